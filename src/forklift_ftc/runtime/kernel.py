"""The step kernel (theory §6), written once over flat float64 arrays and compiled with numba.

One kernel, many uses: the single run, the batch (``run_batch``, parallel over runs) and the
real-time stepper (``rt_step``) all call the same ``process`` / ``advance_*`` functions, so they
give the same numbers.  With ``NUMBA_DISABLE_JIT=1`` the same code runs as plain Python.

Data (laid out as :mod:`forklift_ftc.runtime.schema` defines, packed by :mod:`forklift_ftc.runtime.layout`):

* ``P`` (float64): every parameter block (plant truth, observer and controller gains, tables),
  at the offsets ``I[OFF_P + P_*]``;
* ``I`` (int64): dimensions ``n, m, p, q, d, nf, ns, nn``, the offsets, the monitored indices S
  and, per sensor, its fault-channel slot (-1 if unmonitored);
* ``X`` (float64): the evolving state (plant, filter, observer, rho, reference model, surface
  integral/offset, held samples, discrete state) at ``I[OFF_X + X_*]``;
* ``W`` (float64): the workspace of one step (outputs of the step at ``I[OFF_W + W_*]``).

Order within a step (§6): faults -> y -> dropout hold -> e_y, s, nu, f_hat -> parity relations -> flags ->
x_c, sigma, u -> record -> Euler update of every state.  Nothing allocates inside a step.

The observer update uses the structure of the augmentation (§3): ``Ab = [[A, 0], [a_f C,
-a_f I]]``, ``Bb = [B; 0]``, ``Hb = [0; a_f H]``, ``Fb = [0; a_f F_S]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# the layouts of P, X, W, I and of their sub-blocks, and the fault codes: all in .schema
from .schema import (  # noqa: F401  (re-exported: the kernel's names of the layout)
    CP_FTC, CP_KAPF, CP_KF, CP_KTH, CP_ON, CP_SIG0, CP_TAU, CP_THKNOWN, CP_TR, CP_USESW, CP_XHAT, DIMS,
    FAULT_COLUMNS, FT_KIND, FT_P1, FT_P2, FT_SENSOR, FT_T0, FT_T1, FaultKind, N_CP, N_OP, OFF_P, OFF_S, OFF_W,
    OFF_X, OP_AF, OP_DELTA, OP_EPSL, OP_ETA, OP_FHMODE, OP_J, OP_JSCALE, OP_LAM, OP_OBS, OP_RHOMAX, OP_RHOMIN,
    OP_TD, OP_THMODE, PAR_EPS, PAR_F0, PAR_GAIN, PAR_LAM, PAR_ON, PAR_WARM, P_AN, P_AP, P_AS, P_BN, P_BP, P_BS,
    P_C, P_CINV, P_CP, P_DT, P_FIELDS, P_FTAB, P_H, P_K, P_K0, P_L, P_N0, P_OP, P_PAR, P_SIG, P_SS, P_SSABK,
    P_SSBI, P_TH, P_THR, P_WF, RECORD, SIGNAL_COLUMNS, SIG_CH, SIG_T0, SIG_T1, SIG_VAL, THETA_COLUMNS, THR_ED,
    THR_GD, THR_HU, THR_HX, THR_KX, THR_POLES, WTHR_S, WTHR_SIZE, WTHR_U, WTHR_X, W_CLEAN, W_DX, W_DXH, W_ET,
    W_EY, W_F, W_FD, W_FH, W_FIELDS, W_INV, W_JT, W_NU, W_R, W_S, W_SG, W_TH, W_U, W_UNORM, W_XC, W_Y, W_YM,
    W_YU, X_DSTATE, X_FIELDS, X_INTEG, X_PAR, X_RHO, X_SIGOFF, X_WTHR, X_X, X_XH, X_XS, X_YHOLD, X_Z,
    dstate_offsets, par_size, thr_offsets, xpar_offsets)

#: index cast: unsigned indices skip numba's negative-index wrap-around, which blocks vectorisation
U = np.uint64

# fault kinds as plain ints (compile-time constants of the numba code)
_GAIN, _STUCK, _BIAS, _DRIFT, _NOISE, _DROPOUT, _SAT = (int(k) for k in FaultKind)

# status codes
STATUS_OK, STATUS_DIVERGED = 0, 1
DIVERGENCE_LIMIT = 1e6

FASTMATH = {"reassoc", "contract", "nsz"}   # no 'nnan'/'ninf': NaN marks dropouts and divergence


@njit(cache=True, fastmath=FASTMATH)
def signal_value(P, o_sig, ns, t, j):
    """Sum of the rows ``[t0, t1, channel, value]`` of the signal table active at t for channel j."""
    v = 0.0
    for r in range(ns):
        b = o_sig + SIGNAL_COLUMNS * r
        if int(P[U(b + SIG_CH)]) == j and P[U(b + SIG_T0)] <= t < P[U(b + SIG_T1)]:
            v += P[U(b + SIG_VAL)]
    return v


@njit(cache=True, fastmath=FASTMATH)
def theta_eval(t, P, I, W):
    """theta_j(t) = bias + amplitude sin(omega t + phase) into W[U(theta)]."""
    d = I[4]
    o_th = I[U(OFF_P + P_TH)]
    w_th = I[U(OFF_W + W_TH)]
    for j in range(d):
        b = o_th + THETA_COLUMNS * j
        W[U(w_th + j)] = P[U(b)] + P[U(b + 1)] * math.sin(P[U(b + 2)] * t + P[U(b + 3)])


@njit(cache=True, fastmath=FASTMATH)
def measure(k, t, X, P, I, W, noise):
    """Sensor readings of the simulated plant: faults act on ``c = C x``, then ``+ H theta`` (§2).

    Writes the raw measurement into W[U(y)] (NaN on dropout) and ``C x + H theta`` into W[U(clean)].
    ``noise`` is this run's (chunk_steps, nn) sample array, row ``k`` relative to the chunk.
    """
    n, p, d, nf = I[0], I[2], I[4], I[5]
    o_c, o_h, o_f = I[U(OFF_P + P_C)], I[U(OFF_P + P_H)], I[U(OFF_P + P_FTAB)]
    x0 = I[U(OFF_X + X_X)]
    w_th, w_y, w_cl = I[U(OFF_W + W_TH)], I[U(OFF_W + W_Y)], I[U(OFF_W + W_CLEAN)]
    for i in range(p):
        c = 0.0
        for jj in range(n):
            c += P[U(o_c + i * n + jj)] * X[U(x0 + jj)]
        hth = 0.0
        for j in range(d):
            hth += P[U(o_h + i * d + j)] * W[U(w_th + j)]
        rd = c
        for r in range(nf):
            b = o_f + FAULT_COLUMNS * r
            if int(P[U(b + FT_SENSOR)]) != i or not (P[U(b + FT_T0)] <= t < P[U(b + FT_T1)]):
                continue
            kind = int(P[U(b + FT_KIND)])
            if kind == _GAIN:
                rd = P[U(b + FT_P1)] * rd
            elif kind == _STUCK:
                rd = P[U(b + FT_P1)]
            elif kind == _BIAS:
                rd = rd + P[U(b + FT_P1)]
            elif kind == _DRIFT:
                rd = rd + P[U(b + FT_P1)] * (t - P[U(b + FT_T0)])
            elif kind == _NOISE:
                rd = rd + P[U(b + FT_P1)] * noise[U(k), U(int(P[U(b + FT_P2)]))]
            elif kind == _DROPOUT:
                rd = math.nan
            elif kind == _SAT:
                lim = P[U(b + FT_P1)]
                raw = rd + hth
                if raw > lim:
                    raw = lim
                elif raw < -lim:
                    raw = -lim
                rd = raw - hth
        W[U(w_y + i)] = rd + hth
        W[U(w_cl + i)] = c + hth


@njit(cache=True, fastmath=FASTMATH)
def process(t, dt, X, P, I, W):
    """The algorithm at time t, from the raw measurement W[U(y)] (and W[U(theta)]).

    Dropout hold -> e_y, s, nu, f_hat (§4.1, §4.5) -> exact parity relations (§4.12) -> latched flags
    (§4.6) -> x_c (corrected measurement or x_hat), sigma, u (§5).
    Updates the held samples, the discrete state and, on re-initialisation, the surface offset.
    """
    n, m, p, q, d, ns = I[0], I[1], I[2], I[3], I[4], I[6]
    oS = OFF_S
    x_xh, x_rho, x_xs = I[U(OFF_X + X_XH)], I[U(OFF_X + X_RHO)], I[U(OFF_X + X_XS)]
    x_int, x_off, x_yh, x_ds = I[U(OFF_X + X_INTEG)], I[U(OFF_X + X_SIGOFF)], I[U(OFF_X + X_YHOLD)], I[U(OFF_X + X_DSTATE)]
    x_z = I[U(OFF_X + X_Z)]
    w_y, w_yu, w_ey, w_s, w_nu = I[U(OFF_W + W_Y)], I[U(OFF_W + W_YU)], I[U(OFF_W + W_EY)], I[U(OFF_W + W_S)], I[U(OFF_W + W_NU)]
    w_fh, w_xc, w_et, w_u, w_r = I[U(OFF_W + W_FH)], I[U(OFF_W + W_XC)], I[U(OFF_W + W_ET)], I[U(OFF_W + W_U)], I[U(OFF_W + W_R)]
    w_sg, w_th, w_ym, w_inv = I[U(OFF_W + W_SG)], I[U(OFF_W + W_TH)], I[U(OFF_W + W_YM)], I[U(OFF_W + W_INV)]
    o_h, o_dt, o_wf, o_op = I[U(OFF_P + P_H)], I[U(OFF_P + P_DT)], I[U(OFF_P + P_WF)], I[U(OFF_P + P_OP)]
    o_k0, o_k, o_n0, o_ss = I[U(OFF_P + P_K0)], I[U(OFF_P + P_K)], I[U(OFF_P + P_N0)], I[U(OFF_P + P_SS)]
    o_ssbi, o_cinv, o_cp, o_sig = I[U(OFF_P + P_SSBI)], I[U(OFF_P + P_CINV)], I[U(OFF_P + P_CP)], I[U(OFF_P + P_SIG)]
    # --- dropout hold (conditioning) -----------------------------------------------------------
    for i in range(p):
        yi = W[U(w_y + i)]
        if math.isnan(yi):
            W[U(w_inv + i)] = 1.0
            W[U(w_yu + i)] = X[U(x_yh + i)]
        else:
            W[U(w_inv + i)] = 0.0
            W[U(w_yu + i)] = yi
            X[U(x_yh + i)] = yi
    # --- observer outputs: e_y = z - Cb xh, s = Dt e_y, nu, f_hat = nu + Wf e_y (§4.1, §4.5) ----
    delta = P[U(o_op + OP_DELTA)]
    thmode = int(P[U(o_op + OP_THMODE)])
    full = P[U(o_op + OP_FHMODE)] < 0.5
    observe = P[U(o_op + OP_OBS)] > 0.5      # off: no observer (s = nu = f_hat = 0, no flags)
    for i in range(p):
        W[U(w_ey + i)] = X[U(x_z + i)] - X[U(x_xh + n + i)]
    for i in range(q):
        if not observe:
            W[U(w_s + i)] = 0.0
            W[U(w_nu + i)] = 0.0
            W[U(w_fh + i)] = 0.0
            continue
        si = 0.0
        fi = 0.0
        for j in range(p):
            si += P[U(o_dt + i * p + j)] * W[U(w_ey + j)]
            fi += P[U(o_wf + i * p + j)] * W[U(w_ey + j)]
        W[U(w_s + i)] = si
        nui = X[U(x_rho + i)] * si / (abs(si) + delta)
        W[U(w_nu + i)] = nui
        fi = nui + fi if full else nui
        if thmode == 1:                      # paper-literal: subtract F_S^T H theta
            for j in range(d):
                fi -= P[U(o_h + I[U(oS + i)] * d + j)] * W[U(w_th + j)]
        W[U(w_fh + i)] = fi
    # --- exact parity relations (§4.12): the decision statistic of the channels with one ------
    parity(X, P, I, W, observe)
    # --- detection and isolation, latched (§4.6), against J_i(t) (§4.8) or h_i (§4.12) -------
    T_d = P[U(o_op + OP_TD)]
    o_thr, x_w, w_jt = I[U(OFF_P + P_THR)], I[U(OFF_X + X_WTHR)], I[U(OFF_W + W_JT)]
    o_par, w_fd, x_par = I[U(OFF_P + P_PAR)], I[U(OFF_W + W_FD)], I[U(OFF_X + X_PAR)]
    npr = par_size(p, m)
    KT = THR_POLES
    t_kx, t_ku, t_j0, _, t_ks, _ = thr_offsets(q)
    d_fl, d_on, d_ft, d_ftc, d_ini, _ = dstate_offsets(q)
    _, _, _, p_age, _ = xpar_offsets(q)
    for i in range(q):
        dyn = 0.0                            # the model-error part, >= 0 (its discretisation may dip below)
        for k in range(KT):
            dyn += P[U(o_thr + t_kx + i * KT + k)] * X[U(x_w + WTHR_X + k)]
        for k in range(KT):
            dyn += P[U(o_thr + t_ku + i * KT + k)] * X[U(x_w + WTHR_U + k)]
        for k in range(KT):
            dyn += P[U(o_thr + t_ks + i * KT + k)] * X[U(x_w + WTHR_S + k)]
        J = P[U(o_thr + t_j0 + i)] + (dyn if dyn > 0.0 else 0.0)
        if P[U(o_par + i * npr + PAR_ON)] > 0.5:
            J = P[U(o_par + i * npr + npr - 1)]
        J *= P[U(o_op + OP_JSCALE)]              # the calibrated scale (theory §4.14)
        W[U(w_jt + i)] = J
        if X[U(x_ds + d_fl + i)] > 0.5 or not observe:
            continue
        if W[U(w_inv + I[U(oS + i)])] > 0.5:
            X[U(x_ds + d_fl + i)] = 1.0
            X[U(x_ds + d_ft + i)] = t
        elif abs(W[U(w_fd + i)]) > J and (P[U(o_par + i * npr + PAR_ON)] < 0.5 or
                                          X[U(x_par + p_age + i)] >= P[U(o_par + i * npr + PAR_WARM)]):
            if X[U(x_ds + d_on + i)] < 0.0:
                X[U(x_ds + d_on + i)] = t
            if t - X[U(x_ds + d_on + i)] >= T_d - 1e-9 * dt:
                X[U(x_ds + d_fl + i)] = 1.0
                X[U(x_ds + d_ft + i)] = t
        else:
            X[U(x_ds + d_on + i)] = -1.0
    # --- controller (§5) ---------------------------------------------------------------------
    if P[U(o_cp + CP_ON)] < 0.5:
        for j in range(m):                   # open loop: the signal table is the input itself
            W[U(w_u + j)] = signal_value(P, o_sig, ns, t, j)
            W[U(w_r + j)] = W[U(w_u + j)]
            W[U(w_sg + j)] = 0.0
        input_norm(I, W)
        return
    after = P[U(o_cp + CP_FTC)] > 0.5 and t >= P[U(o_cp + CP_TR)]
    changed = X[U(x_ds + d_ini)] < 0.5
    for i in range(q):
        ci = 1.0 if (after and X[U(x_ds + d_fl + i)] > 0.5) else 0.0
        if ci != X[U(x_ds + d_ftc + i)]:
            changed = True
        X[U(x_ds + d_ftc + i)] = ci
    # corrected measurement x_c = C^-1 (y - H theta - sum_{corrected i} e_S(i) f_hat_i)   (§5.1),
    # or the observer's estimate x_c = x_hat (the first n entries of xh, before this step's update)
    thknown = P[U(o_cp + CP_THKNOWN)] > 0.5
    for i in range(p):
        v = W[U(w_yu + i)]
        if thknown:
            for j in range(d):
                v -= P[U(o_h + i * d + j)] * W[U(w_th + j)]
        W[U(w_ym + i)] = v
    for i in range(q):
        if X[U(x_ds + d_ftc + i)] > 0.5:
            W[U(w_ym + I[U(oS + i)])] -= W[U(w_fh + i)]
    xhat = P[U(o_cp + CP_XHAT)] > 0.5        # x_c = x_hat, the observer's plant-state estimate (§5.8)
    for i in range(n):
        if xhat:
            v = X[U(x_xh + i)]
        else:
            v = 0.0
            for j in range(p):
                v += P[U(o_cinv + i * p + j)] * W[U(w_ym + j)]
        W[U(w_xc + i)] = v
        W[U(w_et + i)] = v - X[U(x_xs + i)]
    for j in range(m):
        W[U(w_r + j)] = signal_value(P, o_sig, ns, t, j)
    # bumpless re-initialisation when the corrected set changes: t0 := t, integral := 0  (§5.3)
    if changed:
        for j in range(m):
            v = 0.0
            for i in range(n):
                v += P[U(o_ss + j * n + i)] * W[U(w_et + i)]
            X[U(x_off + j)] = v
            X[U(x_int + j)] = 0.0
        X[U(x_ds + d_ini)] = 1.0
    snorm = 0.0
    for j in range(m):
        v = -X[U(x_off + j)] - X[U(x_int + j)]
        for i in range(n):
            v += P[U(o_ss + j * n + i)] * W[U(w_et + i)]
        W[U(w_sg + j)] = v
        snorm += v * v
    snorm = math.sqrt(snorm)
    gain = P[U(o_cp + CP_TAU)] + P[U(o_cp + CP_KTH)]
    if after:
        fn = 0.0
        for i in range(q):
            fn += W[U(w_fh + i)] * W[U(w_fh + i)]
        gain += P[U(o_cp + CP_KF)] * math.sqrt(fn) + P[U(o_cp + CP_KAPF)]
    use_sw = P[U(o_cp + CP_USESW)] > 0.5
    den = snorm + P[U(o_cp + CP_SIG0)]
    for j in range(m):
        v = 0.0                              # u_eq = -K0 x_c - K e_t + N0 r   (eq. 32)
        for i in range(n):
            v -= P[U(o_k0 + j * n + i)] * W[U(w_xc + i)] + P[U(o_k + j * n + i)] * W[U(w_et + i)]
        for jj in range(m):
            v += P[U(o_n0 + j * m + jj)] * W[U(w_r + jj)]
        if use_sw and den > 0.0:             # u_sw = -(Ss B)^-1 gain sigma/(||sigma|| + sigma0)
            for jj in range(m):
                v -= P[U(o_ssbi + j * m + jj)] * gain * W[U(w_sg + jj)] / den
        W[U(w_u + j)] = v
    input_norm(I, W)


@njit(cache=True, fastmath=FASTMATH)
def parity(X, P, I, W, observe):
    """The exact parity relations of theory §4.12 at this sample, from the raw reading W[y] less
    ``H theta`` (theta mode 0 and 1), the previous one (X[par] y_prev) and the previous input
    (W[u] still holds it): ``e = F0 . y + F1 . y_prev + G . u_prev``, ``g = lam g + gain e``, two
    low-pass stages ``v = eps v + (1 - eps) in``; a NaN in a sensor the relation uses (now or
    before) leaves its states as they are and restarts its warm-up (``age`` := 0; the flags wait
    for ``age >= warm``).  W[fd] gets ``v2`` on a channel with a relation, the observer's
    ``f_hat`` elsewhere, through the same two stages where the row's ``eps`` is set without a
    relation (the decision smoothing of theory §4.13)."""
    m, p, q, d = I[1], I[2], I[3], I[4]
    o_par, o_h, o_op = I[U(OFF_P + P_PAR)], I[U(OFF_P + P_H)], I[U(OFF_P + P_OP)]
    x_par, w_fd, w_fh = I[U(OFF_X + X_PAR)], I[U(OFF_W + W_FD)], I[U(OFF_W + W_FH)]
    w_y, w_u, w_th = I[U(OFF_W + W_Y)], I[U(OFF_W + W_U)], I[U(OFF_W + W_TH)]
    npr = par_size(p, m)
    s_g, s_v1, s_v2, s_age, s_yp = xpar_offsets(q)
    known = int(P[U(o_op + OP_THMODE)]) != 2
    anyp = False
    for i in range(q):
        b = o_par + i * npr
        if P[U(b + PAR_ON)] < 0.5 or not observe:
            eps = P[U(b + PAR_EPS)]
            if eps > 0.0 and observe:        # the decision smoothing of theory §4.13
                v1 = eps * X[U(x_par + s_v1 + i)] + (1.0 - eps) * W[U(w_fh + i)]
                X[U(x_par + s_v1 + i)] = v1
                X[U(x_par + s_v2 + i)] = eps * X[U(x_par + s_v2 + i)] + (1.0 - eps) * v1
                W[U(w_fd + i)] = X[U(x_par + s_v2 + i)]
            else:
                W[U(w_fd + i)] = W[U(w_fh + i)]
            continue
        anyp = True
        ok = True
        e = 0.0
        for j in range(p):
            f0 = P[U(b + PAR_F0 + j)]
            f1 = P[U(b + PAR_F0 + p + j)]
            if f0 == 0.0 and f1 == 0.0:
                continue
            yj = W[U(w_y + j)]
            if known:
                for jj in range(d):
                    yj -= P[U(o_h + j * d + jj)] * W[U(w_th + jj)]
            yp = X[U(x_par + s_yp + j)]
            if math.isnan(yj) or math.isnan(yp):
                ok = False
            e += f0 * yj
            e += f1 * yp
        for j in range(m):
            e += P[U(b + PAR_F0 + 2 * p + j)] * W[U(w_u + j)]
        if ok:
            eps = P[U(b + PAR_EPS)]
            g = P[U(b + PAR_LAM)] * X[U(x_par + s_g + i)] + P[U(b + PAR_GAIN)] * e
            v1 = eps * X[U(x_par + s_v1 + i)] + (1.0 - eps) * g
            X[U(x_par + s_g + i)] = g
            X[U(x_par + s_v1 + i)] = v1
            X[U(x_par + s_v2 + i)] = eps * X[U(x_par + s_v2 + i)] + (1.0 - eps) * v1
            X[U(x_par + s_age + i)] += 1.0
        else:
            X[U(x_par + s_age + i)] = 0.0
        W[U(w_fd + i)] = X[U(x_par + s_v2 + i)]
    if anyp:
        for j in range(p):
            yj = W[U(w_y + j)]
            if known:
                for jj in range(d):
                    yj -= P[U(o_h + j * d + jj)] * W[U(w_th + jj)]
            X[U(x_par + s_yp + j)] = yj


@njit(cache=True, fastmath=FASTMATH)
def input_norm(I, W):
    """``||u||_2`` of the step's input W[u] into W[unorm] (drives the adaptive threshold, §4.8)."""
    m = I[1]
    w_u = I[U(OFF_W + W_U)]
    v = 0.0
    for j in range(m):
        v += W[U(w_u + j)] * W[U(w_u + j)]
    W[U(I[U(OFF_W + W_UNORM)])] = math.sqrt(v)


