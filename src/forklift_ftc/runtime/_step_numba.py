"""The step of theory §6 as numba functions: PRINTED by runtime/print_numba.py from the definition in
runtime/step.py. Do not edit: change step.py and run `python -m forklift_ftc.runtime.print_numba --write`."""
# flake8: noqa
import math

from numba import njit

# IEEE in the definition's order; the step's sine and tanh, the same bits in every target
from .elementary import FASTMATH, ftc_sin, lane_tanh
from .schema import (CP_CORR, CP_FTC, CP_KAPF, CP_KF, CP_KTH, CP_ON, CP_SIG0, CP_TAU, CP_THKNOWN, CP_TR, CP_USESW, CP_XHAT, OFF_P, OFF_S, OFF_W, OFF_X, OP_AF, OP_DELTA, OP_EPSL, OP_ETA, OP_FHMODE, OP_JSCALE, OP_LAM, OP_OBS, OP_RHOMAX, OP_RHOMIN, OP_TD, OP_THMODE, dstate_offsets, par_size, thr_offsets, xpar_offsets)

U = __import__('numpy').uint64


@njit(cache=True, fastmath=FASTMATH)
def theta_eval(t, P, I, W):
    """theta_j(t) = bias + amplitude sin(omega t + phase) into W[theta] (printed from runtime/step.py)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    wo_theta = I[U(OFF_W + 12)]
    po_th = I[U(OFF_P + 4)]
    for j in range(d):
        W[U(wo_theta + j)] = P[U(po_th + j * 4)] + P[U(po_th + 1 + j * 4)] * ftc_sin(P[U(po_th + 2 + j * 4)] * t + P[U(po_th + 3 + j * 4)])


@njit(cache=True, fastmath=FASTMATH)
def parity(X, P, I, W, observe):
    """The exact parity relations of theory 4.12 at this sample, from the raw reading W[y] less H theta, the previous one (X[par] y_prev) and the previous input (W[u] still holds it): e = F0 . y + F1 . y_prev + G . u_prev, g = lam g + gain e, two low-pass stages v = eps v + (1 - eps) in; a NaN in a sensor the relation uses (now or before) leaves its states as they are and restarts its warm-up (age := 0). W[fd] gets v2 on a channel with a relation, the observer's f_hat elsewhere (through the two stages where the row's eps is set: the decision smoothing of theory 4.13) (printed from runtime/step.py)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    po_op = I[U(OFF_P + 10)]
    po_par = I[U(OFF_P + 24)]
    xo_par = I[U(OFF_X + 10)]
    wo_f_hat = I[U(OFF_W + 6)]
    wo_fd = I[U(OFF_W + 20)]
    wo_y = I[U(OFF_W + 0)]
    po_H = I[U(OFF_P + 3)]
    wo_theta = I[U(OFF_W + 12)]
    wo_u = I[U(OFF_W + 9)]
    e0 = par_size(p, m)
    e1 = xpar_offsets(q)[1]
    e2 = xpar_offsets(q)[2]
    e3 = xpar_offsets(q)[5]
    e4 = xpar_offsets(q)[0]
    e5 = xpar_offsets(q)[3]
    known = int(P[U(po_op + OP_THMODE)]) != 2
    anyp = False
    for i in range(q):
        if P[U(po_par + i * e0)] < 0.5 or not observe:
            eps = P[U(po_par + 3 + i * e0)]
            if eps > 0.0 and observe:
                v1 = eps * X[U(xo_par + e1 + i)] + (1.0 - eps) * W[U(wo_f_hat + i)]
                X[U(xo_par + e1 + i)] = v1
                X[U(xo_par + e2 + i)] = eps * X[U(xo_par + e2 + i)] + (1.0 - eps) * v1
                W[U(wo_fd + i)] = X[U(xo_par + e2 + i)]
            else:
                W[U(wo_fd + i)] = W[U(wo_f_hat + i)]
        else:
            anyp = True
            ok = True
            e = 0.0
            for j in range(p):
                if not (P[U(po_par + 6 + i * e0 + j)] == 0.0 and P[U(po_par + (6 + p) + i * e0 + j)] == 0.0):
                    yj = W[U(wo_y + j)]
                    if known:
                        for jj in range(d):
                            yj = yj - P[U(po_H + j * d + jj)] * W[U(wo_theta + jj)]
                    yp = X[U(xo_par + e3 + j)]
                    if math.isnan(yj) or math.isnan(yp):
                        ok = False
                    e = e + P[U(po_par + 6 + i * e0 + j)] * yj
                    e = e + P[U(po_par + (6 + p) + i * e0 + j)] * yp
            for j in range(m):
                e = e + P[U(po_par + (6 + 2 * p) + i * e0 + j)] * W[U(wo_u + j)]
            if ok:
                eps = P[U(po_par + 3 + i * e0)]
                g = P[U(po_par + 2 + i * e0)] * X[U(xo_par + e4 + i)] + P[U(po_par + 1 + i * e0)] * e
                v1 = eps * X[U(xo_par + e1 + i)] + (1.0 - eps) * g
                X[U(xo_par + e4 + i)] = g
                X[U(xo_par + e1 + i)] = v1
                X[U(xo_par + e2 + i)] = eps * X[U(xo_par + e2 + i)] + (1.0 - eps) * v1
                X[U(xo_par + e5 + i)] = X[U(xo_par + e5 + i)] + 1.0
            else:
                X[U(xo_par + e5 + i)] = 0.0
            W[U(wo_fd + i)] = X[U(xo_par + e2 + i)]
    if anyp:
        for j in range(p):
            yj = W[U(wo_y + j)]
            if known:
                for jj in range(d):
                    yj = yj - P[U(po_H + j * d + jj)] * W[U(wo_theta + jj)]
            X[U(xo_par + e3 + j)] = yj


