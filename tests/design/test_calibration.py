"""Thresholds calibrated on healthy data (theory §4.14): the score is the kernel's decision, the
conformal rank and its false-alarm law, the calibration file, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import beta

import forklift_ftc as ff
from forklift_ftc.design.calibration import (ThresholdCalibration, calibrate_threshold, conformal_rank, far_law,
                                             persistence_samples, run_score, with_calibration)
from forklift_ftc.design.thresholds import UncertaintySet
from forklift_ftc.errors import ArgumentTypeError, ConfigError, DesignError, ParameterError
from forklift_ftc.faults import Noise
from forklift_ftc.paper.plant import paper_plant
from tests.helpers import DT, MON


def _cal(q, n=1):
    return ThresholdCalibration(scale=q, alpha=0.01, mode="pac", delta=0.05, n=n, k=n, unit="run", unit_s=3.0,
                                scores=(q,) * n, sensors=MON)


@pytest.fixture(scope="module")
def noisy_run():
    unc = UncertaintySet(dA_radius=0.1, dB_radius=0.1, noise_sd=0.002)
    obs = ff.design_observer(paper_plant(), MON, dt=DT, uncertainty=unc)
    scn = ff.paper.paper_scenario("S1", dt=DT, horizon=3.0,
                                  faults=tuple(Noise(s, sd=0.002, seed=i + 1) for i, s in enumerate(MON)))
    ctrl = ff.design_controller(paper_plant(), monitored=MON, T_r=scn.T_r, dt=DT)
    return scn, obs, ctrl, ff.simulate(scn, observer=obs, controller=ctrl, log_every=1)


def test_score_is_the_kernels_decision(noisy_run):
    """A healthy run alarms at scale q iff its score exceeds q: just above the score no flag, just
    below a flag on the channel that sets it (the kernel's persistence, its threshold scaled)."""
    scn, obs, ctrl, r = noisy_run
    assert not np.isfinite(r.flag_times).any()
    s = run_score(r.f_hat, r.J, dt=DT, T_d=obs.T_d)
    assert s.shape == (3,) and np.all(s > 0)
    q, i = float(s.max()), int(np.argmax(s))
    above = ff.simulate(scn, observer=with_calibration(obs, _cal(q * (1 + 1e-9))), controller=ctrl, log_every=1)
    below = ff.simulate(scn, observer=with_calibration(obs, _cal(q * (1 - 1e-6))), controller=ctrl, log_every=1)
    assert not np.isfinite(above.flag_times).any()
    assert np.isfinite(below.flag_times[i])
    np.testing.assert_allclose(above.J, q * (1 + 1e-9) * r.J, rtol=1e-12)    # every threshold scaled
    # a decimated record bounds the exact score from above
    dec = ff.simulate(scn, observer=obs, controller=ctrl, log_every=5)
    assert np.all(run_score(dec.f_hat, dec.J, dt=DT, T_d=obs.T_d, record_every=5) >= s * (1 - 1e-12))


def test_score_windows_and_missing_samples():
    assert persistence_samples(0.02, 1e-3) == 20 and persistence_samples(0.0, 1e-3) == 0
    r = np.array([0.1, 0.5, 0.6, 0.55, 0.1, 0.9, 0.2])[:, None]
    # window of N + 1 = 3 samples: max over t of the minimum of three
    assert run_score(r, 1.0, dt=1.0, T_d=2.0)[0] == pytest.approx(0.5)
    assert run_score(r, 2.0, dt=1.0, T_d=0.0)[0] == pytest.approx(0.45)
    inv = np.zeros_like(r, bool)
    inv[2] = True                                # a missing sample breaks every window through it
    assert run_score(r, 1.0, dt=1.0, T_d=2.0, invalid=inv)[0] == pytest.approx(0.1)
    with pytest.raises(ParameterError, match="J must be positive"):
        run_score(r, 0.0, dt=1.0, T_d=2.0)


def test_rank_and_false_alarm_law():
    n, a = 999, 0.01
    assert conformal_rank(n, a, mode="marginal") == 990
    k = conformal_rank(n, a, delta=0.05)
    assert beta.sf(a, n + 1 - k, k) <= 0.05 < beta.sf(a, n + 2 - k, k - 1)       # the smallest such k
    assert far_law(n, k)["mean"] == pytest.approx((n + 1 - k) / (n + 1))
    assert conformal_rank(299, a, delta=0.05) == 299                                # (1 - a)^299 <= 0.05
    with pytest.raises(DesignError, match="need n >= 99"):
        conformal_rank(50, a, mode="marginal")
    with pytest.raises(DesignError, match="need n >= 299"):
        conformal_rank(200, a, delta=0.05)
    # the marginal guarantee, by simulation: the realised FAR over many calibration sets averages (n+1-k)/(n+1)
    rng = np.random.default_rng(0)
    n, a = 99, 0.05
    k = conformal_rank(n, a, mode="marginal")
    fars = [1.0 - np.sort(rng.random(n))[k - 1] for _ in range(4000)]      # uniform scores: FAR = 1 - q
    assert np.mean(fars) == pytest.approx((n + 1 - k) / (n + 1), abs=4 * np.std(fars) / np.sqrt(4000))


def test_calibrate_threshold_file_roundtrip_and_errors(tmp_path, noisy_run):
    rng = np.random.default_rng(1)
    sc = rng.gamma(4.0, 0.01, size=(400, 3))
    cal = calibrate_threshold(sc, alpha=0.05, delta=0.1, sensors=MON, unit_s=20.0, ranges={"noise_sd": [0.0, 1e-3]})
    assert cal.scale == np.sort(sc.max(1))[cal.k - 1] and cal.n == 400
    assert "rank" in cal.statement() and cal.report().passed
    assert cal.check_range(noise_sd=[0.0, 5e-4]) == []
    assert "1 of 2 values" in cal.check_range(noise_sd=[0.0, 2e-3])[0]
    # many new units drawn like the calibration: a few beyond its extremes are expected (2/(n+1) each)
    many = np.r_[np.linspace(0.0, 1e-3, 5000), 1.0001e-3, 1.0002e-3]
    assert cal.check_range(noise_sd=many) == []
    assert "lie outside" in cal.check_range(noise_sd=np.r_[many, np.full(200, 2e-3)])[0]
    p = tmp_path / "cal.json"
    cal.to_json(p)
    back = ThresholdCalibration.load(p)
    assert back == cal
    p.write_text(json.dumps({"format": "other"}))
    with pytest.raises(ConfigError, match="not a threshold calibration"):
        ThresholdCalibration.load(p)
    with pytest.raises(ConfigError, match="not found"):
        ThresholdCalibration.load(tmp_path / "none.json")
    with pytest.raises(ParameterError, match="inf allowed"):
        calibrate_threshold([0.1, np.nan], alpha=0.5, unit_s=1.0)
    with pytest.raises(DesignError, match="residual is zero"):
        calibrate_threshold(np.zeros(100), alpha=0.1, unit_s=1.0)
    _, obs, _, _ = noisy_run
    fixed = ff.design_observer(paper_plant(), MON, dt=DT)
    with pytest.raises(ParameterError, match="adaptive threshold, the observer has the fixed"):
        with_calibration(fixed, cal)
    with pytest.raises(ArgumentTypeError, match="ThresholdCalibration"):
        with_calibration(obs, 0.5)
    assert with_calibration(with_calibration(obs, cal), None).calibration is None


def test_realtime_stepper_decides_with_the_calibrated_threshold(noisy_run):
    """RealtimeFTC (the ECU-style stepper) over a calibrated run's readings and inputs tests the
    scaled threshold and flags where the run flags."""
    scn, obs, ctrl, r = noisy_run
    q = float(run_score(r.f_hat, r.J, dt=DT, T_d=obs.T_d).max()) * (1 - 1e-6)
    o2 = with_calibration(obs, _cal(q))
    ref = ff.simulate(scn, observer=o2, controller=ctrl, log_every=1)
    rt = ff.RealtimeFTC(o2, None, theta=scn.theta)         # the observer over the run's (y, u)
    flagged = None
    for k in range(ref.t.size - 1):
        rt.set_input(ref.u[k])
        rt.step(np.ascontiguousarray(ref.y[k]), float(ref.t[k]))
        np.testing.assert_allclose(rt.J, ref.J[k], rtol=1e-9)
        if flagged is None and rt.flags.any():
            flagged = float(ref.t[k])
    assert flagged == pytest.approx(float(np.nanmin(ref.flag_times)))


@pytest.mark.parametrize("change, pattern", [
    ({"alpha": 5}, r"alpha must lie in \(0, 1\), got 5"),
    ({"delta": 0.0}, r"delta must lie in \(0, 1\), got 0"),
    ({"k": 100}, r"k must be a rank 1 <= k <= n = 20, got 100"),
    ({"k": 0}, r"k must be >= 1, got 0"),
    ({"n": 20.0}, r"n must be an integer, got float"),
    ({"scores": []}, r"scores must hold the n = 20 calibration scores, got 0"),
    ({"scores": ["x"] * 20}, r"scores\[0\] must be a number, got 'x'"),
    ({"scale": 1.0}, r"scale must be the rank-k score scores\[19\] = .* \(k = 20\), got 1.0"),
    ({"k": 19, "scale": None}, r"k must be the rank the marginal rule gives for n = 20, alpha = 0.06 \(k = 20\), "
                               r"got 19"),
    ({"bogus": 1}, r"unknown keys \['bogus'\]"),
    ({"sensors": "gamma"}, r"sensors must be a list of sensor names, got 'gamma'"),
    ({"ranges": {"dt": [1e-3]}}, r"ranges.dt must be a list of 2 numbers, got \[0.001\]"),
    ({"unit": "hour"}, r"unit must be 'run' or 'segment', got 'hour'"),
])
def test_calibration_file_contradictions_are_refused(tmp_path, change, pattern):
    """A calibration file is the one calibrate wrote: each value valid, k the rule's rank of n
    (alpha, mode, delta), scale the k-th of the n sorted scores, no unknown key; one error naming the
    file and the key."""
    rng = np.random.default_rng(3)
    cal = calibrate_threshold(rng.gamma(4.0, 0.01, size=20), alpha=0.06, mode="marginal", sensors=MON,
                              unit="segment", unit_s=0.5, ranges={"dt": [1e-3]})
    d = cal.to_dict()
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(d))
    assert ThresholdCalibration.load(p) == cal                       # the file as written loads
    d.update(change)
    if d["scale"] is None:                                           # the rank-k score of the wrong k
        d["scale"] = d["scores"][d["k"] - 1]
    p.write_text(json.dumps(d))
    with pytest.raises(ConfigError, match=f"^{tmp_path / 'cal.json'}: " + pattern) as info:
        ThresholdCalibration.load(p)
    assert "\n" not in str(info.value)


def test_calibration_scores_must_be_sorted_and_a_direct_object_consistent():
    cal = calibrate_threshold(np.linspace(0.1, 1.0, 20), alpha=0.06, mode="marginal", unit_s=1.0)
    d = cal.to_dict()
    with pytest.raises(ConfigError, match=r"^f.json: scores must be sorted ascending .* scores\[1\] = 0.952632 < "
                                          r"scores\[0\] = 1"):
        ThresholdCalibration.from_dict({**d, "scores": d["scores"][::-1]}, source="f.json")
    with pytest.raises(ConfigError, match=r"^f.json: scores must be >= 0 \(inf allowed\), scores\[0\] is -1"):
        ThresholdCalibration.from_dict({**d, "scores": [-1.0] + d["scores"][1:]}, source="f.json")
    with pytest.raises(ParameterError, match=r"k must be a rank 1 <= k <= n = 1, got 2"):
        ThresholdCalibration(scale=1.0, alpha=0.01, mode="pac", delta=0.05, n=1, k=2, unit="run", unit_s=1.0,
                             scores=(1.0,), sensors=())
