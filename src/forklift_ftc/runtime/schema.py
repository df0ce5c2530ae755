"""The one definition of the flat-array layouts of the step kernel (theory §6).

Every offset into the kernel's arrays is defined here and nowhere else:

* the dimensions ``I[:OFF_P]`` (:data:`DIMS`) and the offset tables of ``I`` (:data:`OFF_P`,
  :data:`OFF_X`, :data:`OFF_W`, :data:`OFF_S`);
* the blocks of ``P`` (parameters), ``X`` (state) and ``W`` (workspace of one step), in order
  (:data:`P_FIELDS`, :data:`X_FIELDS`, :data:`W_FIELDS`) with their sizes
  (:func:`p_sizes`, :func:`x_sizes`, :func:`w_sizes`) and their indices into the offset tables
  (``P_*``, ``X_*``, ``W_*``);
* the entries of the small parameter vectors "op" (``OP_*``) and "cp" (``CP_*``);
* the sub-blocks of P "thr" (the adaptive threshold, :func:`thr_offsets`), of P "par" (one
  parity relation per channel, ``PAR_*``, :func:`par_size`), of X "dstate" (the flags and
  the discrete state, :func:`dstate_offsets`) and of X "par" (the parity relations' states,
  :func:`xpar_offsets`), with named slices of each (``*_slices``);
* the columns of a record row (:data:`RECORD`, :func:`record_columns`);
* the codes of the fault kinds in the fault table (:class:`FaultKind`).

Module-level integers are compile-time constants in numba code; offsets that depend on the
dimensions are small ``@njit`` functions that the scalar kernel calls at run time, the lane-kernel
generator and the packers at design time.  This module imports nothing from the package.
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Mapping
from types import MappingProxyType

from numba import njit


# ---- run status ---------------------------------------------------------------------------------
#: status of a run: ok, or diverged (a plant or observer state left +-DIVERGENCE_LIMIT or is not finite)
STATUS_OK, STATUS_DIVERGED = 0, 1
DIVERGENCE_LIMIT = 1e6


# ---- fault kinds -------------------------------------------------------------------------------
class FaultKind(enum.IntEnum):
    """Code of a fault kind in column 0 of the fault table (theory §2; :mod:`forklift_ftc.faults`)."""

    GAIN = 0
    STUCK = 1
    BIAS = 2
    DRIFT = 3
    NOISE = 4
    DROPOUT = 5
    SATURATION = 6


#: columns of a fault-table row (P block "ftab"): kind, sensor, t0, t1, p1, p2 (p2: the noise column)
FAULT_COLUMNS = 6
FT_KIND, FT_SENSOR, FT_T0, FT_T1, FT_P1, FT_P2 = range(FAULT_COLUMNS)
#: columns of a signal-table row (P block "sig"): t0, t1, channel, value
SIGNAL_COLUMNS = 4
SIG_T0, SIG_T1, SIG_CH, SIG_VAL = range(SIGNAL_COLUMNS)
#: columns of a theta row (P block "th"): bias, amplitude, omega, phase
THETA_COLUMNS = 4

# ---- P block "op": the observer's parameters ---------------------------------------------------
# OP_JSCALE: the calibrated scale of every threshold the decision tests (theory §4.14; 1: none)
OP_AF, OP_DELTA, OP_LAM, OP_EPSL, OP_ETA, OP_RHOMIN, OP_RHOMAX, OP_J, OP_TD, OP_THMODE, OP_FHMODE, OP_OBS, \
    OP_JSCALE = range(13)
N_OP = 13
# ---- P block "cp": the controller's parameters -------------------------------------------------
# CP_XHAT: 1 = the controller feeds back the observer's plant-state estimate x_hat (theory §5.8)
# CP_CORR: 1 = a corrected sensor reads the observer's output estimate c_i x_hat after T_r (§5.1)
CP_ON, CP_TAU, CP_KTH, CP_KF, CP_KAPF, CP_SIG0, CP_TR, CP_USESW, CP_FTC, CP_THKNOWN, CP_XHAT, CP_CORR = range(12)
N_CP = 12

# ---- P block "thr": the adaptive threshold (theory §4.8) ---------------------------------------
#: number of first-order filters of the adaptive threshold: block "thr" of P holds
#: ``[ed, gd, hx, hu (THR_POLES each), kx, ku (q, THR_POLES each), J0 (q), hs (THR_POLES), ks (q, THR_POLES)]``
#: with ``ed = exp(-a dt)``, ``gd = (1 - ed) / a`` per filter pole a; X block "wthr" the filter
#: states ``[wx, wu, ws (THR_POLES each)]`` driven by the bound of ``||x||``,
#: ``||x_hat|| + hx . wx + hu . wu + hs . ws``, by ``||u||`` and by ``||x_hat||``
THR_POLES = 4
#: offsets in "thr" of its sub-blocks that do not depend on q
THR_ED, THR_GD, THR_HX, THR_HU, THR_KX = 0, THR_POLES, 2 * THR_POLES, 3 * THR_POLES, 4 * THR_POLES
#: offsets in X "wthr" of the filter states wx, wu, ws
WTHR_X, WTHR_U, WTHR_S = 0, THR_POLES, 2 * THR_POLES
WTHR_SIZE = 3 * THR_POLES


@njit(cache=True)
def thr_offsets(q):
    """Offsets in P block "thr" of ``(kx, ku, J0, hs, ks)`` and its size, for q monitored channels
    (row i of kx, ku, ks starts at ``+ i * THR_POLES``)."""
    kx = 4 * THR_POLES
    ku = kx + q * THR_POLES
    j0 = ku + q * THR_POLES
    hs = j0 + q
    ks = hs + THR_POLES
    return kx, ku, j0, hs, ks, ks + q * THR_POLES


@functools.lru_cache(maxsize=None)
def thr_slices(q: int) -> Mapping:
    """Named slices of P block "thr": ed, gd, hx, hu, kx, ku, J0, hs, ks (kx, ku, ks: row-major (q, THR_POLES)).

    Like the other ``*_slices`` helpers: computed once per dimension and handed out read-only (the
    packers ask for them at every run)."""
    kx, ku, j0, hs, ks, size = (int(v) for v in thr_offsets(q))
    KT = THR_POLES
    return MappingProxyType({
        "ed": slice(THR_ED, THR_ED + KT), "gd": slice(THR_GD, THR_GD + KT), "hx": slice(THR_HX, THR_HX + KT),
        "hu": slice(THR_HU, THR_HU + KT), "kx": slice(kx, ku), "ku": slice(ku, j0), "J0": slice(j0, hs),
        "hs": slice(hs, ks), "ks": slice(ks, size)})


# ---- P block "par": the exact parity relations (theory §4.12) ----------------------------------
#: per monitored channel ``[on, gain, lam, eps, warm, cus, F0 (p), F1 (p), G (m), h]`` (``par_size``;
#: ``warm``: the warm-up in samples; ``cus``: the threshold of the channel's sequential decision of theory
#: §4.13 on the observer's own ``f_hat``, in units of J x samples, 0: none); X block "par" the states
#: ``[g, v1, v2, age, cg (q each), y_prev (p)]`` (``age``: samples since the recursion (re)started;
#: ``cg``: the sequential decision's statistic; ``y_prev``: the last reading less ``H theta``, NaN at
#: the start); W block "fd" the decision statistic of each channel (the relation's ``f_hat`` where
#: the channel has one, else the observer's), which the record logs as ``f_hat``
PAR_ON, PAR_GAIN, PAR_LAM, PAR_EPS, PAR_WARM, PAR_CUS, PAR_F0 = range(7)


@njit(cache=True)
def par_size(p, m):
    """Entries of one channel's parity relation in block "par": ``[on, gain, lam, eps, warm, cus, F0, F1, G, h]``."""
    return 7 + 2 * p + m