@njit(cache=True, fastmath=FASTMATH)
def process(t, dt, X, P, I, W):
    """The algorithm at time t from the raw reading W[y] (and W[theta]) (printed from runtime/step.py)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    wo_y = I[U(OFF_W + 0)]
    wo_invalid = I[U(OFF_W + 14)]
    wo_y_used = I[U(OFF_W + 2)]
    xo_yhold = I[U(OFF_X + 7)]
    po_op = I[U(OFF_P + 10)]
    wo_e_y = I[U(OFF_W + 3)]
    xo_z = I[U(OFF_X + 1)]
    xo_xh = I[U(OFF_X + 2)]
    wo_s = I[U(OFF_W + 4)]
    wo_nu = I[U(OFF_W + 5)]
    wo_f_hat = I[U(OFF_W + 6)]
    po_Dt = I[U(OFF_P + 8)]
    po_Wf = I[U(OFF_P + 9)]
    xo_rho = I[U(OFF_X + 3)]
    po_H = I[U(OFF_P + 3)]
    wo_theta = I[U(OFF_W + 12)]
    po_thr = I[U(OFF_P + 23)]
    xo_wthr = I[U(OFF_X + 9)]
    po_par = I[U(OFF_P + 24)]
    wo_Jt = I[U(OFF_W + 18)]
    xo_dstate = I[U(OFF_X + 8)]
    xo_par = I[U(OFF_X + 10)]
    wo_fd = I[U(OFF_W + 20)]
    po_cp = I[U(OFF_P + 20)]
    po_sig = I[U(OFF_P + 21)]
    wo_u = I[U(OFF_W + 9)]
    wo_r = I[U(OFF_W + 10)]
    wo_sigma = I[U(OFF_W + 11)]
    wo_y_m = I[U(OFF_W + 13)]
    po_C = I[U(OFF_P + 2)]
    po_Cinv = I[U(OFF_P + 19)]
    wo_x_c = I[U(OFF_W + 7)]
    wo_e_t = I[U(OFF_W + 8)]
    xo_xs = I[U(OFF_X + 4)]
    po_Ss = I[U(OFF_P + 16)]
    xo_sig_off = I[U(OFF_X + 6)]
    xo_integ = I[U(OFF_X + 5)]
    po_K0 = I[U(OFF_P + 11)]
    po_K = I[U(OFF_P + 12)]
    po_N0 = I[U(OFF_P + 13)]
    po_SsBi = I[U(OFF_P + 17)]
    po_SsAbk = I[U(OFF_P + 18)]
    wo_dinteg = I[U(OFF_W + 21)]
    wo_unorm = I[U(OFF_W + 19)]
    e0 = thr_offsets(q)[0]
    e1 = thr_offsets(q)[1]
    e2 = thr_offsets(q)[4]
    e3 = thr_offsets(q)[2]
    e4 = par_size(p, m)
    e5 = dstate_offsets(q)[0]
    e6 = dstate_offsets(q)[2]
    e7 = xpar_offsets(q)[3]
    e8 = xpar_offsets(q)[4]
    e9 = dstate_offsets(q)[1]
    e10 = dstate_offsets(q)[4]
    e11 = dstate_offsets(q)[3]
    # --- dropout hold (conditioning)
    for i in range(p):
        yi = W[U(wo_y + i)]
        if math.isnan(yi):
            W[U(wo_invalid + i)] = 1.0
            W[U(wo_y_used + i)] = X[U(xo_yhold + i)]
        else:
            W[U(wo_invalid + i)] = 0.0
            W[U(wo_y_used + i)] = yi
            X[U(xo_yhold + i)] = yi
    # --- observer outputs: e_y = z - Cb xh, s = Dt e_y, nu, f_hat = nu + Wf e_y (theory 4.1, 4.5)
    delta_ = P[U(po_op + OP_DELTA)]
    thmode = int(P[U(po_op + OP_THMODE)])
    full = P[U(po_op + OP_FHMODE)] < 0.5
    observe = P[U(po_op + OP_OBS)] > 0.5
    for i in range(p):
        W[U(wo_e_y + i)] = X[U(xo_z + i)] - X[U(xo_xh + (n + i))]
    for i in range(q):
        if not observe:
            W[U(wo_s + i)] = 0.0
            W[U(wo_nu + i)] = 0.0
            W[U(wo_f_hat + i)] = 0.0
        else:
            si = 0.0
            fi = 0.0
            for j in range(p):
                si = si + P[U(po_Dt + i * p + j)] * W[U(wo_e_y + j)]
                fi = fi + P[U(po_Wf + i * p + j)] * W[U(wo_e_y + j)]
            W[U(wo_s + i)] = si
            nui = X[U(xo_rho + i)] * si / (abs(si) + delta_)
            W[U(wo_nu + i)] = nui
            fi = nui + fi if full else nui
            if thmode == 1:
                for j in range(d):
                    fi = fi - P[U(po_H + I[U(OFF_S + i)] * d + j)] * W[U(wo_theta + j)]
            W[U(wo_f_hat + i)] = fi
    # --- exact parity relations (theory 4.12) and the decision smoothing (4.13)
    parity(X, P, I, W, observe)
    # --- detection and isolation, latched (theory 4.6), against J_i(t) (4.8) or h_i (4.12); a channel with a sequential decision (4.13) also flags once the CUSUM of the observer's own f_hat, cg = max(0, cg + |f_hat| / J - 1), exceeds cus
    T_d_ = P[U(po_op + OP_TD)]
    for i in range(q):
        dyn = 0.0
        for k in range(4):
            dyn = dyn + P[U(po_thr + e0 + i * 4 + k)] * X[U(xo_wthr + k)]
        for k in range(4):
            dyn = dyn + P[U(po_thr + e1 + i * 4 + k)] * X[U(xo_wthr + 4 + k)]
        for k in range(4):
            dyn = dyn + P[U(po_thr + e2 + i * 4 + k)] * X[U(xo_wthr + 8 + k)]
        J = P[U(po_thr + e3 + i)] + (dyn if dyn > 0.0 else 0.0)
        if P[U(po_par + i * e4)] > 0.5:
            J = P[U(po_par + (e4 - 1) + i * e4)]
        J = J * P[U(po_op + OP_JSCALE)]
        W[U(wo_Jt + i)] = J
        if not (X[U(xo_dstate + e5 + i)] > 0.5 or not observe):
            if W[U(wo_invalid + I[U(OFF_S + i)])] > 0.5:
                X[U(xo_dstate + e5 + i)] = 1.0
                X[U(xo_dstate + e6 + i)] = t
            else:
                warmed = P[U(po_par + i * e4)] < 0.5 or X[U(xo_par + e7 + i)] >= P[U(po_par + 4 + i * e4)]
                above = abs(W[U(wo_fd + i)]) > J and warmed
                fire = False
                if P[U(po_par + 5 + i * e4)] > 0.0:
                    cgi = 0.0
                    if warmed:
                        cgi = X[U(xo_par + e8 + i)] + abs(W[U(wo_f_hat + i)]) / J - 1.0
                        cgi = cgi if cgi > 0.0 else 0.0
                    X[U(xo_par + e8 + i)] = cgi
                    fire = cgi > P[U(po_par + 5 + i * e4)]
                if above:
                    if X[U(xo_dstate + e9 + i)] < 0.0:
                        X[U(xo_dstate + e9 + i)] = t
                    if t - X[U(xo_dstate + e9 + i)] >= T_d_ - 1e-09 * dt:
                        fire = True
                else:
                    X[U(xo_dstate + e9 + i)] = -1.0
                if fire:
                    X[U(xo_dstate + e5 + i)] = 1.0
                    X[U(xo_dstate + e6 + i)] = t
    # --- controller (theory 5)
    if P[U(po_cp + CP_ON)] < 0.5:
        for j in range(m):
            v = 0.0
            for rr in range(ns):
                if int(P[U(po_sig + 2 + rr * 4)]) == j and (P[U(po_sig + rr * 4)] <= t and t < P[U(po_sig + 1 + rr * 4)]):
                    v = v + P[U(po_sig + 3 + rr * 4)]
            W[U(wo_u + j)] = v
            W[U(wo_r + j)] = W[U(wo_u + j)]
            W[U(wo_sigma + j)] = 0.0
    else:
        after = P[U(po_cp + CP_FTC)] > 0.5 and t >= P[U(po_cp + CP_TR)]
        changed = X[U(xo_dstate + e10)] < 0.5
        for i in range(q):
            ci = 1.0 if after and X[U(xo_dstate + e5 + i)] > 0.5 else 0.0
            if ci != X[U(xo_dstate + e11 + i)]:
                changed = True
            X[U(xo_dstate + e11 + i)] = ci
        # --- x_c = C^-1 (y - H theta - sum over corrected i of e_S(i) f_hat_i) (5.1), a corrected entry read as c_S(i) x_hat instead where CP_CORR is set (5.1), or x_hat (5.8)
        thknown = P[U(po_cp + CP_THKNOWN)] > 0.5
        for i in range(p):
            v = W[U(wo_y_used + i)]
            if thknown:
                for jj in range(d):
                    v = v - P[U(po_H + i * d + jj)] * W[U(wo_theta + jj)]
            W[U(wo_y_m + i)] = v
        for i in range(q):
            if X[U(xo_dstate + e11 + i)] > 0.5:
                if P[U(po_cp + CP_CORR)] > 0.5:
                    v = 0.0
                    for j in range(n):
                        v = v + P[U(po_C + I[U(OFF_S + i)] * n + j)] * X[U(xo_xh + j)]
                    W[U(wo_y_m + I[U(OFF_S + i)])] = v
                else:
                    W[U(wo_y_m + I[U(OFF_S + i)])] = W[U(wo_y_m + I[U(OFF_S + i)])] - W[U(wo_f_hat + i)]
        xhat = P[U(po_cp + CP_XHAT)] > 0.5
        for i in range(n):
            if xhat:
                v = X[U(xo_xh + i)]
            else:
                v = 0.0
                for j in range(p):
                    v = v + P[U(po_Cinv + i * p + j)] * W[U(wo_y_m + j)]
            W[U(wo_x_c + i)] = v
            W[U(wo_e_t + i)] = v - X[U(xo_xs + i)]
        for j in range(m):
            v = 0.0
            for rr in range(ns):
                if int(P[U(po_sig + 2 + rr * 4)]) == j and (P[U(po_sig + rr * 4)] <= t and t < P[U(po_sig + 1 + rr * 4)]):
                    v = v + P[U(po_sig + 3 + rr * 4)]
            W[U(wo_r + j)] = v
        # --- bumpless re-initialisation when the corrected set changes: t0 := t, integral := 0 (5.3)
        if changed:
            for j in range(m):
                v = 0.0
                for i in range(n):
                    v = v + P[U(po_Ss + j * n + i)] * W[U(wo_e_t + i)]
                X[U(xo_sig_off + j)] = v
                X[U(xo_integ + j)] = 0.0
            X[U(xo_dstate + e10)] = 1.0
        snorm = 0.0
        for j in range(m):
            v = -X[U(xo_sig_off + j)] - X[U(xo_integ + j)]
            for i in range(n):
                v = v + P[U(po_Ss + j * n + i)] * W[U(wo_e_t + i)]
            W[U(wo_sigma + j)] = v
            snorm = snorm + v * v
        snorm = math.sqrt(snorm)
        gain = P[U(po_cp + CP_TAU)] + P[U(po_cp + CP_KTH)]
        if after:
            fn = 0.0
            for i in range(q):
                fn = fn + W[U(wo_f_hat + i)] * W[U(wo_f_hat + i)]
            gain = gain + (P[U(po_cp + CP_KF)] * math.sqrt(fn) + P[U(po_cp + CP_KAPF)])
        use_sw = P[U(po_cp + CP_USESW)] > 0.5
        den = snorm + P[U(po_cp + CP_SIG0)]
        for j in range(m):
            v = 0.0
            for i in range(n):
                v = v - (P[U(po_K0 + j * n + i)] * W[U(wo_x_c + i)] + P[U(po_K + j * n + i)] * W[U(wo_e_t + i)])
            for jj in range(m):
                v = v + P[U(po_N0 + j * m + jj)] * W[U(wo_r + jj)]
            if use_sw and den > 0.0:
                for jj in range(m):
                    v = v - P[U(po_SsBi + j * m + jj)] * gain * W[U(wo_sigma + jj)] / den
            W[U(wo_u + j)] = v
        # --- the surface integral's rate Ss (A_s - B K) e_t, which advance_algorithm integrates
        for j in range(m):
            v = 0.0
            for i in range(n):
                v = v + P[U(po_SsAbk + j * n + i)] * W[U(wo_e_t + i)]
            W[U(wo_dinteg + j)] = v
    v = 0.0
    for j in range(m):
        v = v + W[U(wo_u + j)] * W[U(wo_u + j)]
    W[U(wo_unorm)] = math.sqrt(v)


@njit(cache=True, fastmath=FASTMATH)
def adapt_gains(dt, X, P, I, W):
    """The adaptive gains' forward-Euler update (theory 4.4), from W[s]; part of advance_algorithm (a lane kernel runs it in a loop of its own) (printed from runtime/step.py)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    po_op = I[U(OFF_P + 10)]
    wo_s = I[U(OFF_W + 4)]
    xo_rho = I[U(OFF_X + 3)]
    if P[U(po_op + OP_OBS)] >= 0.5:
        # --- adaptive gains (theory 4.4): rho' = eta |s| tanh((|s| - lam)/eps_l), projected
        lam_ = P[U(po_op + OP_LAM)]
        eps_l_ = P[U(po_op + OP_EPSL)]
        eta_ = P[U(po_op + OP_ETA)]
        rmin_ = P[U(po_op + OP_RHOMIN)]
        rmax_ = P[U(po_op + OP_RHOMAX)]
        for i in range(q):
            a = abs(W[U(wo_s + i)])
            if eps_l_ > 0.0:
                sw = lane_tanh((a - lam_) / eps_l_)
            else:
                sw = 1.0 if a > lam_ else (-1.0) if a < lam_ else 0.0
            ri = X[U(xo_rho + i)] + dt * eta_ * a * sw
            X[U(xo_rho + i)] = rmin_ if ri < rmin_ else rmax_ if ri > rmax_ else ri


