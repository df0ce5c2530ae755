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

Specialisation
--------------
The lane loops are only fast when everything inside them is straight-line code: a dot product
with a runtime length inside a lane loop keeps its accumulators in memory (measured: ~2 G
multiply-adds/s on this kind of core against ~6.5 with constant lengths).  So the kernel is
*generated* for one layout (the offsets ``I`` -- dimensions, table sizes, monitored set -- and
``LANES``): :func:`kernel_for` writes a Python module with the step unrolled over the
dimensions (same equations, same order of operations as :mod:`.kernel`; per-lane branches --
fault kinds and windows, dropout, flag latching, re-initialisation of the surface, controller
on/off, theta mode, divergence -- become per-lane selects) and compiles it with numba
(``cache=True``: a layout compiles once per machine).  Generated modules live in
``$FORKLIFT_FTC_KERNEL_DIR`` (default ``$XDG_CACHE_HOME/forklift_ftc/lane_kernels``).

It is also specialised to what the runs of a batch share (``shared``, from
:func:`batch_structure` or a caller's fixed choice): a shared parameter that is a small integer
is compiled in as a literal, so the structural zeros of C, C^-1, A, H and the gains vanish from
the dot products, ones become copies, and shared fault kinds, sensors, controller and observer
modes fold their selects away (a fault row whose sensor differs between runs reads its lane's
sensor once instead of being applied to every sensor); any other shared parameter is loaded
once per kernel call, before the step loop (a broadcast), instead of once per lane, and a theta
whose parameters the runs share is computed once per step, before the lane loops.  With one lane
(``simulate(engine="simd")``) the dot products are summed as balanced trees (a single run has
no other lanes to overlap the dependency chains with) and parameters are read where used.  The
adaptive gains (with their tanh) run in a lane loop of their own.

Stores
------
On the 2-core Zen 1 machine this was tuned on, a 256-bit store costs two store-data slots, and
the stores (with the spills) bound the step more than its multiplications do: removing 16 of
them per lane-step saved 8 %.  So the workspace is only written where something reads it: a
later lane loop (nu, s, u, r, theta) or the record.  A step that is not logged runs a copy of
phase a without the record-only stores (y, f, f_hat, sigma).  Phase a advances the surface
integral itself, where e_t is at hand.  Phase b recomputes e_y from z and xh and reads y_used as
the dropout-hold state.  Each of these computes the same operations on the same operands as
before: the results do not change.

Elementary functions: ``math.sin`` and ``math.tanh`` are library calls that do not vectorise;
:func:`lane_sin` and :func:`lane_tanh` are branch-free versions (within 2 and 3 ulp of the C library,
checked in the tests) compiled without ``reassoc`` so that their argument reductions are kept.
A theta argument beyond ``SIN_LIMIT`` falls back to ``math.sin`` for that lane.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from ..errors import ParameterError
from . import kernel as K
from . import schema as S
from .layout import make_layout

#: lanes (runs) per chunk (a multiple of the 4-double AVX2 vector).  Measured on the 2-core AMD EPYC
#: (Zen 1) dev machine, one core, paper S1: 4 lanes 154, 8 lanes 159, 16 lanes 150-158 ns per
#: lane-step (no measurable difference; the step is instruction-bound, not cache-bound); 16 keeps
#: the number of chunks (and per-chunk bookkeeping) low.
LANES = 16
#: |argument| of a theta sine above which the lane falls back to math.sin (exact range reduction)
SIN_LIMIT = 1.0e6
#: numba options of the lane kernels: the scalar kernel's fastmath set (no nnan/ninf: NaN marks
#: dropouts and divergence); the numpy error model, so that a division by zero on a lane whose
#: result is not selected yields inf/nan instead of raising (and does not block vectorisation)
FASTMATH = K.FASTMATH
ERROR_MODEL = "numpy"
#: elementary functions: fma contraction only (reassociation would undo the argument reductions)
MATH_FASTMATH = {"contract"}

U = np.uint64


# ---- bit casts ---------------------------------------------------------------------------------
@intrinsic
def _bits_to_f64(typingctx, b):
    """The float64 with the bit pattern of the int64 ``b``."""
    if not isinstance(b, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def _f64_to_bits(typingctx, x):
    """The bit pattern of the float64 ``x`` as an int64."""
    if not isinstance(x, types.Float):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def select(typingctx, c, a, b):
    """``a if c else b`` as one LLVM ``select`` (no branch: Python's conditional expression is
    lowered as control flow, into which LLVM sinks the work of one side, and the vectoriser then
    predicates it with masked loads and stores, which are slow)."""
    if not isinstance(c, types.Boolean) or not isinstance(a, types.Float) or a != b:
        return None

    def codegen(context, builder, signature, args):
        return builder.select(args[0], args[1], args[2])

    return a(c, a, b), codegen


# ---- branch-free elementary functions ------------------------------------------------------------
# pi/2 = _PIO2_1 + _PIO2_2 + _PIO2_3 (to 1e-37); _PIO2_1 and _PIO2_2 have 33 significant bits, so
# k * _PIO2_1 and k * _PIO2_2 are exact for |k| < 2**20 (|x| < 1.6e6)
_PIO2_1, _PIO2_2, _PIO2_3 = 1.5707963267341256, 6.077100506303966e-11, 2.0222662487959506e-21
_TWO_OVER_PI = 0.6366197723675814
# ln 2 = _LN2_HI + _LN2_LO; _LN2_HI has 32 significant bits
_LN2_HI, _LN2_LO, _INV_LN2 = 0.6931471803691238, 1.9082149292705877e-10, 1.4426950408889634
# x + 1.5 * 2**52 rounds x to an integer held in the low mantissa bits
_ROUND = 6755399441055744.0
_ROUND_BITS = 0x4338000000000000
_F = [1.0 / math.factorial(k) for k in range(19)]
(_F2, _F3, _F4, _F5, _F6, _F7, _F8, _F9, _F10, _F11, _F12, _F13, _F14, _F15, _F16, _F17, _F18) = _F[2:19]


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL)
def lane_tanh(x):
    """tanh(x), branch-free (vectorises), within 3 ulp of the C library's tanh.

    With y = 2 |x| = k ln2 + r (|r| <= ln2/2) and exp(r) = P(r)/P(-r), P the [6/6] Pade
    approximant (relative error < 1e-18 on that range; P = E + O with E, O its even and odd
    parts, integer coefficients), ``tanh |x| = (e^y - 1)/(e^y + 1)
    = ((s - 1) E + (s + 1) O) / ((s + 1) E + (s - 1) O)``, s = 2^k: one division and no
    cancellation near 0 (k = 0 gives O/E).  |x| is clipped at 20 (tanh(20) = 1 in double).
    """
    a = abs(x)
    y = 2.0 * select(a > 20.0, 20.0, a)
    big = y * _INV_LN2 + _ROUND                  # k = round(y / ln2), in the low mantissa bits
    kf = big - _ROUND
    r = (y - kf * _LN2_HI) - kf * _LN2_LO
    z = r * r
    E = ((z + 840.0) * z + 75600.0) * z + 665280.0
    O = r * ((42.0 * z + 10080.0) * z + 332640.0)
    s = _bits_to_f64((_f64_to_bits(big) - _ROUND_BITS + 1023) << 52)
    t = ((s - 1.0) * E + (s + 1.0) * O) / ((s + 1.0) * E + (s - 1.0) * O)
    return select(x < 0.0, -t, t)


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL)
def lane_sincos(x):
    """(sin x, cos x), branch-free (vectorises), each within 2 ulp of the C library for |x| < 1.6e6.

    ``x = k pi/2 + r`` (|r| <= pi/4, three-part pi/2), Taylor polynomials of sin r and cos r to
    r^17 / r^18, then the quadrant k mod 4 picks and signs them."""
    big = x * _TWO_OVER_PI + _ROUND
    kf = big - _ROUND
    r = ((x - kf * _PIO2_1) - kf * _PIO2_2) - kf * _PIO2_3
    z = r * r
    s = r + r * z * (-_F3 + z * (_F5 + z * (-_F7 + z * (_F9 + z * (-_F11 + z * (_F13 + z * (-_F15 + z * _F17)))))))
    c = 1.0 - 0.5 * z + z * z * (_F4 + z * (-_F6 + z * (_F8 + z * (-_F10 + z * (_F12 + z * (-_F14 + z * (_F16 - z * _F18)))))))
    qd = (_f64_to_bits(big) - _ROUND_BITS) & 3
    odd = (qd & 1) == 1
    sv = select(odd, c, s)
    cv = select(odd, -s, c)
    return select(qd >= 2, -sv, sv), select(qd >= 2, -cv, cv)


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL)
def lane_sin(x):
    """sin(x), branch-free (vectorises), within 2 ulp of the C library's sin for |x| < 1.6e6
    (the sine of :func:`lane_sincos`; the unused cosine is dropped by the compiler)."""
    return lane_sincos(x)[0]