@functools.lru_cache(maxsize=None)
def par_row_slices(p: int, m: int) -> Mapping:
    """Named slices of one channel's row of P block "par": F0, F1, G, h (the scalars: ``PAR_*``)."""
    npr = int(par_size(p, m))
    return MappingProxyType({"F0": slice(PAR_F0, PAR_F0 + p), "F1": slice(PAR_F0 + p, PAR_F0 + 2 * p),
                             "G": slice(PAR_F0 + 2 * p, npr - 1), "h": slice(npr - 1, npr)})


@njit(cache=True)
def xpar_offsets(q):
    """Offsets in X block "par" of the states ``(g, v1, v2, age, cg, y_prev)`` (q entries each but
    y_prev, p entries)."""
    return 0, q, 2 * q, 3 * q, 4 * q, 5 * q


@functools.lru_cache(maxsize=None)
def xpar_slices(q: int, p: int) -> Mapping:
    """Named slices of X block "par": g, v1, v2, age, cg, y_prev."""
    g, v1, v2, age, cg, yp = (int(v) for v in xpar_offsets(q))
    return MappingProxyType({"g": slice(g, v1), "v1": slice(v1, v2), "v2": slice(v2, age), "age": slice(age, cg),
                             "cg": slice(cg, yp), "y_prev": slice(yp, yp + p)})


