"""The step kernel (theory §6) vectorised ACROSS RUNS: one SIMD lane per run.

The scalar kernel (:mod:`.kernel`) runs one run at a time; with runtime dimensions its short,
dependent dot products leave the floating-point units idle.  Here a *lane chunk* of ``LANES``
runs is stored field-major with the lanes contiguous, and every operation of the step is a loop
over the lanes, innermost, so the compiler emits vector instructions across runs with no
dependency chain between them.

Lane layout
-----------
One lane chunk is a flat float64 buffer ``B`` of ``NB * LANES`` entries, row-major
``(NB, LANES)``: entry ``B[row * LANES + lane]``.  Its rows are, in order,

* ``Xl`` (nX, LANES): the state, rows ``0 .. nX-1`` (``Xl[:, r]`` is run r's ``X``),
* ``Wl`` (nW, LANES): the step workspace, rows ``nX .. nX+nW-1``,
* ``Pl`` (nP, LANES): the parameters, rows ``nX+nW .. nX+nW+nP-1``,
* two scratch rows: ``ACT`` (1.0 while the lane's run is advancing) and ``DIV`` (1.0 when the
  lane's run left the divergence box this step),

with the SAME offsets ``I`` as the scalar kernel (:func:`.layout.make_layout`), so the P/X/W
packing is shared: ``Xl[I[OFF_X + X_RHO] + i, r]`` is run r's ``rho_i``.  One buffer for all
blocks lets the compiler prove that the rows do not overlap (no runtime alias checks).

Printed from the step's definition
----------------------------------
The lane loops are only fast when everything inside them is straight-line code: a dot product
with a runtime length inside a lane loop keeps its accumulators in memory (measured: ~2 G
multiply-adds/s on this kind of core against ~6.5 with constant lengths).  So the kernel is
*generated* for one layout (the offsets ``I`` -- dimensions, table sizes, monitored set -- and
``LANES``) and for what the runs of a batch share (``shared``, from :func:`batch_structure`):
:mod:`.print_lanes` prints the loop bodies from the step's one definition (:mod:`.step`),
specialised to the layout with the shared small integers compiled in as literals (so the
structural zeros of C, C^-1, A, H and the gains vanish from the dot products, ones become copies,
and shared fault kinds, sensors, controller and observer modes fold their branches away), the
branches left converted into per-lane selects, the values that only depend on shared parameters
computed once per kernel call and those that also depend on the time once per step (a theta or a
fault window the runs share), and the workspace stored only where a later loop or the record
reads it.  This module keeps the loops around them (:data:`_TEMPLATE`: the chunk's steps, the
noise drawn a block of steps at a time, the record, the end of each run) and compiles the module
with numba (``cache=True``: a layout compiles once per machine; the file name is a hash of its
source).  The printed statements sit in the module as data, each block lowered straight to LLVM
IR as one numba intrinsic (:mod:`.lane_ir`) called in the template's loops: numba types a handful
of calls, not thousands of operations (a lane kernel compiles in 3-4 s instead of 9-12).  Generated modules live in ``$FORKLIFT_FTC_KERNEL_DIR`` (default
``$XDG_CACHE_HOME/forklift_ftc/lane_kernels``).

Elementary functions: the step's sine and tanh are its own branch-free functions
(:mod:`.elementary`), which vectorise and compute the same bits in every target; a theta
argument beyond ``SIN_LIMIT`` falls back to ``math.sin`` for that lane (a fix-up loop printed
from the same definition).  The lanes compute in the definition's order with IEEE rounding
(:data:`FASTMATH`), so a lane gives the scalar kernel's bits.

The real-time step (:func:`realtime_kernel_for`, :class:`forklift_ftc.realtime.RealtimeFTC`) is
the same printer at one lane over the algorithm's functions only (no simulated plant).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numba
import numpy as np
from numba import types as nt

from ..errors import ParameterError
from . import elementary as EL
from . import schema as S
from .layout import layout_of
from .print_lanes import REALTIME_SEGMENTS, LanePrinter

#: lanes (runs) per chunk (a multiple of the 4-double AVX2 vector).  Measured on the 2-core AMD EPYC
#: (Zen 1) dev machine, one core, paper S1: 4 lanes 154, 8 lanes 159, 16 lanes 150-158 ns per
#: lane-step (no measurable difference; the step is instruction-bound, not cache-bound); 16 keeps
#: the number of chunks (and per-chunk bookkeeping) low.
LANES = 16
#: numba options of the lane kernels: the scalar kernel's (:data:`.elementary.FASTMATH`): IEEE
#: arithmetic in the definition's order, so that a lane computes the scalar kernel's bits.  The
#: lane loops vectorise without reassociation since their two reductions over the lanes (a lane
#: diverged, a theta argument beyond SIN_LIMIT) are integer sums (with float sums the update loop
#: did not vectorise: 93 against 52 ns per lane-step).  Measured 2026-12-24, 128 runs of S1 on 2
#: cores, three interleaved pairs: 58-65 ns per lane-step against 52-58 with reassociation and
#: contraction (which change the bits).  The numpy error model
#: (:data:`.elementary.ERROR_MODEL`): a division by zero on a lane whose result is not selected
#: yields inf/nan instead of raising (and does not block vectorisation).
FASTMATH = EL.FASTMATH
ERROR_MODEL = EL.ERROR_MODEL
SIN_LIMIT = EL.SIN_LIMIT


# ---- code generation: the loop bodies are printed from the step's definition (.print_lanes) ----


_TEMPLATE = '''"""Generated by forklift_ftc.runtime.batch_kernel for one layout; do not edit.