_SQRT2 = math.sqrt(2.0)
_MANT = (1 << 52) - 1
_ONE_BITS = 1023 << 52


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL)
def lane_log(x):
    """ln(x) for normal x > 0, branch-free (vectorises), within 2 ulp of the C library's log.

    ``x = 2^e m`` with m in [sqrt(1/2), sqrt(2)) (exponent and mantissa from the bits),
    ``ln m = 2 atanh(f)``, ``f = (m - 1)/(m + 1)``, |f| <= 0.1716: the odd series to f^21
    (truncation < 1e-18), then ``e ln2`` added in two parts.
    """
    b = _f64_to_bits(x)
    e = (b >> 52) - 1023
    m = _bits_to_f64((b & _MANT) | _ONE_BITS)
    hi = m > _SQRT2
    m = select(hi, 0.5 * m, m)
    ef = float(e) + select(hi, 1.0, 0.0)
    f = (m - 1.0) / (m + 1.0)
    s = f * f
    p = 2.0 / 21.0
    p = 2.0 / 19.0 + s * p
    p = 2.0 / 17.0 + s * p
    p = 2.0 / 15.0 + s * p
    p = 2.0 / 13.0 + s * p
    p = 2.0 / 11.0 + s * p
    p = 2.0 / 9.0 + s * p
    p = 2.0 / 7.0 + s * p
    p = 2.0 / 5.0 + s * p
    p = 2.0 / 3.0 + s * p
    lm = 2.0 * f + f * s * p
    return ef * _LN2_HI + (ef * _LN2_LO + lm)


# ---- code generation -----------------------------------------------------------------------------
def _is_literal(expr: str) -> bool:
    """Whether a generated operand is a compiled-in number (a parameter the batch shares)."""
    try:
        float(expr)
    except ValueError:
        return False
    return True


