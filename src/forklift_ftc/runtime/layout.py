"""Packing designs and scenarios into the kernel's flat arrays (laid out as :mod:`.schema` defines; see :mod:`.kernel`).

Design time only: everything here validates, allocates and copies; the kernel then only reads.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from . import schema as S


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

    def view(self, X: np.ndarray, block: str, part: str | None = None) -> np.ndarray:
        """A view (not a copy) of block ``block`` of a state vector ``X`` (nX,) or, with ``part``, of
        one of its named sub-blocks (X "dstate": :func:`.schema.dstate_slices`; X "par":
        :func:`.schema.xpar_slices`)."""
        v = X[self.X_slices[block]]
        if part is None:
            return v
        q, p = self.dims["q"], self.dims["p"]
        parts = {"dstate": lambda: S.dstate_slices(q), "par": lambda: S.xpar_slices(q, p)}
        if block not in parts or part not in parts[block]():
            raise ParameterError(f"X block {block!r} has no named part {part!r}")
        return v[parts[block]()[part]]


def make_layout(*, n, m, p, q, d, nf, ns, nn, monitored) -> Layout:
    """The layout for the given sizes and monitored sensor indices (length q); layouts are
    immutable, so equal requests share one object."""
    return _make_layout(int(n), int(m), int(p), int(q), int(d), int(nf), int(ns), int(nn),
                        tuple(int(i) for i in monitored))


@functools.lru_cache(maxsize=256)
def _make_layout(n, m, p, q, d, nf, ns, nn, monitored) -> Layout:
    Ps, nP = S.block_slices(S.P_FIELDS, S.p_sizes(n, m, p, q, d, nf, ns))
    Xs, nX = S.block_slices(S.X_FIELDS, S.x_sizes(n, m, p, q))
    Ws, nW = S.block_slices(S.W_FIELDS, S.w_sizes(n, m, p, q, d))
    dims = dict(n=n, m=m, p=p, q=q, d=d, nf=nf, ns=ns, nn=nn)
    I = np.zeros(S.OFF_S + q + p, dtype=np.int64)
    I[:S.OFF_P] = [dims[k] for k in S.DIMS]
    I[S.OFF_P:S.OFF_X] = [Ps[k].start for k in S.P_FIELDS]
    I[S.OFF_X:S.OFF_W] = [Xs[k].start for k in S.X_FIELDS]
    I[S.OFF_W:S.OFF_S] = [Ws[k].start for k in S.W_FIELDS]
    I[S.OFF_S:S.OFF_S + q] = monitored
    slots = -np.ones(p, dtype=np.int64)
    for j, i in enumerate(monitored):
        slots[i] = j
    I[S.OFF_S + q:] = slots
    I.setflags(write=False)
    return Layout(dims, I, Ps, Xs, Ws, nP, nX, nW)


def layout_of(I) -> Layout:
    """The layout whose offset table is ``I`` (int64, as :attr:`Layout.I`); a table that
    :func:`make_layout` does not make is refused."""
    I = np.asarray(I, dtype=np.int64)
    if I.ndim != 1 or I.size < S.OFF_S:
        raise ParameterError(f"I must be a layout's offset table (runtime.layout.make_layout), got shape {I.shape}")
    n, m, p, q, d, nf, ns, nn = (int(v) for v in I[:S.OFF_P])
    lay = make_layout(n=n, m=m, p=p, q=q, d=d, nf=nf, ns=ns, nn=nn,
                      monitored=[int(v) for v in I[S.OFF_S:S.OFF_S + q]])
    if not np.array_equal(lay.I, I):
        raise ParameterError("I is not a layout made by runtime.layout.make_layout")
    return lay


#: the blocks of P that belong to the run (truth, theta, reference steps, faults); the rest is the
#: design's (:func:`pack_design`)
RUN_BLOCKS = ("Ap", "Bp", "th", "sig", "ftab")


def pack_parameters(layout: Layout, *, Ap, Bp, An, Bn, plant, theta_table, observer, controller, sig_tab, ftab,
                    dt: float, observe: bool = True, parity_input=None) -> np.ndarray:
    """Fill P for one run: :func:`pack_design`, then :func:`put_run_blocks`.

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
    P = pack_design(layout, An=An, Bn=Bn, plant=plant, observer=observer, controller=controller, dt=dt,
                    observe=observe, parity_input=parity_input)
    return put_run_blocks(P, layout, Ap=Ap, Bp=Bp, theta_table=theta_table, sig_tab=sig_tab, ftab=ftab)