I = {I}
LANES = {L}
shared parameters (index, literal or None = read from lane 0): {shared}
"""
import numpy as np
from numba import njit

from forklift_ftc.runtime.elementary import FASTMATH, ERROR_MODEL
from forklift_ftc.runtime.lane_ir import block, hoisted_names
from forklift_ftc.runtime.rng import fill_pair, pair_workspace

LANES = {L}
SLP = {slp}           # compiled with LLVM's SLP vectorizer (batch_kernel.SLP_LANES)
NN = {nn}
NOISE_BLOCK = {nblock}
NX = {nX}
NB = {NB}
ACT = {ACT}
DIV = {DIV}
REC = np.array({rec}, dtype=np.int64)


@njit(cache=True, nogil=True, fastmath=FASTMATH, error_model=ERROR_MODEL)
def chunk_run(kn0, k1, dt, Bc, keyc, onc, runs, log_every, recs, rows, status, kend, Xout, zero):
    """Advance one lane chunk from step kn0 (see batch_kernel.run_lanes)."""
    nrows = recs.shape[1]
    nzb = np.zeros(max(NOISE_BLOCK * NN * LANES, 1))   # the noise of this block of steps, (NOISE_BLOCK, NN, LANES)
    nzbad, nzwords, nzt = pair_workspace(NN * LANES)
    act = np.zeros(LANES, dtype=np.bool_)
    kstop = kn0
    nxt = kn0
    first = True
    for l in range(LANES):
        r = runs[l]
        on = r >= 0
        if on:
            on = status[r] == 0 and kend[r] == kn0 and k1[r] > kn0
        act[l] = on
        Bc[ACT * LANES + l] = 1.0 if on else 0.0
        if on:
            kstop = max(kstop, k1[r])
            nxt = k1[r] if first else min(nxt, k1[r])
            first = False
    Hc = pre_block(Bc, (), (), nzb, 0, 0.0, dt, zero, 0)     # the values of the call (lane_ir)
    k = kn0
    kl = kn0 % log_every                 # k % log_every, counted (no integer division per step)
    while k < kstop:
        t = k * dt
        kb = k % NOISE_BLOCK
        nzo = kb * (NN * LANES)
        if NN > 0 and (kb == 0 or k == kn0):     # drawn here, a block of steps at a time (it stays in L1)
            for jp in range(NOISE_BLOCK // 2):
                fill_pair(keyc, onc, (k - kb) // 2 + jp, nzb, 2 * jp * NN * LANES, nzbad, nzwords, nzt)
        nbig = 0
        Hs = step_block(Bc, Hc, (), nzb, nzo, t, dt, zero, 0)    # and of the step
{theta_loop}{theta_fix_loop}        if kl == 0:
            for l in range(LANES):
                output_log_block(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)
            for l in range(LANES):
                if act[l]:
                    r = runs[l]
                    if rows[r] < nrows:
                        w = rows[r]
                        recs[r, w, 0] = t
                        for c in range(REC.shape[0]):
                            recs[r, w, c + 1] = Bc[REC[c] * LANES + l]
                        rows[r] = w + 1
        else:                            # the same step without the stores only the record reads
            for l in range(LANES):
                output_block(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)
        ndiv = 0
{advance_loop}        k += 1
        kl += 1
        if kl == log_every:
            kl = 0
        if ndiv > 0 or k == nxt:
            kstop = k
            first = True
            for l in range(LANES):
                if not act[l]:
                    continue
                r = runs[l]
                dv = Bc[DIV * LANES + l] > 0.5
                if dv or k == k1[r]:
                    for i in range(NX):
                        Xout[r, i] = Bc[i * LANES + l]
                    kend[r] = k
                    status[r] = 1 if dv else 0
                    act[l] = False
                    Bc[ACT * LANES + l] = 0.0
                    if dv:
                        for i in range(NX):          # a finished lane computes on harmlessly
                            Bc[i * LANES + l] = 0.0
                else:
                    kstop = max(kstop, k1[r])
                    nxt = k1[r] if first else min(nxt, k1[r])
                    first = False


# the step's statements as the lane printer printed them (runtime.print_lanes), each block lowered
# to LLVM IR as one intrinsic (runtime.lane_ir): once per call, once per step, and the lane loops
PRE = {pre}
STEP = {step}
THETA = {theta}
THETA_FIX = {theta_fix}
OUTPUT_LOG = {output_log}
OUTPUT = {output}
UPDATE = {update}
GAINS = {gains}
HIDX = hoisted_names(PRE, STEP)
pre_block = block(PRE, HIDX, returns="Hc")
step_block = block(STEP, HIDX, returns="Hs")
theta_block = block(THETA, HIDX, count="nbig")
theta_fix_block = block(THETA_FIX, HIDX, count="nbig")
output_log_block = block(OUTPUT_LOG, HIDX)
output_block = block(OUTPUT, HIDX)
update_block = block(UPDATE, HIDX, count="ndiv")
gains_block = block(GAINS, HIDX)
advance_block = block(GAINS + UPDATE, HIDX, count="ndiv")
'''


_RT_TEMPLATE = '''"""Generated by forklift_ftc.runtime.batch_kernel: the real-time step for one layout; do not edit.

