"""The counter-based noise streams (runtime.rng): a pure function of (seed, step), Gaussian."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import forklift_ftc as ff
from forklift_ftc.faults import Noise
from forklift_ftc.runtime import rng
from forklift_ftc.runtime.elementary import lane_log
from tests.helpers import paper_case


def test_streams_do_not_depend_on_chunking_or_layout():
    whole = rng.samples(7, 0, 5000)
    parts = np.concatenate([rng.samples(7, 0, 1233), rng.samples(7, 1233, 3001), rng.samples(7, 4234, 766)])
    np.testing.assert_array_equal(whole, parts)
    keys = np.array([rng.stream_key(s) for s in (3, 7, 11, 13, 17)], dtype=np.uint64)
    wide = np.empty((2, 5000, 5))                  # the lane layout: several streams per group
    rng.fill_streams(keys, np.array([[4, 1, 0, 2, 3], [-1, 1, -1, -1, -1]]), 0, wide)
    np.testing.assert_array_equal(wide[0, :, 1], whole)
    np.testing.assert_array_equal(wide[1, :, 1], whole)
    assert not wide[1, :, 0].any()
    np.testing.assert_array_equal(Noise("gamma", sd=1.0, seed=7).samples(100, k0=4000), whole[4000:4100])


def test_samples_are_standard_normal_and_white():
    z = rng.samples(20241215, 0, 400_000)
    assert abs(z.mean()) < 5 / np.sqrt(z.size)
    assert z.var() == pytest.approx(1.0, abs=5 * np.sqrt(2 / z.size))
    assert stats.kstest(z, "norm").pvalue > 1e-4
    for lag in (1, 2, 10, 1000):
        assert abs(np.corrcoef(z[:-lag], z[lag:])[0, 1]) < 5 / np.sqrt(z.size)
    other = rng.samples(20241216, 0, z.size)
    assert abs(np.corrcoef(z, other)[0, 1]) < 5 / np.sqrt(z.size)
    assert np.abs(z).max() < 9.7                      # the tail's 32-bit uniforms bound |z| by 9.7


def test_ziggurat_tables_close_and_the_tail_has_its_mass():
    """The layers of the ziggurat (R, V solved for 1024 layers): each of area V, the recursion
    from X[1] = R ends at the top (x = 0), and the sample's mass beyond R and in the far tail is
    the normal's (the wedge and tail steps are exact, not only the common case)."""
    from scipy.special import erfc

    R, V = float(rng.ZIG_R), float(rng.ZIG_V)
    X, F = rng.ZIG_X, rng.ZIG_F
    assert V == pytest.approx(R * np.exp(-R * R / 2) + np.sqrt(np.pi / 2) * erfc(R / np.sqrt(2)), rel=1e-12)
    top = rng.ZIG_LAYERS - 1
    assert X[top] * (1.0 - F[top]) == pytest.approx(V, rel=1e-9)       # the last layer closes
    assert np.all(np.diff(X) < 0) and X[-1] == 0.0 and X[0] * F[1] == pytest.approx(V, rel=1e-14)
    z = rng.samples(5, 0, 4_000_000)
    for t in (1.0, 3.0, R, 4.5):
        expect = erfc(t / np.sqrt(2)) * z.size
        assert abs(np.sum(np.abs(z) > t) - expect) < 5 * np.sqrt(expect) + 1, t


def test_the_numpy_fallback_draws_the_same_stream():
    """``NUMBA_DISABLE_JIT`` runs the NumPy version: the same samples (the common case to the bit;
    the wedge and tail steps, about 0.4 % of them, to rounding)."""
    keys = np.array([rng.stream_key(s) for s in (1, 2, 3)], dtype=np.uint64)
    idx = np.array([[0, 2, -1], [1, 0, 2]])
    a, b = np.empty((2, 60_001, 3)), np.empty((2, 60_001, 3))
    rng.fill_streams(keys, idx, 12_345, a)
    rng._fill_streams_numpy(keys, idx, 12_345, b)
    assert np.abs(a - b).max() <= 1e-12 and np.mean(a == b) > 0.99
    assert not a[0, :, 2].any()


def test_lane_log_matches_the_c_library():
    x = np.concatenate([np.geomspace(1e-300, 1e300, 20001), np.linspace(0.5, 2.0, 20001)])
    ref = np.log(x)
    got = np.array([lane_log(v) for v in x])
    ulp = np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))
    assert ulp[ref != 0].max() <= 2.0


def test_engines_and_batches_see_the_same_noise():
    """A noisy run: simulate (scalar), a batch on the scalar engine in small chunks, and the lane
    engine give the same trajectories (the noise is a function of seed and step only)."""
    noise = tuple(Noise(s, sd=0.002, seed=40 + i) for i, s in enumerate(("gamma", "p", "delta")))
    scn = paper_case("S3", horizon=2.0, faults=paper_case("S3").faults + noise)
    a = ff.simulate(scn, log_every=10)
    from forklift_ftc.sim import batch as B

    old = B.NOISE_CHUNK_ENTRIES
    try:
        B.NOISE_CHUNK_ENTRIES = 3 * 3 * 137          # chunks of 137 steps
        b = ff.simulate_batch([scn, scn.replace(name="copy")], log_every=10, engine="scalar")
    finally:
        B.NOISE_CHUNK_ENTRIES = old
    c = ff.simulate_batch([scn], log_every=10, engine="simd")
    for r in (b[0], b[1]):
        np.testing.assert_array_equal(r.y, a.y)
    np.testing.assert_allclose(c[0].y, a.y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c[0].f_hat, a.f_hat, rtol=0, atol=1e-9)
