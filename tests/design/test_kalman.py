"""The Kalman bias diagnoser (theory §4.10), the baseline the observer is compared with: its
contract (Riccati equation, stable filter), a constant bias reconstructed, the decision rule, a
dropout, the known disturbance, and its refusals."""

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.kalman import design_kalman_diagnoser
from forklift_ftc.design.thresholds import UncertaintySet
from forklift_ftc.errors import ArgumentTypeError
from forklift_ftc.faults import Bias, Dropout
from forklift_ftc.models.literature import b747_lateral
from forklift_ftc.sim.diagnosers import run_kalman

MON = ["gamma", "p", "delta"]


def _run(plant, mon, faults, *, dt=1e-3, horizon=8.0, theta=None, controller="ismc", ref=0.1):
    scn = ff.Scenario(plant=plant, faults=faults, monitored=mon, dt=dt, horizon=horizon, theta=theta,
                      controller=controller, reference=(ff.Step(1.0, math.inf, ref),) if ref else ())
    return scn, ff.simulate(scn)


def test_contract_and_bias_reconstruction():
    plant = ff.paper.paper_plant()
    kd = design_kalman_diagnoser(plant, MON, dt=1e-3, uncertainty=UncertaintySet(dA_radius=0.1, dB_radius=0.1),
                                 x_ref=0.1, u_ref=0.1)
    assert kd.report.passed
    # the steady-state gain: K = P Ca^T (Ca P Ca^T + R)^-1 with P the prior covariance of the DARE
    P = kd.report.checks[0]
    assert P.value <= 1e-8
    assert np.abs(np.linalg.eigvals((np.eye(9) - kd.K @ kd.Ca) @ kd.Aa)).max() < 1.0
    assert np.all(kd.h >= kd.J) and np.all(kd.h >= kd.n_sigma * kd.sigma_b - 1e-15)
    scn, res = _run(plant, MON, (Bias("p", 0.2, start=3.0),), theta=ff.Theta(amplitude=1.0))
    kr = run_kalman(kd, res.y, res.u, theta=scn.theta)
    late = kr.t > 6.0
    np.testing.assert_allclose(kr.b_hat[late, 1], 0.2, atol=1e-6)                # no model error: exact
    assert np.abs(kr.b_hat[late][:, [0, 2]]).max() < 1e-6
    assert np.abs(kr.b_hat[kr.t < 3.0]).max() < 1e-9
    assert kr.flag_times[1] == pytest.approx(3.0, abs=0.2) and np.isnan(kr.flag_times[[0, 2]]).all()
    # without theta removed the estimates carry it (the disturbance is known to the diagnoser)
    off = run_kalman(kd, res.y, res.u, theta=None)
    assert np.abs(off.b_hat[kr.t < 3.0]).max() > 1e-3


def test_threshold_and_persistence():
    """A bias below h is estimated but not flagged; above it the flag comes after T_d."""
    plant = ff.paper.paper_plant()
    kd = design_kalman_diagnoser(plant, MON, dt=1e-3, T_d=0.05)
    small = 0.5 * kd.h[0]
    _, res = _run(plant, MON, (Bias("gamma", small, start=2.0),))
    kr = run_kalman(kd, res.y, res.u)
    assert np.isnan(kr.flag_times).all()
    assert kr.b_hat[-1, 0] == pytest.approx(small, rel=1e-4)
    _, res = _run(plant, MON, (Bias("gamma", 5 * kd.h[0], start=2.0),))
    kr = run_kalman(kd, res.y, res.u)
    above = kr.t[np.argmax(np.abs(kr.b_hat[:, 0]) > kd.h[0])]
    assert kr.flag_times[0] == pytest.approx(above + 0.05, abs=1.5e-3)


def test_dropout_is_flagged_and_skips_the_update():
    plant = ff.paper.paper_plant()
    kd = design_kalman_diagnoser(plant, MON, dt=1e-3)
    _, res = _run(plant, MON, (Dropout("delta", start=2.0, end=3.0),))
    kr = run_kalman(kd, res.y, res.u)
    assert kr.flag_times[2] == pytest.approx(2.0 + kd.T_d, abs=2e-3)
    assert np.isfinite(kr.b_hat).all()


def test_other_plant_and_refusals():
    plant = b747_lateral()
    kd = design_kalman_diagnoser(plant, ["r"], dt=1e-2)
    _, res = _run(plant, ["r"], (Bias("r", 0.05, start=5.0),), dt=1e-2, horizon=30.0, ref=0.02)
    kr = run_kalman(kd, res.y, res.u)
    assert kr.b_hat[-1, 0] == pytest.approx(0.05, rel=1e-4)
    with pytest.raises(ff.ParameterError, match="dt"):
        design_kalman_diagnoser(plant, ["r"], dt=0.0)
    with pytest.raises(ff.ParameterError, match="bias_rate"):
        design_kalman_diagnoser(plant, ["r"], dt=1e-2, bias_rate=0.0)
    with pytest.raises(ArgumentTypeError, match="y must be"):
        run_kalman(kd, np.zeros((10, 3)), np.zeros((10, 2)))


def test_equals_a_reference_implementation():
    """The compiled loop equals a plain NumPy Kalman filter on a small case, and the steady-state
    gain equals the limit of the Riccati recursion iterated from P = Q (independent of scipy's
    DARE solver)."""
    plant = ff.LinearPlant(A=[[-1.0, 2.0], [0.0, -3.0]], B=[[0.0], [1.0]], C=np.eye(2), sensor_names=["a", "b"])
    kd = design_kalman_diagnoser(plant, ["a"], dt=0.01, uncertainty=UncertaintySet(dA_radius=0.2),
                                 noise_floor=0.01, J=0.0, T_d=0.0, n_sigma=1.0)
    Aa, Ca, Q, R = kd.Aa, kd.Ca, kd.Q, kd.R
    P = Q.copy()
    for _ in range(20000):
        S = Ca @ P @ Ca.T + R
        P = Aa @ (P - P @ Ca.T @ np.linalg.solve(S, Ca @ P)) @ Aa.T + Q
    K_ref = P @ Ca.T @ np.linalg.inv(Ca @ P @ Ca.T + R)
    np.testing.assert_allclose(kd.K, K_ref, rtol=1e-6, atol=1e-12)
    rng = np.random.default_rng(7)
    N = 400
    y = rng.normal(size=(N, 2)) * 0.01 + np.where(np.arange(N)[:, None] >= 200, [0.3, 0.0], 0.0)
    y[50, 1] = np.nan                                                    # a dropout of the trusted sensor
    u = rng.normal(size=(N, 1))
    kr = run_kalman(kd, y, u)
    x = np.zeros(3)
    ref = np.empty((N, 1))
    for k in range(N):
        r = np.where(np.isnan(y[k]), 0.0, y[k] - Ca @ x)
        x = x + kd.K @ r
        ref[k] = x[2:]
        x = Aa @ x + kd.Ba @ u[k]
    np.testing.assert_allclose(kr.b_hat, ref, rtol=1e-12, atol=1e-14)
    above = np.abs(ref[:, 0]) > kd.h[0]
    assert above.any()
    first = np.argmax(above)
    assert kr.flag_times[0] == pytest.approx(kr.t[first])               # T_d = 0: the first sample above h
