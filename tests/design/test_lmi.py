"""Algorithm B (theory §4.3): the LMI observer design, its verified contract, solver fallback,
infeasibility as DesignError, method selection and the A/B comparison report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design import LMISolution, augment, compare_observer_designs, solve_observer_lmi
from forklift_ftc.design import lmi as lmi_mod
from forklift_ftc.design.lmi import DECAY_RTOL, lmi_contract
from forklift_ftc.errors import ArgumentTypeError, DesignError, DimensionError, NonFiniteError, ParameterError

from tests.helpers import MON, paper_case

#: theory §4.3: ||L|| of the minimum-norm solution on the printed model
SPEC_NORM_L = {1.0: 2.4, 2.0: 3.8, 3.0: 57.0}


@pytest.fixture(scope="module")
def lmi_designs(paper):
    """Algorithm B on the printed model for alpha = 1, 2, 3 at dt = 1e-4."""
    return {a: ff.design_observer(paper, MON, dt=1e-4, method="B", alpha=a) for a in SPEC_NORM_L}


@pytest.fixture(scope="module")
def small():
    """A 2-state plant, one monitored sensor: quick LMIs for the solver-path tests."""
    return ff.LinearPlant(A=[[0.0, 1.0], [-2.0, -3.0]], B=[[0.0], [1.0]], C=np.eye(2))


def assert_B_contract(obs, alpha):
    """The contract of theory §4.3 Algorithm B, measured independently of the design code."""
    aug, P, L, D = obs.aug, obs.P, obs.L, obs.D
    N, p = aug.Ab.shape[0], aug.Cb.shape[0]
    q = aug.Fb.shape[1]
    assert P.shape == (N, N) and L.shape == (N, p) and D.shape == (q, p)
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
    lam_P = np.linalg.eigvalsh(P)
    assert lam_P.min() >= 0.99                               # P >= I (normalisation), to solver accuracy
    # P Fb = Cb^T D^T, i.e. D = Fb^T P Cb^T
    assert np.linalg.norm(P @ aug.Fb - aug.Cb.T @ D.T) <= 1e-6 * np.linalg.norm(P, 2)
    # Lyapunov inequality and decay rate
    Ao = aug.Ab - L @ aug.Cb
    Q = -(Ao.T @ P + P @ Ao)
    assert np.linalg.eigvalsh(0.5 * (Q + Q.T)).min() > 0
    assert np.linalg.eigvals(Ao).real.max() <= -alpha * (1 - DECAY_RTOL)
    # Dt = a_f diag(Gamma)^-1 D with Gamma = D Cb Fb: unit-normalised diagonal of Dt Cb Fb / a_f
    Gam = D @ aug.Cb @ aug.Fb
    assert np.all(np.diag(Gam) > 0)
    np.testing.assert_allclose(obs.Dt, aug.a_f * np.diag(1 / np.diag(Gam)) @ D, rtol=1e-12)
    np.testing.assert_allclose(np.diag(obs.Dt @ aug.Cb @ aug.Fb), aug.a_f, rtol=1e-9)
    # Wf: B's default injection is the steady-state exact one, G^+ with G = -Cb (Ab - L Cb)^-1 Fb,
    # i.e. Wf G = I; and kappa_eff in the loop gain
    assert obs.fhat_mode == "dc"
    G = -aug.Cb @ np.linalg.solve(aug.Ab - L @ aug.Cb, aug.Fb)
    np.testing.assert_allclose(obs.Wf @ G, np.eye(G.shape[1]), atol=1e-9)
    kappa_eff = np.abs(np.linalg.eigvals(aug.Cb @ Ao @ aug.Cb.T)).max()
    assert obs.kappa == pytest.approx(kappa_eff, rel=1e-12)
    assert obs.loop_gain == pytest.approx(obs.dt * (kappa_eff + aug.a_f * obs.rho_max / obs.delta), rel=1e-12)
    assert obs.method == "B" and obs.report.passed


# ----------------------------------------------------------------------------------------------
# contract on the printed model and on A_phys
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", sorted(SPEC_NORM_L))
def test_paper_plant_contract(lmi_designs, alpha):
    assert_B_contract(lmi_designs[alpha], alpha)


@pytest.mark.parametrize("alpha", sorted(SPEC_NORM_L))
def test_paper_plant_norm_L_matches_spec(lmi_designs, alpha):
    # theory §4.3: ||L|| = 2.4 / 3.8 / 57 for alpha = 1 / 2 / 3 (reference numbers from CLARABEL)
    q = lmi_designs[alpha].report.quantities
    assert q["norm_L"] == pytest.approx(SPEC_NORM_L[alpha], rel=0.05)
    assert q["norm_L"] <= q["lmi_t"] * (1 + 1e-3)           # ||L|| <= ||Y|| <= t because P >= I (to solver accuracy)
    assert q["solver"] == "CLARABEL"


def test_gain_grows_with_alpha(lmi_designs):
    norms = [lmi_designs[a].report.quantities["norm_L"] for a in sorted(SPEC_NORM_L)]
    assert norms == sorted(norms)


@pytest.mark.parametrize("alpha", [1.0, 2.0, 3.0])
def test_physical_plant_contract(paper_phys, alpha):
    obs = ff.design_observer(paper_phys, MON, dt=1e-4, method="B", alpha=alpha)
    assert_B_contract(obs, alpha)


def test_report_lists_B_checks_and_quantities(lmi_designs):
    rep = lmi_designs[2.0].report
    names = [c.name for c in rep.checks]
    for want in ("rank(Cb Fb) = rank(Fb) = q", "invariant zeros of (Ab, Fb, Cb) stable", "LMI solver status",
                 "P Fb = Cb^T D^T", "Lyapunov", "decay rate", "discrete loop gain"):
        assert any(want in n for n in names), (want, names)
    # Algorithm B does not need (A, C_healthy) observable
    assert not any("observable" in n for n in names)
    q = rep.quantities
    for key in ("norm_L", "lambda_min_Q", "achieved_poles", "solver", "solver_status", "solve_time_s",
                "kappa_eff", "loop_gain_g", "alpha", "certified_decay", "cond_Gamma", "solver_attempts"):
        assert key in q, key
    assert q["method"] == "B" and "Algorithm B" in rep.title
    assert q["solver_status"] in ("optimal", "optimal_inaccurate")
    assert q["solve_time_s"] > 0 and q["lambda_min_Q"] > 0
    assert q["certified_decay"] >= 2.0 * (1 - 1e-3)
    d = json.loads(rep.to_json())
    assert d["passed"] is True
    assert "solver" in rep.to_text() and "PASS" in rep.to_text()


def test_design_is_deterministic(paper, lmi_designs):
    again = ff.design_observer(paper, MON, dt=1e-4, method="B", alpha=2.0)
    np.testing.assert_array_equal(again.L, lmi_designs[2.0].L)


def test_arrays_are_read_only(lmi_designs):
    obs = lmi_designs[2.0]
    for arr in (obs.L, obs.P, obs.D, obs.Dt, obs.Wf):
        with pytest.raises(ValueError):
            arr[0, 0] = 1.0


# ----------------------------------------------------------------------------------------------
# infeasibility and the existence conditions
# ----------------------------------------------------------------------------------------------

def test_huge_alpha_is_infeasible(paper):
    with pytest.raises(DesignError) as info:
        ff.design_observer(paper, MON, dt=1e-4, method="B", alpha=1e3)
    err = info.value
    assert err.condition == "LMI feasibility"
    assert err.details["status"] == "infeasible" and err.details["solver"] == "CLARABEL"
    assert err.details["alpha"] == 1e3
    msg = str(err)
    assert "infeasible" in msg and "CLARABEL" in msg and "alpha" in msg and "too large" in msg


def test_stable_invariant_zero_bounds_the_decay_rate():
    # x1 (eigenvalue -1) is not seen by the healthy sensor: invariant zero at -1 (theory §4.2).
    # Algorithm A needs (A, C_h) observable; B only a stable zero, and then alpha < 1.
    pl = ff.LinearPlant(A=np.diag([-1.0, -2.0]), B=[[1.0], [1.0]], C=np.eye(2))
    with pytest.raises(DesignError) as info:
        ff.design_observer(pl, [0], dt=1e-4, poles=(-3.0, -4.0))
    assert info.value.condition == "(A, C_healthy) observable"
    obs = ff.design_observer(pl, [0], dt=1e-4, method="B", alpha=0.5)
    assert_B_contract(obs, 0.5)
    assert np.isclose(np.linalg.eigvals(obs.aug.Ab - obs.L @ obs.aug.Cb), -1.0, atol=1e-6).any()
    with pytest.raises(DesignError) as info:
        ff.design_observer(pl, [0], dt=1e-4, method="B", alpha=2.0)
    err = info.value
    assert err.condition == "LMI feasibility"
    assert "infeasible" in err.details["status"]
    assert "alpha < 1" in str(err) and "invariant zero" in str(err)


def test_unstable_invariant_zero_raises_before_the_lmi():
    pl = ff.LinearPlant(A=np.diag([0.5, -2.0]), B=[[1.0], [1.0]], C=np.eye(2))
    with pytest.raises(DesignError) as info:
        ff.design_observer(pl, [0], dt=1e-4, method="B")
    assert info.value.condition == "invariant zeros of (Ab, Fb, Cb) stable"
    assert "0.5" in str(info.value)


def test_every_sensor_monitored_raises(paper):
    with pytest.raises(DesignError) as info:
        ff.design_observer(paper, list(paper.sensor_names), dt=1e-4, method="B")
    assert info.value.condition == "healthy set empty"


def test_loop_gain_rule_uses_kappa_eff(paper, lmi_designs):
    with pytest.raises(DesignError) as info:
        ff.design_observer(paper, MON, dt=1e-3, method="B", alpha=2.0, rho_max=10.0)
    err = info.value
    assert "loop gain" in err.condition
    kappa_eff = lmi_designs[2.0].kappa
    assert err.details["value"] == pytest.approx(1e-3 * (kappa_eff + 10 * 10 / 0.01), rel=1e-9)
    # the default rho_max is capped to give g = 1.8, as for A
    obs = ff.design_observer(paper, MON, dt=1e-3, method="B", alpha=2.0)
    assert obs.loop_gain == pytest.approx(1.8)
    assert obs.rho_max == pytest.approx((1.8 / 1e-3 - kappa_eff) * 0.01 / 10)


# ----------------------------------------------------------------------------------------------
# solver path: fallback, contract verification, validation
# ----------------------------------------------------------------------------------------------

def test_falls_back_to_scs_when_clarabel_errors(small, monkeypatch):
    import cvxpy as cp

    real = lmi_mod._solve_once

    def broken_clarabel(problem, solver, options):
        if solver == "CLARABEL":
            raise cp.error.SolverError("simulated Clarabel failure")
        real(problem, solver, options)

    monkeypatch.setattr(lmi_mod, "_solve_once", broken_clarabel)
    obs = ff.design_observer(small, [0], dt=1e-4, method="B", alpha=1.0)
    q = obs.report.quantities
    assert q["solver"] == "SCS"
    assert q["solver_attempts"][0].startswith("CLARABEL: solver_error")
    assert q["solver_attempts"][1].startswith("CLARABEL (retry with static_regularization_constant=1e-07): solver_error")
    assert q["solver_attempts"][2] == f"SCS: {q['solver_status']}"
    assert_B_contract(obs, 1.0)


def test_what_a_solver_prints_to_stdout_is_captured_not_printed(capfd):
    """SCS's C code prints "Failure:error in project_cones" to the standard output whatever
    ``verbose`` says (``design_controller`` on ``random-12-36`` y3, whose faulty-loop LMI it
    solves); on the CLI's stdout that line corrupted ``design --json``.  The solve runs with file
    descriptor 1 captured, C stdio included, and the text goes into the attempt's label."""
    import ctypes
    import os

    with lmi_mod.solver_output() as out:
        os.write(1, b"Failure:error in project_cones\n")
        ctypes.CDLL(None).printf(b"buffered by the C library\n")
    assert "Failure:error in project_cones" in out[0] and "buffered by the C library" in out[0]

    class Talking:                               # a problem whose solver talks and finds no point
        status = "infeasible"

        def solve(self, solver, **options):
            os.write(1, f"{solver} says: error in project_cones\n".encode())

    res = lmi_mod.solve_verified(Talking(), accept=None, solvers=("SCS",))
    assert res.result is None and res.status == "infeasible"
    assert res.attempts[0][0] == "SCS [printed: SCS says: error in project_cones]"
    assert capfd.readouterr().out == ""
    print("stdout works again")
    assert capfd.readouterr().out == "stdout works again\n"