@njit(cache=True, fastmath=FASTMATH)
def advance_algorithm(dt, X, P, I, W):
    """Forward-Euler update of the algorithm's states: reference model, surface integral,
    observer, adaptive gains and output filter (§4.1, §4.4, §5)."""
    n, m, p, q, d = I[0], I[1], I[2], I[3], I[4]
    N = n + p
    x_z, x_xh, x_rho, x_xs, x_int = I[U(OFF_X + X_Z)], I[U(OFF_X + X_XH)], I[U(OFF_X + X_RHO)], I[U(OFF_X + X_XS)], I[U(OFF_X + X_INTEG)]
    w_yu, w_ey, w_s, w_nu, w_et = I[U(OFF_W + W_YU)], I[U(OFF_W + W_EY)], I[U(OFF_W + W_S)], I[U(OFF_W + W_NU)], I[U(OFF_W + W_ET)]
    w_u, w_r, w_th, w_dxh = I[U(OFF_W + W_U)], I[U(OFF_W + W_R)], I[U(OFF_W + W_TH)], I[U(OFF_W + W_DXH)]
    o_an, o_bn, o_c, o_h, o_l = I[U(OFF_P + P_AN)], I[U(OFF_P + P_BN)], I[U(OFF_P + P_C)], I[U(OFF_P + P_H)], I[U(OFF_P + P_L)]
    o_op, o_cp, o_as, o_bs, o_sab = I[U(OFF_P + P_OP)], I[U(OFF_P + P_CP)], I[U(OFF_P + P_AS)], I[U(OFF_P + P_BS)], I[U(OFF_P + P_SSABK)]
    a_f = P[U(o_op + OP_AF)]
    thmode = int(P[U(o_op + OP_THMODE)])
    slot0 = OFF_S + q
    if P[U(o_cp + CP_ON)] > 0.5:
        # surface integral: integ' = Ss (A_s - B K) e_t ; reference model: xs' = A_s xs + B_s r
        for j in range(m):
            v = 0.0
            for i in range(n):
                v += P[U(o_sab + j * n + i)] * W[U(w_et + i)]
            X[U(x_int + j)] += dt * v
        for i in range(n):
            v = 0.0
            for jj in range(n):
                v += P[U(o_as + i * n + jj)] * X[U(x_xs + jj)]
            for j in range(m):
                v += P[U(o_bs + i * m + j)] * W[U(w_r + j)]
            W[U(w_dxh + i)] = v                 # scratch: dxs
        for i in range(n):
            X[U(x_xs + i)] += dt * W[U(w_dxh + i)]
    if P[U(o_op + OP_OBS)] < 0.5:
        return                               # no observer: its states, rho and z stay as they are
    # adaptive-threshold filters (§4.8): w' = -a w + b, b = bound of ||x|| or ||u||, exact for a held b
    o_thr, x_w = I[U(OFF_P + P_THR)], I[U(OFF_X + X_WTHR)]
    KT = THR_POLES
    if P[U(o_thr + THR_GD)] != 0.0:          # gd of the first filter: 0 for a fixed threshold
        bxh = 0.0
        for i in range(n):
            bxh += X[U(x_xh + i)] * X[U(x_xh + i)]
        bxh = math.sqrt(bxh)
        bx = bxh
        o_hs = o_thr + thr_offsets(q)[3]
        for k in range(KT):                  # + the bound of the estimation error ||x - x_hat||
            bx += P[U(o_thr + THR_HX + k)] * X[U(x_w + WTHR_X + k)]
        for k in range(KT):
            bx += P[U(o_thr + THR_HU + k)] * X[U(x_w + WTHR_U + k)]
        for k in range(KT):
            bx += P[U(o_hs + k)] * X[U(x_w + WTHR_S + k)]
        bu = W[U(I[U(OFF_W + W_UNORM)])]
        for k in range(KT):
            ed = P[U(o_thr + THR_ED + k)]
            gd = P[U(o_thr + THR_GD + k)]
            X[U(x_w + WTHR_X + k)] = ed * X[U(x_w + WTHR_X + k)] + gd * bx
            X[U(x_w + WTHR_U + k)] = ed * X[U(x_w + WTHR_U + k)] + gd * bu
            X[U(x_w + WTHR_S + k)] = ed * X[U(x_w + WTHR_S + k)] + gd * bxh
    # observer (§4.1): xh' = Ab xh + Bb u + [mode 0] Hb theta + L e_y + Fb nu, Ab etc. by blocks
    for i in range(n):
        v = 0.0
        for jj in range(n):
            v += P[U(o_an + i * n + jj)] * X[U(x_xh + jj)]
        for j in range(m):
            v += P[U(o_bn + i * m + j)] * W[U(w_u + j)]
        for j in range(p):
            v += P[U(o_l + i * p + j)] * W[U(w_ey + j)]
        W[U(w_dxh + i)] = v
    for r in range(p):
        v = -X[U(x_xh + n + r)]
        for jj in range(n):
            v += P[U(o_c + r * n + jj)] * X[U(x_xh + jj)]
        if thmode == 0:
            for j in range(d):
                v += P[U(o_h + r * d + j)] * W[U(w_th + j)]
        sl = I[U(slot0 + r)]
        if sl >= 0:
            v += W[U(w_nu + sl)]
        v *= a_f
        for j in range(p):
            v += P[U(o_l + (n + r) * p + j)] * W[U(w_ey + j)]
        W[U(w_dxh + n + r)] = v
    for i in range(N):
        X[U(x_xh + i)] += dt * W[U(w_dxh + i)]
    # adaptive gains (§4.4): rho' = eta |s| tanh((|s| - lam)/eps_l), projected on [rho_min, rho_max]
    lam = P[U(o_op + OP_LAM)]
    eps_l = P[U(o_op + OP_EPSL)]
    eta = P[U(o_op + OP_ETA)]
    rmin = P[U(o_op + OP_RHOMIN)]
    rmax = P[U(o_op + OP_RHOMAX)]
    for i in range(q):
        a = abs(W[U(w_s + i)])
        if eps_l > 0.0:
            sw = math.tanh((a - lam) / eps_l)
        else:
            sw = 1.0 if a > lam else (-1.0 if a < lam else 0.0)
        ri = X[U(x_rho + i)] + dt * eta * a * sw
        X[U(x_rho + i)] = rmin if ri < rmin else (rmax if ri > rmax else ri)
    # software output filter (§3): z' = -a_f z + a_f y
    for i in range(p):
        X[U(x_z + i)] += dt * a_f * (W[U(w_yu + i)] - X[U(x_z + i)])


