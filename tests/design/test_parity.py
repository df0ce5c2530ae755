"""Exact parity relations (theory §4.12): which rows qualify, the residual stays at the
integration rule's error for any model error off those rows, a constant fault is reconstructed,
the noise level is the design's, the compiled loop equals the NumPy recursion."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.parity import _recursion, design_parity, exact_rows
from forklift_ftc.design.thresholds import UncertaintySet
from forklift_ftc.errors import ArgumentTypeError, ParameterError
from forklift_ftc.faults import Bias, Dropout
from forklift_ftc.models.plant import Uncertainty
from forklift_ftc.paper.plant import paper_plant
from forklift_ftc.runtime.layout import parity_block
from forklift_ftc.runtime.rng import samples_at
from forklift_ftc.sim.diagnosers import run_parity
from forklift_ftc.sim.scenario import known_disturbance

MON = ["gamma", "p", "delta"]
ROWS = ("gamma", "beta", "p", "delta_dot")          # the rows the paper campaigns perturb
DT = 1e-3


@pytest.fixture(scope="module")
def setup():
    plant = paper_plant()
    unc = UncertaintySet(dA_radius=0.1, dB_radius=0.1, dA_rows=ROWS, dB_rows=("delta_dot",), noise_sd=0.001)
    obs = ff.design_observer(plant, MON, dt=DT)
    pdg = design_parity(plant, MON, dt=DT, uncertainty=unc)
    return plant, unc, obs, pdg


def _run(plant, obs, dA, faults=(), horizon=10.0):
    scn = ff.Scenario(plant=plant, monitored=MON, horizon=horizon, dt=DT,
                      uncertainty=Uncertainty(dA=dA, dB=np.zeros((6, 1))), theta=ff.Theta(),
                      reference=(ff.Step(1.0, 7.0, 0.15),), controller="noftc", faults=faults)
    return ff.simulate(scn, observer=obs, log_every=1)


def test_relations_found_on_the_exact_rows(setup):
    plant, unc, _, pdg = setup
    assert exact_rows(plant, unc) == [plant.state_index("psi"), plant.state_index("delta")]
    rel = dict(zip(MON, pdg.relations))
    assert rel["gamma"] is None                                   # yaw rate: every row it is in is uncertain
    assert rel["p"].row == plant.state_index("psi") and not rel["p"].own        # psi' = p
    assert rel["delta"].row == plant.state_index("delta") and rel["delta"].own  # delta' = delta_dot
    assert pdg.channels == (1, 2) and np.isnan(pdg.h[0])
    # the bandwidth is the widest whose noise level stays at the floor (or the upper end of the range)
    for r in (rel["p"], rel["delta"]):
        assert pdg.n_sigma * r.std <= pdg.J * (1 + 1e-6)
    assert pdg.n_sigma * rel["p"].std == pytest.approx(pdg.J, rel=1e-3)
    with pytest.raises(ff.DesignError, match="exact relation"):     # a ball on every row leaves none
        design_parity(plant, MON, dt=DT, uncertainty=UncertaintySet(dA_radius=0.1))
    # sampled plants that touch a row take it out too
    dA = np.zeros((6, 6))
    dA[plant.state_index("psi"), 0] = 0.01
    u2 = UncertaintySet(dA_radius=0.1, dA_rows=ROWS, plants=[(dA, np.zeros((6, 1)))])
    assert plant.state_index("psi") not in exact_rows(plant, u2)


def test_residual_is_blind_to_model_error_off_its_rows(setup):
    """Fault-free, noise-free runs with model errors far outside the observer's set (radius 0.6
    on the uncertain rows, 6x the set's): the relations stay at the trapezoidal rule's error, far
    below J."""
    plant, _, obs, pdg = setup
    rng = np.random.default_rng(4)
    for _ in range(3):
        G = np.zeros((6, 6))
        G[[plant.state_index(s) for s in ROWS]] = rng.standard_normal((4, 6))
        r = _run(plant, obs, 0.6 * G / np.linalg.norm(G, 2))
        assert r.status == "ok"
        pr = run_parity(pdg, r.y, r.u, theta=r.scenario.theta)
        assert np.all(np.isnan(pr.flag_times))
        worst = np.nanmax(np.abs(pr.f_hat[:, list(pdg.channels)]))
        assert worst < 1e-3 * pdg.J, worst


def test_constant_bias_reconstructed(setup):
    plant, _, obs, pdg = setup
    r = _run(plant, obs, np.zeros((6, 6)), faults=(Bias("p", 0.05, start=4.0),))
    pr = run_parity(pdg, r.y, r.u, theta=r.scenario.theta)
    k = np.searchsorted(r.t, 5.0)
    assert pr.f_hat[k:, 1] == pytest.approx(0.05, abs=1e-4)        # unit DC gain from f_p
    assert 4.0 < pr.flag_times[1] < 4.0 + 0.1 and np.isnan(pr.flag_times[2])
    # the own-row channel: a bias, then its leaky sum's decay exp(-b (t - t0))
    r = _run(plant, obs, np.zeros((6, 6)), faults=(Bias("delta", 0.05, start=4.0),))
    pr = run_parity(pdg, r.y, r.u, theta=r.scenario.theta)
    k = np.searchsorted(r.t, 6.0)
    assert pr.f_hat[k, 2] == pytest.approx(0.05 * np.exp(-pdg.leak * (r.t[k] - 4.0)), rel=1e-3)
    assert 4.0 < pr.flag_times[2] < 4.0 + 0.05 and np.isnan(pr.flag_times[1])
    np.testing.assert_allclose(pdg.fault_response(2, r.f[:, plant.sensor_index("delta")]), pr.f_hat[:, 2],
                               atol=1e-6)


def test_noise_level_is_the_designs(setup):
    """White noise on every sensor: the recursion's standard deviation is the design's std."""
    plant, _, _, pdg = setup
    K = 400_000
    Y = 0.001 * np.stack([samples_at(11 + s, np.arange(K, dtype=np.int64)) for s in range(6)], axis=1)
    for c in pdg.channels:
        rel = pdg.relations[c]
        f = _recursion(rel, Y, np.zeros((K, 1)))[20_000:]
        # the estimate's own sampling error: the samples are correlated over about 1/a (leak: 1/b)
        assert f.std() == pytest.approx(rel.std, rel=0.05)


def test_compiled_loop_equals_the_recursion_and_handles_dropouts(setup):
    plant, _, obs, pdg = setup
    r = _run(plant, obs, np.zeros((6, 6)), faults=(Bias("p", 0.03, start=2.0),), horizon=4.0)
    pr = run_parity(pdg, r.y, r.u, theta=r.scenario.theta)
    Y = r.y - known_disturbance(plant, r.scenario.theta, r.t)
    for c in pdg.channels:
        np.testing.assert_allclose(pr.f_hat[:, c], _recursion(pdg.relations[c], Y, r.u), rtol=1e-9, atol=1e-12)
    y = r.y.copy()
    k = np.searchsorted(r.t, 1.0)
    y[k:, plant.sensor_index("delta")] = np.nan                   # a dropout of delta from 1 s
    pd_ = run_parity(pdg, y, r.u, theta=r.scenario.theta)
    w = int(round(pdg.T_d / DT))
    assert pd_.flag_times[2] == pytest.approx(r.t[k + w], abs=1e-12)
    assert np.all(np.isfinite(pd_.f_hat[:, 2]))                  # held through the dropout
    with pytest.raises(ArgumentTypeError, match="y must be"):
        run_parity(pdg, r.y[:, :5], r.u)
    with pytest.raises(ParameterError, match="no parity relation"):
        pdg.fault_response(0, np.zeros(10))


# ---- the relations inside the kernels: every run, batch, real-time step and diagnosis ----------

@pytest.fixture(scope="module")
def kernel_setup(setup):
    plant, unc, _, pdg = setup
    obs = ff.design_observer(plant, MON, dt=DT, uncertainty=unc, parity=True)
    scn = ff.Scenario(plant=plant, monitored=MON, horizon=8.0, dt=DT, theta=ff.Theta(),
                      reference=(ff.Step(1.0, 7.0, 0.15),), controller="noftc", faults=(Bias("p", 0.05, start=4.0),))
    return obs, scn, ff.simulate(scn, observer=obs, log_every=1)


def test_the_kernel_decides_a_channel_with_a_relation_by_it(setup, kernel_setup):
    """The observer's relations equal the design's recursion over the same log (run_parity), their
    threshold is h, and the channel without a relation is the observer's own, unchanged."""
    plant, _, _, pdg = setup
    obs, scn, r = kernel_setup
    assert obs.parity is not None and obs.parity.channels == pdg.channels
    pr = run_parity(obs.parity, r.y, r.u, theta=r.scenario.theta)
    for c in obs.parity.channels:
        np.testing.assert_allclose(r.f_hat[:, c], pr.f_hat[:, c], rtol=0, atol=1e-12)
        assert np.all(r.J[:, c] == obs.parity.h[c])
    np.testing.assert_array_equal(r.flag_times, np.where(np.isnan(pr.flag_times), r.flag_times, pr.flag_times))
    assert r.flag_times[1] == pytest.approx(pr.flag_times[1]) and 4.0 < r.flag_times[1] < 4.1
    assert np.isnan(r.flag_times[2])
    bare = ff.simulate(scn, observer=dataclasses.replace(obs, parity=None), log_every=1)
    np.testing.assert_array_equal(bare.f_hat[:, 0], r.f_hat[:, 0])        # gamma: the observer's own
    assert not np.array_equal(bare.f_hat[:, 1], r.f_hat[:, 1])


