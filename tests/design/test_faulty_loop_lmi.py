"""Faulty loops kept stable by design (issue 14, item 3; theory §5.9): the LMI for simultaneous
stabilisation of the nominal loop and every monitored sensor at gain 0 and 0.3 before T_r."""

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.faulty_lmi import loop_cases, synthesise_faulty_loop_gain
from forklift_ftc.faults import Bias, Gain


def unstable3():
    """A constructed 3-state, single-input plant with one unstable mode (eig(A) = {+2.04, -0.63,
    -1.81}), all states measured (C = I3); with y2 monitored the pole-placed defaults of §5.7 lose
    the loop when y2 is lost (+9.23) or at 0.3 (+4.76), though a gain exists that keeps all three
    loops stable (found by the LMI)."""
    A = [[0.5, 1.6, -2.3], [0.3, -1.1, 0.6], [-1.3, -0.5, 0.2]]
    B = [[0.6], [0.1], [-0.8]]
    return ff.LinearPlant(A=A, B=B, C=np.eye(3), state_names=("x1", "x2", "x3"), input_names=("u",),
                          sensor_names=("y1", "y2", "y3"), name="unstable3")


def unseen_when_lost():
    """Two decoupled modes, +1 and -1, one input driving both, both measured: the unstable mode is
    seen by y1 only, so with y1 lost no feedback of the remaining sensor can stabilise it."""
    return ff.LinearPlant(A=np.diag([1.0, -1.0]), B=[[1.0], [1.0]], C=np.eye(2), state_names=("a", "b"),
                          input_names=("u",), sensor_names=("y1", "y2"), name="unseen-when-lost")


def _loops(plant, K_tot, mon, gains=(0.0, 0.3)):
    return {lab: float(np.linalg.eigvals(plant.A - plant.B @ K_tot @ np.linalg.inv(plant.C) @ M @ plant.C).real.max())
            for lab, _, _, M in loop_cases(plant, mon, gains)}


def test_lyapunov_structure_turns_every_loop_into_an_lmi():
    """The algebra of §5.9: Q = C^-1 D C^-T with D diagonal on the monitored sensors gives
    Gamma_i Q = Q Gamma_i^T, so (A - B K Gamma_i) Q = A Q - B (K Q) Gamma_i^T."""
    rng = np.random.default_rng(0)
    n, mon = 4, [1, 3]
    C = rng.normal(size=(n, n))
    D = np.diag(rng.uniform(1, 2, n))
    D[0, 2] = D[2, 0] = 0.4                                  # a free block on the unmonitored sensors
    Ci = np.linalg.inv(C)
    Q = Ci @ D @ Ci.T
    for i in mon:
        for g in (0.0, 0.3):
            M = np.eye(n)
            M[i, i] = g
            G = Ci @ M @ C
            np.testing.assert_allclose(G @ Q, Q @ G.T, atol=1e-12)
            np.testing.assert_allclose(np.linalg.solve(Q, G @ Q), G.T, atol=1e-10)


def test_lmi_stabilises_loops_that_pole_placement_loses():
    plant = unstable3()
    with pytest.raises(ff.DesignError, match="sensor y2 at gain 0 gives max Re eig"):
        ff.design_controller(plant, monitored=["y2"], T_r=8.0, faulty_loop_synthesis="none")
    for mode in ("lmi", "search", "auto"):
        ctrl = ff.design_controller(plant, monitored=["y2"], T_r=8.0, faulty_loop_synthesis=mode)
        assert ctrl.report.passed
        q = ctrl.report.quantities["faulty_loop_synthesis"]
        alpha = q["alpha"]
        assert alpha == pytest.approx(0.1 * np.abs(np.linalg.eigvals(plant.A)).max())
        assert q["max_re_eig_pole_placed"]["y2 x0"] > 9 and q["max_re_eig_pole_placed"]["y2 x0.3"] > 4
        loops = _loops(plant, ctrl.K_tot, [1])
        assert set(loops) == {"nominal", "y2 x0", "y2 x0.3"}
        accepted = q.get("alpha_accepted", alpha)          # the search with the default alpha accepts 0.01 omega_p
        assert all(v <= -accepted * 0.99 for v in loops.values())
        # K0 from the reference poles; the error dynamics are eig(A - B K_tot)
        np.testing.assert_allclose(ctrl.As, plant.A - plant.B @ ctrl.K0)
        np.testing.assert_allclose(np.sort_complex(q["error_poles"]),
                                   np.sort_complex(np.linalg.eigvals(plant.A - plant.B @ ctrl.K_tot)), atol=1e-9)
        if mode == "lmi":
            assert q["solver"] == "CLARABEL" and q["norm_Y"] < 10
        else:                                                # 'auto' takes the search's answer first
            assert q["method"].startswith("search") and q["decay_reached"] == pytest.approx(-max(loops.values()))


