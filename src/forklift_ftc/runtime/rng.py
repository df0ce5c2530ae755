"""Counter-based Gaussian noise: sample k of a stream is a pure function of (key, k).

A :class:`~forklift_ftc.faults.Noise` fault with seed s has the stream key ``stream_key(s)``
(SplitMix64 of the seed).  Write ``h(c)`` for the SplitMix64 finaliser of ``key + c * 0x9E3779B97F4A7C15``
(modulo 2^64; output number c of the SplitMix64 sequence started at the key).  Steps come in
pairs: ``z = h(k // 2 + 1)`` serves step k with its low 32 bits for even k, its high 32 bits for
odd k.  That 32-bit half ``b`` becomes a standard-normal sample by the ziggurat method of
Marsaglia and Tsang (J. Stat. Softw. 5(8), 2000) in Doornik's symmetric form (ZIGNOR, 2005) with
``ZIG_LAYERS`` = 1024 layers:

    i = b mod 1024 (its low 10 bits);  u = (2 (b >> 10) + 1) 2^-22 - 1  (in (-1, 1), never 0);
    if |u| < X[i+1] / X[i]:  n = u X[i]                         (99.63 % of the samples)
    else the exact rejection steps (the base strip's tail, the wedges), whose uniforms come from
    h(2^62 + 256 k + c), c = 0, 1, ... in order of use (:func:`normal_at`).

``X`` are the layers' right edges (``X[1] = ZIG_R``, each layer of area ``ZIG_V``), computed at
import in 50-digit decimal arithmetic from the two constants, so they are the same bits on every
machine.  Nothing is carried from one pair of samples to the next, so a stream is the same
whatever the chunking of the steps, the engine (scalar, or the lane kernels, which draw the samples
inside their step loop with :func:`fill_pair`), the number of threads or the order in which runs
are computed.  The only elementary function (in the rare wedge and tail steps) is the project's own
``ln`` polynomial (:func:`~forklift_ftc.runtime.elementary.lane_log`): the stream does not depend
on the C library either.  Values in a layer are quantised to ``X[i] 2^-21``; the exponential tail's
32-bit uniforms bound |n| by R + 33 ln 2 / R < 9.7.

Up to version 15 of the lane kernels the samples were Box-Muller pairs from the same counter: the
ziggurat's common case (a table lookup and a multiplication) is half the work per sample of a
logarithm, a square root and a sine (``make bench``).

SplitMix64 (Steele, Lea and Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014)
passes BigCrush; used on a counter it is a counter-based generator in the sense of Salmon et al.
(SC 2011).  The streams of two seeds overlap only if their keys lie within the number of steps of
each other on the 2^64 cycle.
"""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numba
import numpy as np
from numba import njit, prange

from .elementary import ERROR_MODEL, MATH_FASTMATH, _bits_to_f64, lane_log

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S1, _S10, _S12, _S30, _S27, _S31, _S32 = (np.uint64(v) for v in (1, 10, 12, 30, 27, 31, 32))
_LOW32 = np.uint64(0xFFFFFFFF)
_ONE_BITS = np.int64(0x3FF0000000000000)
_ONE_HALF_BITS = np.uint64(0x3FF0000020000000)    # 1 + 2^-23: the centre of a 22-bit cell
_INV_2_32 = 2.0 ** -32
_MASK64 = (1 << 64) - 1

#: ziggurat layers (a power of two: the layer index is the low bits of the hash)
ZIG_LAYERS = 1024
#: right edge of the first layer above the base strip, and the area of every layer (the
#: unnormalised density exp(-x^2/2)): the root of the closure condition of a 1024-layer ziggurat
#: (the recursion below ends at x = 0), solved with scipy's ``brentq`` and ``erfc`` in float64;
#: ``tests/core/test_rng.py`` checks the closure and V = R f(R) + int_R^inf f
ZIG_R = "4.038849846109504"
ZIG_V = "0.0012263246463530893"
_SLOW_BASE = np.uint64(1 << 62)
_IMASK = np.uint64(ZIG_LAYERS - 1)


def _ziggurat_tables():
    """(X (N+1,), X[i+1]/X[i] (N,), exp(-X^2/2) (N+1,)) in float64, from 50-digit arithmetic."""
    N = ZIG_LAYERS
    with localcontext() as ctx:
        ctx.prec = 50
        R, V = Decimal(ZIG_R), Decimal(ZIG_V)

        def f(x):
            return (-(x * x) / 2).exp()

        X = [V / f(R), R] + [Decimal(0)] * (N - 1)
        for i in range(2, N):
            X[i] = (-2 * (V / X[i - 1] + f(X[i - 1])).ln()).sqrt()
        ratio = [float(X[i + 1] / X[i]) for i in range(N)]
        dens = [float(f(x)) for x in X]
    return np.array([float(x) for x in X]), np.array(ratio), np.array(dens)


ZIG_X, ZIG_RATIO, ZIG_F = _ziggurat_tables()
_ZR = float(Decimal(ZIG_R))
_ln = lane_log                 # the wedge and tail steps' logarithm (C-library independent)


