"""Robust observer gains (theory §4.9): Algorithm A with the healthy-sensor gain from the
H-infinity LMI.  Checked by contract: the eigenvalue region, the bounded-real bound against an
independent frequency sweep of the exact ideal-sliding map, the certificate P Fb = Cb^T D^T, and a
constant bias reconstructed; on the paper plant and on a plant the project was not tuned on."""

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.robust import ROBUST_DECAY, ROBUST_RADIUS, hinf_norm
from forklift_ftc.design.thresholds import UncertaintySet, sliding_error_system
from forklift_ftc.faults import Bias
from forklift_ftc.models.literature import helicopter

MON = ["gamma", "p", "delta"]


def _sweep(As, Bs, Cs, Ds):
    """An independent dense frequency sweep of the peak gain (lower bound of the H-infinity norm)."""
    n = As.shape[0]
    return max(np.linalg.svd(Cs @ np.linalg.solve(1j * w * np.eye(n) - As, Bs) + Ds, compute_uv=False)[0]
               for w in np.concatenate([[0.0], np.logspace(-3, 4, 3000)]))


@pytest.mark.parametrize("make, mon, dt", [(ff.paper.paper_plant, MON, 1e-4), (helicopter, ["vx"], 1e-2)],
                         ids=["paper", "helicopter"])
def test_robust_gain_contract(make, mon, dt):
    plant = make()
    unc = UncertaintySet(dA_radius=0.1, dB_radius=0.1)
    placed = ff.design_observer(plant, mon, dt=dt)
    rob = ff.design_observer(plant, mon, dt=dt, gain_synthesis="robust", uncertainty=unc)
    assert rob.report.passed
    q = rob.report.quantities["gain_synthesis"]
    # the region: relative to the poles the robust gain replaces
    poles = np.asarray(placed.report.quantities["requested_poles"])[:plant.n_states]
    alpha, R = ROBUST_DECAY * np.abs(poles.real).min(), ROBUST_RADIUS * np.abs(poles).max()
    aug = rob.aug
    Lo = rob.report.quantities["Lo_columns_healthy"]
    A11 = plant.A + aug.a_f * Lo @ plant.C[list(aug.healthy)]
    ev = np.linalg.eigvals(A11)
    assert ev.real.max() <= -alpha * 0.99 and np.abs(ev).max() <= R * 1.01
    # the bound holds (bounded-real lemma) and the sweep finds the same peak
    E = np.eye(plant.n_states)
    Cs_ = plant.C[list(aug.monitored)]
    peak = _sweep(A11, E, Cs_, np.zeros((len(mon), plant.n_states)))
    assert peak <= q["gamma_bound"] * (1 + 1e-6)
    assert q["hinf_robust"] == pytest.approx(peak, rel=1e-3)
    # the exact ideal-sliding map from the model error to f_hat: lower than with the placed poles
    Ebig = np.vstack([E, np.zeros((plant.n_sensors, plant.n_states))])
    h_rob = _sweep(*sliding_error_system(rob, Ebig))
    h_pl = _sweep(*sliding_error_system(placed, Ebig))
    assert h_rob < h_pl
    # Algorithm A's certificate is kept
    np.testing.assert_allclose(rob.P @ aug.Fb, aug.Cb.T @ rob.D.T, atol=1e-8 * np.linalg.norm(rob.P))
    Ao = aug.Ab - rob.L @ aug.Cb
    assert np.linalg.eigvalsh(-(Ao.T @ rob.P + rob.P @ Ao)).min() > 0


def test_robust_gain_lowers_the_threshold_and_reconstructs_a_bias():
    """On the paper plant the robust gain lowers the minimum detectable fault of every channel at
    the same operating level, and a constant bias is still reconstructed exactly."""
    plant = ff.paper.paper_plant()
    unc = UncertaintySet(dA_radius=0.1, dB_radius=0.1)
    placed = ff.design_observer(plant, MON, dt=1e-3, uncertainty=unc)
    rob = ff.design_observer(plant, MON, dt=1e-3, uncertainty=unc, gain_synthesis="robust")
    assert np.all(rob.threshold.min_detectable(0.2, 0.1) < placed.threshold.min_detectable(0.2, 0.1))
    scn = ff.Scenario(plant=plant, faults=(Bias("p", 0.05, start=1.0),), monitored=MON, dt=1e-3, horizon=4.0,
                      theta=None, controller="ismc", reference=(ff.Step(0.5, 4.0, 0.1),))
    res = ff.simulate(scn, observer=rob)
    ref = ff.simulate(scn, observer=placed)
    assert res.status == "ok"
    late = res.t >= 3.0
    assert np.abs(res.f_hat[late, 1] - 0.05).max() < 1e-3 * 0.05       # the boundary layer's share
    assert np.abs(res.f_hat[late][:, [0, 2]]).max() < 1e-6
    assert np.abs(res.x[late]).max() > 0.01                              # the loop moves (x != 0)
    # without model error the healthy-state error is zero: both gains reconstruct alike
    np.testing.assert_allclose(res.f_hat[late], ref.f_hat[late], atol=1e-6)