class _Gen:
    """Emit the unrolled lane-loop bodies for one layout (see the module docstring)."""

    def __init__(self, I: np.ndarray, lanes: int, shared=None):
        I = [int(v) for v in I]
        self.shared = dict(shared or {})
        self.tree = lanes == 1
        self.I = I
        self.L = lanes
        self.n, self.m, self.p, self.q, self.d, self.nf, self.ns, self.nn = I[:K.OFF_P]
        self.oP = {f: I[K.OFF_P + j] for j, f in enumerate(K.P_FIELDS)}
        self.oX = {f: I[K.OFF_X + j] for j, f in enumerate(K.X_FIELDS)}
        self.oW = {f: I[K.OFF_W + j] for j, f in enumerate(K.W_FIELDS)}
        self.S = I[K.OFF_S:K.OFF_S + self.q]
        self.slots = I[K.OFF_S + self.q:K.OFF_S + self.q + self.p]
        n, m, p, q, d, nf, ns = self.n, self.m, self.p, self.q, self.d, self.nf, self.ns
        lay = make_layout(n=n, m=m, p=p, q=q, d=d, nf=nf, ns=ns, nn=self.nn, monitored=list(self.S))
        if not np.array_equal(lay.I, np.asarray(I)):
            raise ParameterError("I is not a layout made by runtime.layout.make_layout")
        self.nX, self.nW, self.nP = lay.nX, lay.nW, lay.nP
        self.XR, self.WR, self.PR = 0, self.nX, self.nX + self.nW
        self.ACT = self.nX + self.nW + self.nP
        self.DIV = self.ACT + 1
        self.NB = self.DIV + 1
        self.lines: list[str] = []
        self.hoist: dict = {}
        self.ind = 0
        self.tmp = 0

    # -- emission helpers --
    def e(self, s):
        self.lines.append("    " * self.ind + s)

    def new(self, prefix="v"):
        self.tmp += 1
        return f"{prefix}{self.tmp}"

    def ld(self, row):
        return f"Bc[U({row * self.L} + l)]"

    def X(self, field, i=0):
        return self.ld(self.XR + self.oX[field] + i)

    def W(self, field, i=0):
        return self.ld(self.WR + self.oW[field] + i)

    def P(self, field, i=0):
        """A parameter: per lane, or, when every run of the batch has the same value (``shared``),
        that value as a literal (small integers: 0/1 structure, kinds, channels, modes) or one
        load of lane 0's copy (a broadcast, the same for every lane)."""
        j = self.oP[field] + i
        if j in self.shared:
            v = self.shared[j]
            if v is not None:
                return repr(float(v))
            if self.L == 1:                  # one lane: read where used (nothing to broadcast)
                return self.ld(self.PR + j)
            name = self.hoist.get(j)
            if name is None:                 # loaded once before the lane loop (a broadcast)
                name = self.hoist[j] = f"sh{j}"
            return name
        return self.ld(self.PR + j)

    def old(self, field, i=0, prefix="v"):
        """A state entry that a select may keep (``select(c, old, new)`` stored back): loaded
        ``+ zero`` (a runtime 0.0), else the x86 back end turns the store of the select into a
        masked store (slow on AMD Zen)."""
        return self.let(f"{self.X(field, i)} + zero", prefix)

    def sX(self, field, i, expr):
        self.e(f"{self.X(field, i)} = {expr}")

    # workspace fields that a later lane loop of the step reads (the rest are stored only for
    # the record, or not at all: x_c and e_t, which phase a uses for the surface integral
    # itself; phase b recomputes e_y from z and xh, and reads y_used as the dropout-hold state
    # yhold, which phase a sets to it)
    READ_LATER = frozenset({"nu", "s", "u", "r", "theta"})
    #: the record columns after t, in order: (block X or W, field, its size as a dimension name)
    RECORD = tuple((blk, field, size) for _, blk, field, size in S.RECORD)
    recorded = frozenset(f for blk, f, _ in RECORD if blk == "W")

    logging = True                       # whether the body being generated serves a logged step

    def sW(self, field, i, expr):
        """Store workspace entry ``field[i]``, unless no later loop reads it and, on a step that is
        not logged (``logging`` False), no record holds it."""
        if field in self.READ_LATER or (self.logging and field in self.recorded):
            self.e(f"{self.W(field, i)} = {expr}")

    def val(self, expr, prefix="v"):
        """``expr`` itself when it is a literal (so that later code can fold it), else a new name."""
        return expr if _is_literal(expr) else self.let(expr, prefix)

    def let(self, expr, prefix="v"):
        name = self.new(prefix)
        self.e(f"{name} = {expr}")
        return name

    def dot(self, terms, start=None):
        """Sum ``start + t0 + t1 + ...`` of products (a, b), the structural zeros the batch shares
        left out and its ones as copies: sequential, as the scalar kernel's loop
        ``v = start; for ...: v += a * b`` (start None: v = 0.0), or, for a one-lane kernel
        (``tree``), as a balanced tree of the products, whose dependency chain is log2 as long
        (a single run has no other lanes to overlap the chains with)."""
        prods = [b if a == "1.0" else f"{a} * {b}" for a, b in terms if a != "0.0"]
        if self.tree:
            parts = ([] if start is None else [self.let(start)]) + [self.let(pr) for pr in prods]
            while len(parts) > 1:
                nxt = [self.let(f"{parts[k]} + {parts[k + 1]}") for k in range(0, len(parts) - 1, 2)]
                parts = nxt + parts[len(nxt) * 2:]
            return parts[0] if parts else self.let("0.0")
        v = None if start is None else self.let(start)
        for pr in prods:
            v = self.let(pr if v is None else f"{v} + {pr}")
        return v if v is not None else self.let("0.0")

    def less_h_theta(self, v, row, th):
        """``v - H[row, 0] theta_0 - H[row, 1] theta_1 - ...`` in the scalar kernel's order (``v``
        itself without disturbances)."""
        for j in range(self.d):
            g2 = self.new()
            self.e(f"{g2} = {v} - {self.P('H', row * self.d + j)} * {th[j]}")
            v = g2
        return v

    def sel(self, cond, a, b):
        """``a if cond else b`` of two already computed values (a flat select)."""
        return self.let(f"select({cond}, {a}, {b})")

    def _fault_value(self, kind, t0, p4, nz, rd, hth):
        """The reading ``rd`` (without H theta ``hth``) under a fault row of kind ``kind``
        (kernel.measure): that kind's expression when the batch shares the kind, else every
        kind's, selected per lane."""
        def saturation():
            raw = self.let(f"{rd} + {hth}")
            lo = self.let(f"-{p4}")
            r1 = self.sel(f"{raw} < {lo}", lo, raw)
            r2 = self.sel(f"{raw} > {p4}", p4, r1)
            return self.let(f"{r2} - {hth}")

        value = {K._GAIN: lambda: self.let(f"{p4} * {rd}"),
                 K._STUCK: lambda: p4,
                 K._BIAS: lambda: self.let(f"{rd} + {p4}"),
                 K._DRIFT: lambda: self.let(f"{rd} + {p4} * (t - {t0})"),
                 K._NOISE: lambda: self.let(f"{rd} + {p4} * {nz}"),
                 K._DROPOUT: lambda: "NAN",
                 K._SAT: saturation}
        if _is_literal(kind):
            k = int(float(kind))
            return value[k]() if k in value else rd
        if not self.nn:
            del value[K._NOISE]                  # no noise stream in the batch: never a noise row
        v = value.pop(K._GAIN)()
        for k, expr in value.items():
            v = self.sel(f"{kind} == {float(k)}", expr(), v)
        return v

    # -- the step --
    def output_errors(self):
        """e_y = z - Cb xh (Cb = [0 I]), from the states: phase a and phase b (which recomputes
        it rather than storing and reloading it) both read it before the observer advances."""
        return [self.let(f"{self.X('z', j)} - {self.X('xh', self.n + j)}", "ey") for j in range(self.p)]

    def theta_shared(self, j):
        """Whether all four parameters of theta_j are shared by the batch (then theta_j(t) is one
        value per step, computed before the lane loops: no per-lane sin, store and reload)."""
        return self.L > 1 and all(self.oP["th"] + S.THETA_COLUMNS * j + c in self.shared for c in range(S.THETA_COLUMNS))

    def theta_step(self):
        """The shared theta_j(t) as ``thv{j}``, once per step (scalar code before the lane loops):
        lane_sin, or math.sin beyond SIN_LIMIT, as the lane loop and its fix-up compute it per lane."""
        for j in range(self.d):
            if self.theta_shared(j):
                b = S.THETA_COLUMNS * j
                arg = self.let(f"{self.P('th', b + 2)} * t + {self.P('th', b + 3)}", "arg")
                s = self.let(f"math.sin({arg}) if abs({arg}) > SIN_LIMIT else lane_sin({arg})", "sn")
                self.e(f"thv{j} = {self.P('th', b)} + {self.P('th', b + 1)} * {s}")

    def theta_loads(self):
        """theta_j for the current lane: the shared step value, or the lane's W[theta] row."""
        return [f"thv{j}" if self.theta_shared(j) else self.let(self.W("theta", j), "th") for j in range(self.d)]

    def theta_body(self):
        """theta_j(t) = bias + amplitude sin(omega t + phase) into W[theta] for the theta_j that
        differ between lanes; counts the lanes whose argument is beyond SIN_LIMIT (fixed
        afterwards with math.sin)."""
        for j in range(self.d):
            if self.theta_shared(j):
                continue
            b = S.THETA_COLUMNS * j
            arg = self.let(f"{self.P('th', b + 2)} * t + {self.P('th', b + 3)}", "arg")
            s = self.let(f"lane_sin({arg})", "sn")
            self.sW("theta", j, f"{self.P('th', b)} + {self.P('th', b + 1)} * {s}")
            self.e(f"nbig += select(abs({arg}) > SIN_LIMIT, 1.0, 0.0)")

    def phase_a(self):
        """measure -> process (dropout hold, e_y, s, nu, f_hat, flags, controller) -> f."""
        n, m, p, q, d, nf, ns, nn = self.n, self.m, self.p, self.q, self.d, self.nf, self.ns, self.nn
        oS = self.S
        th = self.theta_loads()
        x = [self.let(self.X("x", j), "x") for j in range(n)]
        # ---- measure (kernel.measure) ----
        self.e("# measure")
        rows = []
        for r in range(nf):
            b = S.FAULT_COLUMNS * r
            kind = self.val(self.P("ftab", b + S.FT_KIND), "fk")
            ch = self.val(self.P("ftab", b + S.FT_SENSOR), "fch")
            t0 = self.val(self.P("ftab", b + S.FT_T0), "ft0")
            t1 = self.val(self.P("ftab", b + S.FT_T1), "ft1")
            p4 = self.val(self.P("ftab", b + S.FT_P1), "fp")
            act = self.let(f"({t0} <= t) & (t < {t1})", "fact")
            nz = "0.0"
            noisy = not _is_literal(kind) or int(float(kind)) == K._NOISE
            if nn and noisy:
                col = self.val(self.P("ftab", b + S.FT_P2), "fcol")
                if _is_literal(col):
                    j = int(float(col))
                    if 0 <= j < nn:
                        nz = self.let(f"nzb[U(nzo + {j * self.L} + l)]", "nzj")
                else:
                    nz = self.let("0.0", "nz")
                    for j in range(nn):
                        cand = self.let(f"nzb[U(nzo + {j * self.L} + l)]", "nzj")
                        nz = self.sel(f"{col} == {float(j)}", cand, nz)
            rows.append((kind, ch, t0, p4, act, nz))
        # the readings c = C x and H theta, then each fault row in order on its sensor: a row whose
        # sensor the batch shares acts on that sensor only; otherwise it reads its lane's sensor
        # (a select over the sensors), acts once and writes back (rows on different sensors commute,
        # so this is the scalar kernel's per-sensor order)
        cs = [self.dot([(self.P("C", i * n + jj), x[jj]) for jj in range(n)]) for i in range(p)]
        hs = [self.dot([(self.P("H", i * d + j), th[j]) for j in range(d)]) for i in range(p)]
        rds = list(cs)
        for kind, ch, t0, p4, act, nz in rows:
            if kind in ("-1.0", "-2.0"):
                continue                                     # an inactive (padding) row in every run
            valid = f"({kind} >= 0.0) & ({kind} <= {float(K._SAT)})"
            if _is_literal(ch):
                i = int(float(ch))
                if 0 <= i < p:
                    v = self._fault_value(kind, t0, p4, nz, rds[i], hs[i])
                    rds[i] = self.sel(f"{act} & {valid}", v, rds[i])
                continue
            cur, hcur = rds[0], hs[0]
            for i in range(1, p):
                cur = self.sel(f"{ch} == {float(i)}", rds[i], cur)
                hcur = self.sel(f"{ch} == {float(i)}", hs[i], hcur)
            v = self._fault_value(kind, t0, p4, nz, cur, hcur)
            hit = self.let(f"{act} & {valid}", "hit")
            for i in range(p):
                rds[i] = self.sel(f"{hit} & ({ch} == {float(i)})", v, rds[i])
        self.clean = []
        ys = []
        for i in range(p):
            y = self.let(f"{rds[i]} + {hs[i]}", "y")
            cl = self.let(f"{cs[i]} + {hs[i]}", "cl")
            self.sW("y", i, y)
            ys.append(y)
            self.clean.append(cl)
        # ---- process (kernel.process): dropout hold ----
        self.e("# process: dropout hold")
        isn, yu = [], []
        for i in range(p):
            nan_i = self.let(f"math.isnan({ys[i]})", "isn")
            yh = self.old("yhold", i, "yh")
            u_ = self.sel(nan_i, yh, ys[i])
            self.sX("yhold", i, u_)
            self.sW("y_used", i, u_)
            isn.append(nan_i)
            yu.append(u_)
        # e_y, s, nu, f_hat
        self.e("# e_y, s, nu, f_hat")
        delta = self.let(self.P("op", K.OP_DELTA), "delta")
        thm = self.let(self.P("op", K.OP_THMODE), "thm")
        full = self.let(f"{self.P('op', K.OP_FHMODE)} < 0.5", "full")
        ey = self.output_errors()
        obs = self.val(self.P("op", K.OP_OBS), "obs")
        off = obs == "0.0"                   # no run of the batch evaluates the observer
        obsb = None if _is_literal(obs) else self.let(f"{obs} > 0.5", "obsb")
        s_, nu_, fh = [], [], []
        for i in range(q):
            if off:
                si = nui = fi = "0.0"
            else:
                si = self.dot([(self.P("Dt", i * p + j), ey[j]) for j in range(p)])
                fi = self.dot([(self.P("Wf", i * p + j), ey[j]) for j in range(p)])
                nui = self.let(f"{self.X('rho', i)} * {si} / (abs({si}) + {delta})", "nu")
                a = self.let(f"{nui} + {fi}")
                fi = self.sel(full, a, nui)
                fi = self.sel(f"{thm} == 1.0", self.less_h_theta(fi, oS[i], th), fi)
                if obsb is not None:
                    si, nui, fi = (self.sel(obsb, v, "0.0") for v in (si, nui, fi))
            self.sW("s", i, si)
            self.sW("nu", i, nui)
            self.sW("f_hat", i, fi)
            s_.append(si)
            nu_.append(nui)
            fh.append(fi)
        stat, hpar = self.parity_relations(ys, th, fh, off, obsb)
        # detection and isolation, latched, against J_i(t) (kernel.process, theory §4.8) or h_i (§4.12)
        self.e("# flags")
        Td = self.let(self.P("op", K.OP_TD), "Td")
        jscale = self.P("op", K.OP_JSCALE)
        if not _is_literal(jscale):
            jscale = self.let(jscale, "jsc")
        KT = S.THR_POLES
        t_kx, t_ku, t_j0, _, t_ks, _ = (int(v) for v in S.thr_offsets(q))
        d_fl, d_on, d_ft, d_ftc, d_ini, _ = (int(v) for v in S.dstate_offsets(q))
        npr, s_cg = K.par_size(self.p, self.m), int(S.xpar_offsets(q)[4])
        ds = []
        for i in range(q):
            d0 = self.old("dstate", d_fl + i, "ds")
            terms = [(self.P("thr", t_kx + i * KT + k), self.X("wthr", S.WTHR_X + k)) for k in range(KT)] \
                + [(self.P("thr", t_ku + i * KT + k), self.X("wthr", S.WTHR_U + k)) for k in range(KT)] \
                + [(self.P("thr", t_ks + i * KT + k), self.X("wthr", S.WTHR_S + k)) for k in range(KT)]
            J0 = self.P("thr", t_j0 + i)
            if any(a != "0.0" for a, _ in terms):      # the model-error part, >= 0 (kernel.process)
                dyn = self.dot(terms)
                J = self.let(f"{J0} + {self.sel(f'{dyn} > 0.0', dyn, '0.0')}", "J")
            else:
                J = self.let(J0, "J")
            if hpar[i] is not None:
                on_i, h_i, _ = hpar[i]
                J = h_i if on_i == "1.0" else self.sel(f"{on_i} > 0.5", h_i, J)
            if jscale != "1.0":                         # the calibrated scale (theory §4.14)
                J = self.let(f"{jscale} * {J}", "J")
            self.sW("Jt", i, J)
            if off:
                ds.append(d0)
                continue
            tex = self.old("dstate", d_on + i, "tex")
            ftm = self.old("dstate", d_ft + i, "ftm")
            nl = self.let(f"not ({d0} > 0.5)", "nl")
            inv = isn[oS[i]]
            cinv = self.let(f"{nl} & {inv}", "cinv")
            exc = self.let(f"abs({stat[i]}) > {J}", "exc")
            ok_w = "True"
            if hpar[i] is not None:              # a relation decides only once warmed up
                on_i, _, warmed = hpar[i]
                ok_w = warmed if on_i == "1.0" else self.let(f"({warmed}) | (not ({on_i} > 0.5))", "pwok")
                exc = self.let(f"{exc} & {ok_w}", "exc")
            cus = self.val(self.P("par", i * npr + K.PAR_CUS), "pcus")
            if cus != "0.0":                     # the sequential decision (kernel.process, theory §4.13)
                cg0 = self.old("par", s_cg + i, "pcg")
                inc = self.let(f"{cg0} + abs({fh[i]}) / {J} - 1.0", "pcg")
                cg1 = self.sel(f"{inc} > 0.0", inc, "0.0")
                if ok_w != "True":
                    cg1 = self.sel(ok_w, cg1, "0.0")
                act = "True" if _is_literal(cus) else self.let(f"{cus} > 0.0", "pact")
                upd = f"{nl} & (not {inv})" + ("" if obsb is None else f" & {obsb}")
                upd = upd if act == "True" else f"{upd} & {act}"
                self.sX("par", s_cg + i, self.sel(upd, cg1, cg0))
                cfire = self.let(f"{act} & ({cg1} > {cus})", "cfire")
            cexc = self.let(f"{nl} & (not {inv}) & {exc}", "cexc")
            coth = self.let(f"{nl} & (not {inv}) & (not {exc})", "coth")
            tex1 = self.sel(f"{cexc} & ({tex} < 0.0)", "t", tex)
            fire = self.let(f"{cinv} | ({cexc} & (t - {tex1} >= {Td} - 1e-9 * dt))", "fire")
            if cus != "0.0":
                fire = self.let(f"{fire} | ({nl} & (not {inv}) & {cfire})", "fire")
            tex2 = self.sel(coth, "-1.0", tex1)
            dn = self.sel(fire, "1.0", d0)
            fn = self.sel(fire, "t", ftm)
            if obsb is not None:
                dn, tex2, fn = self.sel(obsb, dn, d0), self.sel(obsb, tex2, tex), self.sel(obsb, fn, ftm)
            self.sX("dstate", d_fl + i, dn)
            self.sX("dstate", d_on + i, tex2)
            self.sX("dstate", d_ft + i, fn)
            ds.append(dn)
        # controller (§5)
        self.e("# controller")
        on = self.let(f"not ({self.P('cp', K.CP_ON)} < 0.5)", "on")
        sig = []
        for j in range(m):
            v = "0.0"
            for r in range(ns):
                b = S.SIGNAL_COLUMNS * r
                hit = self.let(f"({self.P('sig', b + S.SIG_CH)} == {float(j)}) & ({self.P('sig', b + S.SIG_T0)} <= t) & "
                               f"(t < {self.P('sig', b + S.SIG_T1)})", "shit")
                a = self.let(f"{v} + {self.P('sig', b + S.SIG_VAL)}")
                v = self.sel(hit, a, v)
            sig.append(self.let(v, "sig"))
        after = self.let(f"({self.P('cp', K.CP_FTC)} > 0.5) & (t >= {self.P('cp', K.CP_TR)})", "after")
        d_fl, _, _, d_ftc, d_ini, _ = (int(v) for v in S.dstate_offsets(q))
        init0 = self.old("dstate", d_ini, "ini")
        changed = self.let(f"{init0} < 0.5", "chg")
        corr = []
        for i in range(q):
            ci = self.sel(f"{after} & ({ds[i]} > 0.5)", "1.0", "0.0")
            old = self.old("dstate", d_ftc + i, "cold")
            ch2 = self.let(f"{changed} | ({ci} != {old})", "chg")
            changed = ch2
            self.sX("dstate", d_ftc + i, self.sel(on, ci, old))
            corr.append(ci)
        thknown = self.let(f"{self.P('cp', K.CP_THKNOWN)} > 0.5", "thk")
        ym = []
        for i in range(p):
            ym.append(self.sel(thknown, self.less_h_theta(yu[i], i, th), yu[i]))
        for i in range(q):
            a = self.let(f"{ym[oS[i]]} - {fh[i]}")
            ym[oS[i]] = self.sel(f"{corr[i]} > 0.5", a, ym[oS[i]])
        xc, et = [], []
        xhat = self.val(self.P("cp", K.CP_XHAT), "xhf")   # x_c = x_hat (theory §5.8) where 1
        for i in range(n):
            if xhat == "1.0":                # every run of the batch feeds back the estimate
                v = self.let(self.X("xh", i), "xc")
            elif xhat == "0.0":              # every run: the corrected measurement (as before)
                v = self.dot([(self.P("Cinv", i * p + j), ym[j]) for j in range(p)])
            else:
                v = self.sel(f"{xhat} > 0.5", self.let(self.X("xh", i), "xc"),
                             self.dot([(self.P("Cinv", i * p + j), ym[j]) for j in range(p)]))
            e_ = self.let(f"{v} - {self.X('xs', i)}", "et")
            self.sW("x_c", i, v)
            self.sW("e_t", i, e_)
            xc.append(v)
            et.append(e_)
        # bumpless re-initialisation when the corrected set changes
        off, integ = [], []
        for j in range(m):
            v = self.dot([(self.P("Ss", j * n + i), et[i]) for i in range(n)])
            o_old = self.old("sig_off", j, "off")
            i_old = self.old("integ", j, "itg")
            o_new = self.sel(changed, v, o_old)
            i_new = self.sel(changed, "0.0", i_old)
            self.sX("sig_off", j, self.sel(on, o_new, o_old))
            # the Euler step of the surface integral (kernel.advance_algorithm) here, where e_t
            # is at hand: the value phase b would compute from the stored e_t and integ
            rate = self.dot([(self.P("SsAbk", j * n + i), et[i]) for i in range(n)])
            self.sX("integ", j, self.sel(on, f"{i_new} + dt * {rate}", i_old))
            off.append(o_new)
            integ.append(i_new)
        ini1 = self.sel(changed, "1.0", init0)
        self.sX("dstate", d_ini, self.sel(on, ini1, init0))
        sg = []
        for j in range(m):
            v = self.dot([(self.P("Ss", j * n + i), et[i]) for i in range(n)], start=f"-{off[j]} - {integ[j]}")
            sg.append(v)
        sn = self.dot([(v, v) for v in sg])
        # |sigma|: for one input sqrt(s * s) is |s| (exact in IEEE arithmetic barring underflow)
        snorm = self.let(f"abs({sg[0]})" if m == 1 else f"math.sqrt({sn})", "snorm")
        gain = self.let(f"{self.P('cp', K.CP_TAU)} + {self.P('cp', K.CP_KTH)}", "gain")
        fn = self.dot([(v, v) for v in fh])
        g2 = self.let(f"{gain} + ({self.P('cp', K.CP_KF)} * math.sqrt({fn}) + {self.P('cp', K.CP_KAPF)})", "gain")
        gain = self.sel(after, g2, gain)
        usesw = self.let(f"{self.P('cp', K.CP_USESW)} > 0.5", "usw")
        den = self.let(f"{snorm} + {self.P('cp', K.CP_SIG0)}", "den")
        for j in range(m):
            v = "0.0"
            for i in range(n):
                v2 = self.new()
                self.e(f"{v2} = {v} - ({self.P('K0', j * n + i)} * {xc[i]} + {self.P('K', j * n + i)} * {et[i]})")
                v = v2
            for jj in range(m):
                v2 = self.new()
                self.e(f"{v2} = {v} + {self.P('N0', j * m + jj)} * {sig[jj]}")
                v = v2
            w = v
            for jj in range(m):
                w2 = self.new()
                self.e(f"{w2} = {w} - {self.P('SsBi', j * m + jj)} * {gain} * {sg[jj]} / {den}")
                w = w2
            v = self.sel(f"{usesw} & ({den} > 0.0)", w, v)
            self.sW("u", j, self.sel(on, v, sig[j]))
            self.sW("r", j, sig[j])
            self.sW("sigma", j, self.sel(on, sg[j], "0.0"))
        # the additive-equivalent fault f = y_used - (C x + H theta)
        for i in range(p):
            self.sW("f", i, f"{yu[i]} - {self.clean[i]}")

    def parity_relations(self, ys, th, fh, off, obsb):
        """The exact parity relations (kernel.parity, theory §4.12): ``(stat, hpar)``, per channel
        the statistic the flags test (the relation's ``v2``, or ``f_hat`` where no run of the batch
        has a relation on it) and ``(on, h, warmed)`` (None: no relation in any run; ``warmed``:
        the relation's age has reached its warm-up).  A relation that a
        lane does not have reads zero coefficients (its states stay 0); where the coefficients are
        per lane, a NaN reading enters as 0 (a sensor the relation does not use may drop out)."""
        m, p, q = self.m, self.p, self.q
        npr = K.par_size(p, m)
        if off:
            for i in range(q):
                self.sW("fd", i, fh[i])
            return list(fh), [None] * q
        ons = [self.val(self.P("par", i * npr + K.PAR_ON), "pon") for i in range(q)]
        s_g, s_v1, s_v2, s_age, _, s_yp = (int(v) for v in S.xpar_offsets(q))

        def smoothing(i):
            """The decision smoothing of a row without a relation (kernel.parity, theory §4.13):
            ``(fd, v1, v2)`` with the states kept where the lane's eps is 0 (None: no lane smooths)."""
            eps = self.val(self.P("par", i * npr + K.PAR_EPS), "peps")
            if eps == "0.0":
                return None
            v10, v20 = (self.old("par", o + i, "pst") for o in (s_v1, s_v2))
            v11 = self.let(f"{eps} * {v10} + (1.0 - {eps}) * {fh[i]}", "pv")
            v21 = self.let(f"{eps} * {v20} + (1.0 - {eps}) * {v11}", "pv")
            if _is_literal(eps) and obsb is None:
                return v21, v11, v21
            c = self.let(f"({eps} > 0.0)" + ("" if obsb is None else f" & {obsb}"), "psm")
            return self.sel(c, v21, fh[i]), self.sel(c, v11, v10), self.sel(c, v21, v20)

        relations = any(o != "0.0" for o in ons)         # some run of the batch has a relation
        if relations:
            self.e("# exact parity relations")
            thm = self.let(self.P("op", K.OP_THMODE), "thm")
            yc = []
            for j in range(p):
                g = self.less_h_theta(ys[j], j, th)
                yc.append(g if g == ys[j] else self.sel(f"{thm} == 2.0", ys[j], g))
            yp = [self.old("par", s_yp + j, "yp") for j in range(p)]
            up = [self.let(self.W("u", j), "up") for j in range(m)]
        stat, hpar = [], []
        for i in range(q):
            b = i * npr
            if ons[i] == "0.0":
                sm = smoothing(i)
                if sm is not None:
                    self.sX("par", s_v1 + i, sm[1])
                    self.sX("par", s_v2 + i, sm[2])
                st = fh[i] if sm is None else sm[0]
                self.sW("fd", i, st)
                stat.append(st)
                hpar.append(None)
                continue
            terms, bad = [], "False"
            for j in range(p):
                f0 = self.val(self.P("par", b + K.PAR_F0 + j), "pf")
                f1 = self.val(self.P("par", b + K.PAR_F0 + p + j), "pf")
                if f0 == "0.0" and f1 == "0.0":
                    continue
                nan_j = self.let(f"math.isnan({yc[j]}) | math.isnan({yp[j]})", "pnan")
                if _is_literal(f0) and _is_literal(f1):
                    a0, a1 = yc[j], yp[j]
                    bad = self.let(f"{bad} | {nan_j}", "pbad")
                else:                                # per-lane coefficients: an unused NaN must not enter
                    a0 = self.sel(f"math.isnan({yc[j]})", "0.0", yc[j])
                    a1 = self.sel(f"math.isnan({yp[j]})", "0.0", yp[j])
                    bad = self.let(f"{bad} | ({nan_j} & (({f0} != 0.0) | ({f1} != 0.0)))", "pbad")
                terms += [(f0, a0), (f1, a1)]
            terms += [(self.P("par", b + K.PAR_F0 + 2 * p + j), up[j]) for j in range(m)]
            e_ = self.dot(terms)
            eps = self.let(self.P("par", b + K.PAR_EPS), "peps")
            g0, v10, v20 = (self.old("par", o + i, "pst") for o in (s_g, s_v1, s_v2))
            g1 = self.let(f"{self.P('par', b + K.PAR_LAM)} * {g0} + {self.P('par', b + K.PAR_GAIN)} * {e_}", "pg")
            v11 = self.let(f"{eps} * {v10} + (1.0 - {eps}) * {g1}", "pv")
            v21 = self.let(f"{eps} * {v20} + (1.0 - {eps}) * {v11}", "pv")
            keep = bad if obsb is None else self.let(f"{bad} | (not {obsb})", "pbad")
            news = [g1, v11, v21] if keep == "False" else \
                [self.sel(keep, o, nw) for o, nw in ((g0, g1), (v10, v11), (v20, v21))]
            sm = None if ons[i] == "1.0" else smoothing(i)     # the lanes without a relation here smooth
            if sm is not None:
                ison = self.let(f"{ons[i]} > 0.5", "pison")
                news = [news[0]] + [self.sel(ison, nw, sv) for nw, sv in ((news[1], sm[1]), (news[2], sm[2]))]
            for o, new in zip((s_g, s_v1, s_v2), news):
                self.sX("par", o + i, new)
            age0 = self.old("par", s_age + i, "page")
            age1 = self.let(f"{age0} + 1.0", "page") if keep == "False" else self.sel(keep, "0.0", f"{age0} + 1.0")
            self.sX("par", s_age + i, age1)
            warmed = self.let(f"{age1} >= {self.P('par', b + K.PAR_WARM)}", "pwarm")
            st = news[2] if ons[i] == "1.0" else self.sel(f"{ons[i]} > 0.5", news[2], fh[i] if sm is None else sm[0])
            if obsb is not None:
                st = self.sel(obsb, st, fh[i])
            self.sW("fd", i, st)
            stat.append(st)
            hpar.append((ons[i], self.val(self.P("par", b + npr - 1), "ph"), warmed))
        if relations:
            for j in range(p):
                self.sX("par", s_yp + j, yc[j])
        return stat, hpar

    def phase_b(self):
        """advance_algorithm, then advance_plant; DIV row and the count of diverged active lanes."""
        n, m = self.n, self.m
        dt = "dt"
        on = self.let(f"not ({self.P('cp', K.CP_ON)} < 0.5)", "on")
        rr = [self.let(self.W("r", j), "r") for j in range(m)]
        uu = [self.let(self.W("u", j), "u") for j in range(m)]
        ey = self.output_errors()                 # phase a left z and xh unchanged: the same value
        th = self.theta_loads()
        # reference model (only with the controller on; phase a advanced the surface integral)
        xs = [self.old("xs", i, "xs") for i in range(n)]
        dxs = []
        for i in range(n):
            v = self.dot([(self.P("As", i * n + jj), xs[jj]) for jj in range(n)]
                         + [(self.P("Bs", i * m + j), rr[j]) for j in range(m)])
            dxs.append(v)
        for i in range(n):
            a = self.let(f"{xs[i]} + {dt} * {dxs[i]}")
            self.sX("xs", i, self.sel(on, a, xs[i]))
        bad = self.let("False", "bad")
        obs = self.val(self.P("op", K.OP_OBS), "obs")
        if obs != "0.0":                     # some run of the batch evaluates the observer
            bad = self._observer_update(obs, ey, uu, th, bad)
        # plant
        x = [self.let(self.X("x", i), "x") for i in range(n)]
        dx = []
        for i in range(n):
            dx.append(self.dot([(self.P("Ap", i * n + jj), x[jj]) for jj in range(n)]
                               + [(self.P("Bp", i * m + j), uu[j]) for j in range(m)]))
        for i in range(n):
            v = self.let(f"{x[i]} + {dt} * {dx[i]}", "xn")
            self.sX("x", i, v)
            bad = self.let(f"{bad} | (not (abs({v}) < DIVERGENCE_LIMIT))", "bad")
        dv = self.sel(bad, "1.0", "0.0")
        self.e(f"{self.ld(self.DIV)} = {dv}")
        self.e(f"ndiv += {dv} * {self.ld(self.ACT)}")

    def _observed_states(self, obsb):
        """``(keep, load)`` for the states of the observer: ``keep(new, old)`` is the update, or a
        per-lane select on ``obsb`` (the lane's run evaluates the observer) when the batch mixes
        runs with and without it; ``load`` reads a state, as ``old`` where a select may keep it."""
        if obsb is None:
            return (lambda new, old: new), (lambda field, i, prefix: self.let(self.X(field, i), prefix))
        return (lambda new, old: self.sel(obsb, new, old)), self.old

    def _observer_update(self, obs, ey, uu, th, bad):
        """Observer, adaptive gains and output filter (kernel.advance_algorithm); a lane whose run
        does not evaluate the observer (``obs`` 0) keeps these states.  Returns the divergence flag."""
        n, p, d, m, q = self.n, self.p, self.d, self.m, self.q
        N = n + p
        dt = "dt"
        obsb = None if _is_literal(obs) else self.let(f"{obs} > 0.5", "obsb")
        keep, load = self._observed_states(obsb)
        # observer
        xh = [load("xh", i, "xh") for i in range(N)]
        # adaptive-threshold filters (kernel.advance_algorithm, theory §4.8), unless no run has one
        KT = S.THR_POLES
        gd = [self.val(self.P("thr", S.THR_GD + k), "gd") for k in range(KT)]
        if any(g != "0.0" for g in gd):
            # the filters ws on ||x_hat|| only where some run has sampled plants (hs or ks not all 0)
            sl = S.thr_slices(q)
            o_hs = sl["hs"].start
            use_ws = any(self.P("thr", j) != "0.0" for j in range(o_hs, sl["ks"].stop))      # hs, ks
            ws = [load("wthr", j, "wt") for j in range(S.WTHR_SIZE if use_ws else S.WTHR_S)]
            bxh = self.let(f"math.sqrt({self.dot([(xh[i], xh[i]) for i in range(n)])})", "bxh")
            bx = self.dot([(self.P("thr", S.THR_HX + k), ws[S.WTHR_X + k]) for k in range(KT)]
                          + [(self.P("thr", S.THR_HU + k), ws[S.WTHR_U + k]) for k in range(KT)]
                          + ([(self.P("thr", o_hs + k), ws[S.WTHR_S + k]) for k in range(KT)] if use_ws else []),
                          start=bxh)
            bu = self.let(f"abs({uu[0]})" if m == 1 else f"math.sqrt({self.dot([(v, v) for v in uu])})", "bu")
            banks = ((S.WTHR_X, bx), (S.WTHR_U, bu), (S.WTHR_S, bxh)) if use_ws else ((S.WTHR_X, bx), (S.WTHR_U, bu))
            for k in range(KT):
                ed = self.val(self.P("thr", S.THR_ED + k), "ed")
                for base, b in banks:
                    w = ws[base + k]
                    self.sX("wthr", base + k, keep(self.let(f"{ed} * {w} + {gd[k]} * {b}", "wtn"), w))
        a_f = self.let(self.P("op", K.OP_AF), "af")
        thm = self.let(self.P("op", K.OP_THMODE), "thm")
        dxh = []
        for i in range(n):
            v = self.dot([(self.P("An", i * n + jj), xh[jj]) for jj in range(n)]
                         + [(self.P("Bn", i * m + j), uu[j]) for j in range(m)]
                         + [(self.P("L", i * p + j), ey[j]) for j in range(p)])
            dxh.append(v)
        for r in range(p):
            v = self.dot([(self.P("C", r * n + jj), xh[jj]) for jj in range(n)], start=f"-{xh[n + r]}")
            g = v
            for j in range(d):
                g2 = self.new()
                self.e(f"{g2} = {g} + {self.P('H', r * d + j)} * {th[j]}")
                g = g2
            v = self.sel(f"{thm} == 0.0", g, v)
            sl = self.slots[r]
            if sl >= 0:
                v = self.let(f"{v} + {self.W('nu', sl)}")
            v = self.let(f"{v} * {a_f}")
            v = self.dot([(self.P("L", (n + r) * p + j), ey[j]) for j in range(p)], start=v)
            dxh.append(v)
        for i in range(N):
            v = keep(self.let(f"{xh[i]} + {dt} * {dxh[i]}", "xhn"), xh[i])
            self.sX("xh", i, v)
            bad = self.let(f"{bad} | (not (abs({v}) < DIVERGENCE_LIMIT))", "bad")
        # output filter
        for i in range(p):
            z = load("z", i, "z")
            # y_used: the hold state, which phase a set to this step's used reading
            self.sX("z", i, keep(self.let(f"{z} + {dt} * {a_f} * ({self.X('yhold', i)} - {z})"), z))
        return bad

    def gains_body(self):
        """The adaptive gains (kernel.advance_algorithm, §4.4) in a lane loop of their own: their
        tanh then runs without the register pressure of the observer and plant updates."""
        q = self.q
        dt = "dt"
        obs = self.val(self.P("op", K.OP_OBS), "obs")
        if obs == "0.0":
            return
        obsb = None if _is_literal(obs) else self.let(f"{obs} > 0.5", "obsb")
        keep, load = self._observed_states(obsb)
        # adaptive gains
        lam = self.let(self.P("op", K.OP_LAM), "lam")
        epsl = self.let(self.P("op", K.OP_EPSL), "epsl")
        eta = self.let(self.P("op", K.OP_ETA), "eta")
        rmin = self.let(self.P("op", K.OP_RHOMIN), "rmin")
        rmax = self.let(self.P("op", K.OP_RHOMAX), "rmax")
        for i in range(q):
            a = self.let(f"abs({self.W('s', i)})", "a")
            tz = self.let(f"lane_tanh(({a} - {lam}) / {epsl})", "tz")
            sgn = self.sel(f"{a} < {lam}", "-1.0", "0.0")
            sgn = self.sel(f"{a} > {lam}", "1.0", sgn)
            sw = self.sel(f"{epsl} > 0.0", tz, sgn)
            rho_old = load("rho", i, "rho")
            ri = self.let(f"{rho_old} + {dt} * {eta} * {a} * {sw}", "ri")
            c1 = self.sel(f"{ri} > {rmax}", rmax, ri)
            c2 = self.sel(f"{ri} < {rmin}", rmin, c1)
            self.sX("rho", i, keep(c2, rho_old))

    def record_rows(self):
        """B rows of the record columns after t (:attr:`RECORD`): x, y, f, f_hat, flags, rho, u, r,
        xs, sigma, nu, J."""
        base = {"X": (self.XR, self.oX), "W": (self.WR, self.oW)}
        return [base[blk][0] + base[blk][1][f] + k for blk, f, size in self.RECORD for k in range(getattr(self, size))]

    def body(self, method, indent):
        """``(hoisted, body)``: the shared parameters the lane-loop body (at ``indent``) reads,
        as {index: name}, and the body."""
        self.lines = []
        self.hoist = {}
        self.ind = indent
        method()
        return dict(self.hoist), "\n".join(self.lines)

    def hoisted_loads(self, *hoists, indent=1):
        """The loads of the shared parameters, once per kernel call before the step loop (they are
        constant over a run: loading them every step cost a broadcast and a spill each, 7 %)."""
        seen = {}
        for h in hoists:
            seen.update(h)
        return "\n".join("    " * indent + f"{name} = Bc[U({(self.PR + j) * self.L})]" for j, name in sorted(seen.items()))


