"""The step's elementary functions, the same bits in every target (theory §6.1).

``math.sin`` and ``math.tanh`` are C-library calls that do not vectorise.  :func:`lane_sin` and
:func:`lane_tanh` are branch-free versions (within 2 and 3 ulp of the C library, checked in the
tests) built from IEEE additions, multiplications, one division and bit casts only, so that the
numba scalar kernel, the lane kernels and the printed C (:func:`c_source`) compute them to the
same bits.  The step's sine (theta) is :func:`ftc_sin`: :func:`lane_sin` up to ``SIN_LIMIT`` and
the C library's ``sin`` (exact range reduction) beyond; its tanh (the adaptive gains' boundary
layer) is :func:`lane_tanh`.  :func:`lane_log` is the noise generator's logarithm
(:mod:`.rng`).

``FASTMATH`` is the one set of numba fast-math flags of every kernel of the step: only ``nsz``
(the sign of a zero).  No reassociation and no contraction into fused multiply-adds: every sum is
computed in the definition's order with IEEE rounding, as the C print computes it (ISO C,
``-ffp-contract=off``).  No nnan/ninf: NaN marks dropouts and divergence.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: the numba fast-math flags of every kernel of the step (see the module docstring)
FASTMATH = {"nsz"}

#: |argument| of a theta sine above which the lane falls back to math.sin (exact range reduction)
SIN_LIMIT = 1.0e6
#: numba options of the step's elementary functions: the kernels' IEEE arithmetic (no
#: reassociation, which would also undo the argument reductions; no contraction, so that the C
#: spelling below computes the same bits)
MATH_FASTMATH = FASTMATH
#: the numpy error model (no exception checks in vectorised lane loops)
ERROR_MODEL = "numpy"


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
    if not isinstance(c, types.Boolean) or not isinstance(a, (types.Float, types.Boolean)) or a != b:
        return None

    def codegen(context, builder, signature, args):
        return builder.select(args[0], args[1], args[2])

    return a(c, a, b), codegen


if numba.config.DISABLE_JIT:     # NUMBA_DISABLE_JIT=1: the same bit casts and select in Python
    def _bits_to_f64(b):         # noqa: F811
        return float(np.array(int(b) & 0xFFFFFFFFFFFFFFFF, dtype=np.uint64).view(np.float64))

    def _f64_to_bits(x):         # noqa: F811
        return int(np.array(float(x), dtype=np.float64).view(np.int64))

    def select(c, a, b):         # noqa: F811
        return a if c else b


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
    parts, integer coefficients), s = 2^k: for k <= 2, ``tanh |x| = (e^y - 1)/(e^y + 1) =
    ((s - 1) E + (s + 1) O) / ((s + 1) E + (s - 1) O)`` (no cancellation near 0: k = 0 gives
    O/E); beyond, ``1 - 2 B / (s A + B)`` with A = E + O, B = E - O (the subtracted term is at
    most 0.3, so its rounding costs less than an ulp of the result).  One division; measured within
    3 ulp of the C library for k <= 2 and 2 ulp beyond, without fused multiply-adds.  |x| is
    clipped at 20 (tanh(20) = 1 in double).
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
    small = kf <= 2.0
    B = E - O
    q = (select(small, (s - 1.0) * E + (s + 1.0) * O, 2.0 * B)
         / select(small, (s + 1.0) * E + (s - 1.0) * O, s * (E + O) + B))
    t = select(small, q, 1.0 - q)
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


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL)
def ftc_sin(x):
    """The step's sine: :func:`lane_sin` for ``|x| <= SIN_LIMIT``, the C library's ``sin`` beyond
    (a lane kernel computes the same: :func:`lane_sin` in the lane loop, a fix-up loop with
    ``math.sin`` for the lanes beyond)."""
    if abs(x) > SIN_LIMIT:
        return math.sin(x)
    return lane_sin(x)


def _c(v: float) -> str:
    """A double as C source that parses to the same double."""
    r = repr(float(v))
    return r if ("e" in r or "." in r or "n" in r) else r + ".0"


def c_source() -> str:
    """:func:`lane_tanh` and :func:`ftc_sin` spelled in C99 (``static inline double
    ftc_tanh(double)``, ``static inline double ftc_sin(double)``; needs ``<math.h>``, ``<stdint.h>``, ``<string.h>``): the
    same operations in the same order with the same constants, so that a build with IEEE double
    and no contraction computes the numba functions' bits."""
    neg = {k: _c(-v) for k, v in (("F3", _F3), ("F7", _F7), ("F11", _F11), ("F15", _F15))}
    s_poly = (f"{neg['F3']} + z * ({_c(_F5)} + z * ({neg['F7']} + z * ({_c(_F9)} + z * ({neg['F11']} + z * "
              f"({_c(_F13)} + z * ({neg['F15']} + z * {_c(_F17)}))))))")
    negc = {k: _c(-v) for k, v in (("F6", _F6), ("F10", _F10), ("F14", _F14))}
    c_poly = (f"{_c(_F4)} + z * ({negc['F6']} + z * ({_c(_F8)} + z * ({negc['F10']} + z * ({_c(_F12)} + z * "
              f"({negc['F14']} + z * ({_c(_F16)} - z * {_c(_F18)}))))))")
    return "\n".join([
        "/* the step's elementary functions (forklift_ftc.runtime.elementary): branch-free, IEEE",
        "   additions and multiplications in a fixed order, so every target computes the same bits */",
        "static inline double ftc_from_bits(int64_t b) { double x; memcpy(&x, &b, sizeof x); return x; }",
        "static inline int64_t ftc_to_bits(double x) { int64_t b; memcpy(&b, &x, sizeof b); return b; }",
        "",
        "/* tanh(x) within 3 ulp: 2|x| = k ln2 + r, exp(r) by its [6/6] Pade approximant P(r)/P(-r) */",
        "static inline double ftc_tanh(double x) {",
        "    double a = fabs(x);",
        f"    double y = 2.0 * (a > 20.0 ? 20.0 : a);",
        f"    double big = y * {_c(_INV_LN2)} + {_c(_ROUND)};",
        f"    double kf = big - {_c(_ROUND)};",
        f"    double r = (y - kf * {_c(_LN2_HI)}) - kf * {_c(_LN2_LO)};",
        "    double z = r * r;",
        "    double E = ((z + 840.0) * z + 75600.0) * z + 665280.0;",
        "    double O = r * ((42.0 * z + 10080.0) * z + 332640.0);",
        f"    double s = ftc_from_bits((int64_t)(((uint64_t)(ftc_to_bits(big) - {_ROUND_BITS}LL + 1023)) << 52));",
        "    int small = kf <= 2.0;",
        "    double B = E - O;",
        "    double q = (small ? (s - 1.0) * E + (s + 1.0) * O : 2.0 * B)",
        "               / (small ? (s + 1.0) * E + (s - 1.0) * O : s * (E + O) + B);",
        "    double t = small ? q : 1.0 - q;",
        "    return x < 0.0 ? -t : t;",
        "}",
        "",
        f"/* sin(x): within 2 ulp up to {_c(SIN_LIMIT)} (x = k pi/2 + r, Taylor to r^17), the C library beyond */",
        "static inline double ftc_sin(double x) {",
        f"    if (fabs(x) > {_c(SIN_LIMIT)}) return sin(x);",
        f"    double big = x * {_c(_TWO_OVER_PI)} + {_c(_ROUND)};",
        f"    double kf = big - {_c(_ROUND)};",
        f"    double r = ((x - kf * {_c(_PIO2_1)}) - kf * {_c(_PIO2_2)}) - kf * {_c(_PIO2_3)};",
        "    double z = r * r;",
        f"    double s = r + r * z * ({s_poly});",
        f"    double c = 1.0 - 0.5 * z + z * z * ({c_poly});",
        f"    int64_t qd = (ftc_to_bits(big) - {_ROUND_BITS}LL) & 3;",
        "    double sv = (qd & 1) ? c : s;",
        "    return qd >= 2 ? -sv : sv;",
        "}",
    ])
