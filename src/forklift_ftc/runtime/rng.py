"""Counter-based Gaussian noise: sample k of a stream is a pure function of (key, k).

A :class:`~forklift_ftc.faults.Noise` fault with seed s has the stream key ``stream_key(s)``
(SplitMix64 of the seed), and its sample at simulation step k is

    j = k // 2 (samples come in Box-Muller pairs),
    z = SplitMix64 output number j + 1 of the sequence started at the key
        (state = key + (j + 1) * 0x9E3779B97F4A7C15, then the SplitMix64 finaliser),
    u1, u2 = (high / low 32 bits of z + 1/2) / 2^32   (both in (0, 1)),
    n = sqrt(-2 ln u1) sin(2 pi u2) for even k, sqrt(-2 ln u1) cos(2 pi u2) for odd k.

Nothing is carried from one sample to the next, so a stream is the same whatever the chunking
of the steps, the engine (scalar or lane kernel), the number of threads or the order in which
runs are computed.  ``ln`` and ``sin`` are the project's own branch-free polynomials
(:func:`~forklift_ftc.runtime.batch_kernel.lane_log`, ``lane_sincos``): the stream does not depend on
the C library either.  The 32-bit uniforms bound |n| by sqrt(2 ln 2^33) = 6.8 (a Gaussian sample
beyond that has probability 1e-11).

SplitMix64 (Steele, Lea and Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014)
passes BigCrush; used on a counter it is a counter-based generator in the sense of Salmon et al.
(SC 2011).  The streams of two seeds overlap only if their keys lie within the number of steps of
each other on the 2^64 cycle.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from .batch_kernel import ERROR_MODEL, MATH_FASTMATH, lane_log, lane_sincos

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S1, _S30, _S27, _S31, _S32 = np.uint64(1), np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(32)
_LOW32 = np.uint64(0xFFFFFFFF)
_TWO_PI = 2.0 * math.pi
_INV_2_32 = 2.0 ** -32
_MASK64 = (1 << 64) - 1


def stream_key(seed: int) -> int:
    """The 64-bit key of the noise stream with integer ``seed`` >= 0 (SplitMix64 of the seed)."""
    z = (int(seed) + 0x9E3779B97F4A7C15) & _MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL, inline="always")
def normal_pair(key, j):
    """Standard-normal samples ``2j`` and ``2j + 1`` of the stream ``key`` (uint64): one Box-Muller pair."""
    z = key + (np.uint64(j) + np.uint64(1)) * _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    z = z ^ (z >> _S31)
    # via int64 (exact below 2^32): the unsigned conversion does not vectorise
    u1 = (float(np.int64(z >> _S32)) + 0.5) * _INV_2_32
    u2 = (float(np.int64(z & _LOW32)) + 0.5) * _INV_2_32
    r = math.sqrt(-2.0 * lane_log(u1))
    sn, cs = lane_sincos(_TWO_PI * u2)
    return r * sn, r * cs


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL, inline="always")
def normal_at(key, k):
    """Standard-normal sample number ``k`` (int, >= 0) of the stream ``key`` (uint64)."""
    a, b = normal_pair(key, k >> 1)
    return b if (k & 1) == 1 else a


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
        for w in range(W):
            if idx[g, w] >= 0:
                kg[w] = keys[idx[g, w]]
                on[w] = 1.0
        k = 0
        if (k0 & 1) == 1 and n > 0:          # an odd first step: the second sample of its pair
            for w in range(W):
                dst[g, 0, w] = on[w] * normal_at(kg[w], k0)
            k = 1
        while k + 1 < n:                     # whole pairs, the streams innermost (vectorised)
            j = (k0 + k) >> 1
            for w in range(W):
                a, b = normal_pair(kg[w], j)
                dst[g, k, w] = on[w] * a
                dst[g, k + 1, w] = on[w] * b
            k += 2
        if k < n:
            for w in range(W):
                dst[g, k, w] = on[w] * normal_at(kg[w], k0 + k)


def _fill_streams_numpy(keys, idx, k0, dst):
    """:func:`fill_streams` in NumPy, for ``NUMBA_DISABLE_JIT=1`` (the bit-level intrinsics of the
    compiled ``lane_log`` do not run as Python): the same stream to rounding (``np.log``, ``np.sin``
    in place of the project's polynomials, within 2 ulp)."""
    G, n, W = dst.shape
    steps = np.arange(k0, k0 + n, dtype=np.uint64)
    pairs, odd = steps >> _S1, (steps & _S1) == _S1
    for g in range(G):
        for w in range(W):
            s = idx[g, w]
            if s < 0:
                dst[g, :, w] = 0.0
                continue
            z = np.uint64(keys[s]) + (pairs + np.uint64(1)) * _GOLDEN     # uint64 arrays wrap modulo 2^64
            z = (z ^ (z >> _S30)) * _M1
            z = (z ^ (z >> _S27)) * _M2
            z = z ^ (z >> _S31)
            u1 = ((z >> _S32).astype(np.int64) + 0.5) * _INV_2_32
            u2 = ((z & _LOW32).astype(np.int64) + 0.5) * _INV_2_32
            r = np.sqrt(-2.0 * np.log(u1))
            dst[g, :, w] = np.where(odd, r * np.cos(_TWO_PI * u2), r * np.sin(_TWO_PI * u2))


if numba.config.DISABLE_JIT:
    fill_streams = _fill_streams_numpy       # noqa: F811 (the plain-Python mode of the kernels)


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