@pytest.mark.parametrize("fault", [Gain("y2", start=1.0, gain=0.0), Gain("y2", start=1.0, gain=0.3),
                                   Bias("y2", 0.05, start=1.0)], ids=["lost", "gain0.3", "bias"])
def test_closed_loop_with_a_fault_before_T_r_stays_bounded(fault):
    plant = unstable3()
    copts = {"faulty_loop_synthesis": "lmi"}
    obs = ff.design_observer(plant, ["y2"], dt=1e-3)
    ctrl = ff.design_controller(plant, monitored=["y2"], T_r=math.inf, **copts)
    scn = ff.Scenario(plant=plant, faults=(fault,), monitored=("y2",), dt=1e-3, horizon=40.0, theta=None,
                      T_r=math.inf, reference=(ff.Step(0.0, math.inf, 0.2),), controller_options=copts)
    res = ff.simulate(scn, observer=obs, controller=ctrl)
    assert res.status == "ok"
    late = res.t >= 30.0
    x = np.abs(res.x)
    assert np.isfinite(x).all() and x.max() < 10.0
    assert np.ptp(res.x[late], axis=0).max() < 1e-3                 # settled, not growing


def test_no_controller_exists_names_the_sensor_and_gain():
    plant = unseen_when_lost()
    with pytest.raises(ff.DesignError) as info:
        ff.design_controller(plant, monitored=["y1", "y2"], T_r=8.0, faulty_loop_synthesis="lmi")
    err = info.value
    assert err.condition == "faulty-loop LMI feasibility"
    assert err.details["blocking"] == ["y1 x0"] and err.details["why"] == "alone"
    assert "sensor y1 at gain 0" in str(err) and "no controller of this form exists" in str(err)
    assert err.details["no_controller"] == {"y1 x0": [1 + 0j]}
    # the other sensor is fine: y2 alone is kept stable
    ctrl = ff.design_controller(plant, monitored=["y2"], T_r=8.0, faulty_loop_synthesis="lmi")
    assert all(v < 0 for v in _loops(plant, ctrl.K_tot, [1]).values())


def test_conflicting_loops_are_named_when_each_alone_is_feasible():
    """The drop-one diagnosis: report the loops whose removal makes the rest feasible."""
    plant = unstable3()
    # decay rates the LMI cannot reach for y2 lost are reported as that loop (alone or together)
    with pytest.raises(ff.DesignError) as info:
        synthesise_faulty_loop_gain(plant, [1], (0.0, 0.3), alpha=5.0)
    assert info.value.details["blocking"] and info.value.details["why"] in ("alone", "together", "jointly")
    assert "alpha = 5" in str(info.value)


def test_auto_keeps_a_passing_pole_placed_design_and_none_changes_nothing():
    paper = ff.paper.paper_plant()
    ref = ff.design_controller(paper, monitored=["gamma", "p", "delta"], T_r=8.0, faulty_loop_synthesis="none")
    default = ff.design_controller(paper, monitored=["gamma", "p", "delta"], T_r=8.0)
    np.testing.assert_array_equal(ref.K, default.K)
    auto = ff.design_controller(paper, monitored=["gamma", "p", "delta"], T_r=8.0, faulty_loop_synthesis="auto")
    np.testing.assert_array_equal(ref.K, auto.K)
    assert auto.report.quantities["faulty_loop_synthesis"]["method"].startswith("pole placement")
    assert "faulty_loop_synthesis" not in ref.report.quantities


def test_auto_with_checks_off_keeps_the_pole_placed_gain_and_reports():
    plant = unseen_when_lost()
    placed = ff.design_controller(plant, monitored=["y1"], T_r=8.0, check_faulty_loops=False)
    ctrl = ff.design_controller(plant, monitored=["y1"], T_r=8.0, check_faulty_loops=False,
                                faulty_loop_synthesis="auto")
    if placed.report.passed:                                  # pole placement cannot keep y1 lost either
        pytest.fail("the constructed plant should lose its unstable mode with y1")
    np.testing.assert_array_equal(ctrl.K, placed.K)
    q = ctrl.report.quantities["faulty_loop_synthesis"]
    assert q["blocking"] == ["y1 x0"] and "no controller" in q["verdict"]


@pytest.mark.parametrize("kw, pattern", [({"faulty_loop_synthesis": "yes"}, "must be one of"),
                                         ({"faulty_loop_synthesis": "lmi", "K": [[1.0, 1.0, 1.0]]}, "do not pass K"),
                                         ({"faulty_loop_synthesis": "lmi", "faulty_loop_alpha": -1.0}, "alpha")])
def test_option_validation(kw, pattern):
    with pytest.raises(ff.ParameterError, match=pattern):
        ff.design_controller(unstable3(), monitored=["y2"], T_r=8.0, **kw)