def test_no_solver_succeeds_raises_with_every_verdict(small, monkeypatch):
    import cvxpy as cp

    def broken(problem, solver, options):
        raise cp.error.SolverError(f"simulated {solver} failure")

    monkeypatch.setattr(lmi_mod, "_solve_once", broken)
    with pytest.raises(DesignError) as info:
        ff.design_observer(small, [0], dt=1e-4, method="B")
    err = info.value
    assert err.condition == "LMI feasibility" and err.details["status"] == "solver_error"
    assert [s.split()[0] for s, _ in err.details["attempts"]] == ["CLARABEL", "CLARABEL", "SCS"]
    assert "CLARABEL" in str(err) and "SCS" in str(err)


def test_answer_failing_the_contract_is_rejected(small, monkeypatch):
    def always_fails(*args, **kw):
        values, _ = lmi_contract(*args, **kw)
        return values, ["decay rate missed (simulated)"]

    monkeypatch.setattr(lmi_mod, "lmi_contract", always_fails)
    with pytest.raises(DesignError) as info:
        solve_observer_lmi(augment(small, [0]).Ab, augment(small, [0]).Fb, augment(small, [0]).Cb,
                           alpha=1.0, solvers=("CLARABEL",))
    err = info.value
    assert err.condition == "LMI feasibility"
    assert "fails the contract" in str(err) and "simulated" in str(err)
    assert "contract fails" in err.details["status"]