@njit(cache=True, fastmath=FASTMATH)
def advance_plant(dt, X, P, I, W):
    """Forward-Euler update of the simulated truth ``x' = (A + dA) x + (B + dB) u``.

    Returns the status: 1 (diverged) if a plant or observer state left +-1e6 or is not finite.
    """
    n, m, p = I[0], I[1], I[2]
    x0, xh0 = I[U(OFF_X + X_X)], I[U(OFF_X + X_XH)]
    o_ap, o_bp = I[U(OFF_P + P_AP)], I[U(OFF_P + P_BP)]
    w_u, w_dx = I[U(OFF_W + W_U)], I[U(OFF_W + W_DX)]
    for i in range(n):
        v = 0.0
        for jj in range(n):
            v += P[U(o_ap + i * n + jj)] * X[U(x0 + jj)]
        for j in range(m):
            v += P[U(o_bp + i * m + j)] * W[U(w_u + j)]
        W[U(w_dx + i)] = v
    status = STATUS_OK
    for i in range(n):
        xi = X[U(x0 + i)] + dt * W[U(w_dx + i)]
        X[U(x0 + i)] = xi
        if not (abs(xi) < DIVERGENCE_LIMIT):
            status = STATUS_DIVERGED
    for i in range(n + p):
        if not (abs(X[U(xh0 + i)]) < DIVERGENCE_LIMIT):
            status = STATUS_DIVERGED
    return status


