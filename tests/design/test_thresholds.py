"""Uncertainty-aware thresholds (theory §4.8): the bound's contract, the kernels' J(t), the set."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.banks import fault_sensitivity
from forklift_ftc.design.thresholds import (AdaptiveThreshold, UncertaintySet, design_threshold,
                                            sliding_error_system, with_threshold)
from forklift_ftc.errors import ArgumentTypeError, ParameterError
from forklift_ftc.faults import Noise
from forklift_ftc.models.plant import Uncertainty
from forklift_ftc.paper.plant import paper_plant
from forklift_ftc.runtime.kernel import THR_POLES
from tests.helpers import DT, MON

ROWS = ("gamma", "beta", "p", "delta_dot")        # the rows the paper campaigns perturb
SET = UncertaintySet(dA_radius=0.1, dB_radius=0.1, dA_rows=ROWS, dB_rows=("delta_dot",))


@pytest.fixture(scope="module")
def designs():
    plant = paper_plant()
    obs = ff.design_observer(plant, MON, dt=DT)
    ctrl = ff.design_controller(plant, monitored=MON, T_r=8.0, variant="ismc")
    th = design_threshold(obs, SET, floor=0.0)
    return plant, obs, ctrl, th


def _run(plant, obs, ctrl, dA, dB, *, horizon=12.0, engine="scalar", faults=()):
    scn = ff.Scenario(plant=plant, monitored=MON, horizon=horizon, dt=DT, uncertainty=Uncertainty(dA=dA, dB=dB),
                      theta=ff.Theta(), reference=(ff.Step(1.0, 9.0, 0.15),), controller="ismc", T_r=8.0,
                      faults=faults)
    return ff.simulate(scn, observer=obs, controller=ctrl, log_every=5, engine=engine)


def _worst_case(plant, obs, ctrl, th, radius, channel):
    """A rank-one model error of spectral norm ``radius`` on the set's rows, aligned with the state
    of a nominal run and with the direction channel ``channel`` is most sensitive to at DC."""
    nom = _run(plant, obs, ctrl, np.zeros((6, 6)), np.zeros((6, 1)))
    k = int(np.argmax(np.linalg.norm(nom.x, axis=1)))
    w = nom.x[k] / np.linalg.norm(nom.x[k])
    rows = SET.rows(plant, "A")
    E = np.zeros((obs.aug.Ab.shape[0], len(rows)))
    E[rows, np.arange(len(rows))] = 1.0
    As, Bs, Cs, _ = sliding_error_system(obs, E)
    g = (Cs @ np.linalg.solve(-As, Bs))[channel]
    v = np.zeros(6)
    v[rows] = g / np.linalg.norm(g)
    return radius * np.outer(v, w)


def test_sliding_system_matches_fault_sensitivity(designs):
    """The state-space sliding dynamics give the frequency-domain fault sensitivity's DC gain."""
    _, obs, _, _ = designs
    n, p = 6, 6
    Eb = np.vstack([np.zeros((n, p)), obs.aug.a_f * np.eye(p)])
    As, Bs, Cs, Ds = sliding_error_system(obs, Eb)
    dc = Cs @ np.linalg.solve(-As, Bs) + Ds
    ref, _ = fault_sensitivity(obs)
    np.testing.assert_allclose(dc, ref, atol=1e-8 * np.abs(ref).max())
    assert np.all(np.linalg.eigvals(As).real < 0)


def test_envelope_covers_the_impulse_response(designs):
    _, obs, _, th = designs
    assert th.report.passed
    a = th.poles
    assert np.all(a > 0) and a.size <= THR_POLES
    # the envelope's L1 gain is at least the exact L1 gain and not wildly above it
    env = (th.kx / a).sum(axis=1)
    assert np.all(env >= th.l1_x * (1 - 1e-9))
    assert np.all(env <= 3.0 * th.l1_x)


def test_bound_holds_inside_the_set(designs):
    """Fault-free runs with the worst-case-aligned model error at the set's radius, and random
    draws inside it: |f_hat_i(t)| stays below J_i(t) (floor 0, so J is the bound itself; the
    bound includes that of the estimation error ||x - x_hat||, without which it fails here)."""
    plant, obs, ctrl, th = designs
    o = with_threshold(obs, th)
    o_floor = with_threshold(obs, design_threshold(obs, SET))
    rng = np.random.default_rng(7)
    cases = [(_worst_case(plant, obs, ctrl, th, 0.1, c), np.zeros((6, 1))) for c in range(3)]
    for _ in range(3):
        G = np.zeros((6, 6))
        G[[0, 1, 3, 5]] = rng.standard_normal((4, 6))
        dB = np.zeros((6, 1))
        dB[5, 0] = 0.1 * rng.choice([-1.0, 1.0])
        cases.append((0.1 * G / np.linalg.norm(G, 2), dB))
    for dA, dB in cases:
        assert SET.contains(plant, dA, dB)
        r = _run(plant, o, ctrl, dA, dB)
        # the bound is exact for ideal sliding; the run's boundary layer and the held-input filters
        # leave at most 3.1e-7 (measured) -- 1e-5 is 1/2000 of the default floor J = 0.02 that covers it
        excess = np.abs(r.f_hat) - r.J
        assert excess.max() < 1e-5, excess.max(axis=0)
        r2 = _run(plant, o_floor, ctrl, dA, dB)      # with the default floor J: no flag
        assert not np.isfinite(r2.flag_times).any()


