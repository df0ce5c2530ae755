"""Packing designs and scenarios into the kernel's flat arrays (see :mod:`.kernel`).

Design time only: everything here validates, allocates and copies; the kernel then only reads.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from . import kernel as K


@dataclass(frozen=True, eq=False)
class Layout:
    """Dimensions and offsets of one run's flat arrays.

    Attributes
    ----------
    dims : dict     n, m, p, q, d, nf (fault rows), ns (signal rows), nn (noise channels)
    I : ndarray (int64)   dimensions, offsets of P/X/W blocks, monitored indices, sensor slots
    P_slices, X_slices, W_slices : dict[str, slice]
    nP, nX, nW : int      lengths of P, X and W
    """

    dims: dict
    I: np.ndarray
    P_slices: dict
    X_slices: dict
    W_slices: dict
    nP: int
    nX: int
    nW: int


def _slices(fields, sizes):
    out, o = {}, 0
    for name in fields:
        out[name] = slice(o, o + sizes[name])
        o += sizes[name]
    return out, o


def make_layout(*, n, m, p, q, d, nf, ns, nn, monitored) -> Layout:
    """The layout for the given sizes and monitored sensor indices (length q); layouts are
    immutable, so equal requests share one object."""
    return _make_layout(int(n), int(m), int(p), int(q), int(d), int(nf), int(ns), int(nn),
                        tuple(int(i) for i in monitored))


@functools.lru_cache(maxsize=256)
def _make_layout(n, m, p, q, d, nf, ns, nn, monitored) -> Layout:
    N = n + p
    psz = {"Ap": n * n, "Bp": n * m, "C": p * n, "H": p * d, "th": 4 * d, "An": n * n, "Bn": n * m,
           "L": N * p, "Dt": q * p, "Wf": q * p, "op": K.N_OP, "K0": m * n, "K": m * n, "N0": m * m,
           "As": n * n, "Bs": n * m, "Ss": m * n, "SsBi": m * m, "SsAbk": m * n, "Cinv": n * p, "cp": K.N_CP,
           "sig": 4 * ns, "ftab": 6 * nf,
           "thr": 5 * K.THR_POLES + 3 * q * K.THR_POLES + q, "par": q * K.par_size(p, m)}
    xsz = {"x": n, "z": p, "xh": N, "rho": q, "xs": n, "integ": m, "sig_off": m, "yhold": p, "dstate": 4 * q + 2,
           "wthr": 3 * K.THR_POLES, "par": 4 * q + p}
    wsz = {"y": p, "f": p, "y_used": p, "e_y": p, "s": q, "nu": q, "f_hat": q, "x_c": n, "e_t": n, "u": m, "r": m,
           "sigma": m, "theta": d, "y_m": p, "invalid": p, "dxh": N, "dx": n, "clean": p,
           "Jt": q, "unorm": 1, "fd": q}
    Ps, nP = _slices(K.P_FIELDS, psz)
    Xs, nX = _slices(K.X_FIELDS, xsz)
    Ws, nW = _slices(K.W_FIELDS, wsz)
    dims = dict(n=n, m=m, p=p, q=q, d=d, nf=nf, ns=ns, nn=nn)
    I = np.zeros(K.OFF_S + q + p, dtype=np.int64)
    I[:K.OFF_P] = [dims[k] for k in K.DIMS]
    I[K.OFF_P:K.OFF_X] = [Ps[k].start for k in K.P_FIELDS]
    I[K.OFF_X:K.OFF_W] = [Xs[k].start for k in K.X_FIELDS]
    I[K.OFF_W:K.OFF_S] = [Ws[k].start for k in K.W_FIELDS]
    I[K.OFF_S:K.OFF_S + q] = monitored
    slots = -np.ones(p, dtype=np.int64)
    for j, i in enumerate(monitored):
        slots[i] = j
    I[K.OFF_S + q:] = slots
    I.setflags(write=False)
    return Layout(dims, I, Ps, Xs, Ws, nP, nX, nW)


def pack_parameters(layout: Layout, *, Ap, Bp, An, Bn, plant, theta_table, observer, controller, sig_tab, ftab,
                    dt: float, observe: bool = True, parity_input=None) -> np.ndarray:
    """Fill P for one run.

    Parameters
    ----------
    layout : Layout
    Ap, Bp : ndarray     simulated truth (nominal + uncertainty) in increment form: the kernel's
                         step ``x += dt (Ap x + Bp u)`` (see :func:`forklift_ftc.models.discrete.increment_form`)
    An, Bn : ndarray     the observer's model of the plant, in the same increment form
    plant : LinearPlant  the nominal design plant (C, H used by the observer)
    theta_table : ndarray (d, 4)   ``[bias, amplitude, omega, phase]``
    observer : ObserverDesign
    controller : ControllerDesign or None (open loop: ``sig_tab`` is the input)
    sig_tab : ndarray (ns', 4) with ns' <= ns (padded with inactive rows)
    ftab : ndarray (nf', 6) with nf' <= nf (padded with inactive rows)
    dt : float
        The step the kernel runs at [s] (the adaptive threshold's filters are discretised for it).
    observe : bool
        False: the run does not evaluate the observer (f_hat = 0, no flags; see ``simulate``).
    parity_input : ndarray (m_plant, m), optional
        Where the kernel's input W[u] is not the plant's input (a replay in increment form,
        :func:`forklift_ftc.sim.diagnose.diagnose`): the map ``u = parity_input @ W[u]`` for the
        input term of the parity relations; None: W[u] is the plant's input.
    """
    S = layout.P_slices
    dims = layout.dims
    P = np.zeros(layout.nP)

    def put(name, arr):
        P[S[name]] = np.asarray(arr, dtype=float).ravel()

    put("Ap", Ap)
    put("Bp", Bp)
    put("C", plant.C)
    put("H", plant.H)
    put("th", theta_table)
    put("An", An)
    put("Bn", Bn)
    put("L", observer.L)
    put("Dt", observer.Dt)
    put("Wf", observer.Wf)
    op = np.zeros(K.N_OP)
    op[K.OP_AF], op[K.OP_DELTA], op[K.OP_LAM], op[K.OP_EPSL] = observer.aug.a_f, observer.delta, observer.lam, observer.eps_l
    op[K.OP_ETA], op[K.OP_RHOMIN], op[K.OP_RHOMAX] = observer.eta, observer.rho_min, observer.rho_max
    op[K.OP_J], op[K.OP_TD], op[K.OP_THMODE] = observer.J, observer.T_d, observer.theta_mode
    op[K.OP_FHMODE] = 1.0 if observer.fhat_mode == "nu" else 0.0
    op[K.OP_OBS] = 1.0 if observe else 0.0
    from ..design.calibration import decision_scale

    op[K.OP_JSCALE] = decision_scale(observer)           # theory §4.14 (1: the design's own threshold)
    put("op", op)
    cp = np.zeros(K.N_CP)
    if controller is not None:
        c = controller
        cp[K.CP_ON] = 1.0
        cp[K.CP_TAU], cp[K.CP_KTH], cp[K.CP_KF], cp[K.CP_KAPF] = c.tau, c.kappa_th, c.k_f, c.kappa_f
        cp[K.CP_SIG0] = c.sigma0
        cp[K.CP_TR] = c.T_r if math.isfinite(c.T_r) else 1e300
        cp[K.CP_USESW] = 0.0 if c.variant == "smc" else 1.0
        cp[K.CP_FTC] = 0.0 if c.variant == "noftc" else 1.0
        cp[K.CP_THKNOWN] = 0.0 if observer.theta_mode == 2 else 1.0
        cp[K.CP_XHAT] = 1.0 if getattr(c, "state_source", "measurement") == "estimate" else 0.0
        put("K0", c.K0)
        put("K", c.K)
        put("N0", c.N0)
        put("As", c.As)
        put("Bs", c.Bs)
        put("Ss", c.Ss)
        put("SsBi", c.SsB_inv)
        put("SsAbk", c.Ss @ (c.As - plant.B @ c.K))
        put("Cinv", c.Cinv)
    put("cp", cp)
    put("thr", threshold_block(observer, dims["q"], dt))
    put("par", parity_block(observer, dims["q"], dims["p"], dims["m"], dt, input_map=parity_input))
    put("sig", _pad(sig_tab, dims["ns"], 4))
    put("ftab", _pad(ftab, dims["nf"], 6))
    return P


def threshold_block(observer, q: int, dt: float) -> np.ndarray:
    """The kernel's "thr" block (see :data:`.kernel.THR_POLES`): the observer's adaptive threshold
    (theory §4.8) with its filters discretised exactly for ``dt``, or the fixed ``J`` (all filter
    coefficients zero, ``J0 = J``) when it has none (a calibration's scale is ``op[OP_JSCALE]``)."""
    KT = K.THR_POLES
    o_k = 4 * KT                             # kx, then ku, then J0, then hs, then ks
    o_s = o_k + 2 * q * KT + q
    out = np.zeros(o_s + KT + q * KT)
    th = getattr(observer, "threshold", None)
    if th is None:
        out[o_k + 2 * q * KT:o_s] = observer.J
        return out
    a = np.asarray(th.poles, dtype=float)
    k = a.size
    if k > KT:
        raise ParameterError(f"an adaptive threshold has at most {KT} filter poles, got {k}")
    ed = np.exp(-a * dt)
    out[:k] = ed
    out[KT:KT + k] = -np.expm1(-a * dt) / a
    out[2 * KT:2 * KT + k] = th.hx
    out[3 * KT:3 * KT + k] = th.hu
    kx = np.zeros((q, KT))
    ku = np.zeros((q, KT))
    kx[:, :k] = th.kx
    ku[:, :k] = th.ku
    out[o_k:o_k + q * KT] = kx.ravel()
    out[o_k + q * KT:o_k + 2 * q * KT] = ku.ravel()
    out[o_k + 2 * q * KT:o_s] = th.J0
    out[o_s:o_s + k] = th.hs
    ks = np.zeros((q, KT))
    ks[:, :k] = th.ks
    out[o_s + KT:] = ks.ravel()
    return out


def parity_block(observer, q: int, p: int, m: int, dt: float, *, input_map=None) -> np.ndarray:
    """The kernel's "par" block (see :func:`.kernel.par_size`): the observer's exact parity
    relations (theory §4.12, ``observer.parity``), one row ``[on, gain, lam, eps, warm, F0, F1, G, h]`` per
    monitored channel (all zero for a channel without one, or an observer without relations, but
    ``eps`` = the observer's ``decision_eps``, theory §4.13);
    ``G @ input_map`` where the kernel's ``m`` inputs map to the plant's by ``input_map``
    (m_plant, m).

    Raises
    ------
    ParameterError
        The relations were designed for another sample time than ``dt`` (their coefficients and
        thresholds hold for one ``dt`` only).
    """
    npr = K.par_size(p, m)
    out = np.zeros((q, npr))
    eps = getattr(observer, "decision_eps", None)
    if eps is not None:                  # the decision smoothing of theory §4.13 (rows without a relation)
        if not math.isclose(observer.dt, dt, rel_tol=1e-9):
            raise ParameterError(f"the observer's decision smoothing was designed for dt = {observer.dt:g} s, the run "
                                 f"steps at dt = {dt:g} s: design the observer at the run's dt")
        out[:, K.PAR_EPS] = np.asarray(eps, dtype=float)
    par = getattr(observer, "parity", None)
    if par is None:
        return out.ravel()
    if not math.isclose(par.dt, dt, rel_tol=1e-9):
        raise ParameterError(f"the observer's parity relations were designed for dt = {par.dt:g} s, the run steps at "
                             f"dt = {dt:g} s: design the observer at the run's dt (or with parity=False)")
    for r in par.relations:
        if r is None:
            continue
        row = out[r.channel]
        row[K.PAR_ON], row[K.PAR_GAIN], row[K.PAR_LAM], row[K.PAR_EPS] = 1.0, r.gain, r.lam, r.eps
        row[K.PAR_WARM] = r.warm
        row[K.PAR_F0:K.PAR_F0 + p] = r.F0
        row[K.PAR_F0 + p:K.PAR_F0 + 2 * p] = r.F1
        row[K.PAR_F0 + 2 * p:npr - 1] = r.G if input_map is None else r.G @ np.asarray(input_map, dtype=float)
        row[npr - 1] = par.h[r.channel]
    return out.ravel()


def _pad(tab: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Pad a table with inactive rows (window [-2, -1), never active for t >= 0)."""
    out = np.zeros((rows, cols))
    out[:, 0:2] = (-2.0, -1.0) if cols == 4 else 0.0
    if cols == 6:
        out[:, 0] = -1.0           # no fault kind
        out[:, 2:4] = (-2.0, -1.0)
    out[:tab.shape[0]] = tab
    return out


def initial_state(layout: Layout, rho0: float) -> np.ndarray:
    """X at t = 0 (§6): all states zero, rho = rho0, no flags, exceed/flag times -1, no previous
    reading for the parity relations (NaN)."""
    X = np.zeros(layout.nX)
    q = layout.dims["q"]
    X[layout.X_slices["par"].start + 4 * q:layout.X_slices["par"].stop] = np.nan
    X[layout.X_slices["rho"]] = rho0
    ds = layout.X_slices["dstate"].start
    X[ds + q:ds + 3 * q] = -1.0
    return X


def record_columns(n: int, m: int, p: int, q: int) -> dict:
    """Column slices of a record row (see :func:`kernel.record`)."""
    sizes = [("t", 1), ("x", n), ("y", p), ("f", p), ("f_hat", q), ("flags", q), ("rho", q), ("u", m),
             ("r", m), ("xs", n), ("sigma", m), ("nu", q), ("J", q)]
    out, o = {}, 0
    for name, size in sizes:
        out[name] = slice(o, o + size)
        o += size
    out["_width"] = o
    return out