@njit(cache=True, fastmath=FASTMATH)
def _put(rec, row, c, V, v0, size):
    """Copy ``V[v0:v0+size]`` into ``rec[row, c:c+size]``; return the next column."""
    for i in range(size):
        rec[U(row), U(c + i)] = V[U(v0 + i)]
    return c + size


@njit(cache=True, fastmath=FASTMATH)
def record(rec, row, t, X, I, W):
    """Write one log row ``[t, x, y, f, f_hat, flags, rho, u, r, xs, sigma, nu, J]`` (``f_hat``: the
    reconstruction the decision tests, W[fd]; ``J``: its threshold)."""
    n, m, p, q = I[0], I[1], I[2], I[3]
    rec[U(row), 0] = t
    c = _put(rec, row, 1, X, I[U(OFF_X + X_X)], n)
    c = _put(rec, row, c, W, I[U(OFF_W + W_Y)], p)
    c = _put(rec, row, c, W, I[U(OFF_W + W_F)], p)
    c = _put(rec, row, c, W, I[U(OFF_W + W_FD)], q)            # the decision's reconstruction
    c = _put(rec, row, c, X, I[U(OFF_X + X_DSTATE)], q)        # the flags
    c = _put(rec, row, c, X, I[U(OFF_X + X_RHO)], q)
    c = _put(rec, row, c, W, I[U(OFF_W + W_U)], m)
    c = _put(rec, row, c, W, I[U(OFF_W + W_R)], m)
    c = _put(rec, row, c, X, I[U(OFF_X + X_XS)], n)
    c = _put(rec, row, c, W, I[U(OFF_W + W_SG)], m)
    c = _put(rec, row, c, W, I[U(OFF_W + W_NU)], q)
    _put(rec, row, c, W, I[U(OFF_W + W_JT)], q)