def put_run_blocks(P: np.ndarray, layout: Layout, *, Ap, Bp, theta_table, sig_tab, ftab) -> np.ndarray:
    """Write the run's blocks (:data:`RUN_BLOCKS`) into P (nP,), in place; returns P.  The
    arguments are those of :func:`pack_parameters`."""
    blocks = layout.P_slices
    dims = layout.dims
    for name, arr in (("Ap", Ap), ("Bp", Bp), ("th", theta_table), ("sig", _pad(sig_tab, dims["ns"], S.SIGNAL_COLUMNS)),
                      ("ftab", _pad(ftab, dims["nf"], S.FAULT_COLUMNS))):
        P[blocks[name]] = np.asarray(arr, dtype=float).ravel()
    return P


def pack_design(layout: Layout, *, An, Bn, plant, observer, controller, dt: float, observe: bool = True,
                parity_input=None) -> np.ndarray:
    """P (nP,) with the design's blocks filled (the observer's model, its gains, options and
    threshold, the controller, the parity relations) and the run's (:data:`RUN_BLOCKS`) zero.
    The arguments are those of :func:`pack_parameters`; runs of one design share this part (a
    batch packs it once, :func:`forklift_ftc.sim.simulate.pack_run`)."""
    blocks = layout.P_slices
    dims = layout.dims
    P = np.zeros(layout.nP)

    def put(name, arr):
        P[blocks[name]] = np.asarray(arr, dtype=float).ravel()

    put("C", plant.C)
    put("H", plant.H)
    put("An", An)
    put("Bn", Bn)
    put("L", observer.L)
    put("Dt", observer.Dt)
    put("Wf", observer.Wf)
    op = np.zeros(S.N_OP)
    op[S.OP_AF], op[S.OP_DELTA], op[S.OP_LAM], op[S.OP_EPSL] = observer.aug.a_f, observer.delta, observer.lam, observer.eps_l
    op[S.OP_ETA], op[S.OP_RHOMIN], op[S.OP_RHOMAX] = observer.eta, observer.rho_min, observer.rho_max
    op[S.OP_J], op[S.OP_TD], op[S.OP_THMODE] = observer.J, observer.T_d, observer.theta_mode
    op[S.OP_FHMODE] = 1.0 if observer.fhat_mode == "nu" else 0.0
    op[S.OP_OBS] = 1.0 if observe else 0.0
    from ..design.calibration import decision_scale

    op[S.OP_JSCALE] = decision_scale(observer)           # theory §4.14 (1: the design's own threshold)
    put("op", op)
    cp = np.zeros(S.N_CP)
    if controller is not None:
        c = controller
        cp[S.CP_ON] = 1.0
        cp[S.CP_TAU], cp[S.CP_KTH], cp[S.CP_KF], cp[S.CP_KAPF] = c.tau, c.kappa_th, c.k_f, c.kappa_f
        cp[S.CP_SIG0] = c.sigma0
        cp[S.CP_TR] = c.T_r if math.isfinite(c.T_r) else 1e300
        cp[S.CP_USESW] = 0.0 if c.variant == "smc" else 1.0
        cp[S.CP_FTC] = 0.0 if c.variant == "noftc" else 1.0
        cp[S.CP_THKNOWN] = 0.0 if observer.theta_mode == 2 else 1.0
        cp[S.CP_XHAT] = 1.0 if getattr(c, "state_source", "measurement") == "estimate" else 0.0
        cp[S.CP_CORR] = 1.0 if getattr(c, "corrected_sensor", "reconstruction") == "output_estimate" else 0.0
        put("K0", c.K0)
        put("K", c.K)
        put("N0", c.N0)
        put("As", c.As)
        put("Bs", c.Bs)
        put("Ss", c.Ss)
        put("SsBi", c.SsB_inv)
        put("SsAbk", c.surface_rate)
        put("Cinv", c.Cinv)
    put("cp", cp)
    put("thr", threshold_block(observer, dims["q"], dt))
    put("par", parity_block(observer, dims["q"], dims["p"], dims["m"], dt, input_map=parity_input))
    return P


