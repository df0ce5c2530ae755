"""The run-time step of theory §6, defined once as an IR program (:mod:`.ir`).

Three functions, on the arrays of :mod:`.schema`:

* ``theta_eval(t, P, I, W)``: the known disturbance ``theta_j(t)`` (theory §2);
* ``process(t, dt, X, P, I, W)``: from the raw reading W[y] at time t: dropout hold, e_y, s, nu,
  f_hat (§4.1, §4.5), the exact parity relations and the decision smoothing (§4.12, §4.13), the
  thresholds J_i(t) (§4.8) with the calibrated scale (§4.14), the latched flags (§4.6), the
  corrected measurement or the estimate, the sliding surface and the ISMC input (§5), ``||u||``;
* ``advance_algorithm(dt, X, P, I, W)``: the forward-Euler update of the algorithm's states
  (surface integral, reference model, threshold filters, observer, output filter, then the
  adaptive gains: ``adapt_gains(dt, X, P, I, W)``, a function of its own so that a lane kernel
  can run it in a loop of its own);

and the simulated truth around it (simulations only, never printed for an ECU):

* ``measure(k, t, X, P, I, W, noise)``: the sensors' readings ``C x + H theta`` with the faults of
  the fault table acting on ``C x`` (theory §2), ``noise[k, j]`` the run's noise samples;
* ``fault_equivalent(I, W)``: ``f = y_used - (C x + H theta)``, the additive-equivalent fault;
* ``advance_plant(dt, X, P, I, W)``: ``x += dt (Ap x + Bp u)`` (the truth in increment form);
  returns the run's status (diverged where a plant or observer state leaves +-1e6).

The printers make the numba kernel's functions (:mod:`.print_numba`, used by :mod:`.kernel`) and
the C of ``forklift-ftc codegen`` (:mod:`.print_c`) from this one definition.  The order of every
sum is the order written here (left to right).
"""

from __future__ import annotations

import functools

from . import schema as S
from .ir import (NAN, Builder, Ext, fabs, isnan, land, lnot, lor, select, sin, sqrt, tanh, to_int)


def _ext(source):
    """An integer of the schema, spelled ``source`` in numba code and evaluated on the dimensions."""
    code = compile(source, source, "eval")

    def fn(dims):
        return int(eval(code, {k: getattr(S, k) for k in dir(S) if not k.startswith("_")}, dict(dims)))
    return Ext(source, fn)


#: where the step's reference r(t) comes from: "table", the packed signal table of steps (the
#: kernels: a scenario's reference, or an observer-only stepper's input rows); "input", an argument
#: ``r`` (m,) of the step, the command of a vehicle's driver or the input of an observer-only
#: diagnoser (the C of an ECU, :mod:`.print_c`)
REFERENCES = ("table", "input")