@njit(cache=True, fastmath=FASTMATH)
def _fault_equivalent(I, W):
    """f = conditioned signal - (C x + H theta): the additive-equivalent fault (§2)."""
    p = I[2]
    w_f, w_yu, w_cl = I[U(OFF_W + W_F)], I[U(OFF_W + W_YU)], I[U(OFF_W + W_CLEAN)]
    for i in range(p):
        W[U(w_f + i)] = W[U(w_yu + i)] - W[U(w_cl + i)]


@njit(cache=True, fastmath=FASTMATH)
def run(k0, k1, dt, X, P, I, W, noise, kn0, log_every, rec, row0):
    """Run steps k0 .. k1-1 of one run; record every ``log_every``-th step from row ``row0``.

    ``noise[k - kn0]`` holds the samples of step k.  Returns ``(k_end, next_row, status)``;
    the loop stops after the first diverged step.
    """
    row = row0
    status = STATUS_OK
    k = k0
    while k < k1:
        t = k * dt
        theta_eval(t, P, I, W)
        measure(k - kn0, t, X, P, I, W, noise)
        process(t, dt, X, P, I, W)
        _fault_equivalent(I, W)
        if k % log_every == 0 and row < rec.shape[0]:
            record(rec, row, t, X, I, W)
            row += 1
        advance_algorithm(dt, X, P, I, W)
        status = advance_plant(dt, X, P, I, W)
        k += 1
        if status != STATUS_OK:
            break
    return k, row, status