def test_lmi_contract_detects_violations(small):
    aug = augment(small, [0])
    N, p, q = aug.Ab.shape[0], aug.Cb.shape[0], aug.Fb.shape[1]
    # L = 0 and P = I: the error system is Ab (eig -1, -2, -10, -10): decay 1, no P Fb structure
    values, failures = lmi_contract(aug.Ab, aug.Fb, aug.Cb, np.eye(N), np.zeros((N, p)), np.zeros((q, p)), 3.0)
    text = " ".join(failures)
    assert "P Fb = Cb^T D^T" in text and "decay rate" in text
    assert values["max_re_eig"] == pytest.approx(-1.0)
    # the same with the right D satisfies the equality, and alpha = 0.5 is met
    D = aug.Fb.T @ aug.Cb.T
    values, failures = lmi_contract(aug.Ab, aug.Fb, aug.Cb, np.eye(N), np.zeros((N, p)), D, 0.5)
    assert values["eq_residual"] == 0.0
    assert not any("P Fb" in f or "decay" in f for f in failures)


def test_solve_observer_lmi_direct(paper):
    aug = augment(paper, MON)
    sol = solve_observer_lmi(aug.Ab, aug.Fb, aug.Cb, alpha=2.0)
    assert isinstance(sol, LMISolution)
    np.testing.assert_allclose(sol.L, np.linalg.solve(sol.P, sol.Y), rtol=1e-10, atol=1e-12)
    assert sol.solver == "CLARABEL" and sol.status in ("optimal", "optimal_inaccurate")
    assert sol.wall_time >= sol.solve_time > 0
    assert np.linalg.norm(sol.Y, 2) <= sol.t * (1 + 1e-3)