# ---- X block "dstate": flags and the discrete state (theory §4.6, §5.3) ------------------------
@njit(cache=True)
def dstate_offsets(q):
    """Offsets in X block "dstate" of ``(flag, onset, flag_time, ftc, init)`` and its size: the latched
    flags (0/1), the time the statistic began to exceed its threshold (-1: not exceeding), the time
    each flag was raised (-1: never), the corrected set of the controller (0/1) (q entries each),
    whether the surface offset has been initialised (1 entry), and one spare entry."""
    return 0, q, 2 * q, 3 * q, 4 * q, 4 * q + 2


@functools.lru_cache(maxsize=None)
def dstate_slices(q: int) -> Mapping:
    """Named slices of X block "dstate": flag, onset, flag_time, ftc, init."""
    fl, on, ft, ftc, ini, _ = (int(v) for v in dstate_offsets(q))
    return MappingProxyType({"flag": slice(fl, on), "onset": slice(on, ft), "flag_time": slice(ft, ftc),
                             "ftc": slice(ftc, ini), "init": slice(ini, ini + 1)})


# ---- the blocks of P, X and W and the offset tables of I ---------------------------------------
DIMS = ("n", "m", "p", "q", "d", "nf", "ns", "nn")
P_FIELDS = ("Ap", "Bp", "C", "H", "th", "An", "Bn", "L", "Dt", "Wf", "op",
            "K0", "K", "N0", "As", "Bs", "Ss", "SsBi", "SsAbk", "Cinv", "cp", "sig", "ftab", "thr", "par")
(P_AP, P_BP, P_C, P_H, P_TH, P_AN, P_BN, P_L, P_DT, P_WF, P_OP,
 P_K0, P_K, P_N0, P_AS, P_BS, P_SS, P_SSBI, P_SSABK, P_CINV, P_CP, P_SIG, P_FTAB, P_THR, P_PAR) = range(25)
X_FIELDS = ("x", "z", "xh", "rho", "xs", "integ", "sig_off", "yhold", "dstate", "wthr", "par")
X_X, X_Z, X_XH, X_RHO, X_XS, X_INTEG, X_SIGOFF, X_YHOLD, X_DSTATE, X_WTHR, X_PAR = range(11)
W_FIELDS = ("y", "f", "y_used", "e_y", "s", "nu", "f_hat", "x_c", "e_t", "u", "r", "sigma", "theta",
            "y_m", "invalid", "dxh", "dx", "clean", "Jt", "unorm", "fd", "dinteg")
(W_Y, W_F, W_YU, W_EY, W_S, W_NU, W_FH, W_XC, W_ET, W_U, W_R, W_SG, W_TH,
 W_YM, W_INV, W_DXH, W_DX, W_CLEAN, W_JT, W_UNORM, W_FD, W_DINTEG) = range(22)