@njit(cache=True, parallel=True)
def run_batch(k0, k1, dt, Xs, Ps, I, Ws, noises, kn0, log_every, recs, rows, status, kend):
    """Run every run r of a batch from its step k0[r] to k1[r], in parallel over runs.

    ``Xs`` (N, nX), ``Ps`` (N, nP), ``Ws`` (N, nW), ``noises`` (N, chunk, nn), ``recs``
    (N, rows, width); ``rows``, ``status``, ``kend`` (N,) are updated in place.  A run whose
    status is not ok is skipped (it stays where it diverged); the others go on.
    """
    N = Xs.shape[0]
    for r in prange(N):
        if status[r] != STATUS_OK or k0[r] >= k1[r]:
            continue
        ke, rw, st = run(k0[r], k1[r], dt, Xs[r], Ps[r], I, Ws[r], noises[r], kn0, log_every, recs[r], rows[r])
        kend[r] = ke
        rows[r] = rw
        status[r] = st


@njit(cache=True, fastmath=FASTMATH)
def rt_step(y, t, dt, X, P, I, W):
    """Real-time step: measured y (p,) at time t -> control in W[U(u)], f_hat, flags; then advance
    the algorithm's states by dt.  Same code as the simulation (``process``, ``advance_algorithm``)."""
    p = I[2]
    w_y = I[U(OFF_W + W_Y)]
    for i in range(p):
        W[U(w_y + i)] = y[i]
    theta_eval(t, P, I, W)
    process(t, dt, X, P, I, W)
    advance_algorithm(dt, X, P, I, W)


