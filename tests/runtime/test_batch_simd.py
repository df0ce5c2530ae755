"""The lane-vectorised batch engine: every run of a ``engine="simd"`` batch equals the
same run from ``forklift_ftc.simulate`` to <= 1e-12 (flags and flag times exactly), with fault
kinds, controller variants, open loop, horizons, theta, uncertainty, observer modes and a
diverging run mixed in one batch whose size is not a multiple of the lane count.

All runs share one layout, so the file compiles one lane kernel (about 20 s, cached after).
"""

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import ArgumentTypeError, ParameterError
from forklift_ftc.faults import Bias, Drift, Dropout, Gain, Noise, Saturation, Stuck
from forklift_ftc.runtime import batch_kernel as BK
from forklift_ftc.runtime import elementary as EL
from forklift_ftc.sim.batch import simulate_batch

from tests.helpers import TOL, assert_same_run, paper_case


def _scenarios():
    s1 = paper_case("S1", horizon=3.0)
    plain = s1.replace(faults=(), uncertainty=None, theta=None)
    unstable = ff.Uncertainty(dA=50.0 * np.eye(6), dB=np.zeros((6, 1)))
    return [
        s1,                                                                   # gain on gamma, ismc
        paper_case("S2", horizon=2.5),                                        # paper S2
        paper_case("S3", horizon=3.0, controller="noftc"),                    # noftc
        s1.replace(faults=(Stuck("p", value=0.04, start=1.0), Noise("delta", sd=0.002, start=0.5, seed=3))),
        s1.replace(faults=(Bias("gamma", windows=((0.5, 1.0, 0.05), (1.5, 2.2, -0.03))),), horizon=2.7),
        s1.replace(faults=(Drift("delta", rate=0.02, start=0.8),), controller="smc"),
        s1.replace(faults=(Dropout("p", start=1.2, end=1.6), Noise("gamma", sd=0.001, seed=7)), theta=None),
        s1.replace(faults=(Saturation("gamma", limit=0.01, start=0.3),), uncertainty=None),
        s1.replace(faults=(Gain("gamma", gain=0.0, start=1.0), Stuck("gamma", value=0.02, start=2.0)), horizon=2.2),
        plain,                                                                 # fault-free, nominal
        plain.replace(controller="smc", horizon=1.7),
        plain.replace(controller=None, reference=(ff.Step(0.2, 1.5, 0.05),)),  # open loop
        s1.replace(controller=None, faults=(Dropout("delta", start=0.4),)),    # open loop, dropout
        plain.replace(controller=None, uncertainty=unstable, reference=(ff.Step(0.0, 3.0, 1.0),)),  # diverges
        s1.replace(observer_options={"theta_mode": 1}),
        s1.replace(observer_options={"theta_mode": 2}, faults=(Drift("p", rate=-0.01, start=0.2),)),
        s1.replace(observer_options={"fhat_mode": "nu", "eps_l": 0.0}),
        s1.replace(T_r=1.0, faults=(Noise("p", sd=0.003, start=0.0, seed=11), Gain("delta", gain=0.6, start=0.7))),
        paper_case("S8", horizon=1.3),                                        # several faults at once
    ]


@pytest.fixture(scope="module")
def scenarios():
    return _scenarios()


@pytest.fixture(scope="module")
def batch7(scenarios):
    return simulate_batch(scenarios, log_every=7, engine="simd")


def test_batch_has_a_partial_lane_chunk(scenarios):
    assert len(scenarios) % BK.LANES != 0 and len(scenarios) > BK.LANES


