"""The CUSUM decision on the normalised residual (theory §4.11)."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.decisions import CusumDecision, cusum_arl, design_cusum
from forklift_ftc.design.thresholds import UncertaintySet
from forklift_ftc.errors import ArgumentTypeError, DesignError, ParameterError
from forklift_ftc.paper.plant import paper_plant
from forklift_ftc.sim.diagnosers import run_cusum
from tests.helpers import DT, MON


@pytest.fixture(scope="module")
def observer():
    unc = UncertaintySet(dA_radius=0.1, dB_radius=0.1, noise_sd=0.001)
    return ff.design_observer(paper_plant(), MON, dt=DT, uncertainty=unc)


def test_mean_run_length_matches_a_simulation():
    """Brook and Evans' Markov chain against a Monte Carlo of the same i.i.d. CUSUM (a case with
    short run lengths: increments 0.5 (|N| - 1)); within 4 standard errors."""
    rng = np.random.default_rng(3)
    for h in (1.0, 2.0):
        L = np.empty(2000)
        for r in range(L.size):
            g, k = 0.0, 0
            while g <= h:
                k += 1
                g = max(0.0, g + 0.5 * (abs(rng.standard_normal()) - 1.0))
            L[r] = k
        assert cusum_arl(0.5, 1.0, 1.0, h) == pytest.approx(L.mean(), abs=4 * L.std() / np.sqrt(L.size))
    assert cusum_arl(0.0, 4.0, 1.0, 0.1) == np.inf                 # no noise: the bound is never passed
    assert cusum_arl(0.04, 4.0, 1.0, 0.2) > cusum_arl(0.04, 4.0, 1.0, 0.1) > 1e9


def test_design_reaches_its_mean_run_length(observer):
    cd = design_cusum(observer, dt=1e-3, arl0=1e7)
    assert isinstance(cd, CusumDecision) and cd.report.passed
    assert cd.h >= 0.1 and cd.arl0 >= 1e7 and cd.kappa == 1.0 and cd.T_d == 0.0
    assert np.all(cd.c > 0) and cd.n_sigma == pytest.approx(4.0)
    with pytest.raises(DesignError, match="threshold"):
        design_cusum(ff.design_observer(paper_plant(), MON, dt=DT), dt=1e-3)
    with pytest.raises(ParameterError, match="kappa"):
        design_cusum(observer, dt=1e-3, kappa=0.5)
    with pytest.raises(ArgumentTypeError, match="ObserverDesign"):
        design_cusum("observer", dt=1e-3)


def test_accumulates_the_excess_and_isolates_the_largest(observer):
    cd = design_cusum(observer, dt=1e-3)
    N, q = 400, 3
    J = np.full((N, q), 0.02)
    F = np.full((N, q), 0.018)                       # r = 0.9: below the bound, g stays 0
    r0 = run_cusum(cd, F, J)
    assert not np.isfinite(r0.alarm_time) and r0.isolated == -1 and not r0.g.any()
    F2 = F.copy()
    F2[100:, 2] = 0.0205                             # r = 1.025: the persistence rule would need T_d
    F2[100:, 0] = 0.0201                             # a smaller excess on another channel
    r1 = run_cusum(cd, F2, J, t0=1.0)
    k = int(np.floor(cd.h / 0.025 + 1e-9))           # further samples until the accumulated excess passes h
    assert r1.isolated == 2 and r1.alarm_time == pytest.approx(1.0 + (100 + k) * 1e-3)
    assert np.isnan(r1.flag_times[[0, 1]]).all() and r1.flag_times[2] == r1.alarm_time
    F3 = F.copy()
    F3[50, 1] = np.nan                               # a dropout: at once
    assert run_cusum(cd, F3, J).isolated == 1
    miss = np.zeros((N, q), dtype=bool)
    miss[70, 0] = True                               # the log's reading missing, f_hat held
    rm = run_cusum(cd, F, J, missing=miss, t0=0.0)
    assert rm.isolated == 0 and rm.alarm_time == pytest.approx(70 * 1e-3)
    with pytest.raises(ParameterError, match="missing"):
        run_cusum(cd, F, J, missing=miss[:, :2])
    with pytest.raises(ParameterError, match="f_hat and J"):
        run_cusum(cd, F[:, :2], J)
    with pytest.raises(ParameterError, match="J must be > 0"):
        run_cusum(cd, F, np.zeros_like(J))


def test_on_runs_inside_the_set(observer):
    """A fault-free run inside the set never alarms; a bias on delta alarms on delta, about when
    the observer's own persistence flag does (the CUSUM is faster where the excess over J is
    large, slower where it is a sliver: it needs an accumulated excess of h)."""
    plant = paper_plant()
    ctrl = ff.design_controller(plant, monitored=MON, T_r=8.0, variant="ismc")
    base = dict(plant=plant, monitored=MON, horizon=8.0, dt=DT, theta=ff.Theta(), reference=(ff.Step(1.0, 7.0, 0.15),),
                controller="ismc", T_r=8.0, uncertainty=ff.Uncertainty(dA=0.07 * np.eye(6), dB=np.zeros((6, 1))))
    cd = design_cusum(observer, dt=DT)
    free = ff.simulate(ff.Scenario(**base), observer=observer, controller=ctrl, log_every=1)
    assert not np.isfinite(run_cusum(cd, free.f_hat, free.J).alarm_time)
    faulty = ff.simulate(ff.Scenario(**base, faults=(ff.faults.Bias("delta", 0.08, start=4.0),)),
                         observer=observer, controller=ctrl, log_every=1)
    rc = run_cusum(cd, faulty.f_hat, faulty.J, t0=float(faulty.t[0]))
    own = faulty.flag_times[2]
    assert np.isfinite(own) and rc.isolated == 2 and 4.0 <= rc.alarm_time <= own + 0.05