_TEMPLATE = '''"""Generated by forklift_ftc.runtime.batch_kernel for one layout; do not edit.

I = {I}
LANES = {L}
shared parameters (index, literal or None = read from lane 0): {shared}
"""
import math

import numpy as np
from numba import njit, prange

from forklift_ftc.runtime.batch_kernel import lane_sin, lane_tanh, select, SIN_LIMIT, FASTMATH, ERROR_MODEL
from forklift_ftc.runtime.rng import fill_pair, pair_workspace

U = np.uint64
NAN = math.nan
DIVERGENCE_LIMIT = {divlim!r}
LANES = {L}
NN = {nn}
NOISE_BLOCK = {nblock}
NX = {nX}
NB = {NB}
ACT = {ACT}
DIV = {DIV}
REC = np.array({rec}, dtype=np.int64)
TH_ROWS = np.array({throws}, dtype=np.int64)


@njit(cache=True, fastmath=FASTMATH, error_model=ERROR_MODEL)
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
{pre}
    k = kn0
    while k < kstop:
        t = k * dt
        kb = k % NOISE_BLOCK
        nzo = kb * (NN * LANES)
        if NN > 0 and (kb == 0 or k == kn0):     # drawn here, a block of steps at a time (it stays in L1)
            for jp in range(NOISE_BLOCK // 2):
                fill_pair(keyc, onc, (k - kb) // 2 + jp, nzb, 2 * jp * NN * LANES, nzbad, nzwords, nzt)
        nbig = 0.0
{theta_step}
        for l in range(LANES):
{theta}
        if nbig > 0.0:
            for l in range(LANES):
                for j in range(TH_ROWS.shape[0] // 4):
                    b = TH_ROWS[4 * j]
                    arg = Bc[(b + 2) * LANES + l] * t + Bc[(b + 3) * LANES + l]
                    if abs(arg) > SIN_LIMIT:
                        Bc[TH_ROWS[4 * j + 1] * LANES + l] = Bc[b * LANES + l] + Bc[(b + 1) * LANES + l] * math.sin(arg)
        if k % log_every == 0:
            for l in range(LANES):
{phase_a_log}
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
{phase_a}
        ndiv = 0.0
        for l in range(LANES):
{phase_b}
        for l in range(LANES):
{phase_c}
        k += 1
        if ndiv > 0.0 or k == nxt:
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


@njit(cache=True, parallel=True)
def run_chunks(kn0, k1, dt, B, keys, on, runs, log_every, recs, rows, status, kend, Xout, zero):
    """Every lane chunk c from step kn0, in parallel over the chunks."""
    for c in prange(B.shape[0]):
        chunk_run(kn0, k1, dt, B[c], keys[c], on[c], runs[c], log_every, recs, rows, status, kend, Xout, zero)
'''