I = {I}
shared parameters (index, literal or None = read at run time): {shared}
"""
import numpy as np
from numba import njit

from forklift_ftc.runtime.elementary import FASTMATH, ERROR_MODEL
from forklift_ftc.runtime.lane_ir import block

U = np.uint64
SLP = True            # compiled with LLVM's SLP vectorizer (batch_kernel.SLP_LANES)
NB = {NB}
NY = {ny}
WY = {wy}


@njit(cache=True, fastmath=FASTMATH, error_model=ERROR_MODEL)
def rt_step(y, t, Bc):
    """One sample: y (NY,) measured at time t [s] into the workspace, then the step's output
    (u, f_hat, flags, J) and the algorithm's states advanced by dt.  ``Bc`` = [X, W, P, act, div,
    dt] (batch_kernel.realtime_buffer)."""
    dt = Bc[U(NB)]
    for i in range(NY):
        Bc[U(WY + i)] = y[U(i)]
    step_block(Bc, (), (), Bc, 0, t, dt, 0.0, 0)     # (no noise block: the buffer stands in)


# the step's statements as the lane printer printed them at one lane (runtime.print_lanes): the
# shared values, the step's theta, then its loops' bodies, lowered to LLVM IR as one intrinsic
# (runtime.lane_ir)
STEP = {step}
step_block = block(STEP, {{}})
'''


_RNG_SOURCE = (Path(__file__).with_name("rng.py")).read_bytes()
#: what a generated module imports besides its own text: runtime.rng, runtime.elementary (the sine,
#: tanh, select, the fast-math flags) and this module, part of the kernel cache key
_DEPENDENCY_SOURCE = (_RNG_SOURCE + Path(__file__).read_bytes() + Path(__file__).with_name("lane_ir.py").read_bytes()
                      + Path(EL.__file__).read_bytes() + repr((sorted(FASTMATH), ERROR_MODEL, SIN_LIMIT)).encode())
#: steps of noise a lane kernel draws at a time (even: whole pairs; NOISE_BLOCK * nn * LANES * 8 B
#: stays in the L1 cache beside the lane buffer)
NOISE_BLOCK = 16


#: shared parameters whose value is an integer of at most this magnitude are compiled in as
#: literals (structure: zeros and ones of the matrices, fault kinds, channels, modes)
LITERAL_MAX = 8


#: literal classes of the parameters (:func:`literal_classes`)
LIT_NEVER, LIT_UNIT, LIT_INT, LIT_ZERO = 0, 1, 2, 3
#: matrix blocks: only their zeros and (minus) ones are structure worth a compiled kernel
_MATRIX_BLOCKS = ("Ap", "Bp", "C", "H", "An", "Bn", "L", "Dt", "Wf", "K0", "K", "N0", "As", "Bs", "Ss", "SsBi",
                  "SsAbk", "Cinv")


def literal_classes(I: np.ndarray) -> np.ndarray:
    """Which shared parameters of layout ``I`` may be compiled in, shape (nP,) int8.

    ``LIT_UNIT`` for the matrix entries (compiled in when 0, 1 or -1: the structure of the
    plant, design and gains), ``LIT_INT`` for the discrete fields (observer and controller modes,
    fault kinds, sensors and noise columns, reference channels: compiled in when a small
    integer), ``LIT_ZERO`` for the values whose 0 switches a feature off (the decision smoothing,
    the sequential decision, the boundary layer of the adaptive gains: compiled in when 0),
    ``LIT_NEVER`` for times, magnitudes and gains, which stay run-time values whatever their
    value, so that a batch with other fault times or magnitudes reuses the same kernel.
    """
    lay = layout_of(I)
    oP = {f: sl.start for f, sl in lay.P_slices.items()}
    nf, ns, p, m, q = (lay.dims[k] for k in ("nf", "ns", "p", "m", "q"))
    out = np.full(lay.nP, LIT_NEVER, dtype=np.int8)
    for f in _MATRIX_BLOCKS:
        out[lay.P_slices[f]] = LIT_UNIT
    out[oP["op"] + S.OP_JSCALE] = LIT_UNIT      # the calibrated scale: 1 (none) folds its product away
    for j in (S.OP_THMODE, S.OP_FHMODE, S.OP_OBS):
        out[oP["op"] + j] = LIT_INT
    for j in (S.CP_ON, S.CP_USESW, S.CP_FTC, S.CP_THKNOWN, S.CP_XHAT, S.CP_CORR):
        out[oP["cp"] + j] = LIT_INT
    for r in range(nf):
        for c in (S.FT_KIND, S.FT_SENSOR, S.FT_P2):          # kind, sensor, noise column
            out[oP["ftab"] + S.FAULT_COLUMNS * r + c] = LIT_INT
    for r in range(ns):
        out[oP["sig"] + S.SIGNAL_COLUMNS * r + S.SIG_CH] = LIT_INT     # the input a reference step drives
    # the adaptive threshold's filter coefficients and weights (not J0): all zero for a fixed
    # threshold, which then folds the filters away (theory §4.8)
    o = oP["thr"]
    sl = S.thr_slices(q)
    out[o:o + sl["J0"].start] = LIT_UNIT                    # ed, gd, hx, hu, kx, ku
    out[o + sl["hs"].start:o + sl["ks"].stop] = LIT_UNIT     # hs, ks
    # the parity relations (theory §4.12): which channels have one, and the structure of F0, F1, G
    npr = int(S.par_size(p, m))
    rs = S.par_row_slices(p, m)
    for i in range(q):
        b = oP["par"] + i * npr
        out[b + S.PAR_ON] = LIT_INT
        out[b + rs["F0"].start:b + rs["G"].stop] = LIT_UNIT
        # 0 switches a feature off: the decision smoothing (eps) and the sequential decision (its h)
        out[b + S.PAR_EPS] = LIT_ZERO
        out[b + S.PAR_CUS] = LIT_ZERO
    out[oP["op"] + S.OP_EPSL] = LIT_ZERO         # the adaptive gains' boundary layer: 0 is the sign
    return out


def batch_structure(Ps: np.ndarray, classes: np.ndarray | None = None) -> tuple:
    """What the runs of a batch share, for :func:`kernel_for`.

    Parameters
    ----------
    Ps : ndarray (N, nP)   the runs' parameter vectors
    classes : ndarray (nP,), optional
        :func:`literal_classes` of the layout (default: every small integer may be compiled in).

    Returns
    -------
    tuple of (j, literal)   for every parameter index j with the same value in every run:
        ``literal`` is that value when its class allows it (an integer with ``|v| <= LITERAL_MAX``,
        0/1/-1 for matrix entries, 0 for a switch; compiled in), else None (read once per kernel
        call for all lanes).
    """
    Ps = np.asarray(Ps, dtype=float)
    if Ps.ndim != 2 or Ps.shape[0] < 1:
        raise ParameterError(f"Ps must be an (N, nP) array with N >= 1, got shape {Ps.shape}")
    if classes is not None and np.shape(classes) != (Ps.shape[1],):
        raise ParameterError(f"classes must have shape ({Ps.shape[1]},), got {np.shape(classes)}")
    js = np.flatnonzero(np.all(Ps == Ps[0], axis=0))
    v = Ps[0, js] + 0.0                                      # + 0.0: -0.0 -> 0.0
    cls = np.full(js.size, LIT_INT) if classes is None else np.asarray(classes)[js]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(v) & (v == np.round(v)) & (
            ((cls == LIT_INT) & (np.abs(v) <= LITERAL_MAX)) | ((cls == LIT_UNIT) & (np.abs(v) <= 1.0))
            | ((cls == LIT_ZERO) & (v == 0.0)))
    return tuple((j, x if o else None) for j, x, o in zip(js.tolist(), v.tolist(), ok.tolist()))


def _lines(lines) -> str:
    """Printed statements as a tuple literal of the generated module, one statement per line."""
    if not lines:
        return "()"
    return "(\n" + "".join(f"    {ln!r},\n" for ln in lines) + ")"


_STORE = re.compile(r"Bc\[(\d+)(?: \+ l)?\] =(?!=)")
_LOAD = re.compile(r"Bc\[(\d+)(?: \+ l)?\](?! =(?!=))")
_DEFINES = re.compile(r"^(\w+) = ")

#: the step's last two lane loops, the state update and then the gains' adaptation, as two loops
_ADVANCE_LOOPS = ("        for l in range(LANES):\n"
                  "            ndiv += update_block(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)\n"
                  "        for l in range(LANES):\n"
                  "            gains_block(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)\n")
#: ... and as one loop, the gains first
_ADVANCE_FUSED = ("        for l in range(LANES):\n"
                  "            ndiv += advance_block(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)\n")


def bodies_commute(first, second) -> bool:
    """Whether two printed lane bodies compute the same bits in either order, or interleaved: neither
    writes a buffer entry (``Bc[r + l] = ...``, ``Bc[r] = ...``) that the other reads or writes (rows
    compared by their first entry, which every load and store of a row names), and they define no
    name in common.  (They read the hoisted values and the parameters, which neither writes.)"""
    def rows(lines):
        text = "\n".join(lines)
        stores = {int(v) for v in _STORE.findall(text)}
        return stores, {int(v) for v in _LOAD.findall(text)}

    (s1, l1), (s2, l2) = rows(first), rows(second)
    names = [{m.group(1) for m in map(_DEFINES.match, lines) if m} for lines in (first, second)]
    return not (s1 & (s2 | l2) or s2 & l1 or names[0] & names[1])


def generate_source(I: np.ndarray, lanes: int = LANES, shared=()) -> str:
    """The Python source of the lane kernel for the layout ``I`` (int64 offsets), ``lanes`` and the
    batch's shared parameters ``shared`` (:func:`batch_structure`; empty: nothing shared): the
    template's loops around the step's bodies printed from its definition (:mod:`.print_lanes`)."""
    lay = layout_of(I)
    pr = LanePrinter(lay.I, int(lanes), dict(shared)).print_all()
    b = pr.bodies
    theta_loop = theta_fix_loop = ""
    if b["theta"]:                   # theta per lane (a theta the lanes share is a value of the step)
        theta_loop = ("        for l in range(LANES):\n"
                      "            nbig += theta_block(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)\n")
    if pr.fixup:                     # lanes whose theta argument is beyond SIN_LIMIT: the step's sine
        theta_fix_loop = ("        if nbig > 0.0:\n            for l in range(LANES):\n"
                          "                theta_fix_block(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)\n")
    # the gains' adaptation reads what the output loop wrote and the state update does not touch
    # it: one lane loop, the adaptation first, lets its tanh's latency (a chain of about a hundred
    # cycles per gain) run under the update's multiply-adds (3-5 % of a lane step, measured on S1,
    # AMD Zen 5); the same operations on the same values, so the same bits
    fused = bodies_commute(b["gains"], b["update"])
    return _TEMPLATE.format(I=[int(v) for v in lay.I], L=int(lanes), shared=list(shared), nX=lay.nX, NB=pr.NB,
                            slp=int(lanes) in SLP_LANES,
                            advance_loop=_ADVANCE_FUSED if fused else _ADVANCE_LOOPS,
                            ACT=pr.ACT, DIV=pr.DIV, nn=lay.dims["nn"], nblock=NOISE_BLOCK, rec=pr.record,
                            theta_loop=theta_loop, theta_fix_loop=theta_fix_loop,
                            pre=_lines(pr.pre), step=_lines(pr.step), theta=_lines(b["theta"]),
                            theta_fix=_lines(b["theta_fix"] if pr.fixup else []),
                            output_log=_lines(b["output_log"]), output=_lines(b["output"]),
                            update=_lines(b["update"]), gains=_lines(b["gains"]))


def buffer_rows(I: np.ndarray) -> dict:
    """Row offsets of a lane-chunk buffer: ``{"X": 0, "W": nX, "P": nX + nW, "ACT": .., "DIV": .., "NB": ..}``."""
    lay = layout_of(I)
    ACT = lay.nX + lay.nW + lay.nP
    return {"X": 0, "W": lay.nX, "P": lay.nX + lay.nW, "ACT": ACT, "DIV": ACT + 1, "NB": ACT + 2, "nX": lay.nX,
            "nW": lay.nW, "nP": lay.nP}


def kernel_dir() -> Path:
    """Where generated kernel modules are written (and numba caches them)."""
    env = os.environ.get("FORKLIFT_FTC_KERNEL_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "forklift_ftc" / "lane_kernels"


_LOADED: dict = {}
_LOCK = threading.Lock()


def kernel_for(I: np.ndarray, lanes: int = LANES, shared=()):
    """The compiled lane kernel module for layout ``I`` and the batch structure ``shared``
    (:func:`batch_structure`), generated and imported on first use.

    Returns the module; its ``chunk_run`` advances one lane chunk (see :func:`run_lanes`).
    """
    lanes = int(lanes)
    if lanes < 1:
        raise ParameterError(f"lanes must be >= 1, got {lanes}")
    shared = tuple(shared)
    return _module(("lanes", tuple(int(v) for v in I), lanes, shared),
                   lambda: generate_source(np.asarray(I), lanes, shared),
                   slp=("chunk_run", _CHUNK_RUN_SIGNATURE) if lanes in SLP_LANES else None)


def generate_realtime_source(I: np.ndarray, shared=()) -> str:
    """The Python source of the real-time step (``rt_step(y, t, Bc)``) for layout ``I`` and the
    run's structure ``shared`` (:func:`batch_structure` of its one parameter vector): the step's
    theta, ``process``, ``advance_algorithm`` and ``adapt_gains`` printed at one lane
    (:data:`.print_lanes.REALTIME_SEGMENTS`) with the C library's sin and tanh and the scalar
    kernel's IEEE arithmetic (:data:`.print_numba.FASTMATH`), so that it computes the scalar
    kernel's bits; the outputs (u, the decided and the observer's fault estimates, the threshold)
    are stored at every step."""
    lay = layout_of(I)
    pr = LanePrinter(lay.I, 1, dict(shared), segments=REALTIME_SEGMENTS, keep=("u", "fd", "f_hat", "Jt"),
                     exact=True).print_all()
    b = pr.bodies
    # the shared values first: they read the parameters and dt only, not the sample
    lines = list(pr.pre) + list(pr.step) + [ln for k in ("theta", "output", "update", "gains") for ln in b[k]]
    return _RT_TEMPLATE.format(I=[int(v) for v in lay.I], shared=list(shared), NB=pr.NB, ny=lay.dims["p"],
                               wy=lay.nX + lay.W_slices["y"].start, step=_lines(lines))


def realtime_kernel_for(I: np.ndarray, shared=()):
    """The compiled real-time step module for layout ``I`` and the run's structure ``shared``
    (:func:`generate_realtime_source`), generated and imported on first use (cached on disk like
    the lane kernels).  Its ``rt_step(y, t, Bc)`` runs one sample on a :func:`realtime_buffer`."""
    shared = tuple(shared)
    return _module(("realtime", tuple(int(v) for v in I), shared),
                   lambda: generate_realtime_source(np.asarray(I), shared),
                   slp=("rt_step", (_A1(nt.float64), nt.float64, _A1(nt.float64))))


def realtime_buffer(I: np.ndarray, X: np.ndarray, P: np.ndarray, dt: float) -> np.ndarray:
    """The buffer of :func:`realtime_kernel_for`'s ``rt_step``: ``[X, W, P, act, div, dt]``, shape
    (NB + 1,), with X (nX,) and P (nP,) copied in, W zero (the act and div rows are unused)."""
    rows = buffer_rows(I)
    if np.shape(X) != (rows["nX"],) or np.shape(P) != (rows["nP"],):
        raise ParameterError(f"X/P have shapes {np.shape(X)}/{np.shape(P)}; the layout needs "
                             f"({rows['nX']},)/({rows['nP']},)")
    B = np.zeros(rows["NB"] + 1)
    B[rows["X"]:rows["X"] + rows["nX"]] = X
    B[rows["P"]:rows["P"] + rows["nP"]] = P
    B[rows["NB"]] = float(dt)
    return B


#: lane counts whose kernels LLVM's SLP vectorizer compiles (numba leaves it off by default): the
#: one-lane kernel of a single run is straight-line scalar code, in which it packs independent
#: operations into vector instructions -- 12 % faster on S1 (118 -> 104 ns per step, AMD Zen 5),
#: the real-time step 3-6 % -- while the 16-lane batch, whose lane loops the loop vectorizer
#: already vectorises, was 5 % slower with it.  The vectorizer packs the same IEEE operations on
#: the same values (no reassociation without the fast-math flags that allow it), so the bits
#: are unchanged.
SLP_LANES = (1,)


def _A1(dtype):
    return nt.Array(dtype, 1, "C")


#: ``chunk_run``'s argument types as :func:`run_lanes` passes them (compiled eagerly under SLP; a
#: call with other types compiles its own specialisation, without it)
_CHUNK_RUN_SIGNATURE = (nt.int64, _A1(nt.int64), nt.float64, _A1(nt.float64), _A1(nt.uint64), _A1(nt.float64),
                        _A1(nt.int64), nt.int64, nt.Array(nt.float64, 3, "C"), _A1(nt.int64), _A1(nt.int64),
                        _A1(nt.int64), nt.Array(nt.float64, 2, "C"), nt.float64)


def _compile_with_slp(dispatcher, signature) -> None:
    """Compile (or load from numba's cache) ``dispatcher`` for ``signature`` with LLVM's SLP
    vectorizer on (:data:`SLP_LANES`); numba reads the switch whenever it builds a pass manager, so
    it is set for this compilation only, under numba's compiler lock."""
    from numba.core.compiler_lock import global_compiler_lock

    with global_compiler_lock:
        old = numba.config.SLP_VECTORIZE
        numba.config.SLP_VECTORIZE = 1
        try:
            dispatcher.compile(signature)
        finally:
            numba.config.SLP_VECTORIZE = old


def _module(key, make_source, slp=None):
    """The generated module for ``key``: imported once per process; its source written once to
    :func:`kernel_dir` under a name hashed from the source (numba caches it there).  ``slp``:
    ``(function name, argument types)`` compiled at once with LLVM's SLP vectorizer
    (:func:`_compile_with_slp`)."""
    with _LOCK:
        mod = _LOADED.get(key)
        if mod is not None:
            return mod
        src = make_source()
        # the cache key: the generated source and the sources it imports (runtime.rng, and the
        # lane helpers of this module: numba's cache does not follow those dependencies), so no
        # hand-kept version number
        digest = hashlib.sha256(src.encode() + _DEPENDENCY_SOURCE).hexdigest()[:20]
        name = f"_ftc_{key[0]}_{digest}"
        path = None
        for d in (kernel_dir(), Path(tempfile.gettempdir()) / "forklift_ftc_lane_kernels"):
            try:
                d.mkdir(parents=True, exist_ok=True)
                p = d / f"{name}.py"
                if not p.exists() or p.read_text() != src:
                    tmp = d / f".{name}.{os.getpid()}.{threading.get_ident()}.tmp"
                    tmp.write_text(src)
                    os.replace(tmp, p)           # atomic: concurrent processes see a whole file
                path = p
                break
            except OSError:
                continue
        if path is None:
            raise ParameterError("no writable directory for the generated lane kernels; set FORKLIFT_FTC_KERNEL_DIR")
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        if slp is not None and not numba.config.DISABLE_JIT:
            _compile_with_slp(getattr(mod, slp[0]), slp[1])
        _LOADED[key] = mod
        return mod


def pack_lanes(I: np.ndarray, Xs: np.ndarray, Ps: np.ndarray, lanes: int = LANES):
    """Lane-chunk buffers for N runs.

    Parameters
    ----------
    I : ndarray (int64)      the common layout's offsets
    Xs : ndarray (N, nX)     initial states
    Ps : ndarray (N, nP)     parameters
    lanes : int

    Returns
    -------
    B : ndarray (C, NB * lanes)   C = ceil(N / lanes) chunks; chunk c's ``B[c].reshape(NB, lanes)``
        holds ``Xl``, ``Wl``, ``Pl`` (see the module docstring).  Padding lanes copy run 0 and are
        never advanced.
    runs : ndarray (C, lanes) int64   the run of each lane (-1: padding)
    """
    rows = buffer_rows(I)
    N, nX = Xs.shape
    nP = Ps.shape[1]
    if nX != rows["nX"] or nP != rows["nP"]:
        raise ParameterError(f"Xs/Ps have {nX}/{nP} columns; the layout needs {rows['nX']}/{rows['nP']}")
    C = -(-N // lanes)
    idx = np.zeros(C * lanes, dtype=np.int64)
    idx[:N] = np.arange(N)
    runs = -np.ones(C * lanes, dtype=np.int64)
    runs[:N] = np.arange(N)
    B = np.zeros((C, rows["NB"], lanes))
    Bv = B.reshape(C, rows["NB"], lanes)
    Xl = Xs[idx].reshape(C, lanes, nX).transpose(0, 2, 1)
    Pl = Ps[idx].reshape(C, lanes, nP).transpose(0, 2, 1)
    Bv[:, rows["X"]:rows["X"] + nX, :] = Xl
    Bv[:, rows["P"]:rows["P"] + nP, :] = Pl
    return B.reshape(C, rows["NB"] * lanes), runs.reshape(C, lanes)


def run_lanes(mod, kn0: int, k1: np.ndarray, dt: float, B: np.ndarray, keys: np.ndarray, on: np.ndarray,
              runs: np.ndarray, log_every: int, recs: np.ndarray, rows: np.ndarray, status: np.ndarray, kend: np.ndarray,
              Xout: np.ndarray) -> None:
    """Advance every lane whose run stands at step ``kn0`` (``kend[r] == kn0``, status ok) to its
    ``k1[r]``, in parallel over the lane chunks.

    Parameters
    ----------
    mod : module from :func:`kernel_for`
    kn0 : int                    first step of this call
    k1 : ndarray (N,) int64      end step of each run in this call
    dt : float
    B : ndarray (C, NB * LANES)  lane-chunk buffers (:func:`pack_lanes`), updated in place
    keys : ndarray (C, nn * LANES) uint64   the noise streams' keys (:func:`..runtime.rng.stream_key`),
                                 ``(nn, LANES)`` per chunk; the kernel draws sample k of each at step k
    on : ndarray (C, nn * LANES)  1.0 where that stream exists, else 0.0 (its samples are 0)
    runs : ndarray (C, LANES) int64
    log_every : int
    recs : ndarray (N, rows, width)   per-run records (kernel.record's columns), written in place
    rows, status, kend : ndarray (N,) int64   next record row, status (0 ok, 1 diverged), step reached
    Xout : ndarray (N, nX)       each run's state where it stopped in this call
    """
    def chunk(c):
        mod.chunk_run(int(kn0), k1, float(dt), B[c], keys[c], on[c], runs[c], int(log_every), recs, rows, status,
                      kend, Xout, 0.0)

    # the chunks in parallel on numba's thread count, each a call of the compiled chunk_run (it
    # releases the GIL).  Not a prange: numba's cache of a parallel caller of chunk_run held other
    # machine code than chunk_run's own, and a cached batch's results differed from a freshly
    # compiled one's in the last bits (2026-12-24)
    C = B.shape[0]
    workers = min(C, numba.get_num_threads())
    if workers <= 1:
        for c in range(C):
            chunk(c)
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for _ in pool.map(chunk, range(C)):
            pass