@njit(cache=True, fastmath=FASTMATH)
def advance_algorithm(dt, X, P, I, W):
    """Forward-Euler update of the algorithm's states (printed from runtime/step.py)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    po_op = I[U(OFF_P + 10)]
    po_cp = I[U(OFF_P + 20)]
    xo_integ = I[U(OFF_X + 5)]
    wo_dinteg = I[U(OFF_W + 21)]
    po_As = I[U(OFF_P + 14)]
    xo_xs = I[U(OFF_X + 4)]
    po_Bs = I[U(OFF_P + 15)]
    wo_r = I[U(OFF_W + 10)]
    wo_dxh = I[U(OFF_W + 15)]
    po_thr = I[U(OFF_P + 23)]
    xo_xh = I[U(OFF_X + 2)]
    xo_wthr = I[U(OFF_X + 9)]
    wo_unorm = I[U(OFF_W + 19)]
    wo_e_y = I[U(OFF_W + 3)]
    xo_z = I[U(OFF_X + 1)]
    po_An = I[U(OFF_P + 5)]
    po_Bn = I[U(OFF_P + 6)]
    wo_u = I[U(OFF_W + 9)]
    po_L = I[U(OFF_P + 7)]
    po_C = I[U(OFF_P + 2)]
    po_H = I[U(OFF_P + 3)]
    wo_theta = I[U(OFF_W + 12)]
    wo_nu = I[U(OFF_W + 5)]
    xo_yhold = I[U(OFF_X + 7)]
    e0 = thr_offsets(q)[3]
    a_f_ = P[U(po_op + OP_AF)]
    thmode = int(P[U(po_op + OP_THMODE)])
    if P[U(po_cp + CP_ON)] > 0.5:
        # --- surface integral: integ' = Ss (A_s - B K) e_t (its rate from process); reference model: xs' = A_s xs + B_s r
        for j in range(m):
            X[U(xo_integ + j)] = X[U(xo_integ + j)] + dt * W[U(wo_dinteg + j)]
        for i in range(n):
            v = 0.0
            for jj in range(n):
                v = v + P[U(po_As + i * n + jj)] * X[U(xo_xs + jj)]
            for j in range(m):
                v = v + P[U(po_Bs + i * m + j)] * W[U(wo_r + j)]
            W[U(wo_dxh + i)] = v
        for i in range(n):
            X[U(xo_xs + i)] = X[U(xo_xs + i)] + dt * W[U(wo_dxh + i)]
    if P[U(po_op + OP_OBS)] >= 0.5:
        # --- adaptive-threshold filters (theory 4.8): w' = -a w + b, exact for a held b
        if P[U(po_thr + 4)] != 0.0:
            bxh = 0.0
            for i in range(n):
                bxh = bxh + X[U(xo_xh + i)] * X[U(xo_xh + i)]
            bxh = math.sqrt(bxh)
            bx = bxh
            for k in range(4):
                bx = bx + P[U(po_thr + 8 + k)] * X[U(xo_wthr + k)]
            for k in range(4):
                bx = bx + P[U(po_thr + 12 + k)] * X[U(xo_wthr + 4 + k)]
            for k in range(4):
                bx = bx + P[U(po_thr + e0 + k)] * X[U(xo_wthr + 8 + k)]
            bu = W[U(wo_unorm)]
            for k in range(4):
                ed = P[U(po_thr + k)]
                gd = P[U(po_thr + 4 + k)]
                X[U(xo_wthr + k)] = ed * X[U(xo_wthr + k)] + gd * bx
                X[U(xo_wthr + 4 + k)] = ed * X[U(xo_wthr + 4 + k)] + gd * bu
                X[U(xo_wthr + 8 + k)] = ed * X[U(xo_wthr + 8 + k)] + gd * bxh
        # --- observer (theory 4.1): xh' = Ab xh + Bb u + [mode 0] Hb theta + L e_y + Fb nu; e_y = z - Cb xh again from the states (process left them as they were: the same numbers), so that a target which runs this update apart need not keep process's e_y
        for i in range(p):
            W[U(wo_e_y + i)] = X[U(xo_z + i)] - X[U(xo_xh + (n + i))]
        for i in range(n):
            v = 0.0
            for jj in range(n):
                v = v + P[U(po_An + i * n + jj)] * X[U(xo_xh + jj)]
            for j in range(m):
                v = v + P[U(po_Bn + i * m + j)] * W[U(wo_u + j)]
            for j in range(p):
                v = v + P[U(po_L + i * p + j)] * W[U(wo_e_y + j)]
            W[U(wo_dxh + i)] = v
        for r in range(p):
            v = -X[U(xo_xh + (n + r))]
            for jj in range(n):
                v = v + P[U(po_C + r * n + jj)] * X[U(xo_xh + jj)]
            if thmode == 0:
                for j in range(d):
                    v = v + P[U(po_H + r * d + j)] * W[U(wo_theta + j)]
            sl = I[U(OFF_S + q + r)]
            if sl >= 0:
                v = v + W[U(wo_nu + sl)]
            v = v * a_f_
            for j in range(p):
                v = v + P[U(po_L + (n + r) * p + j)] * W[U(wo_e_y + j)]
            W[U(wo_dxh + (n + r))] = v
        for i in range(n + p):
            X[U(xo_xh + i)] = X[U(xo_xh + i)] + dt * W[U(wo_dxh + i)]
        # --- software output filter (theory 3): z' = -a_f z + a_f y, y the used reading (the hold state: process set it to this step's y_used)
        for i in range(p):
            X[U(xo_z + i)] = X[U(xo_z + i)] + dt * a_f_ * (X[U(xo_yhold + i)] - X[U(xo_z + i)])
    adapt_gains(dt, X, P, I, W)


@njit(cache=True, fastmath=FASTMATH)
def measure(k, t, X, P, I, W, noise):
    """Sensor readings of the simulated plant: faults act on c = C x, then + H theta (printed from runtime/step.py)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    po_C = I[U(OFF_P + 2)]
    xo_x = I[U(OFF_X + 0)]
    po_H = I[U(OFF_P + 3)]
    wo_theta = I[U(OFF_W + 12)]
    po_ftab = I[U(OFF_P + 22)]
    wo_y = I[U(OFF_W + 0)]
    wo_clean = I[U(OFF_W + 17)]
    for i in range(p):
        c = 0.0
        for jj in range(n):
            c = c + P[U(po_C + i * n + jj)] * X[U(xo_x + jj)]
        hth = 0.0
        for j in range(d):
            hth = hth + P[U(po_H + i * d + j)] * W[U(wo_theta + j)]
        rd = c
        for r in range(nf):
            if not (int(P[U(po_ftab + 1 + r * 6)]) != i or not (P[U(po_ftab + 2 + r * 6)] <= t and t < P[U(po_ftab + 3 + r * 6)])):
                kind = int(P[U(po_ftab + r * 6)])
                if kind == 0:
                    rd = P[U(po_ftab + 4 + r * 6)] * rd
                elif kind == 1:
                    rd = P[U(po_ftab + 4 + r * 6)]
                elif kind == 2:
                    rd = rd + P[U(po_ftab + 4 + r * 6)]
                elif kind == 3:
                    rd = rd + P[U(po_ftab + 4 + r * 6)] * (t - P[U(po_ftab + 2 + r * 6)])
                elif kind == 4:
                    rd = rd + P[U(po_ftab + 4 + r * 6)] * noise[U(k), U(int(P[U(po_ftab + 5 + r * 6)]))]
                elif kind == 5:
                    rd = math.nan
                elif kind == 6:
                    lim = P[U(po_ftab + 4 + r * 6)]
                    raw = rd + hth
                    if raw > lim:
                        raw = lim
                    elif raw < -lim:
                        raw = -lim
                    rd = raw - hth
        W[U(wo_y + i)] = rd + hth
        W[U(wo_clean + i)] = c + hth


