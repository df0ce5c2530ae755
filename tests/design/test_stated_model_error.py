"""Designs for a stated model error.  The controller's gains (theory §5.10): the small-gain bound
is exact where it can be computed by hand, its verdict holds on the set's draws, the default gains
are replaced only where they do not tolerate the set and the poles are defaults, and a preset's
gains never.  The observer's gain (theory §4.9): the robust gain where the placed gain's error
bound fails for the set."""

from __future__ import annotations

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.controller import robust_stability_gain
from forklift_ftc.design.thresholds import UncertaintySet
from forklift_ftc.models.literature import mass_chain


def _ball(rng, shape, radius):
    G = rng.standard_normal(shape)
    return G * (radius / np.linalg.norm(G, 2))


@pytest.mark.parametrize("rA, rB", [(0.3, 0.0), (0.3, 0.2), (0.0, 0.5)])
def test_gain_of_a_first_order_loop_is_the_hand_value(rA, rB):
    """x' = -a x + u, u = -k x: gamma = ||(rA, rB k)|| ||(1, 1)|| / (a + k) (peak at w = 0), the
    columns of [P_A, P_B] present only for a positive radius."""
    a, k = 0.5, 1.5
    plant = ff.LinearPlant(A=[[-a]], B=[[1.0]], C=[[1.0]])
    g = robust_stability_gain(plant, [[k]], UncertaintySet(dA_radius=rA, dB_radius=rB))
    cols = (rA > 0) + (rB > 0)
    assert g == pytest.approx(math.hypot(rA, rB * k) * math.sqrt(cols) / (a + k), rel=1e-9)
    assert robust_stability_gain(plant, [[k]], UncertaintySet()) == 0.0
    # a sampled plant whose loop is unstable: inf
    assert robust_stability_gain(plant, [[k]], UncertaintySet(plants=(([[3.0]], [[0.0]]),))) == math.inf


def test_the_default_gains_are_replaced_where_they_do_not_tolerate_the_set():
    """The mass chain with q1 monitored (one input at the chain's end, poles pushed to the fastest
    mode's speed): the default gains give gamma >= 1 for a 0.5 % ball, and draws of that ball make
    their loop unstable; the LQR gains chosen give gamma < 1 and no draw does."""
    plant = mass_chain()
    u = UncertaintySet(dA_radius=0.005 * np.linalg.norm(plant.A, 2), dB_radius=0.005 * np.linalg.norm(plant.B, 2))
    base = ff.design_controller(plant, monitored=["q1"], T_r=30.0, dt=1e-2)
    rob = ff.design_controller(plant, monitored=["q1"], T_r=30.0, dt=1e-2, uncertainty=u)
    assert robust_stability_gain(plant, base.K_tot, u) >= 1.0
    rs = rob.report.quantities["robust_stability"]
    assert rs["tolerated"] and rs["gamma"] == pytest.approx(robust_stability_gain(plant, rob.K_tot, u), rel=1e-12)
    assert rs["gamma"] < 1.0 and "LQR" in rob.report.quantities["defaults"]["gains"]
    assert rob.report.checks[-1].name == "loop tolerates the stated model error" and rob.report.checks[-1].passed
    rng = np.random.default_rng(7)
    unstable_base = unstable_rob = 0
    for _ in range(300):
        dA = _ball(rng, plant.A.shape, u.dA_radius)
        dB = _ball(rng, plant.B.shape, u.dB_radius)
        unstable_base += np.linalg.eigvals(plant.A + dA - (plant.B + dB) @ base.K_tot).real.max() >= 0
        unstable_rob += np.linalg.eigvals(plant.A + dA - (plant.B + dB) @ rob.K_tot).real.max() >= 0
    assert unstable_base > 0 and unstable_rob == 0


def test_tolerated_defaults_and_given_gains_are_kept():
    plant = mass_chain()
    small = UncertaintySet(dA_radius=1e-6, dB_radius=1e-6)
    base = ff.design_controller(plant, monitored=["q1"], T_r=30.0, dt=1e-2)
    kept = ff.design_controller(plant, monitored=["q1"], T_r=30.0, dt=1e-2, uncertainty=small)
    assert np.array_equal(kept.K0, base.K0) and np.array_equal(kept.K, base.K)
    assert kept.report.quantities["robust_stability"]["tolerated"] and "gains" not in kept.report.quantities["defaults"]
    big = UncertaintySet(dA_radius=0.005 * np.linalg.norm(plant.A, 2))
    poles = base.report.quantities["defaults"]["reference_poles"]
    given = ff.design_controller(plant, monitored=["q1"], T_r=30.0, dt=1e-2, uncertainty=big, reference_poles=poles)
    assert np.array_equal(given.K0, base.K0)                        # given poles: a verdict, not a new gain
    assert not given.report.quantities["robust_stability"]["tolerated"] and not given.report.checks[-1].passed