@functools.lru_cache(maxsize=2)
def program(reference: str = "table"):
    """The step as an :class:`.ir.Program` (built once per ``reference``, :data:`REFERENCES`)."""
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {REFERENCES}, got {reference!r}")
    b = Builder()
    n, m, p, q, d, nf, ns, nn = b.dims("n", "m", "p", "q", "d", "nf", "ns", "nn")
    N = n + p
    KT = S.THR_POLES

    # ctype "time": a time [s] or a rate of time (theta's frequency and phase); a single-precision
    # build keeps these in double (a float clock's resolution passes dt after dt 2^24 s)
    def P(name, shape, block=None, sub=0, strides=None, doc="", ctype="double"):
        return b.array(name, "P", block or name, shape, strides, sub, doc=doc, ctype=ctype)

    def Pscalar(name, block, entry, ctype="double"):
        return b.array(name, "P", block, (), (), _ext(entry), ctype=ctype)[()]

    # parameters: the plant model and the observer
    C = P("C", (p, n), doc="sensor matrix")
    H = P("H", (p, d), doc="known-disturbance map")
    th_bias = P("th_bias", (d,), "th", 0, (S.THETA_COLUMNS,))
    th_amp = P("th_amp", (d,), "th", 1, (S.THETA_COLUMNS,))
    th_omega = P("th_omega", (d,), "th", 2, (S.THETA_COLUMNS,), ctype="time")
    th_phase = P("th_phase", (d,), "th", 3, (S.THETA_COLUMNS,), ctype="time")
    An = P("An", (n, n), doc="the observer's plant model, increment form (x += dt (An x + Bn u))")
    Bn = P("Bn", (n, m))
    L = P("L", (N, p), doc="observer gain")
    Dt = P("Dt", (q, p), doc="sliding output map s = Dt e_y")
    Wf = P("Wf", (q, p), doc="reconstruction map f_hat = nu + Wf e_y")
    a_f = Pscalar("a_f", "op", "OP_AF")
    delta = Pscalar("delta", "op", "OP_DELTA")
    lam = Pscalar("lam", "op", "OP_LAM")
    eps_l = Pscalar("eps_l", "op", "OP_EPSL")
    eta = Pscalar("eta", "op", "OP_ETA")
    rho_min = Pscalar("rho_min", "op", "OP_RHOMIN")
    rho_max = Pscalar("rho_max", "op", "OP_RHOMAX")
    T_d = Pscalar("T_d", "op", "OP_TD", ctype="time")
    theta_mode = Pscalar("theta_mode", "op", "OP_THMODE")
    fhat_mode = Pscalar("fhat_mode", "op", "OP_FHMODE")
    obs_on = Pscalar("observe", "op", "OP_OBS")
    jscale = Pscalar("J_scale", "op", "OP_JSCALE")
    # the controller
    K0 = P("K0", (m, n))
    K = P("K", (m, n))
    N0 = P("N0", (m, m))
    As = P("As", (n, n), doc="reference model")
    Bs = P("Bs", (n, m))
    Ss = P("Ss", (m, n), doc="sliding surface")
    SsBi = P("SsBi", (m, m), doc="(Ss B)^-1")
    SsAbk = P("SsAbk", (m, n), doc="the surface integral's rate (ControllerDesign.surface_rate)")
    Cinv = P("Cinv", (n, p))
    cp_on = Pscalar("ctrl_on", "cp", "CP_ON")
    tau = Pscalar("tau", "cp", "CP_TAU")
    kappa_th = Pscalar("kappa_th", "cp", "CP_KTH")
    k_f = Pscalar("k_f", "cp", "CP_KF")
    kappa_f = Pscalar("kappa_f", "cp", "CP_KAPF")
    sigma0 = Pscalar("sigma0", "cp", "CP_SIG0")
    T_r = Pscalar("T_r", "cp", "CP_TR", ctype="time")
    use_sw_p = Pscalar("use_switching", "cp", "CP_USESW")
    ftc_p = Pscalar("ftc_on", "cp", "CP_FTC")
    thknown_p = Pscalar("theta_known", "cp", "CP_THKNOWN")
    xhat_p = Pscalar("x_from_estimate", "cp", "CP_XHAT")
    corr_p = Pscalar("corrected_reads_estimate", "cp", "CP_CORR")
    # the reference (signal table rows [t0, t1, channel, value])
    sig_t0 = P("sig_t0", (ns,), "sig", S.SIG_T0, (S.SIGNAL_COLUMNS,), ctype="time")
    sig_t1 = P("sig_t1", (ns,), "sig", S.SIG_T1, (S.SIGNAL_COLUMNS,), ctype="time")
    sig_ch = P("sig_ch", (ns,), "sig", S.SIG_CH, (S.SIGNAL_COLUMNS,))
    sig_val = P("sig_val", (ns,), "sig", S.SIG_VAL, (S.SIGNAL_COLUMNS,))
    # the adaptive threshold (block "thr")
    t_kx, t_ku, t_j0, t_hs, t_ks = (_ext(f"thr_offsets(q)[{k}]") for k in range(5))
    thr_ed = P("thr_ed", (KT,), "thr", S.THR_ED)
    thr_gd = P("thr_gd", (KT,), "thr", S.THR_GD)
    thr_hx = P("thr_hx", (KT,), "thr", S.THR_HX)
    thr_hu = P("thr_hu", (KT,), "thr", S.THR_HU)
    thr_kx = P("thr_kx", (q, KT), "thr", t_kx)
    thr_ku = P("thr_ku", (q, KT), "thr", t_ku)
    thr_J0 = P("thr_J0", (q,), "thr", t_j0)
    thr_hs = P("thr_hs", (KT,), "thr", t_hs)
    thr_ks = P("thr_ks", (q, KT), "thr", t_ks)
    # the parity relations (block "par": one row of par_size(p, m) per channel)
    npr = _ext("par_size(p, m)")
    par_on = P("par_on", (q,), "par", S.PAR_ON, (npr,))
    par_gain = P("par_gain", (q,), "par", S.PAR_GAIN, (npr,))
    par_lam = P("par_lam", (q,), "par", S.PAR_LAM, (npr,))
    par_eps = P("par_eps", (q,), "par", S.PAR_EPS, (npr,))
    par_warm = P("par_warm", (q,), "par", S.PAR_WARM, (npr,))
    par_cus = P("par_cus", (q,), "par", S.PAR_CUS, (npr,))
    par_F0 = P("par_F0", (q, p), "par", S.PAR_F0, (npr, 1))
    par_F1 = P("par_F1", (q, p), "par", S.PAR_F0 + p, (npr, 1))
    par_G = P("par_G", (q, m), "par", S.PAR_F0 + 2 * p, (npr, 1))
    par_h = P("par_h", (q,), "par", npr - 1, (npr,))
    # structure: the monitored sensors and each sensor's channel (-1: unmonitored)
    mon = b.array("monitored", "I", "S", (q,), ctype="int")
    slot = b.array("slot", "I", "S", (p,), None, q, ctype="int")

    # state
    def X(name, shape, block=None, sub=0, ctype="double"):
        return b.array(name, "X", block or name, shape, None, sub, ctype=ctype)

    z = X("z", (p,))
    xh = X("xh", (N,))
    rho = X("rho", (q,))
    xs = X("xs", (n,))
    integ = X("integ", (m,))
    sig_off = X("sig_off", (m,))
    yhold = X("yhold", (p,))
    d_fl, d_on, d_ft, d_ftc, d_ini = (_ext(f"dstate_offsets(q)[{k}]") for k in range(5))
    flag = X("flag", (q,), "dstate", d_fl)
    onset = X("onset", (q,), "dstate", d_on, ctype="time")
    ftime = X("flag_time", (q,), "dstate", d_ft, ctype="time")
    ftc = X("ftc", (q,), "dstate", d_ftc)
    init = X("init", (), "dstate", d_ini)[()]
    wx = X("wthr_x", (KT,), "wthr", S.WTHR_X)
    wu = X("wthr_u", (KT,), "wthr", S.WTHR_U)
    ws = X("wthr_s", (KT,), "wthr", S.WTHR_S)
    s_g, s_v1, s_v2, s_age, s_cg, s_yp = (_ext(f"xpar_offsets(q)[{k}]") for k in range(6))
    pg = X("par_g", (q,), "par", s_g)
    pv1 = X("par_v1", (q,), "par", s_v1)
    pv2 = X("par_v2", (q,), "par", s_v2)
    page = X("par_age", (q,), "par", s_age)
    pcg = X("par_cg", (q,), "par", s_cg)
    pyp = X("par_y_prev", (p,), "par", s_yp)

    # workspace
    def W(name, shape, block=None):
        return b.array(name, "W", block or name, shape)

    y = W("y", (p,))
    yu = W("y_used", (p,))
    ey = W("e_y", (p,))
    s_ = W("s", (q,))
    nu = W("nu", (q,))
    fh = W("f_hat", (q,))
    xc = W("x_c", (n,))
    et = W("e_t", (n,))
    u = W("u", (m,))
    r_ = W("r", (m,))
    sg = W("sigma", (m,))
    theta = W("theta", (d,))
    ym = W("y_m", (p,))
    inv = W("invalid", (p,))
    dxh = W("dxh", (N,))
    Jt = W("Jt", (q,))
    unorm = W("unorm", (1,))[0]
    fd = W("fd", (q,))
    dinteg = W("dinteg", (m,))

    v = b.local("v")

    def less_h_theta(local, row, when):
        """local -= H[row, :] theta, where ``when`` (theta mode known, or the controller's switch)."""
        with b.when(when):
            with b.loop("jj", d) as jj:
                b.set(local, local - H[row, jj] * theta[jj])
    # ---------------------------------------------------------------------------------------------
    with b.function("theta_eval", ("t", "P", "I", "W"),
                    doc="theta_j(t) = bias + amplitude sin(omega t + phase) into W[theta]") as (t,):
        with b.loop("j", d) as j:
            b.set(theta[j], th_bias[j] + th_amp[j] * sin(th_omega[j] * t + th_phase[j]))

    r_in = b.array("r_in", "in", "r", (m,))

    def signal(t, j):
        """v := the reference of channel j at t: the sum of the signal-table rows active at t, or
        the step's argument r[j]."""
        if reference == "input":
            b.set(v, r_in[j])
            return
        b.set(v, 0.0)
        with b.loop("rr", ns) as rr:
            with b.when(land(to_int(sig_ch[rr]).eq(j), land(sig_t0[rr] <= t, t < sig_t1[rr]))):
                b.set(v, v + sig_val[rr])

    def input_norm():
        b.set(v, 0.0)
        with b.loop("j", m) as j:
            b.set(v, v + u[j] * u[j])
        b.set(unorm, sqrt(v))

    with b.function("parity", ("X", "P", "I", "W", "observe:bool"),
                    doc="The exact parity relations of theory 4.12 at this sample, from the raw reading W[y] less "
                        "H theta, the previous one (X[par] y_prev) and the previous input (W[u] still holds it): "
                        "e = F0 . y + F1 . y_prev + G . u_prev, g = lam g + gain e, two low-pass stages "
                        "v = eps v + (1 - eps) in; a NaN in a sensor the relation uses (now or before) leaves its "
                        "states as they are and restarts its warm-up (age := 0). W[fd] gets v2 on a channel with a "
                        "relation, the observer's f_hat elsewhere (through the two stages where the row's eps is set: "
                        "the decision smoothing of theory 4.13)") as (observe,):
        known = b.local("known", "bool")
        eps, v1, g, e, yj, yp = (b.local(k) for k in ("eps", "v1", "g", "e", "yj", "yp"))
        anyp, ok = b.local("anyp", "bool"), b.local("ok", "bool")
        b.set(known, to_int(theta_mode).ne(2))
        b.set(anyp, False)
        with b.loop("i", q) as i:
            with b.when(lor(par_on[i] < 0.5, lnot(observe))):
                b.set(eps, par_eps[i])
                with b.when(land(eps > 0.0, observe)):
                    b.set(v1, eps * pv1[i] + (1.0 - eps) * fh[i])
                    b.set(pv1[i], v1)
                    b.set(pv2[i], eps * pv2[i] + (1.0 - eps) * v1)
                    b.set(fd[i], pv2[i])
                with b.otherwise():
                    b.set(fd[i], fh[i])
            with b.otherwise():
                b.set(anyp, True)
                b.set(ok, True)
                b.set(e, 0.0)
                with b.loop("j", p) as j:
                    with b.when(lnot(land(par_F0[i, j].eq(0.0), par_F1[i, j].eq(0.0)))):
                        b.set(yj, y[j])
                        less_h_theta(yj, j, known)
                        b.set(yp, pyp[j])
                        with b.when(lor(isnan(yj), isnan(yp))):
                            b.set(ok, False)
                        b.set(e, e + par_F0[i, j] * yj)
                        b.set(e, e + par_F1[i, j] * yp)
                with b.loop("j", m) as j:
                    b.set(e, e + par_G[i, j] * u[j])
                with b.when(ok):
                    b.set(eps, par_eps[i])
                    b.set(g, par_lam[i] * pg[i] + par_gain[i] * e)
                    b.set(v1, eps * pv1[i] + (1.0 - eps) * g)
                    b.set(pg[i], g)
                    b.set(pv1[i], v1)
                    b.set(pv2[i], eps * pv2[i] + (1.0 - eps) * v1)
                    b.set(page[i], page[i] + 1.0)
                with b.otherwise():
                    b.set(page[i], 0.0)
                b.set(fd[i], pv2[i])
        with b.when(anyp):
            with b.loop("j", p) as j:
                b.set(yj, y[j])
                less_h_theta(yj, j, known)
                b.set(pyp[j], yj)

    with b.function("process", ("t", "dt", "X", "P", "I", "W"),
                    doc="The algorithm at time t from the raw reading W[y] (and W[theta])") as (t, dt):
        yi, si, fi, nui = (b.local(k) for k in ("yi", "si", "fi", "nui"))
        observe, full = b.local("observe", "bool"), b.local("full", "bool")
        thmode = b.local("thmode", "int")
        b.comment("dropout hold (conditioning)")
        with b.loop("i", p) as i:
            b.set(yi, y[i])
            with b.when(isnan(yi)):
                b.set(inv[i], 1.0)
                b.set(yu[i], yhold[i])
            with b.otherwise():
                b.set(inv[i], 0.0)
                b.set(yu[i], yi)
                b.set(yhold[i], yi)
        b.comment("observer outputs: e_y = z - Cb xh, s = Dt e_y, nu, f_hat = nu + Wf e_y (theory 4.1, 4.5)")
        delta_ = b.local("delta_")
        b.set(delta_, delta)
        b.set(thmode, to_int(theta_mode))
        b.set(full, fhat_mode < 0.5)
        b.set(observe, obs_on > 0.5)
        with b.loop("i", p) as i:
            b.set(ey[i], z[i] - xh[n + i])
        with b.loop("i", q) as i:
            with b.when(lnot(observe)):
                b.set(s_[i], 0.0)
                b.set(nu[i], 0.0)
                b.set(fh[i], 0.0)
            with b.otherwise():
                b.set(si, 0.0)
                b.set(fi, 0.0)
                with b.loop("j", p) as j:
                    b.set(si, si + Dt[i, j] * ey[j])
                    b.set(fi, fi + Wf[i, j] * ey[j])
                b.set(s_[i], si)
                b.set(nui, rho[i] * si / (fabs(si) + delta_))
                b.set(nu[i], nui)
                b.set(fi, select(full, nui + fi, nui))
                with b.when(thmode.eq(1)):             # paper-literal: subtract F_S^T H theta
                    with b.loop("j", d) as j:
                        b.set(fi, fi - H[mon[i], j] * theta[j])
                b.set(fh[i], fi)

        b.comment("exact parity relations (theory 4.12) and the decision smoothing (4.13)")
        b.call("parity", observe)

        b.comment("detection and isolation, latched (theory 4.6), against J_i(t) (4.8) or h_i (4.12); a channel "
                  "with a sequential decision (4.13) also flags once the CUSUM of the observer's own f_hat, "
                  "cg = max(0, cg + |f_hat| / J - 1), exceeds cus")
        dyn, J, T_d_, cgi = b.local("dyn"), b.local("J"), b.local("T_d_"), b.local("cgi")
        above, warmed, fire = b.local("above", "bool"), b.local("warmed", "bool"), b.local("fire", "bool")
        b.set(T_d_, T_d)
        with b.loop("i", q) as i:
            b.set(dyn, 0.0)                 # the model-error part, >= 0 (its discretisation may dip below)
            with b.loop("k", KT) as k:
                b.set(dyn, dyn + thr_kx[i, k] * wx[k])
            with b.loop("k", KT) as k:
                b.set(dyn, dyn + thr_ku[i, k] * wu[k])
            with b.loop("k", KT) as k:
                b.set(dyn, dyn + thr_ks[i, k] * ws[k])
            b.set(J, thr_J0[i] + select(dyn > 0.0, dyn, 0.0))
            with b.when(par_on[i] > 0.5):
                b.set(J, par_h[i])
            b.set(J, J * jscale)            # the calibrated scale (theory 4.14)
            b.set(Jt[i], J)
            with b.when(lnot(lor(flag[i] > 0.5, lnot(observe)))):
                with b.when(inv[mon[i]] > 0.5):
                    b.set(flag[i], 1.0)
                    b.set(ftime[i], t)
                with b.otherwise():
                    b.set(warmed, lor(par_on[i] < 0.5, page[i] >= par_warm[i]))
                    b.set(above, land(fabs(fd[i]) > J, warmed))
                    b.set(fire, False)
                    with b.when(par_cus[i] > 0.0):
                        b.set(cgi, 0.0)
                        with b.when(warmed):
                            b.set(cgi, pcg[i] + fabs(fh[i]) / J - 1.0)
                            b.set(cgi, select(cgi > 0.0, cgi, 0.0))
                        b.set(pcg[i], cgi)
                        b.set(fire, cgi > par_cus[i])
                    with b.when(above):
                        with b.when(onset[i] < 0.0):
                            b.set(onset[i], t)
                        with b.when(t - onset[i] >= T_d_ - 1e-9 * dt):
                            b.set(fire, True)
                    with b.otherwise():
                        b.set(onset[i], -1.0)
                    with b.when(fire):
                        b.set(flag[i], 1.0)
                        b.set(ftime[i], t)

        b.comment("controller (theory 5)")
        after, changed = b.local("after", "bool"), b.local("changed", "bool")
        thknown, xhat, use_sw = b.local("thknown", "bool"), b.local("xhat", "bool"), b.local("use_sw", "bool")
        ci, snorm, gain, fn, den = (b.local(k) for k in ("ci", "snorm", "gain", "fn", "den"))
        with b.when(cp_on < 0.5):
            with b.loop("j", m) as j:                  # open loop: the signal table is the input itself
                signal(t, j)
                b.set(u[j], v)
                b.set(r_[j], u[j])
                b.set(sg[j], 0.0)
        with b.otherwise():
            b.set(after, land(ftc_p > 0.5, t >= T_r))
            b.set(changed, init < 0.5)
            with b.loop("i", q) as i:
                b.set(ci, select(land(after, flag[i] > 0.5), 1.0, 0.0))
                with b.when(ci.ne(ftc[i])):
                    b.set(changed, True)
                b.set(ftc[i], ci)
            b.comment("x_c = C^-1 (y - H theta - sum over corrected i of e_S(i) f_hat_i) (5.1), a corrected "
                      "entry read as c_S(i) x_hat instead where CP_CORR is set (5.1), or x_hat (5.8)")
            b.set(thknown, thknown_p > 0.5)
            with b.loop("i", p) as i:
                b.set(v, yu[i])
                less_h_theta(v, i, thknown)
                b.set(ym[i], v)
            with b.loop("i", q) as i:
                with b.when(ftc[i] > 0.5):
                    with b.when(corr_p > 0.5):             # c_i x_hat: the reading in ideal sliding
                        b.set(v, 0.0)
                        with b.loop("j", n) as j:
                            b.set(v, v + C[mon[i], j] * xh[j])
                        b.set(ym[mon[i]], v)
                    with b.otherwise():                    # y_m - f_hat: the paper's law
                        b.set(ym[mon[i]], ym[mon[i]] - fh[i])
            b.set(xhat, xhat_p > 0.5)
            with b.loop("i", n) as i:
                with b.when(xhat):
                    b.set(v, xh[i])
                with b.otherwise():
                    b.set(v, 0.0)
                    with b.loop("j", p) as j:
                        b.set(v, v + Cinv[i, j] * ym[j])
                b.set(xc[i], v)
                b.set(et[i], v - xs[i])
            with b.loop("j", m) as j:
                signal(t, j)
                b.set(r_[j], v)
            b.comment("bumpless re-initialisation when the corrected set changes: t0 := t, integral := 0 (5.3)")
            with b.when(changed):
                with b.loop("j", m) as j:
                    b.set(v, 0.0)
                    with b.loop("i", n) as i:
                        b.set(v, v + Ss[j, i] * et[i])
                    b.set(sig_off[j], v)
                    b.set(integ[j], 0.0)
                b.set(init, 1.0)
            b.set(snorm, 0.0)
            with b.loop("j", m) as j:
                b.set(v, -sig_off[j] - integ[j])
                with b.loop("i", n) as i:
                    b.set(v, v + Ss[j, i] * et[i])
                b.set(sg[j], v)
                b.set(snorm, snorm + v * v)
            b.set(snorm, sqrt(snorm))
            b.set(gain, tau + kappa_th)
            with b.when(after):
                b.set(fn, 0.0)
                with b.loop("i", q) as i:
                    b.set(fn, fn + fh[i] * fh[i])
                b.set(gain, gain + (k_f * sqrt(fn) + kappa_f))
            b.set(use_sw, use_sw_p > 0.5)
            b.set(den, snorm + sigma0)
            with b.loop("j", m) as j:
                b.set(v, 0.0)                          # u_eq = -K0 x_c - K e_t + N0 r (eq. 32)
                with b.loop("i", n) as i:
                    b.set(v, v - (K0[j, i] * xc[i] + K[j, i] * et[i]))
                with b.loop("jj", m) as jj:
                    b.set(v, v + N0[j, jj] * r_[jj])
                with b.when(land(use_sw, den > 0.0)):  # u_sw = -(Ss B)^-1 gain sigma / (||sigma|| + sigma0)
                    with b.loop("jj", m) as jj:
                        b.set(v, v - SsBi[j, jj] * gain * sg[jj] / den)
                b.set(u[j], v)
            b.comment("the surface integral's rate Ss (A_s - B K) e_t, which advance_algorithm integrates")
            with b.loop("j", m) as j:
                b.set(v, 0.0)
                with b.loop("i", n) as i:
                    b.set(v, v + SsAbk[j, i] * et[i])
                b.set(dinteg[j], v)
        input_norm()

    # ---------------------------------------------------------------------------------------------
    with b.function("adapt_gains", ("dt", "X", "P", "I", "W"),
                    doc="The adaptive gains' forward-Euler update (theory 4.4), from W[s]; part of "
                        "advance_algorithm (a lane kernel runs it in a loop of its own)") as (dt,):
        a, sw, ri = (b.local(k) for k in ("a", "sw", "ri"))
        with b.when(obs_on >= 0.5):                    # no observer: rho stays as it is
            b.comment("adaptive gains (theory 4.4): rho' = eta |s| tanh((|s| - lam)/eps_l), projected")
            lam_, eps_l_, eta_, rmin_, rmax_ = (b.local(k) for k in ("lam_", "eps_l_", "eta_", "rmin_", "rmax_"))
            for loc, val in ((lam_, lam), (eps_l_, eps_l), (eta_, eta), (rmin_, rho_min), (rmax_, rho_max)):
                b.set(loc, val)
            with b.loop("i", q) as i:
                b.set(a, fabs(s_[i]))
                with b.when(eps_l_ > 0.0):
                    b.set(sw, tanh((a - lam_) / eps_l_))
                with b.otherwise():
                    b.set(sw, select(a > lam_, 1.0, select(a < lam_, -1.0, 0.0)))
                b.set(ri, rho[i] + dt * eta_ * a * sw)
                b.set(rho[i], select(ri < rmin_, rmin_, select(ri > rmax_, rmax_, ri)))

    with b.function("advance_algorithm", ("dt", "X", "P", "I", "W"),
                    doc="Forward-Euler update of the algorithm's states") as (dt,):
        bxh, bx, bu, ed, gd = (b.local(k) for k in ("bxh", "bx", "bu", "ed", "gd"))
        thmode = b.local("thmode", "int")
        sl = b.local("sl", "int")
        a_f_ = b.local("a_f_")
        b.set(a_f_, a_f)
        b.set(thmode, to_int(theta_mode))
        with b.when(cp_on > 0.5):
            b.comment("surface integral: integ' = Ss (A_s - B K) e_t (its rate from process); reference model: "
                      "xs' = A_s xs + B_s r")
            with b.loop("j", m) as j:
                b.set(integ[j], integ[j] + dt * dinteg[j])
            with b.loop("i", n) as i:
                b.set(v, 0.0)
                with b.loop("jj", n) as jj:
                    b.set(v, v + As[i, jj] * xs[jj])
                with b.loop("j", m) as j:
                    b.set(v, v + Bs[i, j] * r_[j])
                b.set(dxh[i], v)                       # scratch: dxs
            with b.loop("i", n) as i:
                b.set(xs[i], xs[i] + dt * dxh[i])
        with b.when(obs_on >= 0.5):                    # no observer: its states, rho and z stay as they are
            b.comment("adaptive-threshold filters (theory 4.8): w' = -a w + b, exact for a held b")
            with b.when(thr_gd[0].ne(0.0)):            # gd of the first filter: 0 for a fixed threshold
                b.set(bxh, 0.0)
                with b.loop("i", n) as i:
                    b.set(bxh, bxh + xh[i] * xh[i])
                b.set(bxh, sqrt(bxh))
                b.set(bx, bxh)
                with b.loop("k", KT) as k:             # + the bound of the estimation error ||x - x_hat||
                    b.set(bx, bx + thr_hx[k] * wx[k])
                with b.loop("k", KT) as k:
                    b.set(bx, bx + thr_hu[k] * wu[k])
                with b.loop("k", KT) as k:
                    b.set(bx, bx + thr_hs[k] * ws[k])
                b.set(bu, unorm)
                with b.loop("k", KT) as k:
                    b.set(ed, thr_ed[k])
                    b.set(gd, thr_gd[k])
                    b.set(wx[k], ed * wx[k] + gd * bx)
                    b.set(wu[k], ed * wu[k] + gd * bu)
                    b.set(ws[k], ed * ws[k] + gd * bxh)
            b.comment("observer (theory 4.1): xh' = Ab xh + Bb u + [mode 0] Hb theta + L e_y + Fb nu; e_y = z - Cb xh "
                      "again from the states (process left them as they were: the same numbers), so that a target "
                      "which runs this update apart need not keep process's e_y")
            with b.loop("i", p) as i:
                b.set(ey[i], z[i] - xh[n + i])
            with b.loop("i", n) as i:
                b.set(v, 0.0)
                with b.loop("jj", n) as jj:
                    b.set(v, v + An[i, jj] * xh[jj])
                with b.loop("j", m) as j:
                    b.set(v, v + Bn[i, j] * u[j])
                with b.loop("j", p) as j:
                    b.set(v, v + L[i, j] * ey[j])
                b.set(dxh[i], v)
            with b.loop("r", p) as r:
                b.set(v, -xh[n + r])
                with b.loop("jj", n) as jj:
                    b.set(v, v + C[r, jj] * xh[jj])
                with b.when(thmode.eq(0)):
                    with b.loop("j", d) as j:
                        b.set(v, v + H[r, j] * theta[j])
                b.set(sl, slot[r])
                with b.when(sl >= 0):
                    b.set(v, v + nu[sl])
                b.set(v, v * a_f_)
                with b.loop("j", p) as j:
                    b.set(v, v + L[n + r, j] * ey[j])
                b.set(dxh[n + r], v)
            with b.loop("i", N) as i:
                b.set(xh[i], xh[i] + dt * dxh[i])
            b.comment("software output filter (theory 3): z' = -a_f z + a_f y, y the used reading (the hold state: "
                      "process set it to this step's y_used)")
            with b.loop("i", p) as i:
                b.set(z[i], z[i] + dt * a_f_ * (yhold[i] - z[i]))
        b.call("adapt_gains", dt)

    # ---- the simulated truth ---------------------------------------------------------------------
    xp = X("x", (n,))
    Ap = P("Ap", (n, n), doc="the truth, increment form (x += dt (Ap x + Bp u))")
    Bp = P("Bp", (n, m))
    ft = {c: P(f"ft_{c}", (nf,), "ftab", getattr(S, f"FT_{c.upper()}"), (S.FAULT_COLUMNS,),
               ctype="time" if c in ("t0", "t1") else "double")
          for c in ("kind", "sensor", "t0", "t1", "p1", "p2")}
    f_ = W("f", (p,))
    dx = W("dx", (n,))
    clean = W("clean", (p,))
    noise = b.array("noise", "noise", "noise", (b.local("chunk", "int"), nn))
    kinds = S.FaultKind
    with b.function("measure", ("k", "t", "X", "P", "I", "W", "noise"),
                    doc="Sensor readings of the simulated plant: faults act on c = C x, then + H theta") as (k, t):
        c, hth, rd, lim, raw = (b.local(nm) for nm in ("c", "hth", "rd", "lim", "raw"))
        kind = b.local("kind", "int")
        with b.loop("i", p) as i:
            b.set(c, 0.0)
            with b.loop("jj", n) as jj:
                b.set(c, c + C[i, jj] * xp[jj])
            b.set(hth, 0.0)
            with b.loop("j", d) as j:
                b.set(hth, hth + H[i, j] * theta[j])
            b.set(rd, c)
            with b.loop("r", nf) as r:
                with b.when(lnot(lor(to_int(ft["sensor"][r]).ne(i), lnot(land(ft["t0"][r] <= t, t < ft["t1"][r]))))):
                    b.set(kind, to_int(ft["kind"][r]))
                    p1 = ft["p1"][r]
                    cases = [
                        (kinds.GAIN, lambda: b.set(rd, p1 * rd)),
                        (kinds.STUCK, lambda: b.set(rd, p1)),
                        (kinds.BIAS, lambda: b.set(rd, rd + p1)),
                        (kinds.DRIFT, lambda: b.set(rd, rd + p1 * (t - ft["t0"][r]))),
                        (kinds.NOISE, lambda: b.set(rd, rd + p1 * noise[k, to_int(ft["p2"][r])])),
                        (kinds.DROPOUT, lambda: b.set(rd, NAN)),
                    ]

                    def saturate():
                        b.set(lim, p1)
                        b.set(raw, rd + hth)
                        with b.when(raw > lim):
                            b.set(raw, lim)
                        with b.otherwise():
                            with b.when(raw < -lim):
                                b.set(raw, -lim)
                        b.set(rd, raw - hth)

                    def chain(rest):
                        code, act = rest[0]
                        with b.when(kind.eq(int(code))):
                            act()
                        with b.otherwise():
                            if len(rest) > 1:
                                chain(rest[1:])
                            else:
                                with b.when(kind.eq(int(kinds.SATURATION))):
                                    saturate()
                    chain(cases)
            b.set(y[i], rd + hth)
            b.set(clean[i], c + hth)

    with b.function("fault_equivalent", ("I", "W"),
                    doc="f = conditioned signal - (C x + H theta): the additive-equivalent fault"):
        with b.loop("i", p) as i:
            b.set(f_[i], yu[i] - clean[i])

    with b.function("advance_plant", ("dt", "X", "P", "I", "W"),
                    doc="Forward-Euler update of the simulated truth x' = (A + dA) x + (B + dB) u; returns the "
                        "status (1: a plant or observer state left +-DIVERGENCE_LIMIT or is not finite)") as (dt,):
        status = b.local("status", "int")
        xi = b.local("xi")
        with b.loop("i", n) as i:
            b.set(v, 0.0)
            with b.loop("jj", n) as jj:
                b.set(v, v + Ap[i, jj] * xp[jj])
            with b.loop("j", m) as j:
                b.set(v, v + Bp[i, j] * u[j])
            b.set(dx[i], v)
        b.set(status, S.STATUS_OK)
        with b.loop("i", n) as i:
            b.set(xi, xp[i] + dt * dx[i])
            b.set(xp[i], xi)
            with b.when(lnot(fabs(xi) < S.DIVERGENCE_LIMIT)):
                b.set(status, S.STATUS_DIVERGED)
        with b.loop("i", N) as i:
            with b.when(lnot(fabs(xh[i]) < S.DIVERGENCE_LIMIT)):
                b.set(status, S.STATUS_DIVERGED)
        b.returns(status)
    return b.program()
