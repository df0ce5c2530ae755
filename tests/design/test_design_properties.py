"""Property tests of the observer designs (theory §4.2-§4.5) over random plants, stable and
unstable (hypothesis, deterministic profile).

* When the existence checks of §4.2 pass (and (A, C_healthy) is observable), Algorithm A meets
  its contract (requested poles, ``P Fb = Cb^T D^T``, Lyapunov inequality) and so does
  Algorithm B where its LMI is feasible (``P Fb = Cb^T D^T``, Lyapunov, decay rate alpha).
* When a check fails, ``design_observer`` raises ``DesignError`` whose ``condition`` names it;
  for B, a stable unobservable mode at ``s`` (an invariant zero) bounds the decay rate, alpha < -s.
* In an open-loop simulation a constant bias on a monitored sensor is reconstructed in steady
  state to <= 1 % by both algorithms: A with the §4.5 injection, B with its default steady-state
  exact injection ``fhat_mode="dc"`` (the §4.5 form leaves an O(delta) bias with B's gain, up
  to ~90 % at delta = 0.01; see test_lmi.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, note, settings
from hypothesis import strategies as st

import forklift_ftc as ff
from forklift_ftc.design import augment, obsv_rank, smo_existence_checks
from forklift_ftc.design.lmi import DECAY_RTOL
from forklift_ftc.errors import DesignError

from tests.helpers import eig_match

ALPHA = 1.0                 # decay rate asked of Algorithm B
BIAS = 0.1                  # constant sensor bias of the reconstruction test
PROFILE = settings(derandomize=True, max_examples=25, deadline=None, database=None,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@st.composite
def plants(draw, defects=(None, None, None, "stable-unobservable", "unstable-unobservable")):
    """(plant, monitored, info): n in 2..5, p in 2..5, q in 1..min(2, p-1), random full-rank C.

    ``info["defect"]``: None (generic), or a mode ``s`` of A hidden from the healthy sensors,
    stable (``s < 0``: an invariant zero, A's observability check fails) or unstable (the
    invariant-zero check fails).  Generic plants are drawn stable or unstable.
    """
    n = draw(st.integers(2, 5), label="n")
    p = draw(st.integers(2, 5), label="p")
    q = draw(st.integers(1, min(2, p - 1)), label="q")
    stable = draw(st.booleans(), label="stable A")
    defect = draw(st.sampled_from(defects), label="defect")
    seed = draw(st.integers(0, 2 ** 32 - 1), label="seed")
    rng = np.random.default_rng(seed)
    A = 1.5 * rng.standard_normal((n, n))
    top = np.linalg.eigvals(A).real.max()
    A = A - (top + rng.uniform(0.2, 2.0)) * np.eye(n) if stable else A - (top - rng.uniform(0.1, 1.5)) * np.eye(n)
    C = rng.standard_normal((p, n))
    monitored = tuple(sorted(int(i) for i in rng.choice(p, size=q, replace=False)))
    healthy = [i for i in range(p) if i not in monitored]
    s_hidden = None
    if defect is not None:
        v = rng.standard_normal(n)
        v /= np.linalg.norm(v)
        Pv = np.eye(n) - np.outer(v, v)
        s_hidden = -rng.uniform(0.3, 3.0) if defect == "stable-unobservable" else rng.uniform(0.2, 2.0)
        A = A @ Pv + s_hidden * np.outer(v, v)        # A v = s v
        C[healthy] = C[healthy] @ Pv                  # C_h v = 0: the healthy sensors miss that mode
    assume(np.linalg.matrix_rank(C) == min(n, p))
    assume(np.linalg.cond(C) < 1e3)
    plant = ff.LinearPlant(A=A, B=rng.standard_normal((n, 1)), C=C)
    info = {"defect": defect, "stable": bool(np.linalg.eigvals(A).real.max() < 0), "s_hidden": s_hidden}
    note(f"n={n} p={p} q={q} monitored={monitored} info={info}")
    return plant, monitored, info


def lambda_o(n: int) -> tuple[float, ...]:
    """Requested observer poles for Algorithm A: -3, -3.7, ... (distinct, one per state)."""
    return tuple(-3.0 - 0.7 * i for i in range(n))


def assert_certificate(obs, *, alpha=None):
    aug, P, L, D = obs.aug, obs.P, obs.L, obs.D
    assert np.linalg.norm(P - P.T) <= 1e-10 * np.linalg.norm(P)
    assert np.linalg.eigvalsh(P).min() > 0
    # P Fb = Cb^T D^T
    assert np.linalg.norm(P @ aug.Fb - aug.Cb.T @ D.T) <= 1e-6 * max(1.0, np.linalg.norm(P, 2))
    # Lyapunov inequality (Ab - L Cb)^T P + P (Ab - L Cb) < 0
    Ao = aug.Ab - L @ aug.Cb
    M = Ao.T @ P + P @ Ao
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).max() < 0
    if alpha is not None:
        assert np.linalg.eigvals(Ao).real.max() <= -alpha * (1 - DECAY_RTOL)
    assert obs.report.passed


@PROFILE
@given(plants())
def test_checks_decide_and_both_algorithms_meet_their_contracts(case):
    plant, mon, info = case
    n = plant.n_states
    aug = augment(plant, mon)
    C_h = plant.C[list(aug.healthy), :]
    checks = smo_existence_checks(aug.Ab, aug.Fb, aug.Cb, A=plant.A, C_healthy=C_h)
    failed = [c.name for c in checks if not c.passed]
    if info["defect"] is None:
        assert not failed and obsv_rank(plant.A, C_h) == n
    elif info["defect"] == "stable-unobservable":
        assert failed == ["(A, C_healthy) observable"]
    else:                                          # an unstable zero is also unobservable
        assert failed == ["invariant zeros of (Ab, Fb, Cb) stable", "(A, C_healthy) observable"]

    # --- Algorithm A: requested poles, certificate -- or the failing check's name ----------
    if failed:
        with pytest.raises(DesignError) as exc:
            ff.design_observer(plant, mon, dt=1e-3, poles=lambda_o(n))
        assert exc.value.condition == failed[0]
    else:
        obs = ff.design_observer(plant, mon, dt=1e-3, poles=lambda_o(n))
        Ao = aug.Ab - obs.L @ aug.Cb
        want = list(lambda_o(n)) + [-obs.kappa] * plant.n_sensors
        assert eig_match(np.linalg.eigvals(Ao), want) <= 1e-6 * obs.kappa
        assert_certificate(obs)

    # --- Algorithm B: needs only rank + stable invariant zeros; the LMI decides alpha ----------
    failed_B = [f for f in failed if f != "(A, C_healthy) observable"]
    if failed_B:
        with pytest.raises(DesignError) as exc:
            ff.design_observer(plant, mon, dt=1e-3, method="B", alpha=ALPHA)
        assert exc.value.condition == failed_B[0]
        return
    try:
        obs = ff.design_observer(plant, mon, dt=1e-3, method="B", alpha=ALPHA)
    except DesignError as err:
        assert err.condition == "LMI feasibility", str(err)
        # infeasible only where an invariant zero (the hidden stable mode) bounds alpha
        assert info["defect"] == "stable-unobservable" and -info["s_hidden"] < 1.2 * ALPHA, str(err)
        assert "alpha <" in str(err)
        return
    if info["defect"] == "stable-unobservable":
        assert -info["s_hidden"] > ALPHA * (1 - DECAY_RTOL)       # the zero is an eigenvalue of Ab - L Cb
    assert_certificate(obs, alpha=ALPHA)


@PROFILE
@given(plants(defects=(None,)), st.data())
def test_constant_bias_is_reconstructed_open_loop(case, data):
    plant, mon, info = case
    j = data.draw(st.integers(0, len(mon) - 1), label="faulty channel")
    for method in ("A", "B"):
        obs = ff.design_observer(plant, mon, dt=1e-3, poles=lambda_o(plant.n_states), method=method, alpha=ALPHA)
        Ao = obs.aug.Ab - obs.L @ obs.aug.Cb
        dt = min(1e-3, 0.2 / np.abs(np.linalg.eigvals(Ao)).max())   # Euler-stable observer
        if dt < 1e-3:
            obs = ff.design_observer(plant, mon, dt=dt, poles=lambda_o(plant.n_states), method=method, alpha=ALPHA)
        scn = ff.Scenario(plant=plant, monitored=mon, controller=None, theta=None, uncertainty=None,
                          reference=(ff.Step(0.0, 1e9, 0.0),),
                          faults=(ff.faults.Bias(mon[j], value=BIAS, start=0.5),), horizon=12.0, dt=dt)
        res = ff.simulate(scn, observer=obs, log_every=max(1, int(round(1e-2 / dt))))
        assert res.status == "ok"
        assert np.all(np.isfinite(res.f_hat))
        np.testing.assert_array_equal(res.x, 0.0)          # zero input: the (possibly unstable) plant rests
        tail = res.t >= 11.0        # B's slowest pole is -alpha = -1: 10 s after onset the transient is e^-10
        err = np.abs(res.f_hat[tail] - res.reconstruction_target()[tail]).max()
        note(f"method {method}: steady-state |f_hat - f| = {err:.3g} (dt = {dt:g})")
        assert err <= 0.01 * BIAS