def threshold_block(observer, q: int, dt: float) -> np.ndarray:
    """The kernel's "thr" block (see :func:`.schema.thr_offsets`): the observer's adaptive threshold
    (theory §4.8) with its filters discretised exactly for ``dt``, or the fixed ``J`` (all filter
    coefficients zero, ``J0 = J``) when it has none (a calibration's scale is ``op[OP_JSCALE]``)."""
    KT = S.THR_POLES
    sl = S.thr_slices(q)
    out = np.zeros(sl["ks"].stop)
    th = getattr(observer, "threshold", None)
    if th is None:
        out[sl["J0"]] = observer.J
        return out
    a = np.asarray(th.poles, dtype=float)
    k = a.size
    if k > KT:
        raise ParameterError(f"an adaptive threshold has at most {KT} filter poles, got {k}")
    ed = np.exp(-a * dt)
    out[sl["ed"].start:sl["ed"].start + k] = ed
    out[sl["gd"].start:sl["gd"].start + k] = -np.expm1(-a * dt) / a
    out[sl["hx"].start:sl["hx"].start + k] = th.hx
    out[sl["hu"].start:sl["hu"].start + k] = th.hu
    for name, rows in (("kx", th.kx), ("ku", th.ku), ("ks", th.ks)):
        full = np.zeros((q, KT))
        full[:, :k] = rows
        out[sl[name]] = full.ravel()
    out[sl["J0"]] = th.J0
    out[sl["hs"].start:sl["hs"].start + k] = th.hs
    return out


def parity_block(observer, q: int, p: int, m: int, dt: float, *, input_map=None) -> np.ndarray:
    """The kernel's "par" block (see :func:`.schema.par_size`): the observer's exact parity
    relations (theory §4.12, ``observer.parity``), one row ``[on, gain, lam, eps, warm, cus, F0, F1, G, h]``
    per monitored channel (all zero for a channel without one, or an observer without relations, but
    ``eps`` = the observer's ``decision_eps`` and ``cus`` its ``decision_cusum``, theory §4.13);
    ``G @ input_map`` where the kernel's ``m`` inputs map to the plant's by ``input_map``
    (m_plant, m).

    Raises
    ------
    ParameterError
        The relations were designed for another sample time than ``dt`` (their coefficients and
        thresholds hold for one ``dt`` only).
    """
    npr = S.par_size(p, m)
    out = np.zeros((q, npr))
    eps = getattr(observer, "decision_eps", None)
    if eps is not None:                  # the decision smoothing of theory §4.13 (rows without a relation)
        if not math.isclose(observer.dt, dt, rel_tol=1e-9):
            raise ParameterError(f"the observer's decision smoothing was designed for dt = {observer.dt:g} s, the run "
                                 f"steps at dt = {dt:g} s: design the observer at the run's dt")
        out[:, S.PAR_EPS] = np.asarray(eps, dtype=float)
    cus = getattr(observer, "decision_cusum", None)
    if cus is not None:                  # the sequential decision of theory §4.13
        if not math.isclose(observer.dt, dt, rel_tol=1e-9):
            raise ParameterError(f"the observer's sequential decision was designed for dt = {observer.dt:g} s, the run "
                                 f"steps at dt = {dt:g} s: design the observer at the run's dt")
        cus = np.asarray(cus, dtype=float)
        if cus.shape != (q,) or not np.all(np.isfinite(cus)) or np.any(cus < 0):
            raise ParameterError(f"the observer's decision_cusum must be {q} finite values >= 0 (one per monitored "
                                 f"channel), got {observer.decision_cusum!r}")
        out[:, S.PAR_CUS] = cus
    par = getattr(observer, "parity", None)
    if par is None:
        return out.ravel()
    if not math.isclose(par.dt, dt, rel_tol=1e-9):
        raise ParameterError(f"the observer's parity relations were designed for dt = {par.dt:g} s, the run steps at "
                             f"dt = {dt:g} s: design the observer at the run's dt (or with parity=False)")
    rs = S.par_row_slices(p, m)
    for r in par.relations:
        if r is None:
            continue
        row = out[r.channel]
        row[S.PAR_ON], row[S.PAR_GAIN], row[S.PAR_LAM], row[S.PAR_EPS] = 1.0, r.gain, r.lam, r.eps
        row[S.PAR_WARM] = r.warm
        row[rs["F0"]] = r.F0
        row[rs["F1"]] = r.F1
        row[rs["G"]] = r.G if input_map is None else r.G @ np.asarray(input_map, dtype=float)
        row[rs["h"]] = par.h[r.channel]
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
    layout.view(X, "par", "y_prev")[:] = np.nan
    layout.view(X, "rho")[:] = rho0
    layout.view(X, "dstate", "onset")[:] = -1.0
    layout.view(X, "dstate", "flag_time")[:] = -1.0
    return X


def record_columns(n: int, m: int, p: int, q: int):
    """Column slices of a record row (see :func:`kernel.record`): :func:`.schema.record_columns`
    (read-only)."""
    return S.record_columns(n, m, p, q)