def test_hinf_norm_of_a_known_system():
    """A lightly damped second-order system: the peak 1 / (2 zeta sqrt(1 - zeta^2)) at w sqrt(1 - 2 zeta^2)."""
    w0, z = 3.0, 0.05
    A = np.array([[0.0, 1.0], [-w0 ** 2, -2 * z * w0]])
    B = np.array([[0.0], [w0 ** 2]])
    C = np.array([[1.0, 0.0]])
    peak, w = hinf_norm(A, B, C, np.zeros((1, 1)))
    assert peak == pytest.approx(1 / (2 * z * np.sqrt(1 - z ** 2)), rel=1e-6)
    assert w == pytest.approx(w0 * np.sqrt(1 - 2 * z ** 2), rel=1e-3)


def test_robust_gain_option_validation():
    plant = ff.paper.paper_plant()
    with pytest.raises(ff.ParameterError, match="gain_synthesis must be one of"):
        ff.design_observer(plant, MON, dt=1e-4, gain_synthesis="hinf")
    with pytest.raises(ff.ParameterError, match="method B"):
        ff.design_observer(plant, MON, dt=1e-4, gain_synthesis="robust", method="B")


def test_cli_design_robust_gain():
    from tests.helpers import run_cli

    code, out, err = run_cli(["design", "--gain-synthesis", "robust", "--dA-radius", "0.1", "--json"])
    assert code == 0, err
    import json

    reports = json.loads(out)
    q = reports[0]["quantities"]["gain_synthesis"]
    assert q["hinf_robust"] < q["hinf_pole_placed"] and q["solver"] in ("CLARABEL", "SCS")


def test_cli_design_robust_input_weight():
    import json

    from tests.helpers import run_cli

    code, out, err = run_cli(["design", "--gain-synthesis", "robust", "--robust-input-weight", "100", "--json"])
    assert code == 0, err
    q = json.loads(out)[0]["quantities"]["gain_synthesis"]
    assert q["input_weight"] == 100.0 and "input directions" in q["directions"]
    code, out, err = run_cli(["design", "--robust-input-weight", "100"])
    assert code == 2 and "gain_synthesis='robust'" in err and "Traceback" not in err


def test_robust_gain_over_sampled_plants():
    """Sampled plants (min-max): one bounded-real inequality per plant with a common Lyapunov
    matrix.  Each plant's error dynamics A_k + a_f Lo C_h is stable and its H-infinity gain from
    (x_hat, u, the ball) to the monitored channels, by an independent sweep, is within the LMI's
    gamma; the pole-placed gain, unstable on one of them, is reported as inf."""
    plant = ff.paper.paper_plant()
    rng = np.random.default_rng(3)
    errs = []
    for s in range(3):
        G = np.zeros((6, 6))
        G[[0, 1, 3, 5]] = rng.standard_normal((4, 6))
        errs.append((0.5 * G / np.linalg.norm(G, 2), np.zeros((6, 1))))
    bad = np.zeros((6, 6))
    bad[1, 1] = 20.0                                   # destabilises the pole-placed error dynamics
    errs.append((bad, np.zeros((6, 1))))
    unc = UncertaintySet(plants=errs, dA_radius=0.02, dA_rows=("gamma", "beta", "p", "delta_dot"))
    placed = ff.design_observer(plant, MON, dt=1e-4)
    A11p = plant.A + bad + placed.aug.a_f * placed.report.quantities["Lo_columns_healthy"] @ \
        plant.C[list(placed.aug.healthy)]
    assert np.linalg.eigvals(A11p).real.max() > 0
    rob = ff.design_observer(plant, MON, dt=1e-4, gain_synthesis="robust", uncertainty=unc, n_sigma=4)
    q = rob.report.quantities["gain_synthesis"]
    assert q["hinf_pole_placed"] == float("inf") and np.isfinite(q["hinf_robust"])
    aug = rob.aug
    Lo = rob.report.quantities["Lo_columns_healthy"]
    C_h, C_S = plant.C[list(aug.healthy)], plant.C[list(aug.monitored)]
    ball = np.eye(6)[:, [0, 1, 3, 5]]
    worst = 0.0
    for dA, _ in errs:
        A11 = plant.A + dA + aug.a_f * Lo @ C_h
        assert np.linalg.eigvals(A11).real.max() < 0
        Ek = np.hstack([dA, ball])
        worst = max(worst, _sweep(A11, Ek, C_S, np.zeros((3, Ek.shape[1]))))
    assert worst <= q["gamma_bound"] * (1 + 1e-6)
    assert q["hinf_robust"] == pytest.approx(worst, rel=1e-3)
    assert "sampled plants" in q["directions"]
    # the threshold on the same set is designed (each plant's error dynamics stable)
    assert rob.threshold is not None and rob.threshold.report.passed
