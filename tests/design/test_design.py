"""Design time (theory §3-§5): the observer of Algorithm A and the integral SMC meet their
contracts, the existence conditions are enforced, and infeasible designs raise DesignError."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design import augment, invariant_zeros, obsv_rank, unobservable_modes
from forklift_ftc.forklift.model import DEFAULT_ERROR_POLES, DEFAULT_OBSERVER_POLES, DEFAULT_REFERENCE_POLES
from forklift_ftc.errors import DesignError, DimensionError, ParameterError

from tests.helpers import MON, eig_match

PRINTED_K = np.array([-6.0, 20.0, 5.0, 7.0, -24.0, 9.0])     # the paper's printed K (theory §5.5)


# ----------------------------------------------------------------------------------------------
# augmentation (theory §3)
# ----------------------------------------------------------------------------------------------

def test_augmentation_blocks(paper):
    a_f = 10.0
    aug = augment(paper, MON, a_f=a_f)
    n, p = 6, 6
    assert aug.Ab.shape == (12, 12) and aug.Fb.shape == (12, 3) and aug.Cb.shape == (6, 12)
    np.testing.assert_array_equal(aug.Ab[:n, :n], paper.A)
    np.testing.assert_array_equal(aug.Ab[:n, n:], 0)
    np.testing.assert_array_equal(aug.Ab[n:, :n], a_f * paper.C)
    np.testing.assert_array_equal(aug.Ab[n:, n:], -a_f * np.eye(p))
    np.testing.assert_array_equal(aug.Bb[:n], paper.B)
    np.testing.assert_array_equal(aug.Bb[n:], 0)
    np.testing.assert_array_equal(aug.Hb, np.vstack([np.zeros((n, 1)), a_f * paper.H]))
    FS = np.zeros((6, 3))
    FS[[0, 3, 4], [0, 1, 2]] = 1.0                   # F_S = [e1 e4 e5]
    np.testing.assert_array_equal(aug.FS, FS)
    np.testing.assert_array_equal(aug.Fb, np.vstack([np.zeros((n, 3)), a_f * FS]))
    np.testing.assert_array_equal(aug.Cb, np.hstack([np.zeros((p, n)), np.eye(p)]))
    assert aug.monitored == (0, 3, 4) and aug.healthy == (1, 2, 5)


# ----------------------------------------------------------------------------------------------
# observer, Algorithm A (theory §4.3)
# ----------------------------------------------------------------------------------------------

def test_observer_poles(observer):
    aug = observer.aug
    Ao = aug.Ab - observer.L @ aug.Cb
    want = np.concatenate([np.array(DEFAULT_OBSERVER_POLES), -observer.kappa * np.ones(6)])
    assert observer.kappa == 50.0
    assert eig_match(np.linalg.eigvals(Ao), want) <= 1e-6 * 50


def test_observer_certificate(observer):
    aug, P, D = observer.aug, observer.P, observer.D
    np.testing.assert_allclose(P, P.T, atol=1e-12 * np.abs(P).max())
    # P Fb = Cb^T D^T exactly (theory §4.3 step 6)
    assert np.linalg.norm(P @ aug.Fb - aug.Cb.T @ D.T) <= 1e-9 * np.linalg.norm(P)
    # P > 0 and (Ab - L Cb)^T P + P (Ab - L Cb) < 0
    assert np.linalg.eigvalsh(P).min() > 0
    Ao = aug.Ab - observer.L @ aug.Cb
    Q = Ao.T @ P + P @ Ao
    assert np.linalg.eigvalsh(0.5 * (Q + Q.T)).max() < 0
    # theory §4.3 step 6: D = (a_f / (2 kappa)) F_S^T, step 7: Dt = F_S^T
    np.testing.assert_allclose(D, aug.a_f / (2 * observer.kappa) * aug.FS.T, atol=1e-9)
    np.testing.assert_allclose(observer.Dt, aug.FS.T, atol=1e-9)


def test_observer_reference_numbers(observer):
    q = observer.report.quantities
    # theory §4.3 "Computed results": ||L|| = 1907, lambda_min(Q) = 6.9e-4
    assert q["norm_L"] == pytest.approx(1907, rel=0.01)
    assert q["lambda_min_Q"] == pytest.approx(6.9e-4, rel=0.05)


def test_observer_healthy_gain_places_Lambda_o(observer, paper):
    # theory §4.3 step 2: eig(A + a_f Lo C_h) = Lambda_o
    Lo = observer.report.quantities["Lo_columns_healthy"]
    C_h = paper.C[[1, 2, 5], :]
    assert eig_match(np.linalg.eigvals(paper.A + 10.0 * Lo @ C_h), DEFAULT_OBSERVER_POLES) <= 1e-6 * 13


def test_equivalent_injection_weight(observer):
    # theory §4.5: f_hat = nu + (1/a_f) F_S^T (L_z + a_f I6) e_y, L_z = rows 7..12 of L
    a_f = observer.aug.a_f
    Lz = observer.L[6:, :]
    np.testing.assert_allclose(observer.Wf, observer.aug.FS.T @ (Lz + a_f * np.eye(6)) / a_f,
                               atol=1e-9 * np.abs(observer.Wf).max())


def test_observer_defaults_and_loop_gain(observer):
    # theory §4.4 defaults and g = dt (kappa + a_f rho_max / delta) = 1.005
    assert (observer.delta, observer.lam, observer.eps_l, observer.eta) == (0.01, 0.005, 0.002, 200.0)
    assert (observer.rho0, observer.rho_min, observer.rho_max) == (1.0, 0.05, 10.0)
    assert (observer.J, observer.T_d, observer.theta_mode, observer.fhat_mode) == (0.02, 0.02, 0, "full")
    assert observer.loop_gain == pytest.approx(1.005, abs=1e-12)
    assert observer.report.quantities["loop_gain_g"] == pytest.approx(1.005, abs=1e-12)
    assert observer.report.passed
    assert observer.monitored == (0, 3, 4) and observer.monitored_names == MON


def _same_design(a, b):
    """Gains to rounding and the same checks (names, pass/fail) and threshold / parity presence."""
    for k in ("L", "P", "D", "Dt", "Wf"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * np.abs(y).max(), err_msg=k)
    assert [(c.name, bool(c.passed)) for c in a.report.checks] == [(c.name, bool(c.passed)) for c in b.report.checks]
    assert (a.threshold is None, a.parity is None) == (b.threshold is None, b.parity is None)


def test_given_healthy_gain_runs_the_steps_and_checks_of_the_placed_one(observer, paper):
    """design_observer(..., Lo=...) skips step 2 only: with the placed Lo it is the placed design
    (issue 24, the gain schedule's path); Lo is checked, and is Algorithm A's alone."""
    Lo = observer.report.quantities["Lo_columns_healthy"]
    given = ff.design_observer(paper, MON, dt=1e-4, Lo=Lo)
    _same_design(given, observer)
    assert given.report.quantities["Lo_source"].startswith("given") and "Lo_source" not in observer.report.quantities
    with pytest.raises(DesignError, match="A \\+ a_f Lo C_h is not Hurwitz") as info:
        ff.design_observer(paper, MON, dt=1e-4, Lo=np.zeros_like(Lo))       # printed sign: A is unstable
    assert info.value.condition == "eig(A + a_f Lo C_h) Hurwitz"
    with pytest.raises(DimensionError, match=r"Lo has shape \(6, 2\), expected \(6, 3\)"):
        ff.design_observer(paper, MON, dt=1e-4, Lo=Lo[:, :2])
    with pytest.raises(DimensionError, match="Lo has shape"):
        ff.design_observer(paper, MON, dt=1e-4, Lo=Lo[:5])
    with pytest.raises(ParameterError, match="method B computes its gain"):
        ff.design_observer(paper, MON, dt=1e-4, Lo=Lo, method="B")


def test_given_healthy_gain_on_a_balanced_plant():
    """A badly scaled plant is designed balanced (states 2^13 apart): a given Lo, in the plant's
    own states, is mapped into the balanced ones and back, and gives the placed design."""
    T = np.diag([1.0, 1e4])
    plant = ff.LinearPlant(A=T @ np.array([[0.0, 1.0], [-2.0, -3.0]]) @ np.linalg.inv(T),
                           B=T @ np.array([[1.0], [0.5]]), C=np.linalg.inv(T), H=np.zeros((2, 0)), name="scaled",
                           state_names=("x1", "x2"), sensor_names=("y1", "y2"), input_names=("u",))
    placed = ff.design_observer(plant, ["y1"], dt=1e-3)
    assert "balanced_state_scaling" in placed.report.quantities
    Lo = placed.report.quantities["Lo_columns_healthy"]
    given = ff.design_observer(plant, ["y1"], dt=1e-3, Lo=Lo)
    _same_design(given, placed)
    np.testing.assert_allclose(given.report.quantities["Lo_columns_healthy"], Lo, rtol=1e-14)


def test_observer_default_rho_max_capped_at_dt_1e3(paper):
    # the default rho_max is min(10, value giving g = 1.8); at dt = 1e-3 it is 1.75 (intended)
    obs = ff.design_observer(paper, MON, dt=1e-3)
    assert obs.rho_max == pytest.approx(1.75)
    assert obs.loop_gain == pytest.approx(1.8)
    assert obs.rho0 == 1.0


def test_loop_gain_above_2_raises(paper):
    with pytest.raises(DesignError) as info:
        ff.design_observer(paper, MON, dt=1e-3, rho_max=10.0)
    err = info.value
    assert "g =" in str(err) and "loop gain" in str(err)
    assert "loop gain" in err.condition
    assert err.details["value"] == pytest.approx(1e-3 * (50 + 10 * 10 / 0.01))


def test_monitoring_every_sensor_raises(paper):
    with pytest.raises(DesignError, match="healthy"):
        ff.design_observer(paper, list(paper.sensor_names), dt=1e-4)


def test_unobservable_healthy_set_raises_stable_zero():
    # the healthy sensor (x2) does not see the stable mode x1: no unstable zero, but
    # Algorithm A cannot place all poles -> observability check
    pl = ff.LinearPlant(A=np.diag([-1.0, -2.0]), B=[[1.0], [1.0]], C=np.eye(2))
    aug = augment(pl, [0])
    z = invariant_zeros(aug.Ab, aug.Fb, aug.Cb)
    assert eig_match(z, [-1.0]) < 1e-6                 # theory §4.2: zeros = unobservable modes of (A, C_Hs)
    with pytest.raises(DesignError, match="observ") as info:
        ff.design_observer(pl, [0], dt=1e-4, poles=(-3.0, -4.0))
    assert "-1" in str(info.value)                # names the unobservable mode


def test_unobservable_unstable_mode_raises_invariant_zero():
    pl = ff.LinearPlant(A=np.diag([0.5, -2.0]), B=[[1.0], [1.0]], C=np.eye(2))
    with pytest.raises(DesignError, match="invariant zero") as info:
        ff.design_observer(pl, [0], dt=1e-4, poles=(-3.0, -4.0))
    assert "0.5" in str(info.value)


def test_paper_plant_has_no_invariant_zeros(observer, paper):
    aug = observer.aug
    # theory §4.2: (A, C_Hs) observable on the printed model, so (Ab, Fb, Cb) has no zeros
    assert obsv_rank(paper.A, paper.C[[1, 2, 5], :]) == 6
    assert unobservable_modes(paper.A, paper.C[[1, 2, 5], :]).size == 0
    assert invariant_zeros(aug.Ab, aug.Fb, aug.Cb).size == 0


def test_physical_plant_designs(paper_phys):
    obs = ff.design_observer(paper_phys, MON, dt=1e-4)
    assert obs.report.passed
    Ao = obs.aug.Ab - obs.L @ obs.aug.Cb
    assert eig_match(np.linalg.eigvals(Ao), list(DEFAULT_OBSERVER_POLES) + [-50.0] * 6) <= 1e-6 * 50
    ctrl = ff.design_controller(paper_phys, monitored=MON)
    assert ctrl.report.passed


def test_low_gain_observer_set(paper):
    # theory §4.3: lower-gain set {-3, -3.5, ..., -5.5}, kappa = 20, ||L|| = 115
    obs = ff.design_observer(paper, MON, dt=1e-4, poles=(-3, -3.5, -4, -4.5, -5, -5.5), kappa=20.0)
    assert obs.report.quantities["norm_L"] == pytest.approx(115, rel=0.02)
    np.testing.assert_allclose(obs.Dt, obs.aug.FS.T, atol=1e-9)


def test_observer_report_json(observer):
    d = json.loads(observer.report.to_json())
    assert d["passed"] is True
    assert len(d["checks"]) >= 7 and all(c["passed"] for c in d["checks"])
    assert "PASS" in observer.report.to_text()


# ----------------------------------------------------------------------------------------------
# invariant zeros (theory §4.2)
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("num, den, zeros", [
    ([1.0, 3.0], [1.0, 3.0, 2.0], [-3.0]),                  # (s + 3) / ((s + 1)(s + 2))
    ([1.0, -2.0], [1.0, 3.0, 5.0], [2.0]),                  # non-minimum phase (s - 2) / (s^2 + 3s + 5)
    ([1.0, 2.0, 5.0], [1.0, 6.0, 11.0, 6.0], [-1 + 2j, -1 - 2j]),
    ([1.0], [1.0, 2.0, 1.0], []),                           # 1 / (s + 1)^2: no finite zero
])
def test_invariant_zeros_siso(num, den, zeros):
    control = pytest.importorskip("control")
    sys = control.tf2ss(control.tf(num, den))
    z = invariant_zeros(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C))
    if zeros:
        assert eig_match(z, zeros) < 1e-6
    else:
        assert z.size == 0


def test_paper_literal_per_sensor_module_zeros_are_eig_A(paper):
    # theory §4.2: observer i seeing only its own z_i has invariant zeros = eig(A), incl. +0.625
    A, a_f = paper.A, 10.0
    eigA = np.linalg.eigvals(A)
    for i in (0, 3, 4):
        Ci = paper.C[i:i + 1, :]
        Ab = np.block([[A, np.zeros((6, 1))], [a_f * Ci, -a_f * np.ones((1, 1))]])
        Fb = np.vstack([np.zeros((6, 1)), [[a_f]]])
        Cb = np.hstack([np.zeros((1, 6)), [[1.0]]])
        z = invariant_zeros(Ab, Fb, Cb)
        assert eig_match(z, eigA) < 1e-6
        assert np.min(np.abs(z - 0.625)) < 5e-4
        assert np.any(z.real > 0)                            # unstable: the module is infeasible


# ----------------------------------------------------------------------------------------------
# controller (theory §5)
# ----------------------------------------------------------------------------------------------

def test_controller_pole_placement(controller, paper):
    A, B = paper.A, paper.B
    assert eig_match(np.linalg.eigvals(A - B @ controller.K0), DEFAULT_REFERENCE_POLES) <= 1e-6 * 25
    np.testing.assert_allclose(controller.As, A - B @ controller.K0, atol=1e-12)
    assert eig_match(np.linalg.eigvals(controller.As - B @ controller.K), DEFAULT_ERROR_POLES) <= 1e-6 * 40
    assert eig_match(np.linalg.eigvals(A - B @ controller.K_tot), DEFAULT_ERROR_POLES) <= 1e-6 * 40


def test_controller_unit_dc_gain_to_delta(controller):
    # x_s' = A_s x_s + B_s r: steady state x_s = -A_s^-1 B_s r, delta component = r
    xs_ss = -np.linalg.solve(controller.As, controller.Bs)
    assert xs_ss[4, 0] == pytest.approx(1.0, abs=1e-12)
    assert controller.tracked == (4,)
    np.testing.assert_allclose(controller.Bs, controller.plant.B @ controller.N0, atol=1e-15)


def test_controller_reference_numbers(controller):
    # single-input placement is unique: theory §5.5 prints K0, N0, K_tot to 5-6 digits
    np.testing.assert_allclose(controller.K0.ravel(),
                               [0.26757, -0.15332, -1.34168, -0.04474, -0.07513, 0.11415], atol=1e-5)
    assert controller.N0[0, 0] == pytest.approx(0.102960, abs=1e-6)
    np.testing.assert_allclose(controller.K_tot.ravel(),
                               [-1.20168, -3.22910, 8.10785, 2.94416, 3.98289, 0.44798], atol=1e-5)


def test_controller_surface_and_defaults(controller, paper):
    np.testing.assert_array_equal(controller.Ss, [[0, 0, 0, 1, 1, 1]])
    assert (controller.Ss @ paper.B)[0, 0] == pytest.approx(98.8506)
    assert controller.SsB_inv[0, 0] == pytest.approx(1 / 98.8506)
    assert (controller.tau, controller.kappa_th, controller.k_f, controller.kappa_f, controller.sigma0,
            controller.T_r, controller.variant) == (0.5, 0.1, 1.0, 0.1, 0.01, 8.0, "ismc")


def test_faulty_loop_check_passes_for_defaults(controller, paper):
    chk = [c for c in controller.report.checks if c.name.startswith("faulty loops")]
    assert len(chk) == 1 and chk[0].passed
    assert controller.report.passed
    # theory §5.5: A - B K_tot M Hurwitz, max Re = -2.77, -2.50, -0.49, -0.52
    A, B = paper.A, paper.B
    for diag, want in [((0.3, 1, 1, 1, 1, 1), -2.77), ((0, 1, 1, 1, 1, 1), -2.50),
                       ((1, 1, 1, 0, 1, 1), -0.49), ((1, 1, 1, 1, 0, 1), -0.52)]:
        mr = np.linalg.eigvals(A - B @ controller.K_tot @ np.diag(diag)).real.max()
        assert mr < 0
        assert mr == pytest.approx(want, abs=0.01)


def test_design_controller_needs_the_monitored_set(paper):
    """The faulty-loop check of theory §5.5 is about the monitored sensors, so they must be named;
    with them, every other option at its default passes."""
    with pytest.raises(TypeError, match="monitored"):
        ff.design_controller(paper)
    assert ff.design_controller(paper, monitored=MON).report.passed
    # all six sensors failing in turn is stricter: losing delta_dot destabilises the pole-placed loop (+1.68)
    with pytest.raises(DesignError, match="delta_dot"):
        ff.design_controller(paper, monitored=paper.sensor_names, faulty_loop_synthesis="none")


def test_printed_K_is_rejected(paper):
    A, B = paper.A, paper.B
    # theory §5.5: eig(A - B K) contains +3.01 and eig(A + B K) contains +885
    eig_m = np.linalg.eigvals(A - B @ PRINTED_K[None, :])
    eig_p = np.linalg.eigvals(A + B @ PRINTED_K[None, :])
    assert np.min(np.abs(eig_m - 3.01)) < 0.01
    assert np.min(np.abs(eig_p - 885)) < 1.0
    with pytest.raises(DesignError, match="unstable"):
        ff.design_controller(paper, monitored=MON, K=PRINTED_K)              # with the default K0
    with pytest.raises(DesignError, match="Hurwitz") as info:
        ff.design_controller(paper, monitored=MON, K0=PRINTED_K, K=np.zeros(6))
    assert "3.01" in str(info.value)
    with pytest.raises(DesignError, match="Hurwitz"):
        ff.design_controller(paper, monitored=MON, K0=-PRINTED_K)


def test_zero_error_gain_fails_faulty_loop_check(paper):
    # theory §5.5: K = 0 is unstable under the S1 fault (+1.92)
    with pytest.raises(DesignError, match="faulty loop") as info:
        ff.design_controller(paper, monitored=MON, K=np.zeros(6))
    assert "1.920" in str(info.value)
    assert info.value.condition.startswith("faulty loops")
    ctrl = ff.design_controller(paper, monitored=MON, K=np.zeros(6), check_faulty_loops=False)
    assert not ctrl.report.passed
    assert [c.name for c in ctrl.report.failed()] == ["faulty loops before T_r Hurwitz"]


def test_controller_needs_invertible_C():
    """The corrected measurement needs C square and invertible; 'auto' then uses the estimate (§5.8)."""
    pl = ff.LinearPlant(A=[[0.0, 1.0], [-2.0, -3.0]], B=[[0.0], [1.0]], C=[[1.0, 0.0]])
    with pytest.raises(DesignError, match="C must be square and invertible"):
        ff.design_controller(pl, monitored=["y1"], state_source="measurement")
    assert ff.design_controller(pl, monitored=["y1"]).state_source == "estimate"


def test_controller_variants(controller):
    assert controller.with_variant("smc").variant == "smc"
    with pytest.raises(ParameterError, match="variant"):
        controller.with_variant("pid")
    with pytest.raises(ParameterError, match="variant"):
        ff.design_controller(controller.plant, monitored=MON, variant="pid")


def test_controller_report_json(controller):
    d = json.loads(controller.report.to_json())
    assert d["passed"] is True
    assert {c["name"] for c in d["checks"]} >= {"A_s - B K Hurwitz", "faulty loops before T_r Hurwitz"}
    np.testing.assert_allclose(d["quantities"]["K0"], controller.K0.ravel())
    assert math.isclose(d["quantities"]["T_r"], 8.0)