@njit(cache=True, fastmath=FASTMATH)
def fault_equivalent(I, W):
    """f = conditioned signal - (C x + H theta): the additive-equivalent fault (printed from runtime/step.py)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    wo_f = I[U(OFF_W + 1)]
    wo_y_used = I[U(OFF_W + 2)]
    wo_clean = I[U(OFF_W + 17)]
    for i in range(p):
        W[U(wo_f + i)] = W[U(wo_y_used + i)] - W[U(wo_clean + i)]


@njit(cache=True, fastmath=FASTMATH)
def advance_plant(dt, X, P, I, W):
    """Forward-Euler update of the simulated truth x' = (A + dA) x + (B + dB) u; returns the status (1: a plant or observer state left +-DIVERGENCE_LIMIT or is not finite) (printed from runtime/step.py)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    po_Ap = I[U(OFF_P + 0)]
    xo_x = I[U(OFF_X + 0)]
    po_Bp = I[U(OFF_P + 1)]
    wo_u = I[U(OFF_W + 9)]
    wo_dx = I[U(OFF_W + 16)]
    xo_xh = I[U(OFF_X + 2)]
    for i in range(n):
        v = 0.0
        for jj in range(n):
            v = v + P[U(po_Ap + i * n + jj)] * X[U(xo_x + jj)]
        for j in range(m):
            v = v + P[U(po_Bp + i * m + j)] * W[U(wo_u + j)]
        W[U(wo_dx + i)] = v
    status = 0
    for i in range(n):
        xi = X[U(xo_x + i)] + dt * W[U(wo_dx + i)]
        X[U(xo_x + i)] = xi
        if not abs(xi) < 1000000.0:
            status = 1
    for i in range(n + p):
        if not abs(X[U(xo_xh + i)]) < 1000000.0:
            status = 1
    return status