@pytest.mark.parametrize("kw, exc, pattern", [
    ({"alpha": 0.0}, ParameterError, r"alpha must be > 0"),
    ({"alpha": -1.0}, ParameterError, r"alpha must be > 0.*-1"),
    ({"alpha": float("nan")}, NonFiniteError, r"alpha must be finite"),
    ({"alpha": "2"}, ArgumentTypeError, r"alpha must be a number.*str"),
    ({"method": "C"}, ParameterError, r"method must be one of \['A', 'B'\].*'C'"),
    ({"method": 2}, ParameterError, r"method must be one of .*2"),
    ({"method": None}, ParameterError, r"method must be one of .*None"),
])
def test_bad_method_or_alpha(paper, kw, exc, pattern):
    with pytest.raises(exc, match=pattern):
        ff.design_observer(paper, MON, dt=1e-4, **kw)


@pytest.mark.parametrize("kw, exc, pattern", [
    ({"solvers": ("NOPE",)}, ParameterError, r"solver 'NOPE' is not installed; expected one of"),
    ({"solvers": ()}, ParameterError, r"solvers must name at least one"),
    ({"solvers": (3,)}, ArgumentTypeError, r"solvers must hold solver names"),
    ({"eps": 0.0}, ParameterError, r"eps must be > 0"),
])
def test_solve_observer_lmi_validation(small, kw, exc, pattern):
    aug = augment(small, [0])
    with pytest.raises(exc, match=pattern):
        solve_observer_lmi(aug.Ab, aug.Fb, aug.Cb, **{"alpha": 1.0, **kw})