@pytest.mark.compile
def test_every_simd_run_equals_the_single_run(scenarios, batch7):
    """Every lane equals its single run on the scalar kernel, to the bit: both compute the step in
    the definition's order with IEEE rounding and the step's own sine and tanh (theory §6.1)."""
    statuses = []
    for s, b in zip(scenarios, batch7):
        a = ff.simulate(s, log_every=7)
        assert_same_run(b, a)
        assert_same_run(b, a, atol=0.0)
        statuses.append(b.status)
    assert statuses.count("diverged") == 1 and statuses[13] == "diverged"
    assert batch7[13].final_state.k < scenarios[13].n_steps
    # the others ran to their own horizons
    assert all(b.final_state.k == s.n_steps for s, b in zip(scenarios, batch7) if b.status == "ok")
    # the faults did something: flags latched in some runs, not in the fault-free one
    assert any(np.isfinite(b.flag_times).any() for b in batch7)
    assert not np.isfinite(batch7[9].flag_times).any()


@pytest.mark.compile
def test_diverged_run_matches_the_single_run_up_to_its_stop(scenarios, batch7):
    a = ff.simulate(scenarios[13], log_every=7)
    b = batch7[13]
    assert a.status == b.status == "diverged"
    ok = np.isfinite(a.x).all(axis=1) & (np.abs(a.x) < 1e3).all(axis=1)
    np.testing.assert_allclose(b.x[ok], a.x[ok], rtol=1e-12, atol=TOL)


@pytest.mark.compile
def test_every_step_logged_and_engines_agree(scenarios):
    pick = [0, 3, 6, 11, 13, 16]
    # the same layout (padding to the batch's table sizes) needs the whole list: run all, check some
    simd = simulate_batch(scenarios, log_every=1, engine="simd")
    for i in pick:
        assert_same_run(simd[i], ff.simulate(scenarios[i], log_every=1))
    scalar = simulate_batch([scenarios[i] for i in pick], log_every=1, engine="scalar")
    for i, c in zip(pick, scalar):
        assert_same_run(simd[i], c)


@pytest.mark.compile
def test_simd_batch_is_independent_of_thread_count(scenarios, batch7):
    one = simulate_batch(scenarios, log_every=7, threads=1, engine="simd")
    for a, b in zip(one, batch7):
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.final_state.X, b.final_state.X)


def test_engine_validation():
    s1 = paper_case("S1", horizon=0.1)
    with pytest.raises(ParameterError, match="engine"):
        simulate_batch([s1], engine="gpu")
    with pytest.raises(ArgumentTypeError, match="engine"):
        simulate_batch([s1], engine=1)


def _ulps(a, b):
    return float(np.max(np.abs(a - b) / np.spacing(np.maximum(np.abs(b), 1e-300))))


def test_lane_elementary_functions_are_within_3_ulp():
    rng = np.random.default_rng(5)
    xt = np.concatenate([rng.uniform(-1, 1, 20000), rng.uniform(-25, 25, 20000), rng.uniform(-1e-6, 1e-6, 2000),
                         np.linspace(0.545, 0.552, 2001), np.linspace(0.17, 0.18, 2001),   # k = 0 -> 1
                         [0.0, 1e-300, -1e-300, 19.0, 20.0, 21.0, -30.0]])
    got = np.array([EL.lane_tanh(v) for v in xt])
    assert _ulps(got, np.tanh(xt)) <= 3.0
    xs = np.concatenate([rng.uniform(-4, 4, 20000), rng.uniform(-2e3, 2e3, 20000), rng.uniform(-1e6, 1e6, 2000),
                         [0.0, math.pi, -math.pi / 2, 1e-300]])
    got = np.array([EL.lane_sin(v) for v in xs])
    assert float(np.max(np.abs(got - np.sin(xs)))) <= 2.3e-16
    assert math.isnan(EL.lane_tanh(math.nan)) and math.isnan(EL.lane_sin(math.nan))


def test_generated_source_is_deterministic_and_checked():
    scn = paper_case("S1", horizon=0.1)
    from forklift_ftc.sim.simulate import pack_run, resolve_designs
    sp = pack_run(scn, *resolve_designs(scn, None, None))
    a = BK.generate_source(sp.layout.I, 8)
    assert a == BK.generate_source(sp.layout.I, 8)
    assert "math.tanh" not in a
    bad = sp.layout.I.copy()
    bad[0] += 1
    with pytest.raises(ParameterError):
        BK.generate_source(bad, 8)