def test_a_preset_plant_keeps_its_gains_and_gets_the_verdict():
    plant = ff.paper.paper_plant()
    u = UncertaintySet(dA_radius=0.5, dB_radius=0.5)
    base = ff.design_controller(plant, monitored=["gamma", "p", "delta"], T_r=8.0, dt=1e-4)
    rob = ff.design_controller(plant, monitored=["gamma", "p", "delta"], T_r=8.0, dt=1e-4, uncertainty=u)
    assert np.array_equal(rob.K0, base.K0) and np.array_equal(rob.K, base.K)
    assert "robust_stability" in rob.report.quantities and "gains" not in rob.report.quantities["defaults"]


def test_the_observer_takes_the_robust_gain_where_the_placed_gains_bound_fails():
    """The DC motor with its speed monitored (the current alone observes the speed weakly): for a
    0.5 % ball the pole-placed gain's error bound is unstable (the adaptive threshold refuses it);
    gain_synthesis "auto" then takes the robust gain of §4.9, whose bound holds, and says so; an
    explicit "place" keeps the refusal, and where the robust gain fails too both are named."""
    from forklift_ftc.errors import DesignError
    from forklift_ftc.models.literature import ctms_dc_motor, ctms_pitch

    plant = ctms_dc_motor()
    u = UncertaintySet(dA_radius=0.005 * np.linalg.norm(plant.A, 2), dB_radius=0.005 * np.linalg.norm(plant.B, 2))
    with pytest.raises(DesignError, match="bound of .* is unstable") as exc:
        ff.design_observer(plant, ["omega"], dt=1e-3, uncertainty=u, gain_synthesis="place")
    assert exc.value.condition == "state bound loop stable"
    obs = ff.design_observer(plant, ["omega"], dt=1e-3, uncertainty=u)
    assert obs.report.quantities["defaults"]["gain_synthesis"].startswith("robust")
    assert "gain_synthesis" in obs.report.quantities                  # the robust gain's own entry
    assert all(c.passed for c in obs.report.checks if c.name == "state bound loop stable")
    pitch = ctms_pitch()
    up = UncertaintySet(dA_radius=0.005 * np.linalg.norm(pitch.A, 2))
    with pytest.raises(DesignError, match=r"unstable .*; the robust gain of theory §4\.9 too: .*unstable"):
        ff.design_observer(pitch, ["alpha"], dt=1e-3, uncertainty=up)


def test_cli_design_with_a_stated_model_error_designs_the_controller_for_it():
    import json

    from tests.helpers import run_cli

    code, out, err = run_cli(["design", "--literature", "mass-chain", "--monitored", "q1", "--dt", "1e-2",
                              "--dA-radius", "0.0177", "--dB-radius", "0.005", "--json"])
    assert code == 0, err
    ctrl = next(r for r in json.loads(out) if "robust_stability" in r["quantities"])
    assert ctrl["quantities"]["robust_stability"]["tolerated"] is True
    assert any(c["name"] == "loop tolerates the stated model error" and c["passed"] for c in ctrl["checks"])


def test_the_loop_gain_of_an_estimate_fed_controller_includes_the_observer():
    """The pendulum with x_dot monitored feeds back the estimate: its whole loop's bound exceeds
    the state feedback's (the observer error enters), the design with the observer given chooses
    gains whose whole-loop bound is below 1, and draws of the ball leave that loop
    (``loop_matrix`` with the error in the truth's rows) stable."""
    from forklift_ftc.design.controller import loop_stability_gain
    from forklift_ftc.design.loop import loop_matrix
    from forklift_ftc.models.literature import ctms_pendulum

    plant = ctms_pendulum()
    u = UncertaintySet(dA_radius=0.005 * np.linalg.norm(plant.A, 2), dB_radius=0.005 * np.linalg.norm(plant.B, 2))
    obs = ff.design_observer(plant, ["x_dot"], dt=1e-3, uncertainty=u)
    base = ff.design_controller(plant, monitored=["x_dot"], T_r=2.0, dt=1e-3)
    assert base.state_source == "estimate"
    g_loop = loop_stability_gain(plant, obs, base, u)
    assert g_loop > robust_stability_gain(plant, base.K_tot, u) and g_loop >= 1.0
    rob = ff.design_controller(plant, monitored=["x_dot"], T_r=2.0, dt=1e-3, uncertainty=u, observer=obs)
    rs = rob.report.quantities["robust_stability"]
    assert rob.state_source == "estimate" and rs["loop"].startswith("observer-controller") and rs["gamma"] < 1.0
    assert rs["gamma"] == pytest.approx(loop_stability_gain(plant, obs, rob, u), rel=1e-12)
    n, m = plant.B.shape
    F0 = loop_matrix(plant, obs, rob, dt=0.0)
    h0 = n + plant.n_sensors
    rng = np.random.default_rng(3)
    for _ in range(100):
        dA, dB = _ball(rng, (n, n), u.dA_radius), _ball(rng, (n, m), u.dB_radius)
        F = F0.copy()
        F[:n, :n] += dA
        F[:n, h0:h0 + n] -= dB @ rob.K_tot
        assert np.linalg.eigvals(F).real.max() < 0
