"""Sampled-data truth: the plant advances exactly over each sample (input held), the observer's
model likewise, and a log replayed at its own rate gives the simulation's flags (theory §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import solve_ivp

import forklift_ftc as ff
from forklift_ftc.design.observer import discrete_error_radius
from forklift_ftc.errors import DesignError, ParameterError
from forklift_ftc.models.discrete import increment_form, input_increments, zoh


def _drive_train():
    """Two-mass drive train (twist, rotor speed, generator speed): a 40 rad/s mode damped at 0.5 %."""
    J_r, J_g, k, c = 1.0, 0.5, 533.3, 0.0667          # k (1/J_r + 1/J_g) = 40^2, zeta ~ 0.005
    A = np.array([[0.0, 1.0, -1.0],
                  [-k / J_r, -c / J_r, c / J_r],
                  [k / J_g, c / J_g, -c / J_g - 0.05]])
    B = np.array([[0.0], [1.0 / J_r], [0.0]])
    return ff.LinearPlant(A=A, B=B, C=np.eye(3), sensor_names=["twist", "w_r", "w_g"], name="drive-train")


def test_increment_form_is_the_exact_zoh_step():
    rng = np.random.default_rng(3)
    A, B, T = 20 * rng.standard_normal((4, 4)), rng.standard_normal((4, 2)), 1e-2
    Phi, Gam = zoh(A, B, T)
    E = sla.expm(np.block([[A, B], [np.zeros((2, 6))]]) * T)          # Van Loan, independently
    np.testing.assert_allclose(Phi, E[:4, :4], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Gam, E[:4, 4:], rtol=1e-12, atol=1e-14)
    A_e, B_e = increment_form(A, B, T, discretisation="euler")
    np.testing.assert_array_equal(A_e, A)
    with pytest.raises(ParameterError, match="discretisation must be one of"):
        increment_form(A, B, T, discretisation="tustin")


def test_increment_form_is_computed_once_per_plant_and_handed_out_as_copies():
    """A batch asks for the same plant's increments once per run: the second call is the first's
    numbers (one matrix exponential), in arrays of its own, so that a caller that writes into its
    matrices changes no later call; another T, or a matrix that differs in one entry, is its own."""
    rng = np.random.default_rng(5)
    A, B = rng.standard_normal((5, 5)), rng.standard_normal((5, 2))
    A_e, B_e = increment_form(A, B, 1e-3)
    ref_A, ref_B = A_e.copy(), B_e.copy()
    A_e[:] = 0.0
    B_e[:] = 0.0
    again_A, again_B = increment_form(np.asfortranarray(A), B, 1e-3)        # the same matrix, another memory order
    np.testing.assert_array_equal(again_A, ref_A)
    np.testing.assert_array_equal(again_B, ref_B)
    A2 = A.copy()
    A2[2, 3] += 0.5
    E = sla.expm(np.block([[A2, B], [np.zeros((2, 7))]]) * 1e-3)
    np.testing.assert_allclose(np.eye(5) + 1e-3 * increment_form(A2, B, 1e-3)[0], E[:5, :5], rtol=1e-12, atol=1e-14)
    assert not np.array_equal(increment_form(A, B, 2e-3)[0], ref_A)


def test_a_hold_beyond_double_precision_is_refused_by_name():
    """A truth whose zero-order hold overflows double (|dA| 1e6 at dt = 1 ms: e^1000) is refused
    with one line naming the truth and the uncertainty, and no numpy warning escapes; the
    observer's rate check reads such a hold as unstable (radius inf)."""
    import warnings

    scn = ff.paper.paper_scenario("S1", dt=1e-3)
    n, m = scn.plant.A.shape[0], scn.plant.B.shape[1]
    huge = scn.replace(uncertainty=ff.Uncertainty(1e6 * np.eye(n), np.zeros((n, m))))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ParameterError, match=r"truth A \+ dA \(with the uncertainty: max \|dA\| = 1e\+06\).*overflows"):
            ff.simulate(huge, t_end=0.01)
        with pytest.raises(ParameterError, match="overflows double precision"):
            increment_form(1e6 * np.eye(2), np.ones((2, 1)), 1e-3)


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_input_increments_against_an_ode_solution(hold):
    rng = np.random.default_rng(4)
    A, B, T = rng.standard_normal((3, 3)), rng.standard_normal((3, 2)), 0.05
    U = rng.standard_normal((3, 2))
    W = input_increments(A, B, T, U, hold=hold)
    for k in range(2):
        du = (U[k + 1] - U[k]) if hold == "foh" else 0.0
        sol = solve_ivp(lambda t, x: A @ x + B @ (U[k] + du * t / T), (0, T), np.zeros(3), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(T * W[k], sol.y[:, -1], rtol=1e-8, atol=1e-13)


@pytest.mark.parametrize("dt", [1e-4, 1e-3, 1e-2])
def test_fast_lightly_damped_truth_equals_matrix_exponential(dt):
    """The truth does not depend on the algorithm's rate (Euler at 1e-2 diverges on this plant)."""
    plant = _drive_train()
    horizon = 2.0
    scn = ff.Scenario(plant=plant, monitored=["w_g"], controller=None, theta=None, horizon=horizon, dt=dt,
                      reference=(ff.Step(0.1, math.inf, 1.0),))
    # the observer is not evaluated (observe=False); at 1e-3 and 1e-2 its sampled error system
    # would be unstable on this plant, which the design refuses unless told it will not run
    obs = ff.design_observer(plant, ["w_g"], dt=dt, poles=(-3.0, -4.0, -5.0), kappa=20.0, check_rate=False)
    res = ff.simulate(scn, observer=obs, observe=False, log_every=max(1, int(round(0.01 / dt))))
    assert res.status == "ok"
    # reference: x(t) = Psi(t - 0.1) B for the unit step at 0.1 s, by one matrix exponential per time
    M = np.zeros((4, 4))
    M[:3, :3], M[:3, 3:] = plant.A, plant.B
    ref = np.array([sla.expm(M * max(t - 0.1, 0.0))[:3, 3] for t in res.t])
    scale = np.abs(ref).max(axis=0)
    assert np.abs(res.x - ref).max(axis=0).max() / scale.min() < 1e-9
    if dt == 1e-2:   # forward Euler is unstable here: the old truth left the model
        eul = ff.simulate(scn.replace(discretisation="euler"), observer=obs, observe=False, log_every=1)
        assert eul.status == "diverged" or np.abs(eul.x).max() > 10 * scale.max()


@pytest.mark.parametrize("dt", [1e-3, 2e-3, 5e-3, 1e-2])
def test_gain_fault_diagnosed_at_real_sensor_rates(paper, dt):
    """S1 as a sampled-data loop at 1 kHz .. 100 Hz: gamma flagged within 2 T_d + one sample of the
    onset, p and delta healthy; the log replayed at its own rate gives the same flags."""
    scn = ff.paper.paper_scenario("S1", dt=dt)
    res = ff.simulate(scn, log_every=1)
    T_d = res.observer.T_d
    assert 4.0 <= res.flag_times[0] <= 4.0 + 2 * T_d + dt + 1e-9
    assert np.isnan(res.flag_times[1]) and np.isnan(res.flag_times[2])
    obs = ff.design_observer(scn.plant, scn.monitored, dt=dt)
    d = ff.diagnose(obs, res.y, res.u, theta=scn.theta)
    np.testing.assert_array_equal(d.flag_times, res.flag_times)
    np.testing.assert_allclose(d.f_hat, res.f_hat, rtol=0, atol=1e-10)


@pytest.fixture(scope="module")
def s1_fast_log():
    """S1 simulated at 1e-4 (the loop at 10 kHz) and logged every step: a log to decimate."""
    scn = ff.paper.paper_scenario("S1", dt=1e-4)
    return scn, ff.simulate(scn, log_every=1)


@pytest.mark.parametrize("T", [1e-3, 2e-3, 5e-3, 1e-2])
def test_log_of_a_faster_loop_decimated_to_sensor_rates(s1_fast_log, T):
    """A 10 kHz loop's log decimated to 1 kHz .. 100 Hz: its input moved within each sample, which
    the pole-placed observer reads as a fault of p and delta; the robust gain with the input
    directions (theory §4.9) keeps that error out: gamma flagged within 2 T_d + one sample of the
    onset, p and delta healthy."""
    scn, res = s1_fast_log
    k = int(round(T / 1e-4))
    y, u = res.y[::k], res.u[::k]
    rob = ff.design_observer(scn.plant, scn.monitored, dt=T, gain_synthesis="robust", robust_input_weight=100.0)
    d = ff.diagnose(rob, y, u, theta=scn.theta)
    assert 4.0 <= d.flag_times[0] <= 4.0 + 2 * rob.T_d + T + 1e-9
    assert np.isnan(d.flag_times[1]) and np.isnan(d.flag_times[2])
    q = rob.report.quantities["gain_synthesis"]
    assert q["input_weight"] == 100.0 and q["hinf_robust"] < q["hinf_pole_placed"]
    placed = ff.diagnose(ff.design_observer(scn.plant, scn.monitored, dt=T), y, u, theta=scn.theta)
    assert np.isfinite(placed.flag_times[1:]).any()          # the failure the robust gain removes


@pytest.mark.parametrize("name, sensor", [("S2", 1), ("S3", 2), ("S6", 2)])
def test_other_faults_in_a_decimated_log(name, sensor):
    """The same on the stuck, bias and dropout scenarios at 100 Hz: only the faulty sensor flagged,
    at the simulation's flag time to one sample (theory §4.9; the pole-placed observer flags the
    others too)."""
    scn = ff.paper.paper_scenario(name, dt=1e-4)
    res = ff.simulate(scn, log_every=1)
    T = 1e-2
    k = int(round(T / 1e-4))
    rob = ff.design_observer(scn.plant, scn.monitored, dt=T, gain_synthesis="robust", robust_input_weight=100.0)
    d = ff.diagnose(rob, res.y[::k], res.u[::k], theta=scn.theta)
    assert abs(d.flag_times[sensor] - res.flag_times[sensor]) <= T + 1e-9
    assert np.isnan(np.delete(d.flag_times, sensor)).all()


def test_robust_input_weight_needs_the_robust_gain(paper):
    with pytest.raises(ParameterError, match="gain_synthesis='robust'"):
        ff.design_observer(paper, ["gamma", "p", "delta"], dt=1e-3, robust_input_weight=10.0)


def test_design_report_states_the_slowest_sample_time(paper):
    obs = ff.design_observer(paper, ["gamma", "p", "delta"], dt=1e-3)
    q = obs.report.quantities
    dt_max = q["max_sample_time_s"]
    assert 1e-3 < dt_max < 1.0
    (chk,) = [c for c in obs.report.checks if c.name == "sampled error system stable at dt"]
    assert chk.passed and chk.value == pytest.approx(discrete_error_radius(paper, obs.aug, obs.L, 1e-3))
    # the bound is the loop gain at rho_min or the stability of the sampled error system, whichever is first
    assert dt_max <= 2.0 / (obs.kappa + obs.aug.a_f * obs.rho_min / obs.delta) + 1e-15
    assert discrete_error_radius(paper, obs.aug, obs.L, 0.999 * dt_max) < 1.0
    with pytest.raises(DesignError, match="slowest sample time"):
        ff.design_observer(paper, ["gamma", "p", "delta"], dt=1.5 * dt_max)


def test_paper_rate_keeps_the_reference_figures():
    """At 1e-4 the exact truth moves the S1 figures by less than the theory §8 tolerances."""
    scn = ff.paper.paper_scenario("S1", dt=1e-4)
    assert scn.discretisation == "zoh"
    res, base = ff.simulate(scn), ff.simulate(scn.fault_free())
    m = ff.evaluate(res, base, windows=ff.paper.paper_windows(res.scenario))
    assert m.windows[0]["rms_error"] == pytest.approx(0.0066, abs=5e-4)
    assert m.t_recover_s == pytest.approx(1.24, abs=0.05)
    assert m.t_detect_s == pytest.approx(4.02, abs=0.005)


def test_scenario_discretisation_is_validated(paper):
    with pytest.raises(ParameterError, match="discretisation must be one of"):
        ff.Scenario(plant=paper, discretisation="rk4")
    assert ff.Scenario(plant=paper, dt=2e-3).sample_time == 2e-3
