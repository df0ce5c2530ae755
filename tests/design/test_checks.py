"""Existence checks (theory §3-§5) with the failing condition named, and the controller's design
errors and gains: LQR error dynamics, a two-input ISMC on a literature plant.  Log replay:
tests/sim/test_diagnose.py; the check/design/diagnose commands: tests/cli/test_cli_commands.py."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.checks import check_existence, check_per_sensor_module
from forklift_ftc.errors import DesignError, ParameterError

from tests.helpers import MON, quadruple_tank


def test_existence_checks_pass_on_the_paper_plant():
    rep = check_existence(ff.paper.paper_plant(), MON)
    assert rep.passed
    assert [c.name for c in rep.checks] == ["rank(Cb Fb) = rank(Fb) = q", "invariant zeros of (Ab, Fb, Cb) stable",
                                            "(A, C_healthy) observable", "(A, B) controllable"]


def test_paper_literal_per_sensor_module_is_infeasible_with_reason():
    """theory §4.2: the zeros of the per-sensor module are eig(A), which includes +0.625."""
    plant = ff.paper.paper_plant()
    for s in MON:
        rep = check_per_sensor_module(plant, s)
        assert not rep.passed
        z = np.sort_complex(rep.quantities["invariant_zeros"])
        np.testing.assert_allclose(z, np.sort_complex(np.linalg.eigvals(plant.A)), atol=1e-6)
        failed = rep.failed()[0]
        assert failed.name.startswith("invariant zeros") and "0.625" in failed.detail


def test_all_sensors_monitored_fails_with_remedy():
    rep = check_existence(ff.paper.paper_plant(), ff.paper.paper_plant().sensor_names)
    assert not rep.passed
    assert any("leave at least one sensor" in c.detail for c in rep.failed())


def test_uncontrollable_plant_is_named():
    # the second state is driven by nothing and not coupled: uncontrollable mode -3
    pl = ff.LinearPlant(A=[[-1.0, 0.0], [0.0, -3.0]], B=[[1.0], [0.0]], C=np.eye(3, 2) + np.eye(3, 2, -1),
                        sensor_names=["a", "b", "c"])
    rep = check_existence(pl, ["a"])
    bad = {c.name: c for c in rep.failed()}
    assert "(A, B) controllable" in bad
    assert "-3" in bad["(A, B) controllable"].detail


def test_unobservable_by_healthy_sensors_names_the_mode():
    # healthy sensor sees only state 1; state 2 (mode -4) is invisible -> unstable? no: stable zero -4
    pl = ff.LinearPlant(A=[[-1.0, 0.0], [0.0, -4.0]], B=[[1.0], [1.0]], C=[[1.0, 0.0], [0.0, 1.0]],
                        sensor_names=["s1", "s2"])
    rep = check_existence(pl, ["s2"])
    names = {c.name: c for c in rep.checks}
    assert names["invariant zeros of (Ab, Fb, Cb) stable"].passed          # the zero -4 is stable
    obs = names["(A, C_healthy) observable"]
    assert not obs.passed and "-4" in obs.detail
    with pytest.raises(DesignError) as info:
        ff.design_observer(pl, ["s2"], dt=1e-3, poles=(-8, -9))
    assert "observable" in info.value.condition


def test_lqr_gains_satisfy_the_riccati_contract():
    import scipy.linalg as sla

    plant = ff.paper.paper_plant()
    Q, R = np.eye(6) * 10.0, np.array([[0.01]])
    c = ff.design_controller(plant, monitored=MON, error_lqr=(Q, R))
    X = sla.solve_continuous_are(c.As, plant.B, Q, R)
    np.testing.assert_allclose(c.K, np.linalg.solve(R, plant.B.T @ X), rtol=1e-9)
    assert np.linalg.eigvals(c.As - plant.B @ c.K).real.max() < 0
    with pytest.raises(ParameterError, match="positive"):
        ff.design_controller(plant, monitored=MON, error_lqr=(-np.eye(6), R))


def test_faulty_loop_failure_names_sensor_and_mode():
    plant = ff.paper.paper_plant()
    with pytest.raises(DesignError, match="delta_dot at gain 0") as info:
        ff.design_controller(plant, monitored=plant.sensor_names, faulty_loop_synthesis="none")
    assert "+1.680" in str(info.value)
    # by default the search of theory §5.9 replaces the pole-placed gain that fails the check
    ctrl = ff.design_controller(plant, monitored=plant.sensor_names)
    q = ctrl.report.quantities["faulty_loop_synthesis"]
    assert q["method"].startswith("search") and q["max_re_eig_pole_placed"]["delta_dot x0"] > 1.6
    Ci = np.linalg.inv(plant.C)
    for i in range(6):
        for g in (0.0, 0.3):
            M = np.eye(6)
            M[i, i] = g
            assert np.linalg.eigvals(plant.A - plant.B @ ctrl.K_tot @ Ci @ M @ plant.C).real.max() < 0


def test_uncontrollable_plant_is_a_design_error():
    pl = ff.LinearPlant(A=[[-1.0, 0.0], [0.0, -3.0]], B=[[1.0], [0.0]], C=np.eye(2), sensor_names=["a", "b"])
    with pytest.raises(DesignError, match="not controllable") as info:
        ff.design_controller(pl, monitored=["a"], reference_poles=(-1, -2), error_poles=(-3, -4))
    assert info.value.condition == "(A, B) controllable"


def test_multi_input_ismc_on_a_literature_plant():
    """Two-input ISMC (default surface S_s = pinv(B), S_s B = I) on the linearised quadruple-tank process
    (``helpers.quadruple_tank``, Johansson 2000, operating point P-).  All four levels are
    measured; a fifth sensor (tank-1 + tank-3 level sum) gives the redundancy the observer needs.
    The corrected measurement named: with these poles its loop is stable for h3 only up to a gain
    of 1.04, so the default would feed back the estimate (theory §5.9)."""
    pl = quadruple_tank()
    # h1 is seen by no other level (nothing flows into h1's sensors): monitoring it needs an extra
    # sensor; with the four level sensors, monitor h3 (it feeds h1, so h1, h2, h4 observe it)
    ctrl = ff.design_controller(pl, monitored=["h3"], reference_poles=(-0.1, -0.12, -0.14, -0.16),
                                error_poles=(-0.3, -0.35, -0.4, -0.45), tracked=("h1", "h2"), T_r=150.0,
                                tau=0.05, kappa_th=0.01, state_source="measurement")
    np.testing.assert_allclose(ctrl.Ss @ pl.B, np.eye(2), atol=1e-12)
    assert ctrl.report.quantities["defaults"]["source"].startswith("derived")
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(ctrl.As - pl.B @ ctrl.K).real), [-0.45, -0.4, -0.35, -0.3])
    dc = -np.linalg.solve(ctrl.As, ctrl.Bs)[[0, 1]]          # unit DC gain from r to the tracked levels
    np.testing.assert_allclose(dc, np.eye(2), atol=1e-9)
    obs = ff.design_observer(pl, ["h3"], dt=1e-2, poles=(-1.0, -1.1, -1.2, -1.3), kappa=5.0)
    scn = ff.Scenario(plant=pl, monitored=["h3"], controller="ismc", theta=None, horizon=300.0, dt=1e-2, T_r=150.0,
                      reference=(ff.Step(10.0, 300.0, 1.0, 0), ff.Step(10.0, 300.0, 0.5, 1)),
                      faults=(ff.faults.Bias("h3", value=0.5, start=100.0),))
    ftc = ff.simulate(scn, observer=obs, controller=ctrl, log_every=100)
    off = ff.simulate(scn.replace(controller="noftc"), observer=obs, controller=ctrl.with_variant("noftc"),
                      log_every=100)
    assert ftc.flag_times[0] == pytest.approx(100.0, abs=0.5)
    np.testing.assert_allclose(ftc.x[-1, :2], [1.0, 0.5], atol=2e-3)       # both levels tracked after T_r
    assert np.abs(off.x[-1, :2] - [1.0, 0.5]).max() > 0.3                 # without FTC they drift away
    assert ftc.f_hat[-1, 0] == pytest.approx(0.5, abs=5e-3)
    # with the extra sum sensor, h1 itself can be monitored, open loop
    C5 = np.vstack([np.eye(4), [1.0, 0.0, 1.0, 0.0]])
    pl5 = pl.replace(C=C5, sensor_names=["h1", "h2", "h3", "h4", "h13"])
    obs5 = ff.design_observer(pl5, ["h1"], dt=1e-2, poles=(-1.0, -1.1, -1.2, -1.3), kappa=5.0)
    scn5 = ff.Scenario(plant=pl5, monitored=["h1"], controller=None, theta=None, horizon=200.0, dt=1e-2,
                       reference=(ff.Step(0.0, 200.0, 1.0, 0), ff.Step(0.0, 200.0, 0.5, 1)),
                       faults=(ff.faults.Bias("h1", value=0.5, start=100.0),))
    res = ff.simulate(scn5, observer=obs5, log_every=10)
    assert np.abs(res.f_hat[res.t > 180.0, 0] - 0.5).max() < 0.005


def test_sensors_that_see_every_state_make_a_stiff_plant_observable():
    """A fast mode at -1e20 beside one at -2: C alone has rank n, so (A, C) is observable; the
    observability matrix's powers of A (entries 1e20) used to swamp C's rows and give rank 1."""
    from forklift_ftc.design.checks import obsv_rank

    A = np.array([[-1e20, 1.0], [-0.02, -2.0]])
    C = np.array([[0.0, 1.0], [1.0, 1.0]])
    assert obsv_rank(A, C) == 2
    assert obsv_rank(np.diag([-1.0, -2.0]), np.array([[1.0, 0.0]])) == 1     # and a rank-deficient pair stays so


def test_observability_by_the_staircase_agrees_with_the_pbh_test():
    """``random-0-44`` (10 states, modes 0.3-17 rad/s, 11 sensors) with y1 monitored: the rank of
    the observability matrix read 6 of 10 (C A^9 swamps C), so the existence check refused a plant
    whose healthy sensors see every mode (the PBH test finds no unobservable mode).  The staircase
    gives 10; a sensor set that misses a mode is still found unobservable."""
    from forklift_ftc.design.checks import obsv_rank, unobservable_modes
    from forklift_ftc.models.random_plants import random_plants

    pl = next(r.plant for r in random_plants(0, 45) if r.plant.name == "random-0-44")
    C_h = pl.C[1:]
    assert pl.n_states == 10 and obsv_rank(pl.A, C_h) == 10 and unobservable_modes(pl.A, C_h).size == 0
    assert ff.check_existence(pl, ["y1"]).passed
    A = np.diag([-0.3, -1.0, -17.0])                 # the third mode unseen by the sensor
    A[0, 1] = 1.0
    C = np.array([[1.0, 0.0, 0.0]])
    assert obsv_rank(A, C) == 2 and np.allclose(unobservable_modes(A, C), [-17.0])


def test_a_double_eigenvalue_with_one_input_is_uncontrollable_by_the_staircase_and_pbh():
    """Two modes at the same eigenvalue (two independent eigenvectors) cannot both be moved by one
    input: ``random-5-10`` of the sweep (10 states, its unstable real mode drawn twice) is
    uncontrollable by the PBH test and by the staircase, as a diagonal example is."""
    from forklift_ftc.design.checks import ctrb_rank, uncontrollable_modes
    from forklift_ftc.models.random_plants import random_plants

    pl = next(r.plant for r in random_plants(5, 11) if r.plant.name == "random-5-10")
    assert ctrb_rank(pl.A, pl.B) < 10 and uncontrollable_modes(pl.A, pl.B).size > 0
    A = np.diag([-1.0, -1.0, -3.0])
    assert ctrb_rank(A, np.array([[1.0], [1.0], [1.0]])) == 2
    assert ctrb_rank(A, np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])) == 3