def test_solve_observer_lmi_shapes(small):
    aug = augment(small, [0])
    with pytest.raises(DimensionError, match=r"Fb has shape \(3, 1\), expected \(4, \*\)"):
        solve_observer_lmi(aug.Ab, aug.Fb[:3], aug.Cb, alpha=1.0)
    with pytest.raises(DimensionError, match=r"Cb has shape"):
        solve_observer_lmi(aug.Ab, aug.Fb, aug.Cb[:, :3], alpha=1.0)


# ----------------------------------------------------------------------------------------------
# method selection
# ----------------------------------------------------------------------------------------------

def test_method_A_is_the_default_and_unchanged(paper, observer):
    obs = ff.design_observer(paper, MON, dt=1e-4, method="A", alpha=5.0)   # alpha unused by A
    np.testing.assert_array_equal(obs.L, observer.L)
    assert obs.method == observer.method == "A" and obs.kappa == 50.0
    assert observer.report.quantities["method"] == "A"
    assert ff.design_observer(paper, MON, dt=1e-4, method="b", alpha=2.0).method == "B"


def test_B_ignores_the_A_options(paper, lmi_designs):
    # poles / kappa belong to Algorithm A; B works on any plant size with the defaults
    obs = ff.design_observer(paper, MON, dt=1e-4, method="B", alpha=2.0, kappa=20.0, poles=(-1, -2, -3, -4, -5, -6))
    np.testing.assert_array_equal(obs.L, lmi_designs[2.0].L)


def test_scenario_observer_options_select_B(paper):
    scn = paper_case("S1", observer_options={"method": "B", "alpha": 2.0})
    res = ff.simulate(scn, log_every=50)
    assert res.status == "ok" and res.observer.method == "B"
    from forklift_ftc.design.observer import observer_options
    assert observer_options("lmi") == {"method": "B", "alpha": 2.0}


def test_S1_closed_loop_with_B_is_worse(paper):
    # theory §4.3/§8: the minimum-norm alpha = 2 design reconstructs worse in closed loop (S1 RMS 0.039,
    # with the §4.5 injection "full"); the steady-state exact injection "dc" (B's default) halves
    # most of that gap but A stays best
    from forklift_ftc.comparison import run_case

    rms = {}
    for key, opts in (("A", {"method": "A"}), ("B-full", {"method": "B", "alpha": 2.0, "fhat_mode": "full"}),
                      ("B-dc", {"method": "B", "alpha": 2.0})):
        case = run_case(ff.paper.paper_scenario("S1", dt=1e-4, observer_options=opts), variants=["ismc"])
        rms[key] = case.metrics["ismc"].windows[0]["rms_error"]
    assert rms["A"] == pytest.approx(0.0066, abs=1e-3)
    assert rms["B-full"] == pytest.approx(0.039, rel=0.1)
    assert rms["A"] < rms["B-dc"] < rms["B-full"] / 2


