"""Forklift model family across speed and load, the gain schedule, and fixed vs scheduled."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.forklift.schedule import ScheduledDesign, design_schedule, observer_from_gain
from forklift_ftc.errors import ArgumentTypeError, DesignError, ParameterError
from forklift_ftc.forklift.family import (LOAD_MAX, UnstableOperatingPointWarning, axle_loads, bicycle_critical_speed,
                                        critical_speed, family_plant, forklift_family, forklift_params,
                                        understeer_gradient)
from forklift_ftc.paper.scheduling import MONITORED, compare_fixed_vs_scheduled

from tests.helpers import eig_distances

BASE_V = 10.0 / 3.6
NO_FAULTY_LOOP_CHECK = {"check_faulty_loops": False}


@pytest.fixture(scope="module")
def schedule():
    """Default grid (1..4 m/s x 0..3500 kg) at dt = 1e-3, faulty-loop check reported, not enforced."""
    return design_schedule(monitored=MONITORED, dt=1e-3, controller_options=NO_FAULTY_LOOP_CHECK)


# ----------------------------------------------------------------------------------------------
# family: base point, physics, stability, validation
# ----------------------------------------------------------------------------------------------

def test_base_point_reproduces_identified_truck_exactly():
    p = forklift_params(BASE_V, 0.0)
    assert p == ff.forklift.ForkliftParams()
    fam = family_plant(BASE_V, 0.0)
    ref = ff.forklift.forklift_plant(ff.forklift.ForkliftParams())
    assert np.array_equal(fam.A, ref.A) and np.array_equal(fam.B, ref.B) and np.array_equal(fam.H, ref.H)
    assert np.max(np.abs(fam.A - ff.paper.paper_plant().A)) <= 1e-4
    phys = family_plant(BASE_V, 0.0, aligning_sign=-1)
    assert np.array_equal(phys.A, ff.forklift.forklift_plant(aligning_sign=-1).A)


def test_load_changes_mass_cg_and_inertia_as_documented():
    p0, p = forklift_params(2.0, 0.0), forklift_params(2.0, 3500.0)
    assert p.M == p0.M + 3500 and p.Ms == p0.Ms + 3500
    x_L = p0.a + 0.95
    x_c = 3500 * x_L / p.M
    assert p.a == pytest.approx(p0.a - x_c) and p.b == pytest.approx(p0.b + x_c)
    assert p.a + p.b == pytest.approx(p0.a + p0.b)                    # wheelbase kept
    assert p.h == pytest.approx((p0.Ms * p0.h + 3500 * 0.40) / p.Ms)  # load 0.40 m above the roll axis
    assert p.Ix == pytest.approx(p0.Ix + 3500 * 0.40 ** 2)
    assert p.Iz == pytest.approx(p0.Iz + p0.M * 3500 / p.M * x_L ** 2)
    assert (p.k1, p.k2, p.aligning_gain) == (p0.k1, p0.k2, p0.aligning_gain)   # default: tyres kept
    # monotone in the load; the CG moves towards the steered axle, which carries more
    prev = forklift_params(2.0, 0.0)
    for lk in np.linspace(250, LOAD_MAX, 14):
        q = forklift_params(2.0, float(lk))
        assert q.M > prev.M and q.Ms > prev.Ms and q.Ix > prev.Ix and q.Iz > prev.Iz
        assert q.a < prev.a and q.b > prev.b and q.h > prev.h
        assert axle_loads(q)[0] > axle_loads(prev)[0]
        assert sum(axle_loads(q)) == pytest.approx(q.M * q.g)
        assert understeer_gradient(q) > understeer_gradient(prev)
        prev = q


def test_tyre_load_scaling_keeps_the_understeer_gradient():
    p0 = forklift_params(2.0, 0.0, tyre_load_exponent=1.0)
    p = forklift_params(2.0, 3500.0, tyre_load_exponent=1.0)
    assert understeer_gradient(p) == pytest.approx(understeer_gradient(p0), rel=1e-12)
    assert p.k1 / p0.k1 == pytest.approx(axle_loads(p)[0] / axle_loads(p0)[0])
    assert p.aligning_gain / p0.aligning_gain == pytest.approx(p.k1 / p0.k1)


def test_critical_speed_and_stability_check():
    empty, full = forklift_params(1.0, 0.0), forklift_params(1.0, 3500.0)
    assert understeer_gradient(empty) == pytest.approx(-0.0715, abs=5e-4)        # theory §1.2
    assert bicycle_critical_speed(empty) == pytest.approx(5.0, abs=0.03)
    vc = critical_speed(empty)
    assert 4.9 < vc < bicycle_critical_speed(empty)
    assert critical_speed(full) == math.inf and bicycle_critical_speed(full) == math.inf
    with pytest.raises(ParameterError, match=r"v = 5\.1 m/s .*critical speed"):
        forklift_params(5.1, 0.0)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        forklift_params(5.1, 0.0, allow_unstable=True)
    assert any(issubclass(w.category, UnstableOperatingPointWarning) for w in rec)
    forklift_params(6.0, 3500.0)                              # the loaded truck understeers
    for v in np.linspace(1.0, 4.0, 7):                        # the 4-state model is stable on the family range
        for lk in (0.0, 1750.0, 3500.0):
            assert np.linalg.eigvals(ff.forklift.lateral_model(forklift_params(float(v), lk)).A).real.max() < 0


@pytest.mark.parametrize("load", [0.0, 3500.0])
def test_eigenvalues_are_continuous_in_speed(load):
    def worst_jump(dv):
        vs = np.arange(1.0, 4.9, dv)
        eig = [np.linalg.eigvals(family_plant(float(v), load).A) for v in vs]
        return max(float((eig_distances(e1, e0) / np.maximum(1.0, np.abs(e0))).max()) for e0, e1 in zip(eig, eig[1:]))

    # no jumps: the largest relative change per step is small and shrinks with the step (at
    # least like sqrt(dv), the rate where two real eigenvalues meet and become a complex pair)
    coarse, fine = worst_jump(0.01), worst_jump(0.005)
    assert coarse < 0.1
    assert fine < 0.75 * coarse


def test_family_grid():
    fam = forklift_family((1.5, 4.0), (0, 3500))
    assert list(fam) == [(1.5, 0.0), (1.5, 3500.0), (4.0, 0.0), (4.0, 3500.0)]
    assert all(isinstance(p, ff.LinearPlant) and p.A.shape == (6, 6) for p in fam.values())
    np.testing.assert_array_equal(fam[(4.0, 3500.0)].A, ff.forklift.forklift_plant(forklift_params(4.0, 3500.0)).A)
    # row 6 carries -s k_al a / v for the point's own a and v
    p = forklift_params(4.0, 3500.0)
    assert fam[(4.0, 3500.0)].A[5, 0] == pytest.approx(-p.aligning_gain * p.a / 4.0)


@pytest.mark.parametrize("kwargs, name", [
    (dict(v=2.0, load_kg=-1.0), "load_kg"),
    (dict(v=2.0, load_kg=3500.1), "load_kg"),
    (dict(v=0.0, load_kg=0.0), "v"),
    (dict(v=-1.0, load_kg=0.0), "v"),
    (dict(v=6.5, load_kg=3500.0), "v"),
    (dict(v=2.0, load_kg=3500.0, load_height=1.5), "load_height"),     # roll divergence
    (dict(v=2.0, load_kg=3500.0, load_ahead=3.0), "load_kg"),          # tips forward
    (dict(v=2.0, load_kg=0.0, load_ahead=-0.1), "load_ahead"),
    (dict(v=2.0, load_kg=0.0, tyre_load_exponent=2.0), "tyre_load_exponent"),
])
def test_invalid_operating_points_name_the_parameter(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        forklift_params(**kwargs)


def test_invalid_types():
    with pytest.raises(ArgumentTypeError, match="load_kg"):
        forklift_params(2.0, "full")
    with pytest.raises(ArgumentTypeError, match="base"):
        forklift_params(2.0, 0.0, base="truck")
    with pytest.raises(ParameterError, match="speeds"):
        forklift_family([], [0.0])


# ----------------------------------------------------------------------------------------------
# schedule
# ----------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_schedule_at_grid_point_is_the_grid_design(schedule):
    assert isinstance(schedule, ScheduledDesign) and schedule.shape == (7, 5)
    i, j = schedule.speeds.index(4.0), schedule.loads.index(3500.0)
    for method in ("bilinear", "nearest"):
        pt = schedule.at(4.0, 3500.0, method=method)
        assert pt.method == "grid" and pt.note == ""
        assert pt.observer is schedule.observers[i][j] and pt.controller is schedule.controllers[i][j]
        assert pt.plant is schedule.plants[i][j]
    direct = ff.design_observer(family_plant(4.0, 3500.0), MONITORED, dt=1e-3)
    np.testing.assert_array_equal(pt.observer.L, direct.L)
    np.testing.assert_array_equal(pt.plant.A, family_plant(4.0, 3500.0).A)


@pytest.mark.slow
def test_interpolated_design_meets_its_contract(schedule):
    v, load = 3.25, 3000.0
    pt = schedule.at(v, load)
    assert pt.method == "bilinear" and not pt.fell_back
    assert sum(w for _, w in pt.corners) == pytest.approx(1.0) and len(pt.corners) == 4
    np.testing.assert_array_equal(pt.plant.A, family_plant(v, load).A)      # the point's own model
    obs, ctrl, aug = pt.observer, pt.controller, pt.observer.aug
    Ao = aug.Ab - obs.L @ aug.Cb
    assert np.linalg.eigvals(Ao).real.max() < 0
    assert np.linalg.norm(obs.P @ aug.Fb - aug.Cb.T @ obs.D.T) <= 1e-8 * np.linalg.norm(obs.P)
    Q = -(Ao.T @ obs.P + obs.P @ Ao)
    assert np.linalg.eigvalsh(0.5 * (Q + Q.T)).min() > 0
    np.testing.assert_allclose(obs.Dt, aug.FS.T, atol=1e-12)                  # Algorithm A: Dt = F_S^T
    Wf = np.linalg.pinv(aug.Cb @ aug.Fb) @ aug.Cb @ (obs.L - aug.Ab @ aug.Cb.T)
    np.testing.assert_allclose(obs.Wf, Wf)
    # Lo and the controller gains are the weighted corner averages
    idx = {(sv, sl): (schedule.speeds.index(sv), schedule.loads.index(sl)) for (sv, sl), _ in pt.corners}
    Lo = sum(w * schedule.observers[idx[c][0]][idx[c][1]].report.quantities["Lo_columns_healthy"] for c, w in pt.corners)
    K0 = sum(w * schedule.controllers[idx[c][0]][idx[c][1]].K0 for c, w in pt.corners)
    np.testing.assert_allclose(obs.report.quantities["Lo_columns_healthy"], Lo)
    np.testing.assert_allclose(ctrl.K0, K0)
    # derived controller quantities recomputed on the point's model
    np.testing.assert_allclose(ctrl.As, pt.plant.A - pt.plant.B @ ctrl.K0)
    assert np.linalg.eigvals(ctrl.As).real.max() < 0
    assert np.linalg.eigvals(ctrl.As - pt.plant.B @ ctrl.K).real.max() < 0
    dc = -(np.linalg.solve(ctrl.As, pt.plant.B @ ctrl.N0))[4, 0]              # unit DC gain r -> delta
    assert dc == pytest.approx(1.0)
    failed = {c.name for c in pt.report.failed()}
    assert failed <= {"faulty loops before T_r Hurwitz"}                     # reported, not enforced here


@pytest.mark.slow
def test_failed_interpolation_falls_back_to_nearest(schedule):
    pt = schedule.at(1.25, 250.0)           # light, slow truck: K0 changes fastest between grid points
    assert pt.fell_back and pt.method == "nearest" and pt.requested == "bilinear"
    assert "fell back" in pt.note and "A - B K0 is not Hurwitz" in pt.note
    assert pt.report.checks[0].name == "bilinear interpolation meets the design contract"
    assert not pt.report.checks[0].passed
    near = schedule.at(1.25, 250.0, method="nearest")
    assert pt.observer is near.observer and pt.controller is near.controller
    assert near.corners[0][0] == (1.0, 0.0)                                   # ties go to the lower value


@pytest.mark.slow
def test_observer_from_gain_rejects_a_destabilising_gain(schedule):
    tmpl = schedule.observers[0][0]
    Lo = np.zeros_like(tmpl.report.quantities["Lo_columns_healthy"])
    obs, why = observer_from_gain(family_plant(4.0, 0.0), Lo, tmpl)   # printed sign: A is unstable
    assert obs is None and "not Hurwitz" in why


def test_scheduled_observer_is_design_observer_at_every_point():
    """Issue 24: the schedule's observer, at a grid point and between two, is design_observer at
    the point's plant with the schedule's options and the point's Lo: the same steps 3-7 (Wf by
    fhat_mode "dc"), the same checks and pass/fail, and the threshold the options ask for."""
    opts = {"fhat_mode": "dc", "uncertainty": {"noise_sd": 1e-3}}
    sched = design_schedule((3.0, 3.5), (3500.0,), monitored=MONITORED, dt=1e-3, observer_options=opts,
                            controller_options=NO_FAULTY_LOOP_CHECK)
    grid, mid = sched.grid_point(0, 0), sched.at(3.25, 3500.0)
    assert mid.method == "bilinear" and len(mid.corners) == 2
    placed = None
    for pt in (grid, mid):
        obs = pt.observer
        Lo = obs.report.quantities["Lo_columns_healthy"]
        ref = ff.design_observer(pt.plant, MONITORED, dt=1e-3, Lo=Lo, **opts)
        for k in ("L", "P", "D", "Dt", "Wf"):
            np.testing.assert_allclose(getattr(obs, k), getattr(ref, k), rtol=1e-12,
                                       atol=1e-12 * np.abs(getattr(ref, k)).max(), err_msg=k)
        placed = obs if pt is grid else ff.design_observer(pt.plant, MONITORED, dt=1e-3, **opts)
        for d in (ref, placed):
            assert [(c.name, bool(c.passed)) for c in obs.report.checks] == \
                   [(c.name, bool(c.passed)) for c in d.report.checks]
            assert (obs.threshold is None, obs.parity is None) == (d.threshold is None, d.parity is None) == (False, True)
            assert (obs.fhat_mode, obs.rho_max, obs.rho0, obs.kappa, obs.J) == (d.fhat_mode, d.rho_max, d.rho0, d.kappa, d.J)
        aug = obs.aug                                     # "dc": Wf = G^+, G the DC gain from f - nu to e_y
        G = -aug.Cb @ np.linalg.solve(aug.Ab - obs.L @ aug.Cb, aug.Fb)
        np.testing.assert_allclose(obs.Wf, np.linalg.pinv(G), rtol=1e-9, atol=1e-9 * np.abs(obs.Wf).max())
    assert not np.allclose(mid.observer.L, placed.L)     # between grid points: the interpolated Lo, not a placed one
    obs, why = observer_from_gain(mid.plant, mid.observer.report.quantities["Lo_columns_healthy"],
                                  sched.observers[0][0], options=opts, title="t")
    assert why == "" and obs.report.title == "t" and obs.threshold is not None
    np.testing.assert_allclose(obs.L, mid.observer.L, rtol=1e-12, atol=1e-12 * np.abs(obs.L).max())


@pytest.mark.slow
def test_schedule_validation(schedule):
    with pytest.raises(ParameterError, match="v must lie within the schedule grid"):
        schedule.at(4.5, 0.0)
    with pytest.raises(ParameterError, match="load_kg must lie within"):
        schedule.at(2.0, -10.0)
    with pytest.raises(ParameterError, match="method"):
        schedule.at(2.0, 0.0, method="cubic")
    with pytest.raises(ParameterError, match="strictly increasing"):
        design_schedule((2.0, 1.0), (0.0,), monitored=MONITORED, dt=1e-3)
    with pytest.raises(ParameterError, match="observer_options"):
        design_schedule((2.0,), (0.0,), monitored=MONITORED, dt=1e-3, observer_options={"dt": 1e-4})
    # the mandatory §5.5 check fails on the grid with the pole-placed default: named grid point
    with pytest.raises(DesignError, match=r"grid point v = 1 m/s, load_kg = 0 kg.*faulty loop"):
        design_schedule(monitored=MONITORED, dt=1e-3, controller_options={"faulty_loop_synthesis": "none"})
    assert (4.0, 3500.0, "faulty loops before T_r Hurwitz") in schedule.failed_checks()


# ----------------------------------------------------------------------------------------------
# fixed paper design vs scheduled design on the loaded truck
# ----------------------------------------------------------------------------------------------

def test_scheduled_beats_fixed_at_4_mps_full_load_s1():
    sched = design_schedule((3.5, 4.0), (2625.0, 3500.0), monitored=MONITORED, dt=1e-3,
                            controller_options=NO_FAULTY_LOOP_CHECK)
    cmp = compare_fixed_vs_scheduled(scenarios=("S1",), speeds=(4.0,), load_kg=3500.0, dt=1e-3, schedule=sched)
    case = cmp.case("S1", 4.0)
    fx, sc = case.fixed, case.scheduled
    assert sc.status == "ok" and sc.method == "grid"
    assert case.scheduled_better_rms
    assert sc.rms_error[0] < 0.005 < 0.1 < fx.rms_error[0]
    assert sc.t_detect_s == pytest.approx(4.02, abs=0.01) and sc.t_recover_s is not None and sc.t_recover_s < 3
    assert not sc.metrics.false_flags
    # the fixed design falsely flags every channel before the 4 s onset and never recovers
    assert len(fx.metrics.false_flags) == 3 and fx.t_recover_s is None
    # its model error is in the vehicle rows (gamma, p), not the steering row
    rows = np.array(fx.model_error_rows)
    assert rows.argmax() == 0 and rows[3] > rows[5] and rows[2] == rows[4] == 0.0
    assert sc.model_error_rows == (0.0,) * 6
    json.dumps(cmp.to_dict())
    assert "S1" in cmp.table()
