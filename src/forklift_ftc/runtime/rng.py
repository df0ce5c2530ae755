"""Counter-based Gaussian noise: sample k of a stream is a pure function of (key, k).

A :class:`~forklift_ftc.faults.Noise` fault with seed s has the stream key ``stream_key(s)``
(SplitMix64 of the seed), and its sample at simulation step k is

    z = SplitMix64 output number k + 1 of the sequence started at the key
        (state = key + (k + 1) * 0x9E3779B97F4A7C15, then the SplitMix64 finaliser),
    u1, u2 = (high / low 32 bits of z + 1/2) / 2^32   (both in (0, 1)),
    n = sqrt(-2 ln u1) sin(2 pi u2)                    (Box-Muller).

Nothing is carried from one sample to the next, so a stream is the same whatever the chunking
of the steps, the engine (scalar or lane kernel), the number of threads or the order in which
runs are computed.  ``ln`` and ``sin`` are the project's own branch-free polynomials
(:func:`~forklift_ftc.runtime.batch_kernel.lane_log`, ``lane_sin``): the stream does not depend on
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

from .batch_kernel import ERROR_MODEL, MATH_FASTMATH, lane_log, lane_sin

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S32 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(32)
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
def normal_at(key, k):
    """Standard-normal sample number ``k`` (int, >= 0) of the stream ``key`` (uint64)."""
    z = key + (np.uint64(k) + np.uint64(1)) * _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    z = z ^ (z >> _S31)
    # via int64 (exact below 2^32): the unsigned conversion does not vectorise
    u1 = (float(np.int64(z >> _S32)) + 0.5) * _INV_2_32
    u2 = (float(np.int64(z & _LOW32)) + 0.5) * _INV_2_32
    return math.sqrt(-2.0 * lane_log(u1)) * lane_sin(_TWO_PI * u2)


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
        if W >= 4:
            for k in range(n):               # the streams innermost: contiguous, vectorised
                for w in range(W):
                    dst[g, k, w] = on[w] * normal_at(kg[w], k0 + k)
        else:
            for w in range(W):               # few streams: the steps innermost
                key = kg[w]
                o = on[w]
                for k in range(n):
                    dst[g, k, w] = o * normal_at(key, k0 + k)


def _fill_streams_numpy(keys, idx, k0, dst):
    """:func:`fill_streams` in NumPy, for ``NUMBA_DISABLE_JIT=1`` (the bit-level intrinsics of the
    compiled ``lane_log`` do not run as Python): the same stream to rounding (``np.log``, ``np.sin``
    in place of the project's polynomials, within 2 ulp)."""
    G, n, W = dst.shape
    steps = np.arange(k0 + 1, k0 + n + 1, dtype=np.uint64)
    for g in range(G):
        for w in range(W):
            s = idx[g, w]
            if s < 0:
                dst[g, :, w] = 0.0
                continue
            z = np.uint64(keys[s]) + steps * _GOLDEN          # uint64 arrays wrap modulo 2^64
            z = (z ^ (z >> _S30)) * _M1
            z = (z ^ (z >> _S27)) * _M2
            z = z ^ (z >> _S31)
            u1 = ((z >> _S32).astype(np.int64) + 0.5) * _INV_2_32
            u2 = ((z & _LOW32).astype(np.int64) + 0.5) * _INV_2_32
            dst[g, :, w] = np.sqrt(-2.0 * np.log(u1)) * np.sin(_TWO_PI * u2)


if numba.config.DISABLE_JIT:
    fill_streams = _fill_streams_numpy       # noqa: F811 (the plain-Python mode of the kernels)


@njit(cache=True, fastmath=MATH_FASTMATH, error_model=ERROR_MODEL)
def _fill_one(key, k0, out):
    """``out[k] = normal_at(key, k0 + k)``: one stream, serial (no thread-pool start per call)."""
    for k in range(out.shape[0]):
        out[k] = normal_at(key, k0 + k)


def samples(seed: int, k0: int, n: int) -> np.ndarray:
    """Samples ``k0 .. k0 + n - 1`` of the stream of ``seed``, shape (n,)."""
    n = max(int(n), 0)
    out = np.empty(n)
    if n == 0:
        return out
    if numba.config.DISABLE_JIT:
        tmp = out.reshape(1, n, 1)
        _fill_streams_numpy(np.array([stream_key(seed)], dtype=np.uint64), np.zeros((1, 1), dtype=np.int64), int(k0), tmp)
        return out
    _fill_one(np.uint64(stream_key(seed)), int(k0), out)
    return out