def test_bound_fails_outside_the_set(designs):
    """The same construction at 10x the radius leaves the set and breaks the bound."""
    plant, obs, ctrl, th = designs
    dA = _worst_case(plant, obs, ctrl, th, 1.0, 0)
    assert not SET.contains(plant, dA, np.zeros((6, 1)))
    r = _run(plant, with_threshold(obs, th), ctrl, dA, np.zeros((6, 1)))
    assert (np.abs(r.f_hat[1:, 0]) / r.J[1:, 0]).max() > 1.0


def test_engines_agree_and_fixed_threshold_is_constant(designs):
    plant, obs, ctrl, th = designs
    dA = _worst_case(plant, obs, ctrl, th, 0.1, 1)
    o = with_threshold(obs, design_threshold(obs, SET))
    a = _run(plant, o, ctrl, dA, np.zeros((6, 1)), horizon=4.0, engine="scalar")
    b = _run(plant, o, ctrl, dA, np.zeros((6, 1)), horizon=4.0, engine="simd")
    np.testing.assert_allclose(a.J, b.J, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a.f_hat, b.f_hat, rtol=1e-9, atol=1e-12)
    assert a.J.max() > 2 * obs.J                    # it follows the operating point
    assert np.all(a.J >= obs.J)                     # and never drops below the floor
    c = _run(plant, obs, ctrl, dA, np.zeros((6, 1)), horizon=1.0)
    assert np.all(c.J == obs.J)


def test_threshold_evaluate_matches_kernel_filters(designs):
    """AdaptiveThreshold.evaluate (numpy) on a constant operating level reaches level()."""
    _, _, _, th = designs
    K = 20000
    J = th.evaluate(DT, np.full((K, 6), 0.1), np.full((K, 1), 0.2))
    np.testing.assert_allclose(J[-1], th.level(np.sqrt(6) * 0.1, 0.2), rtol=1e-6)
    np.testing.assert_allclose(th.min_detectable(0.0, 0.0), 2 * th.J0 - th.J_floor)


def test_noise_level_and_floor(designs):
    """The noise level is n_sigma standard deviations of f_hat from the noise: at least the noise
    of the channel's own sensor (its reconstruction passes it at every frequency), and a noisy
    nominal run's f_hat spreads no more than that (and never flags)."""
    plant, obs, ctrl, _ = designs
    sd = 0.001
    th = design_threshold(obs, UncertaintySet(noise_sd=sd), n_sigma=4.0)
    np.testing.assert_allclose(th.J0 - obs.J, th.noise_level)
    assert np.all(th.noise_level >= 4.0 * sd * (1 - 1e-9))
    assert np.all(th.kx == 0) and np.all(th.ku == 0)
    noise = tuple(Noise(s, sd=sd, seed=i) for i, s in enumerate(plant.sensor_names))
    scn = ff.Scenario(plant=plant, monitored=MON, horizon=12.0, dt=DT, theta=None, reference=(ff.Step(0.5, 12.0, 0.1),),
                      controller="ismc", T_r=8.0, faults=noise)
    r = ff.simulate(scn, observer=with_threshold(obs, th), controller=ctrl, log_every=1)
    spread = r.f_hat[r.t > 1.0].std(axis=0)
    assert np.all(spread <= 1.15 * th.noise_level / 4.0), (spread, th.noise_level / 4)   # measured 0.98-1.04
    assert not np.isfinite(r.flag_times).any()


def test_from_plants_covers_the_family():
    plant = paper_plant()
    other = ff.LinearPlant(A=plant.A + np.diag([0.2, 0, 0, 0, 0, 0]), B=plant.B, C=plant.C, H=plant.H,
                           state_names=plant.state_names, input_names=plant.input_names,
                           sensor_names=plant.sensor_names)
    s = UncertaintySet.from_plants(plant, [plant, other])
    assert s.dA_radius == pytest.approx(0.2) and s.dA_rows == ("gamma",) and s.dB_radius == 0.0
    assert s.contains(plant, other.A - plant.A, other.B - plant.B)