def test_B_boundary_layer_bias_shrinks_with_delta(paper):
    # Algorithm A reconstructs a constant bias exactly (its gain decouples the sliding coordinates);
    # B's does not, so the boundary layer delta leaves an O(delta) bias in f_hat (open loop)
    err = {}
    for method, delta, dt in (("A", 1e-2, 1e-4), ("B", 1e-2, 1e-4), ("B", 1e-3, 1e-4), ("B-dc", 1e-2, 1e-4)):
        opts = {"fhat_mode": "dc"} if method == "B-dc" else {"fhat_mode": "full"}
        obs = ff.design_observer(paper, MON, dt=dt, method=method[0], alpha=2.0, delta=delta,
                                 rho_max=None if delta == 1e-2 else 1.0, **opts)
        scn = ff.Scenario(plant=paper, monitored=MON, controller=None, theta=None, uncertainty=None,
                          reference=(ff.Step(0.0, 1e9, 0.0),), faults=(ff.faults.Bias("gamma", value=0.1, start=0.5),),
                          horizon=6.0, dt=dt)
        res = ff.simulate(scn, observer=obs, log_every=10)
        tail = res.t >= 5.0
        err[(method, delta)] = float(np.abs(res.f_hat[tail, 0] - 0.1).max())
    assert err[("A", 1e-2)] < 1e-6
    assert err[("B", 1e-2)] > 1e-2                        # > 10 % of the bias at the default delta
    assert err[("B", 1e-3)] < err[("B", 1e-2)] / 5
    assert err[("B-dc", 1e-2)] < 0.01 * 0.1              # the DC-exact injection: < 1 % after 4.5 s


# ----------------------------------------------------------------------------------------------
# comparison report
# ----------------------------------------------------------------------------------------------

def test_compare_on_the_printed_model(paper):
    rep = compare_observer_designs(paper, MON, dt=1e-4, alpha=2.0)
    assert rep.passed and len(rep.checks) == 2
    q = rep.quantities
    assert q["A.norm_L"] == pytest.approx(1907, rel=0.01)
    assert q["B.norm_L"] == pytest.approx(3.8, rel=0.05)
    assert q["A.slowest_pole"] == pytest.approx(-8.0, abs=1e-6)
    assert -2.0 * (1 + 0.2) <= np.real(q["B.slowest_pole"]) <= -2.0 * (1 - DECAY_RTOL)
    assert q["A.lambda_min_Q"] == pytest.approx(6.9e-4, rel=0.02)     # theory §4.3
    assert q["B.lambda_min_Q"] > 0 and q["B.lambda_min_Q_over_norm_P"] > 0
    assert q["A.kappa"] == 50.0 and q["B.kappa"] > 0
    assert q["A.loop_gain_g"] == pytest.approx(1.005) and q["B.loop_gain_g"] <= 2
    assert q["B.solver"] == "CLARABEL"
    assert len(q["A.achieved_poles"]) == len(q["B.achieved_poles"]) == 12
    text = rep.to_text()
    assert "||L||" in q["table"] and "slowest pole" in q["table"] and "Algorithm A" in text and "Algorithm B" in text
    d = json.loads(rep.to_json())
    assert d["quantities"]["B.norm_L"] == pytest.approx(q["B.norm_L"])


def test_compare_passes_options_and_reports_a_failed_design(paper):
    rep = compare_observer_designs(paper, MON, dt=1e-4, alpha=1e3, kappa=20.0,
                                   poles=(-3, -3.5, -4, -4.5, -5, -5.5))
    assert not rep.passed
    a, b = rep.checks
    assert a.passed and rep.quantities["A.norm_L"] == pytest.approx(115, rel=0.02)   # low-gain set, theory §4.3
    assert not b.passed and b.value == "LMI feasibility" and "infeasible" in b.detail
    assert "B.norm_L" not in rep.quantities and "failed" in rep.quantities["table"]
    json.loads(rep.to_json())


def test_compare_rejects_method(paper):
    with pytest.raises(ParameterError, match="method"):
        compare_observer_designs(paper, MON, dt=1e-4, method="B")
    with pytest.raises(ParameterError, match="alpha must be > 0"):
        compare_observer_designs(paper, MON, dt=1e-4, alpha=-2.0)
    assert math.isfinite(compare_observer_designs(paper, MON, dt=1e-4, alpha=1.0).quantities["B.norm_L"])