def stream_key(seed: int) -> int:
    """The 64-bit key of the noise stream with integer ``seed`` >= 0 (SplitMix64 of the seed)."""
    z = (int(seed) + 0x9E3779B97F4A7C15) & _MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


@njit(cache=True, error_model=ERROR_MODEL, inline="always")
def _h(key, c):
    """The SplitMix64 finaliser of ``key + c * golden`` (uint64)."""
    z = key + c * _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, error_model=ERROR_MODEL, inline="always")
def _u52(z):
    """[0, 1) from bits 12..63 of ``z`` (a bit cast: vectorises where int64 -> float64 does not)."""
    return _bits_to_f64(np.int64(z >> _S12) | _ONE_BITS) - 1.0


@njit(cache=True, error_model=ERROR_MODEL, inline="always")
def _u22(h):
    """(-1, 1) from bits 10..31 of the 32-bit ``h``: odd multiples of 2^-22 (symmetric, never 0)."""
    return 2.0 * _bits_to_f64(np.int64(((h >> _S10) << _S30) | _ONE_HALF_BITS)) - 3.0


@njit(cache=True, inline="always")
def pair_workspace(n):
    """``(bad, words, zt)``, the workspace of :func:`fill_pair` for ``n`` streams: ``bad`` uint8 zeros
    of ``2n`` rounded up to a multiple of 8, ``words`` its uint64 view (the rejections are looked
    for 8 at a time), ``zt`` (n,) uint64 for the hashes."""
    bad = np.zeros(max(8, ((2 * n + 7) // 8) * 8), dtype=np.uint8)
    return bad, bad.view(np.uint64), np.zeros(max(n, 1), dtype=np.uint64)


@njit(cache=True, error_model=ERROR_MODEL, inline="always")
def fill_pair(keys, on, j, out, off, bad, words, zt):
    """Samples ``2j`` and ``2j + 1`` of every stream: ``out[off + w] = on[w] * normal_at(keys[w], 2j)``,
    ``out[off + n + w] = on[w] * normal_at(keys[w], 2j + 1)`` for w < n (``keys``, ``on`` (n,),
    ``out`` (>= off + 2n,); ``bad, words, zt`` from :func:`pair_workspace`).

    One hash per pair; the common case in vectorised loops (the hashes, then each half) that mark
    their rejections in ``bad``; then the rejected samples (0.37 %) by :func:`normal_at`, found
    8 flags (one word) at a time.  Allocates nothing."""
    n = keys.shape[0]
    cnt = np.uint64(j) + _S1
    for w in range(n):
        zt[w] = _h(keys[w], cnt)
    for w in range(n):
        h = zt[w] & _LOW32
        i = np.int64(h & _IMASK)
        u = _u22(h)
        out[off + w] = on[w] * (u * ZIG_X[i])
        bad[w] = np.uint8(not (abs(u) < ZIG_RATIO[i]))
    for w in range(n):
        h = zt[w] >> _S32
        i = np.int64(h & _IMASK)
        u = _u22(h)
        out[off + n + w] = on[w] * (u * ZIG_X[i])
        bad[n + w] = np.uint8(not (abs(u) < ZIG_RATIO[i]))
    for q in range((2 * n + 7) // 8):
        if words[q] != 0:
            for w in range(8 * q, min(8 * q + 8, 2 * n)):
                if bad[w] != 0:
                    odd = w >= n
                    ws = w - n if odd else w
                    out[off + w] = on[ws] * normal_at(keys[ws], 2 * j + (1 if odd else 0))


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL)
def normal_at(key, k):
    """Standard-normal sample number ``k`` (int, >= 0) of the stream ``key`` (uint64): the whole
    ziggurat algorithm, the common case first, then the tail and wedge steps (:func:`fill_pair`
    does the common case for many streams at once and calls this where it rejects)."""
    kk = np.uint64(k)
    z = _h(key, (kk >> _S1) + _S1)
    h = (z >> _S32) if (kk & _S1) == _S1 else (z & _LOW32)
    c = _SLOW_BASE + (kk << np.uint64(8))
    while True:
        i = np.int64(h & _IMASK)
        u = _u22(h)
        if abs(u) < ZIG_RATIO[i]:
            return u * ZIG_X[i]
        if i == 0:                       # the base strip beyond R: Marsaglia's exponential tail
            while True:
                z2 = _h(key, c)
                c += _S1
                e1 = -_ln((float(np.int64(z2 >> _S32)) + 0.5) * _INV_2_32) / _ZR
                e2 = -_ln((float(np.int64(z2 & _LOW32)) + 0.5) * _INV_2_32)
                if 2.0 * e2 >= e1 * e1:
                    return -(_ZR + e1) if u < 0.0 else _ZR + e1
        x = u * ZIG_X[i]                 # a wedge: a height uniform between the layer's bounds
        yv = ZIG_F[i] + _u52(_h(key, c)) * (ZIG_F[i + 1] - ZIG_F[i])
        c += _S1
        if _ln(yv) < -0.5 * x * x:
            return x
        h = _h(key, c) & _LOW32          # a new try
        c += _S1


@njit(cache=True, parallel=True)
def fill_streams(keys, idx, k0, dst):
    """``dst[g, k, w] = normal_at(keys[idx[g, w]], k0 + k)`` (0 where ``idx`` is -1), parallel over g.

    ``keys`` (S,) uint64, ``idx`` (G, W) int64, ``dst`` (G, n, W): a chunk of n steps from step
    ``k0`` of every stream, in the kernels' step-major noise layout.
    """
    G, n, W = dst.shape
    for g in prange(G):
        kg = np.zeros(W, dtype=np.uint64)
        on = np.zeros(W)
        pair = np.empty(2 * W)
        bad, words, zt = pair_workspace(W)
        for w in range(W):
            if idx[g, w] >= 0:
                kg[w] = keys[idx[g, w]]
                on[w] = 1.0
        for k in range(n):
            ks = k0 + k
            if k == 0 or (ks & 1) == 0:
                fill_pair(kg, on, ks >> 1, pair, 0, bad, words, zt)
            o = (ks & 1) * W
            for w in range(W):
                dst[g, k, w] = pair[o + w]


def _h_numpy(key, c):
    """:func:`_h` on uint64 arrays (which wrap modulo 2^64)."""
    with np.errstate(over="ignore"):
        z = np.uint64(key) + np.asarray(c, dtype=np.uint64) * _GOLDEN
        z = (z ^ (z >> _S30)) * _M1
        z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def _u52_numpy(z):
    return ((np.asarray(z, dtype=np.uint64) >> _S12) | np.uint64(_ONE_BITS)).view(np.float64) - 1.0


def _u22_numpy(h):
    h = np.asarray(h, dtype=np.uint64)
    return 2.0 * (((h >> _S10) << _S30) | np.uint64(_ONE_HALF_BITS)).view(np.float64) - 3.0


def _fill_streams_numpy(keys, idx, k0, dst):
    """:func:`fill_streams` in NumPy, for ``NUMBA_DISABLE_JIT=1`` (the bit casts of the compiled
    path do not run as Python): the same stream, the common case to the bit, the rejected samples
    by :func:`normal_at` (run as Python there on the NumPy stand-ins of its bit casts, with
    ``math.log`` in place of the project's polynomial: the same to rounding, within 2 ulp)."""
    G, n, W = dst.shape
    steps = np.arange(k0, k0 + n, dtype=np.uint64)
    for g in range(G):
        for w in range(W):
            s = idx[g, w]
            if s < 0:
                dst[g, :, w] = 0.0
                continue
            z = _h_numpy(keys[s], (steps >> _S1) + _S1)
            h = np.where((steps & _S1) == _S1, z >> _S32, z & _LOW32)
            i = (h & _IMASK).astype(np.int64)
            u = _u22_numpy(h)
            col = u * ZIG_X[i]
            for q in np.flatnonzero(~(np.abs(u) < ZIG_RATIO[i])):
                col[q] = normal_at(np.uint64(keys[s]), int(k0) + int(q))
            dst[g, :, w] = col


if numba.config.DISABLE_JIT:
    # the plain-Python mode of the kernels: NumPy stand-ins for what only runs compiled
    fill_streams = _fill_streams_numpy       # noqa: F811
    _h, _u22, _u52, _ln = _h_numpy, _u22_numpy, _u52_numpy, math.log     # noqa: F811


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL)
def _fill_at(key, steps, out):
    """``out[i] = normal_at(key, steps[i])``: one stream, serial (no thread-pool start per call)."""
    for i in range(steps.shape[0]):
        out[i] = normal_at(key, steps[i])


def samples_at(seed: int, steps) -> np.ndarray:
    """The samples of the stream of ``seed`` at the simulation steps ``steps`` (int >= 0), same shape."""
    st = np.ascontiguousarray(steps, dtype=np.int64).ravel()
    if st.size and st.min() < 0:
        raise ValueError("steps must be >= 0")
    out = np.empty(st.size)
    if st.size == 0:
        return out.reshape(np.shape(steps))
    if numba.config.DISABLE_JIT:
        for i, k in enumerate(st):
            tmp = np.empty((1, 1, 1))
            _fill_streams_numpy(np.array([stream_key(seed)], dtype=np.uint64), np.zeros((1, 1), dtype=np.int64),
                                int(k), tmp)
            out[i] = tmp[0, 0, 0]
    else:
        _fill_at(np.uint64(stream_key(seed)), st, out)
    return out.reshape(np.shape(steps))


def samples(seed: int, k0: int, n: int) -> np.ndarray:
    """Samples ``k0 .. k0 + n - 1`` of the stream of ``seed``, shape (n,)."""
    n = max(int(n), 0)
    if numba.config.DISABLE_JIT or n > 4096:
        out = np.empty((1, n, 1))
        fill_streams(np.array([stream_key(seed)], dtype=np.uint64), np.zeros((1, 1), dtype=np.int64), int(k0), out)
        return out[0, :, 0]
    return samples_at(seed, np.arange(int(k0), int(k0) + n))