_RNG_SOURCE = (Path(__file__).with_name("rng.py")).read_bytes()
#: what a generated module imports besides its own text: runtime.rng and this module (lane_sin,
#: lane_tanh, select, the fast-math flags), part of the kernel cache key
_DEPENDENCY_SOURCE = _RNG_SOURCE + Path(__file__).read_bytes() + repr((FASTMATH, ERROR_MODEL, SIN_LIMIT)).encode()
#: steps of noise a lane kernel draws at a time (even: whole pairs; NOISE_BLOCK * nn * LANES * 8 B
#: stays in the L1 cache beside the lane buffer)
NOISE_BLOCK = 16


#: shared parameters whose value is an integer of at most this magnitude are compiled in as
#: literals (structure: zeros and ones of the matrices, fault kinds, channels, modes)
LITERAL_MAX = 8


#: literal classes of the parameters (:func:`literal_classes`)
LIT_NEVER, LIT_UNIT, LIT_INT = 0, 1, 2
#: matrix blocks: only their zeros and (minus) ones are structure worth a compiled kernel
_MATRIX_BLOCKS = ("Ap", "Bp", "C", "H", "An", "Bn", "L", "Dt", "Wf", "K0", "K", "N0", "As", "Bs", "Ss", "SsBi",
                  "SsAbk", "Cinv")