def test_bad_inputs(designs):
    _, obs, _, th = designs
    with pytest.raises(ParameterError, match="dA_radius"):
        UncertaintySet(dA_radius=-1.0)
    with pytest.raises(ArgumentTypeError, match="dA_rows"):
        UncertaintySet(dA_rows="gamma")
    with pytest.raises(ArgumentTypeError, match="UncertaintySet"):
        design_threshold(obs, {"dA_radius": 0.1})
    with pytest.raises(ArgumentTypeError, match="AdaptiveThreshold"):
        with_threshold(obs, 0.1)
    assert isinstance(th, AdaptiveThreshold)


def test_uncertainty_as_an_observer_option(tmp_path):
    """design_observer(..., uncertainty=...) attaches the threshold; a scenario file's [observer]
    table carries it to simulate; the campaign refuses it in [observer] (it has its own tables)."""
    from forklift_ftc.campaign.loader import campaign_from_dict
    from forklift_ftc.errors import ConfigError
    from forklift_ftc.io.config import load_config
    from tests.helpers import write_toml

    plant = paper_plant()
    o = ff.design_observer(plant, MON, dt=DT, uncertainty={"dA_radius": 0.1, "dA_rows": list(ROWS)})
    assert isinstance(o.threshold, AdaptiveThreshold) and o.threshold.uncertainty.dA_rows == ROWS
    with pytest.raises(ParameterError, match="unknown key"):
        ff.design_observer(plant, MON, dt=DT, uncertainty={"radius": 0.1})
    path = write_toml(tmp_path, """
        plant = "paper"
        dt = 1e-3
        horizon = 3.0
        controller = "ismc"
        T_r = 2.0
        uncertainty = 0.1
        [observer]
        uncertainty = {dA_radius = 0.1, dB_radius = 0.1}
        [[reference]]
        start = 0.5
        end = 3.0
        value = 0.1
        """)
    r = ff.simulate(load_config(path), log_every=10)
    assert r.observer.threshold is not None and r.J.max() > 1.5 * r.J.min()
    with pytest.raises(ConfigError, match="observer.uncertainty"):
        campaign_from_dict({"runs": 1, "seed": 1, "observer": {"uncertainty": {"dA_radius": 0.1}}})


def _sampled(plant, scale, seed):
    """A model error of spectral norm ``scale`` on the set's rows (the paper campaigns' structure)."""
    G = np.zeros((6, 6))
    G[[0, 1, 3, 5]] = np.random.default_rng(seed).standard_normal((4, 6))
    return scale * G / np.linalg.norm(G, 2)


def test_sampled_plants_bound_holds_on_each_plant(designs):
    """A set of sampled plants (exact model errors, no ball): each plant's own error dynamics
    give the bound, in (x_hat, u) directly (no estimation-error loop), and every fault-free run on
    a sampled plant stays below it -- at a spread where the ball of the same radius is refused."""
    plant, obs, ctrl, _ = designs
    errs = [(_sampled(plant, 0.6, s), np.zeros((6, 1))) for s in (1, 2, 3)]
    unc = UncertaintySet(plants=errs)
    th = design_threshold(obs, unc, floor=0.0)
    assert th.report.passed and np.all(th.hx == 0) and np.all(th.hu == 0)
    with pytest.raises(ff.DesignError, match="unstable"):
        design_threshold(obs, UncertaintySet(dA_radius=0.6, dA_rows=ROWS))
    o = with_threshold(obs, th)
    for dA, dB in errs:
        assert unc.contains(plant, dA, dB)
        r = _run(plant, o, ctrl, dA, dB)
        excess = np.abs(r.f_hat) - r.J              # the same tolerance as the ball's bound above
        assert excess.max() < 1e-5, excess.max(axis=0)
    assert not unc.contains(plant, 2.0 * errs[0][0], errs[0][1])


def test_sampled_plants_are_tighter_than_their_ball(designs):
    """The exact errors of sampled plants bound f_hat no looser than the ball that covers them."""
    plant, obs, _, _ = designs
    errs = [(_sampled(plant, 0.05, s), np.zeros((6, 1))) for s in (4, 5)]
    exact = UncertaintySet(plants=errs)
    ball = exact.as_ball()
    assert ball.dA_radius == pytest.approx(0.05) and ball.plants == () and ball.dA_rows is None
    t_exact, t_ball = design_threshold(obs, exact, floor=0.0), design_threshold(obs, ball, floor=0.0)
    assert np.all(t_exact.level(1.0, 1.0) <= t_ball.level(1.0, 1.0))
    with_ball = UncertaintySet(plants=errs, dA_radius=0.01, dA_rows=ROWS)
    t_both = design_threshold(obs, with_ball, floor=0.0)
    assert np.all(t_both.level(1.0, 1.0) >= t_exact.level(1.0, 1.0)) and t_both.hx.any()
    assert hash(exact) == hash(UncertaintySet(plants=errs)) and exact == UncertaintySet(plants=errs)