OFF_P = len(DIMS)
OFF_X = OFF_P + len(P_FIELDS)
OFF_W = OFF_X + len(X_FIELDS)
OFF_S = OFF_W + len(W_FIELDS)          # q monitored sensor indices, then p slots


def p_sizes(n: int, m: int, p: int, q: int, d: int, nf: int, ns: int) -> dict:
    """Sizes of the blocks of P, in the order of :data:`P_FIELDS` (matrices row-major)."""
    N = n + p
    return {"Ap": n * n, "Bp": n * m, "C": p * n, "H": p * d, "th": THETA_COLUMNS * d, "An": n * n, "Bn": n * m,
            "L": N * p, "Dt": q * p, "Wf": q * p, "op": N_OP, "K0": m * n, "K": m * n, "N0": m * m,
            "As": n * n, "Bs": n * m, "Ss": m * n, "SsBi": m * m, "SsAbk": m * n, "Cinv": n * p, "cp": N_CP,
            "sig": SIGNAL_COLUMNS * ns, "ftab": FAULT_COLUMNS * nf,
            "thr": int(thr_offsets(q)[5]), "par": q * int(par_size(p, m))}


def x_sizes(n: int, m: int, p: int, q: int) -> dict:
    """Sizes of the blocks of X, in the order of :data:`X_FIELDS`."""
    return {"x": n, "z": p, "xh": n + p, "rho": q, "xs": n, "integ": m, "sig_off": m, "yhold": p,
            "dstate": int(dstate_offsets(q)[5]), "wthr": WTHR_SIZE, "par": int(xpar_offsets(q)[5]) + p}


def w_sizes(n: int, m: int, p: int, q: int, d: int) -> dict:
    """Sizes of the blocks of W, in the order of :data:`W_FIELDS`."""
    return {"y": p, "f": p, "y_used": p, "e_y": p, "s": q, "nu": q, "f_hat": q, "x_c": n, "e_t": n, "u": m, "r": m,
            "sigma": m, "theta": d, "y_m": p, "invalid": p, "dxh": n + p, "dx": n, "clean": p,
            "Jt": q, "unorm": 1, "fd": q, "dinteg": m}


def block_slices(fields, sizes: dict) -> tuple:
    """``({name: slice}, total length)`` of consecutive blocks ``fields`` of the given sizes."""
    out, o = {}, 0
    for name in fields:
        out[name] = slice(o, o + sizes[name])
        o += sizes[name]
    return out, o


# ---- the record ---------------------------------------------------------------------------------
#: the columns of a record row after ``t`` (one column), in order: (column name, block X or W,
#: field, its size as a dimension name); ``f_hat`` logs W[fd] (the reconstruction the decision
#: tests), ``flags`` the flags of X[dstate], ``J`` W[Jt], ``f_obs`` W[f_hat] (the observer's own
#: reconstruction, which the sequential decision of theory §4.13 accumulates)
RECORD = (("x", "X", "x", "n"), ("y", "W", "y", "p"), ("f", "W", "f", "p"), ("f_hat", "W", "fd", "q"),
          ("flags", "X", "dstate", "q"), ("rho", "X", "rho", "q"), ("u", "W", "u", "m"), ("r", "W", "r", "m"),
          ("xs", "X", "xs", "n"), ("sigma", "W", "sigma", "m"), ("nu", "W", "nu", "q"), ("J", "W", "Jt", "q"),
          ("f_obs", "W", "f_hat", "q"))


@functools.lru_cache(maxsize=None)
def record_columns(n: int, m: int, p: int, q: int) -> MappingProxyType:
    """Column slices of a record row (see :func:`.kernel.record`), and ``"_width"``; computed once
    per dimension and handed out read-only."""
    dims = {"n": n, "m": m, "p": p, "q": q}
    out, o = {"t": slice(0, 1)}, 1
    for name, _, _, dim in RECORD:
        out[name] = slice(o, o + dims[dim])
        o += dims[dim]
    out["_width"] = o
    return MappingProxyType(out)