def literal_classes(I: np.ndarray) -> np.ndarray:
    """Which shared parameters of layout ``I`` may be compiled in, shape (nP,) int8.

    ``LIT_UNIT`` for the matrix entries (compiled in when 0, 1 or -1: the structure of the
    plant, design and gains), ``LIT_INT`` for the discrete fields (observer and controller modes,
    fault kinds, sensors and noise columns, reference channels: compiled in when a small
    integer), ``LIT_NEVER`` for times, magnitudes and gains, which stay run-time values whatever
    their value, so that a batch with other fault times or magnitudes reuses the same kernel.
    """
    g = _Gen(np.asarray(I), 1)
    out = np.full(g.nP, LIT_NEVER, dtype=np.int8)
    sizes = {f: (g.oP[K.P_FIELDS[k + 1]] if k + 1 < len(K.P_FIELDS) else g.nP) - g.oP[f]
             for k, f in enumerate(K.P_FIELDS)}
    for f in _MATRIX_BLOCKS:
        out[g.oP[f]:g.oP[f] + sizes[f]] = LIT_UNIT
    out[g.oP["op"] + K.OP_JSCALE] = LIT_UNIT      # the calibrated scale: 1 (none) folds its product away
    for j in (K.OP_THMODE, K.OP_FHMODE, K.OP_OBS):
        out[g.oP["op"] + j] = LIT_INT
    for j in (K.CP_ON, K.CP_USESW, K.CP_FTC, K.CP_THKNOWN, K.CP_XHAT):
        out[g.oP["cp"] + j] = LIT_INT
    for r in range(g.nf):
        for c in (S.FT_KIND, S.FT_SENSOR, S.FT_P2):          # kind, sensor, noise column
            out[g.oP["ftab"] + S.FAULT_COLUMNS * r + c] = LIT_INT
    for r in range(g.ns):
        out[g.oP["sig"] + S.SIGNAL_COLUMNS * r + S.SIG_CH] = LIT_INT     # the input a reference step drives
    # the adaptive threshold's filter coefficients and weights (not J0): all zero for a fixed
    # threshold, which then folds the filters away (theory §4.8)
    o = g.oP["thr"]
    sl = S.thr_slices(g.q)
    out[o:o + sl["J0"].start] = LIT_UNIT                    # ed, gd, hx, hu, kx, ku
    out[o + sl["hs"].start:o + sl["ks"].stop] = LIT_UNIT     # hs, ks
    # the parity relations (theory §4.12): which channels have one, and the structure of F0, F1, G
    npr = int(S.par_size(g.p, g.m))
    rs = S.par_row_slices(g.p, g.m)
    for i in range(g.q):
        b = g.oP["par"] + i * npr
        out[b + S.PAR_ON] = LIT_INT
        out[b + rs["F0"].start:b + rs["G"].stop] = LIT_UNIT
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
        or 0/1/-1 for matrix entries; compiled in), else None (read once per kernel call for all lanes).
    """
    Ps = np.asarray(Ps, dtype=float)
    if Ps.ndim != 2 or Ps.shape[0] < 1:
        raise ParameterError(f"Ps must be an (N, nP) array with N >= 1, got shape {Ps.shape}")
    if classes is not None and np.shape(classes) != (Ps.shape[1],):
        raise ParameterError(f"classes must have shape ({Ps.shape[1]},), got {np.shape(classes)}")
    same = np.all(Ps == Ps[0], axis=0)
    out = []
    for j in np.flatnonzero(same):
        v = float(Ps[0, j])
        cls = LIT_INT if classes is None else int(classes[j])
        ok = math.isfinite(v) and v == round(v) and (
            (cls == LIT_INT and abs(v) <= LITERAL_MAX) or (cls == LIT_UNIT and abs(v) <= 1.0))
        out.append((int(j), v + 0.0 if ok else None))        # + 0.0: -0.0 -> 0.0
    return tuple(out)


def generate_source(I: np.ndarray, lanes: int = LANES, shared=()) -> str:
    """The Python source of the lane kernel for the layout ``I`` (int64 offsets), ``lanes`` and the
    batch's shared parameters ``shared`` (:func:`batch_structure`; empty: nothing shared)."""
    g = _Gen(np.asarray(I), lanes, dict(shared))
    h_s, theta_step = g.body(g.theta_step, 2)
    theta_step = theta_step or "        pass"
    h_t, theta = g.body(g.theta_body, 3)
    theta = theta or "            pass"
    h_a, pa_log = g.body(g.phase_a, 4)
    g.logging = False
    _, pa = g.body(g.phase_a, 4)
    g.logging = True
    h_b, pb = g.body(g.phase_b, 3)
    h_c, pc = g.body(g.gains_body, 3)
    pc = pc or "            pass"
    pre = g.hoisted_loads(h_s, h_t, h_a, h_b, h_c)
    throws = []
    for j in range(g.d):
        if not g.theta_shared(j):
            throws += [g.PR + g.oP["th"] + S.THETA_COLUMNS * j, g.WR + g.oW["theta"] + j, 0, 0]
    return _TEMPLATE.format(I=[int(v) for v in I], L=lanes, shared=list(shared), nX=g.nX, NB=g.NB,
                            ACT=g.ACT, DIV=g.DIV, nn=g.nn, nblock=NOISE_BLOCK, rec=g.record_rows(), throws=throws, theta=theta,
                            theta_step=theta_step, pre=pre, phase_a=pa, phase_a_log=pa_log, phase_b=pb, phase_c=pc, divlim=K.DIVERGENCE_LIMIT)


