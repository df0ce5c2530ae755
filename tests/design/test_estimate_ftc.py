"""FTC from the observer's estimate (issue 14, item 2; theory §5.8): the ISMC and the regular SMC
feeding back x_hat where C is not square, the observer-controller loop checked (nominal and
faulty), the corrected-measurement path unchanged where C is square and invertible."""

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.loop import check_loop, loop_matrix
from forklift_ftc.errors import DesignError, ParameterError
from forklift_ftc.faults import Bias, Gain
from forklift_ftc.models.discrete import zoh
from forklift_ftc.runtime import kernel as K

from forklift_ftc.models.literature import ctms_dc_motor, ctms_pendulum as pendulum

DT_P = 1e-3            # pendulum sample time
T_F, T_R, HORIZON, BIAS, REF = 1.0, 4.0, 10.0, 0.05, 0.2


def _scenario(plant, s, variant="ismc", faults=None, horizon=HORIZON):
    faults = (Bias(s, BIAS, start=T_F),) if faults is None else faults
    return ff.Scenario(plant=plant, faults=faults, monitored=(s,), dt=DT_P, horizon=horizon, theta=None, T_r=T_R,
                       reference=(ff.Step(0.0, math.inf, REF),), controller=variant)


def test_auto_state_source_and_its_refusals():
    paper = ff.paper.paper_plant()
    c = ff.design_controller(paper, monitored=["gamma", "p", "delta"])
    assert c.state_source == "measurement" and c.loop_check is None
    assert "state_source" not in c.report.quantities                  # the forklift report is as before
    pend = pendulum()
    c = ff.design_controller(pend, monitored=["phi"], T_r=T_R)
    assert c.state_source == "estimate" and "not run here" in c.report.quantities["loop_check"]
    assert np.all(c.Cinv == 0.0)
    with pytest.raises(DesignError, match="state_source='measurement' needs the state from the sensors"):
        ff.design_controller(pend, monitored=["phi"], state_source="measurement")
    with pytest.raises(ParameterError, match="state_source must be one of"):
        ff.design_controller(pend, monitored=["phi"], state_source="x_hat")
    obs = ff.design_observer(pend, ["phi"], dt=DT_P)
    with pytest.raises(ParameterError, match="must monitor the same sensors"):
        ff.design_controller(pend, monitored=["x_dot"], observer=obs)
    with pytest.raises(ParameterError, match="observe=False needs a loop that does not use the observer"):
        ff.simulate(_scenario(pend, "phi", "noftc").fault_free(), observer=obs, observe=False)


@pytest.mark.parametrize("s", ["phi", "x_dot"])
def test_separation_nominal_loop_is_state_feedback_plus_observer(s):
    """M = I: eig(loop) = eig(Phi - Gamma K_tot) + eig(I + T (Ab_e - L Cb)) + (1 - T a_f) p times,
    exactly (the observer's model is the truth's discretisation); with Algorithm A every faulty
    loop has the same eigenvalues (x_hat does not use the monitored sensor)."""
    pl = pendulum()
    obs = ff.design_observer(pl, [s], dt=DT_P)
    ctrl = ff.design_controller(pl, monitored=[s], T_r=T_R, observer=obs)
    assert ctrl.report.passed and ctrl.loop_check.passed
    assert [c.name for c in ctrl.loop_check.checks] == [
        "nominal loop stable", f"loop with sensor {s} at gain 0 stable", f"loop with sensor {s} at gain 0.3 stable"]
    Phi, Gam = zoh(pl.A, pl.B, DT_P)
    from forklift_ftc.design.observer import discrete_error_radius  # noqa: F401  (the same Ab_e)
    from forklift_ftc.models.discrete import increment_form
    Ae, _ = increment_form(pl.A, pl.B, DT_P)
    Ab = np.array(obs.aug.Ab)
    Ab[:pl.n_states, :pl.n_states] = Ae
    want = np.concatenate([np.linalg.eigvals(Phi - Gam @ ctrl.K_tot),
                           np.linalg.eigvals(np.eye(Ab.shape[0]) + DT_P * (Ab - obs.L @ obs.aug.Cb)),
                           np.full(pl.n_sensors, 1.0 - DT_P * obs.aug.a_f)])
    got = np.linalg.eigvals(loop_matrix(pl, obs, ctrl))
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(want), atol=1e-7)
    for c in ctrl.loop_check.checks:
        assert c.value == pytest.approx(ctrl.loop_check.checks[0].value, abs=1e-9)
    # the open-loop plant is unstable, the loop is not
    assert np.linalg.eigvals(pl.A).real.max() > 1.0 and ctrl.loop_check.checks[0].value < 1.0
    cont = check_loop(pl, obs, ctrl, dt=0.0)
    assert cont.passed and cont.quantities["discretisation"] is None