def _two_state():
    """x1' = x2 + u (exact, with an input), x2' = -2 x1 - 3 x2 + 0.5 u (uncertain); both measured;
    y1 monitored: an own-row relation with a non-zero input term (its y1 coefficients are +-1,
    which a lane kernel compiles in, its y2 ones are not)."""
    A = np.array([[0.0, 1.0], [-2.0, -3.0]])
    plant = ff.LinearPlant(A=A, B=np.array([[1.0], [0.5]]), C=np.eye(2), H=np.zeros((2, 0)), name="two",
                           state_names=("x1", "x2"), sensor_names=("y1", "y2"), input_names=("u",))
    obs = ff.design_observer(plant, ["y1"], dt=DT, uncertainty=UncertaintySet(dA_radius=0.2, dA_rows=("x2",)),
                             parity=True)
    scn = ff.Scenario(plant=plant, monitored=("y1",), dt=DT, horizon=6.0, theta=None, controller=None,
                      reference=(ff.Step(0.5, 6.0, 1.0),), faults=(Bias("y1", 0.1, start=3.0),),
                      uncertainty=Uncertainty(dA=np.array([[0.0, 0.0], [0.15, -0.1]]), dB=np.zeros((2, 1))))
    return plant, obs, scn


def test_simd_lanes_and_mixed_batches_equal_the_scalar_kernel():
    """A lane batch whose runs share the relations (compiled in as literals) and one mixing runs
    with and without them (per-lane coefficients), with dropouts on the monitored sensor (latches)
    and on the relation's other sensor (the relation holds its states): the same reconstruction,
    thresholds and flags as the scalar kernel (on a small plant, for short compiles)."""
    _, obs, scn = _two_state()
    bare = dataclasses.replace(obs, parity=None)
    drop = dataclasses.replace(scn, faults=(Dropout("y2", start=1.0, end=1.3), Dropout("y1", start=4.0, end=4.2)))
    for runs in ([(scn, obs), (drop, obs)], [(scn, obs), (drop, bare)]):
        batch = ff.simulate_batch([x for x, _ in runs], observers=[o for _, o in runs], log_every=1, engine="simd")
        for (x, o), b in zip(runs, batch):
            ref = ff.simulate(x, observer=o, log_every=1)
            np.testing.assert_allclose(b.f_hat, ref.f_hat, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(b.J, ref.J, rtol=1e-12)
            np.testing.assert_array_equal(b.flag_times, ref.flag_times)
    ref = ff.simulate(drop, observer=obs, log_every=1)
    assert ref.flag_times[0] == pytest.approx(4.0)                         # the dropout of y1 latches it
    held = (ref.t >= 1.0) & (ref.t < 1.3)
    assert np.all(np.diff(ref.f_hat[held, 0]) == 0.0)                      # y2 missing: the relation holds


def test_diagnose_and_the_realtime_stepper_run_the_relations(kernel_setup):
    """A log replayed by diagnose, and sample by sample through RealtimeFTC, gives the simulation's
    relation outputs and flags (they read y, the input term through the replay's increment form)."""
    obs, scn, r = kernel_setup
    dg = ff.diagnose(obs, r.y, r.u, theta=r.scenario.theta)
    for c in obs.parity.channels:
        np.testing.assert_allclose(dg.f_hat[:, c], r.f_hat[:, c], rtol=0, atol=1e-12)
    assert dg.flag_times[1] == pytest.approx(r.flag_times[1])
    rt = ff.RealtimeFTC(obs, None, theta=r.scenario.theta)
    out = np.empty((r.t.size, 3))
    for k in range(r.t.size):
        rt.set_input(r.u[k])
        rt.step(np.ascontiguousarray(r.y[k]), float(r.t[k]))
        out[k] = rt.f_hat
    for c in obs.parity.channels:
        np.testing.assert_allclose(out[:, c], r.f_hat[:, c], rtol=0, atol=1e-12)


def test_the_input_term_of_a_relation_survives_the_replay():
    """A plant whose exact row has an input (x1' = x2 + u): the relation's ``G u`` in the
    simulation and, in diagnose, through the increment form (u = pinv(B_e) w) give the same
    reconstruction; a bias on x1 is reconstructed."""
    _, obs, scn = _two_state()
    rel = obs.parity.relations[0]
    assert rel is not None and rel.own and rel.G[0] == pytest.approx(-DT)
    r = ff.simulate(scn, observer=obs, log_every=1)
    dg = ff.diagnose(obs, r.y, r.u)
    np.testing.assert_allclose(dg.f_hat[:, 0], r.f_hat[:, 0], rtol=0, atol=1e-9)
    before = (r.t > 1.0) & (r.t < 3.0)
    assert np.abs(r.f_hat[before, 0]).max() < 1e-3 * obs.parity.J    # the input and dA do not reach it
    # the step, then its leaky sum's decay: the design's own response
    np.testing.assert_allclose(r.f_hat[:, 0], obs.parity.fault_response(0, r.f[:, 0]), rtol=0, atol=1e-6)
    assert r.f_hat[np.searchsorted(r.t, 3.05), 0] == pytest.approx(0.1, rel=0.1)
    assert 3.0 < r.flag_times[0] < 3.1


def test_parity_option_auto_and_errors(setup):
    """``parity="auto"``: relations (and the min-max gain) where the set holds sampled plants, none
    with a ball alone; relations designed for another dt are refused at packing, a bad value at design."""
    plant, unc, _, _ = setup
    assert ff.design_observer(plant, MON, dt=DT, uncertainty=unc).parity is None
    dA = np.zeros((6, 6))
    dA[plant.state_index("p"), plant.state_index("p")] = -0.2
    fam = dataclasses.replace(unc, plants=((dA, np.zeros((6, 1))),))
    obs = ff.design_observer(plant, MON, dt=DT, uncertainty=fam)
    assert obs.parity is not None and "gain_synthesis" in obs.report.quantities
    assert ff.design_observer(plant, MON, dt=DT, uncertainty=fam, parity=False).parity is None
    with pytest.raises(ParameterError, match="parity must be"):
        ff.design_observer(plant, MON, dt=DT, parity="yes")
    with pytest.raises(ff.DesignError, match="exact relation"):
        ff.design_observer(plant, MON, dt=DT, uncertainty=UncertaintySet(dA_radius=0.1), parity=True)
    with pytest.raises(ParameterError, match="designed for dt = 0.001 s, the run steps at dt = 0.002"):
        parity_block(obs, 3, 6, 1, 2 * DT)


def test_the_warm_up_covers_the_first_readings_noise():
    """The recursion starts at the second sample, so the first reading's noise enters once, not as a
    difference: at 10 kHz a psi reading 4 sigma off at t = 0 would flag p (the relation
    differentiates psi).  The design's warm-up (the transient of that reading down to J / 2)
    holds the decision until it has passed: not flagged; with the warm-up removed, flagged."""
    plant = paper_plant()
    dt = 1e-4
    unc = UncertaintySet(dA_radius=0.1, dA_rows=ROWS, noise_sd=0.001)
    obs = ff.design_observer(plant, MON, dt=dt, uncertainty=unc, parity=True)
    rel = obs.parity.relations[1]
    assert rel.sensor == plant.sensor_index("p") and 0.02 < rel.warm * dt < 0.2
    # the definition: the startup transient at n_sigma sd is below J / 2 from the warm-up on
    e = np.zeros(rel.warm + 2000)
    e[1] = rel.F1[plant.sensor_index("psi")] * obs.parity.n_sigma * 0.001
    from forklift_ftc.design.parity import _smooth

    tr = np.abs(_smooth(e, rel.gain, rel.lam, rel.eps))
    assert tr[rel.warm:].max() <= 0.5 * obs.parity.J < tr[rel.warm - 1]
    scn = ff.Scenario(plant=plant, monitored=MON, horizon=0.3, dt=dt, theta=None, controller="noftc",
                      reference=(ff.Step(0.1, 0.3, 0.05),), faults=(Bias("psi", 0.004, start=0.0, end=dt),))
    r = ff.simulate(scn, observer=obs, log_every=10)
    assert np.all(np.isnan(r.flag_times))
    cold = dataclasses.replace(obs.parity, relations=tuple(None if x is None else dataclasses.replace(x, warm=0)
                                                           for x in obs.parity.relations))
    r0 = ff.simulate(scn, observer=dataclasses.replace(obs, parity=cold), log_every=10)
    assert r0.flag_times[1] < 0.05 and np.isnan(r0.flag_times[2])