@njit(cache=True, fastmath=FASTMATH)
def replay(k0, dt, Y, Uin, Un, X, P, I, W, log_every, rec, row0):
    """Run the observer over recorded data: ``Y`` (K, p) measurements (NaN = dropout) and ``Uin``
    (K, m) applied inputs (or their increments, see :func:`forklift_ftc.sim.diagnose.diagnose`),
    ``Un`` (K,) the norm ``||u||`` of the applied input (the adaptive threshold's input), sample k
    at time (k0 + k) dt.  Same ``process`` / ``advance_algorithm``
    as the simulation, with the controller off and W[u] taken from the log.  Returns the next row.
    """
    p, m = I[2], I[1]
    w_y, w_u, w_f = I[U(OFF_W + W_Y)], I[U(OFF_W + W_U)], I[U(OFF_W + W_F)]
    row = row0
    for kk in range(Y.shape[0]):
        k = k0 + kk
        t = k * dt
        for i in range(p):
            W[U(w_y + i)] = Y[U(kk), U(i)]
            W[U(w_f + i)] = math.nan         # the true fault is unknown in a log
        theta_eval(t, P, I, W)
        process(t, dt, X, P, I, W)
        for j in range(m):
            W[U(w_u + j)] = Uin[U(kk), U(j)]
        W[U(I[U(OFF_W + W_UNORM)])] = Un[U(kk)]
        if k % log_every == 0 and row < rec.shape[0]:
            record(rec, row, t, X, I, W)
            row += 1
        advance_algorithm(dt, X, P, I, W)
    return row


@njit(cache=True, fastmath=FASTMATH)
def rt_step_packed(y, t, B, I):
    """``rt_step`` with the state, workspace and parameters in one buffer, for the lowest call
    overhead from Python.

    ``B`` = ``[dt, X, W, P]``; the last four entries of ``I`` are the offsets of X, W, P and the
    length of P in B (see :class:`forklift_ftc.realtime.RealtimeFTC`).
    """
    L = I.shape[0]
    ox, ow, op_, npar = I[L - 4], I[L - 3], I[L - 2], I[L - 1]
    rt_step(y, t, B[0], B[ox:ow], B[op_:op_ + npar], I, B[ow:op_])