def buffer_rows(I: np.ndarray) -> dict:
    """Row offsets of a lane-chunk buffer: ``{"X": 0, "W": nX, "P": nX + nW, "ACT": .., "DIV": .., "NB": ..}``."""
    g = _Gen(np.asarray(I), 1)
    return {"X": g.XR, "W": g.WR, "P": g.PR, "ACT": g.ACT, "DIV": g.DIV, "NB": g.NB, "nX": g.nX, "nW": g.nW,
            "nP": g.nP}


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

    Returns the module; its ``run_chunks`` is the entry point (see :func:`run_lanes`).
    """
    lanes = int(lanes)
    if lanes < 1:
        raise ParameterError(f"lanes must be >= 1, got {lanes}")
    shared = tuple(shared)
    key = (tuple(int(v) for v in I), lanes, shared)
    with _LOCK:
        mod = _LOADED.get(key)
        if mod is not None:
            return mod
        src = generate_source(np.asarray(I), lanes, shared)
        # the cache key: the generated source and the sources it imports (runtime.rng, and the
        # lane helpers of this module: numba's cache does not follow those dependencies), so no
        # hand-kept version number
        digest = hashlib.sha256(src.encode() + _DEPENDENCY_SOURCE).hexdigest()[:20]
        name = f"_ftc_lanes_{digest}"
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
    mod.run_chunks(int(kn0), k1, float(dt), B, keys, on, runs, int(log_every), recs, rows, status, kend, Xout, 0.0)