@njit(cache=True, fastmath=FASTMATH)
def record(rec, row, t, X, I, W):
    """One log row [t, x, y, f, f_hat, flags, rho, u, r, xs, sigma, nu, J, f_obs] (printed from schema.RECORD)."""
    n, m, p, q, d, nf, ns, nn = I[0], I[1], I[2], I[3], I[4], I[5], I[6], I[7]
    r = U(row)
    rec[r, 0] = t
    c = 1
    o = I[U(OFF_X + 0)]   # x: X[x]
    for i in range(n):
        rec[r, U(c + i)] = X[U(o + i)]
    c += n
    o = I[U(OFF_W + 0)]   # y: W[y]
    for i in range(p):
        rec[r, U(c + i)] = W[U(o + i)]
    c += p
    o = I[U(OFF_W + 1)]   # f: W[f]
    for i in range(p):
        rec[r, U(c + i)] = W[U(o + i)]
    c += p
    o = I[U(OFF_W + 20)]   # f_hat: W[fd]
    for i in range(q):
        rec[r, U(c + i)] = W[U(o + i)]
    c += q
    o = I[U(OFF_X + 8)]   # flags: X[dstate]
    for i in range(q):
        rec[r, U(c + i)] = X[U(o + i)]
    c += q
    o = I[U(OFF_X + 3)]   # rho: X[rho]
    for i in range(q):
        rec[r, U(c + i)] = X[U(o + i)]
    c += q
    o = I[U(OFF_W + 9)]   # u: W[u]
    for i in range(m):
        rec[r, U(c + i)] = W[U(o + i)]
    c += m
    o = I[U(OFF_W + 10)]   # r: W[r]
    for i in range(m):
        rec[r, U(c + i)] = W[U(o + i)]
    c += m
    o = I[U(OFF_X + 4)]   # xs: X[xs]
    for i in range(n):
        rec[r, U(c + i)] = X[U(o + i)]
    c += n
    o = I[U(OFF_W + 11)]   # sigma: W[sigma]
    for i in range(m):
        rec[r, U(c + i)] = W[U(o + i)]
    c += m
    o = I[U(OFF_W + 5)]   # nu: W[nu]
    for i in range(q):
        rec[r, U(c + i)] = W[U(o + i)]
    c += q
    o = I[U(OFF_W + 18)]   # J: W[Jt]
    for i in range(q):
        rec[r, U(c + i)] = W[U(o + i)]
    c += q
    o = I[U(OFF_W + 6)]   # f_obs: W[f_hat]
    for i in range(q):
        rec[r, U(c + i)] = W[U(o + i)]
    c += q


SOURCE_HASH = 'e429858c23bee3d6'
