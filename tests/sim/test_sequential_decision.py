"""The sequential decision of a noisy log (theory §4.13): the kernel's CUSUM on ``|f_hat| / J``
beside (or in place of) the persistence rule, the same decision in the lane kernel, the generic C
and the event timeline, and the log design that chooses it from the noise-only replay."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.runtime.events import timeline, timeline_rule
from forklift_ftc.sim.batch import simulate_batch
from forklift_ftc.sim.diagnose import _cusum, design_for_log, diagnose

from tests.helpers import MON

DT = 1e-2


def _bias_log(plant, *, F, t0=1.0, T=3.0, sensor=0, sd=0.0, seed=0):
    """A log of the paper plant at rest with a constant bias F on one sensor from t0, plus white noise."""
    K = int(round(T / DT))
    t = np.arange(K) * DT
    y = np.random.default_rng(seed).normal(0.0, sd, (K, plant.n_sensors)) if sd else np.zeros((K, plant.n_sensors))
    y[t >= t0 - 1e-12, sensor] += F
    return t, y, np.zeros((K, plant.n_inputs))


def _first_cusum_alarm(f, J, h):
    """Index of the first sample at which max(0, g + |f| / J - 1) exceeds h (numpy, independent of the kernel)."""
    g = _cusum(np.abs(f) / J - 1.0)
    hit = np.flatnonzero(g > h)
    return int(hit[0]) if hit.size else None


@pytest.mark.parametrize("eps", [0.0, 0.8])
def test_kernel_flags_at_the_cusum_of_the_raw_reconstruction_or_the_persistence_rule(eps):
    """A constant bias of 1.5 J on gamma: the kernel flags at the first sample where the CUSUM of the
    observer's raw reconstruction exceeds h, or where the persistence rule on the (smoothed) statistic
    fires, whichever comes first; the healthy channels stay unflagged; the statistic and the record's
    f_obs are the design's without the CUSUM; the timeline's first event is the flag."""
    plant = ff.paper.paper_plant()
    obs = ff.design_observer(plant, MON, dt=DT)
    q = len(MON)
    sm = dataclasses.replace(obs, decision_eps=(eps,) * q if eps else None)
    t, y, u = _bias_log(plant, F=1.5 * obs.J)
    base = diagnose(sm, y, u)                                      # the persistence rule alone
    for h in (1.0, 6.0, 40.0):                                     # CUSUM first, ..., persistence first
        seq = dataclasses.replace(sm, decision_cusum=(h,) * q)
        d = diagnose(seq, y, u)
        np.testing.assert_array_equal(d.f_hat, base.f_hat)
        np.testing.assert_array_equal(d.f_obs, base.f_obs)
        k = _first_cusum_alarm(base.f_obs[:, 0], base.J[:, 0], h)
        want = min(t[k] if k is not None else np.inf, base.flag_times[0])
        assert d.flag_times[0] == pytest.approx(want, abs=1e-9)
        assert np.all(np.isnan(d.flag_times[1:]))
        ev = [e for e in d.events if e.cause == "threshold"]
        assert ev and ev[0].sensor == MON[0] and ev[0].onset_s == pytest.approx(d.flag_times[0])
    if eps:
        np.testing.assert_array_equal(base.f_obs, diagnose(obs, y, u).f_hat)   # f_obs: before the smoothing
    assert diagnose(dataclasses.replace(sm, decision_cusum=(1.0,) * q), y, u).flag_times[0] < base.flag_times[0]


def test_lanes_and_generic_c_run_the_same_decision_and_smoothing():
    """The lane kernel (and the generic C, where a compiler is installed) give the scalar kernel's
    flags, flag times, smoothed statistic and raw reconstruction for designs with the decision
    smoothing and the sequential decision; one batch holds both kinds of lane parameter: per lane
    (gamma's smoothing and CUSUM, delta's smoothing) and shared (p's CUSUM, delta's none: literals)."""
    scn = ff.paper.paper_scenario("S8", dt=1e-3, horizon=6.0)
    obs = ff.design_observer(scn.plant, scn.monitored, dt=scn.dt, **dict(scn.observer_options or {}))
    seq = dataclasses.replace(obs, decision_eps=(0.9, 0.0, 0.8), decision_cusum=(30.0, 20.0, 0.0))
    other = dataclasses.replace(obs, decision_cusum=(0.0, 20.0, 0.0))
    engines = ["scalar", "simd"] + (["c"] if shutil.which("cc") or shutil.which("gcc") else [])
    out = {e: simulate_batch([scn, scn], observers=[seq, other], engine=e, log_every=1) for e in engines}
    ref = out["scalar"]
    assert np.isfinite(ref[0].flag_times).all()
    for e in engines[1:]:
        for a, b in zip(ref, out[e]):
            np.testing.assert_array_equal(a.flag_times, b.flag_times)
            for name in ("f_hat", "f_obs"):
                ra, rb = getattr(a, name), getattr(b, name)
                np.testing.assert_allclose(rb, ra, rtol=0, atol=1e-12 * max(1.0, np.abs(ra).max()))


def test_noisy_log_design_adds_the_cusum_and_stays_quiet_on_noise():
    """At 100 Hz with sensors of sd 0.001 (f_hat's noise alone passes J), the log design keeps the
    smoothed persistence rule and adds the sequential decision on the raw reconstruction, with h at
    least 2 T_d / dt (a reconstruction at 2 J accumulates h in 2 T_d): a 3 J bias is flagged within
    2 T_d, sooner than by the smoothed persistence rule alone, and a 200 s noise-only log of another
    seed raises no event."""
    plant = ff.paper.paper_plant()
    t, y, u = _bias_log(plant, F=0.0, T=200.0, sd=0.001, seed=11)
    obs, rep = design_for_log(plant, MON, dt=DT, y=y, u=u)
    assert obs.decision_cusum is not None and any(h > 0 for h in obs.decision_cusum)
    assert all(h == 0 or h >= 2 * obs.T_d / DT - 1e-9 for h in obs.decision_cusum)
    np.testing.assert_array_equal(rep["cusum_h"], obs.decision_cusum)
    assert rep["noise_response"] == "the log with added noise, less the log"
    _, rep_map = design_for_log(plant, MON, dt=DT, noise_sd=0.001)           # no log (a monitor's start)
    assert rep_map["noise_response"] == "a noise-only replay" and np.any(rep_map["cusum_h"] > 0)
    smoothed = np.asarray(obs.decision_eps) > 0
    assert np.all((np.asarray(obs.decision_cusum) > 0) == smoothed)    # both where the raw noise passes J / 2
    d = diagnose(obs, y, u)
    assert not any(e.cause == "threshold" for e in d.events), [e.to_dict() for e in d.events]
    assert np.all(np.isnan(d.flag_times))
    t2, y2, u2 = _bias_log(plant, F=3.0 * obs.J, T=4.0, sd=0.001, seed=12)
    d2 = diagnose(obs, y2, u2)
    assert d2.faulty() == [MON[0]]
    assert 1.0 <= d2.flag_times[0] <= 1.0 + 2 * obs.T_d + 1e-9
    late = diagnose(dataclasses.replace(obs, decision_cusum=None), y2, u2).flag_times[0]
    assert late > d2.flag_times[0]                                   # the smoothing alone is later


def test_bad_sequential_decision_parameters_are_refused():
    plant = ff.paper.paper_plant()
    obs = ff.design_observer(plant, MON, dt=DT)
    t, y, u = _bias_log(plant, F=0.0, T=0.5)
    with pytest.raises(ff.errors.ParameterError, match="decision_cusum"):
        diagnose(dataclasses.replace(obs, decision_cusum=(-1.0,) * len(MON)), y, u)
    with pytest.raises(ff.errors.ParameterError, match="decision_cusum"):
        diagnose(dataclasses.replace(obs, decision_cusum=(1.0,)), y, u)