def test_sampled_plant_where_the_observer_is_unstable_is_named(designs):
    _, obs, _, _ = designs
    bad = np.zeros((6, 6))
    bad[0, 0] = 200.0                                  # far beyond what the observer's error dynamics absorb
    with pytest.raises(ff.DesignError, match="sampled plant 1"):
        design_threshold(obs, UncertaintySet(plants=[(np.zeros((6, 6)), np.zeros((6, 1))), (bad, np.zeros((6, 1)))]))


def test_sampled_plants_bad_inputs():
    with pytest.raises(ParameterError, match=r"plants\[0\]"):
        UncertaintySet(plants=[(np.zeros((6, 5)), np.zeros((6, 1)))])
    with pytest.raises(ParameterError, match=r"plants\[1\]"):
        UncertaintySet(plants=[(np.zeros((6, 6)), np.zeros((6, 1))), (np.zeros((5, 5)), np.zeros((5, 1)))])
    with pytest.raises(ArgumentTypeError, match=r"plants\[0\]"):
        UncertaintySet(plants=[np.zeros((6, 6))])
    with pytest.raises(ParameterError, match=r"plants\[0\]"):
        UncertaintySet(plants=[(np.full((2, 2), np.nan), np.zeros((2, 1)))])


def test_sampled_plants_as_an_observer_option():
    """The ``uncertainty`` option as a dict (a scenario file's [observer] table) carries sampled
    plants as nested lists: the same threshold as the object."""
    plant = paper_plant()
    dA = _sampled(plant, 0.3, 9)
    obj = ff.design_observer(plant, MON, dt=DT, uncertainty=UncertaintySet(plants=[(dA, np.zeros((6, 1)))]))
    dct = ff.design_observer(plant, MON, dt=DT, uncertainty={"plants": [[dA.tolist(), [[0.0]] * 6]]})
    np.testing.assert_array_equal(obj.threshold.kx, dct.threshold.kx)
    assert obj.threshold.uncertainty == dct.threshold.uncertainty


def test_sampled_plants_with_a_ball_keep_the_sampled_part_out_of_the_loop(designs):
    """Sampled plants with a ball around each: only the ball's part of the estimation-error bound
    is in the loop (hx); the sampled part is fed forward from ||x_hat|| (hs, ks).  Checked against
    the runs: every fault-free run on a sampled plant plus a model error on the ball's surface stays
    below J(t); the scalar and lane kernels give the same J(t), and evaluate() reproduces it.
    At this spread the same set with the sampled part in the loop (the old bound) is unstable."""
    plant, obs, ctrl, _ = designs
    errs = [(_sampled(plant, 0.6, s), np.zeros((6, 1))) for s in (1, 2)]
    unc = UncertaintySet(plants=errs, dA_radius=0.02, dA_rows=ROWS)
    th = design_threshold(obs, unc, floor=0.0)
    assert th.report.passed and th.hs.any() and th.ks.any() and th.hx.any()
    # the loop sees the ball alone: its gain is what the ball alone gives
    ball_only = design_threshold(obs, UncertaintySet(dA_radius=0.02, dA_rows=ROWS), floor=0.0)
    assert (th.hx / th.poles).sum() < 1.0
    # without the ball the sampled part is exact: the ball adds to it, never removes
    exact = design_threshold(obs, UncertaintySet(plants=errs), floor=0.0)
    assert np.all(th.level(1.0, 1.0) >= exact.level(1.0, 1.0))
    assert np.all(th.level(1.0, 1.0) >= ball_only.level(1.0, 1.0))
    o = with_threshold(obs, th)
    rng = np.random.default_rng(11)
    for dA, dB in errs:
        G = np.zeros((6, 6))
        G[[0, 1, 3, 5]] = rng.standard_normal((4, 6))
        D = dA + 0.02 * G / np.linalg.norm(G, 2)
        assert unc.contains(plant, D, dB)
        r = _run(plant, o, ctrl, D, dB)
        excess = np.abs(r.f_hat) - r.J
        assert excess.max() < 1e-5, excess.max(axis=0)
    a = _run(plant, o, ctrl, errs[0][0], errs[0][1], horizon=3.0, engine="scalar")
    b = _run(plant, o, ctrl, errs[0][0], errs[0][1], horizon=3.0, engine="simd")
    np.testing.assert_allclose(a.J, b.J, rtol=1e-12, atol=1e-15)
    K = 20000
    J = th.evaluate(DT, np.full((K, 6), 0.1), np.full((K, 1), 0.2))
    np.testing.assert_allclose(J[-1], th.level(np.sqrt(6) * 0.1, 0.2), rtol=1e-6)