@pytest.mark.parametrize("variant", ["ismc", "smc"])
@pytest.mark.parametrize("s", ["phi", "x_dot"])
def test_pendulum_stabilised_from_the_estimate_reconstructs_and_recovers(s, variant):
    pl = pendulum()
    obs = ff.design_observer(pl, [s], dt=DT_P)                          # no tuning argument
    ctrl = ff.design_controller(pl, monitored=[s], T_r=T_R, variant=variant, observer=obs)
    scn = _scenario(pl, s, variant)
    res = ff.simulate(scn, observer=obs, controller=ctrl)
    base = ff.simulate(scn.fault_free(), observer=obs, controller=ctrl.with_variant("noftc"))
    assert res.status == "ok" and base.status == "ok"
    late = res.t >= HORIZON - 0.2 * (HORIZON - T_F)
    assert np.abs(res.f_hat[late, 0] - BIAS).max() <= 0.02 * BIAS
    assert T_F < res.flag_times[0] < T_R
    ev = ff.evaluate(res, base)
    assert ev.t_recover_s is not None and ev.t_recover_s < HORIZON - T_R
    # the cart follows the reference, the pendulum stays up (the measured phi is biased, the loop is not)
    assert abs(res.x[-1, 0] - REF) < 1e-3 and np.abs(res.x[res.t > T_F, 2]).max() < 0.05


def test_pendulum_lost_sensor_before_T_r():
    """The angle sensor lost (gain 0) from 0.1 s, while the cart moves: the loop from the estimate
    does not notice (x_hat does not use the monitored sensor)."""
    pl = pendulum()
    obs = ff.design_observer(pl, ["phi"], dt=DT_P)
    ctrl = ff.design_controller(pl, monitored=["phi"], T_r=T_R, observer=obs)
    scn = _scenario(pl, "phi", faults=(Gain("phi", gain=0.0, start=0.1),))
    res = ff.simulate(scn, observer=obs, controller=ctrl)
    base = ff.simulate(scn.fault_free(), observer=obs, controller=ctrl.with_variant("noftc"))
    assert res.status == "ok" and np.abs(res.f[:, 1]).max() > 1e-3         # the fault is there
    assert np.abs(res.x - base.x).max() < 1e-6


def test_separation_check_names_the_unstable_faulty_loop():
    """The LMI observer (Algorithm B) leans on the monitored angle sensor for the state estimate:
    the nominal loop is stable, losing the angle (or reading it at 0.3) before T_r is not."""
    pl = pendulum()
    obs_b = ff.design_observer(pl, ["phi"], dt=DT_P, method="B")
    with pytest.raises(DesignError, match=r"loop with sensor phi at gain 0 \(before T_r, x_c from the estimate\) "
                                          r"is unstable: eigenvalue \+1\.03"):
        ff.design_controller(pl, monitored=["phi"], T_r=T_R, observer=obs_b)
    ctrl = ff.design_controller(pl, monitored=["phi"], T_r=T_R, observer=obs_b, check_faulty_loops=False)
    assert not ctrl.report.passed
    assert [c.name for c in ctrl.loop_check.failed()] == ["loop with sensor phi at gain 0 stable",
                                                          "loop with sensor phi at gain 0.3 stable"]
    loops = ctrl.loop_check.quantities["loops"]
    assert loops["nominal"]["stable"] and abs(loops["phi x0"]["eigenvalue"]) > 1.03
    assert loops["phi x0"]["s_equivalent"].real > 30.0                       # about +36 1/s
    # the verdict is the simulation's: run anyway, the angle lost at 1 s, the loop diverges before T_r
    lost = _scenario(pl, "phi", faults=(Gain("phi", gain=0.0, start=T_F),))
    res = ff.simulate(lost, observer=obs_b, controller=ctrl)
    assert res.status == "diverged" and res.t[-1] < T_R
    # simulate checks a controller designed without the observer, at the scenario's dt
    plain = ff.design_controller(pl, monitored=["phi"], T_r=T_R)
    with pytest.raises(DesignError, match="observer-controller loop is unstable: loop with sensor phi at gain 0"):
        ff.simulate(_scenario(pl, "phi", horizon=1.0), observer=obs_b, controller=plain)
    # the Algorithm-A observer passes with the same controller
    ff.simulate(_scenario(pl, "phi", horizon=0.5), observer=ff.design_observer(pl, ["phi"], dt=DT_P),
                controller=plain)


def test_measurement_path_where_C_is_square():
    """C square and invertible: 'auto' keeps the corrected measurement (CP_XHAT = 0); 'estimate'
    is allowed there too and runs the loop on x_hat."""
    from forklift_ftc.sim.simulate import pack_run

    pl = ctms_dc_motor()
    obs = ff.design_observer(pl, ["omega"], dt=1e-3)
    scn = ff.Scenario(plant=pl, faults=(Bias("omega", 0.05, start=2.0),), monitored=("omega",), dt=1e-3,
                      horizon=8.0, theta=None, T_r=4.0, reference=(ff.Step(0.0, math.inf, 1.0),))
    runs = {}
    for src in ("auto", "estimate"):
        c = ff.design_controller(pl, monitored=["omega"], T_r=4.0, state_source=src, observer=obs)
        assert c.loop_check.passed
        spec = pack_run(scn, obs, c)
        assert spec.P[spec.layout.P_slices["cp"]][K.CP_XHAT] == (1.0 if src == "estimate" else 0.0)
        runs[src] = ff.simulate(scn, observer=obs, controller=c)
        assert runs[src].status == "ok"
    assert not np.allclose(runs["auto"].u, runs["estimate"].u)
