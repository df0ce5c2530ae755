"""Metrics (theory §6): hand-computable cases of the building blocks and the schema of evaluate()."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import ParameterError
from forklift_ftc.metrics import Metrics, chattering_pp, convergence_time, recovery_time

from tests.helpers import DT, paper_case


def grid(t1=10.0, dt=0.1):
    return np.round(np.arange(0.0, t1 + dt / 2, dt), 10)


# ----------------------------------------------------------------------------------------------
# recovery_time
# ----------------------------------------------------------------------------------------------

def test_recovery_time_hand_case():
    t = grid()
    dev = np.where(t < 3.0, 1.0, 0.1)[:, None]
    # violated up to 2.9, fine from 3.0: recovered 1.0 s after t_from = 2
    assert recovery_time(t, dev, np.array([0.5]), 2.0, 10.0) == pytest.approx(1.0)


def test_recovery_time_never_violated_and_never_recovered():
    t = grid()
    assert recovery_time(t, np.zeros((t.size, 2)), np.array([0.1, 0.1]), 2.0, 10.0) == 0.0
    assert recovery_time(t, np.ones((t.size, 1)), np.array([0.5]), 2.0, 10.0) is None
    # empty window
    assert recovery_time(t, np.zeros((t.size, 1)), np.array([0.5]), 20.0, 30.0) is None


def test_recovery_time_all_channels_and_window_end():
    t = grid()
    dev = np.zeros((t.size, 2))
    dev[t < 4.0, 0] = 1.0            # channel 0 recovers at 4.0
    dev[t < 5.0, 1] = -1.0           # channel 1 (negative deviation) at 5.0
    dev[t > 8.0, 0] = 1.0            # violated again after the window end
    assert recovery_time(t, dev, np.array([0.5, 0.5]), 3.0, 8.0) == pytest.approx(2.0)
    # with the late violation inside the window: never recovered
    assert recovery_time(t, dev, np.array([0.5, 0.5]), 3.0, 10.0) is None
    # per-channel tolerances: a looser tolerance on channel 1 ignores it
    assert recovery_time(t, dev, np.array([0.5, 2.0]), 3.0, 8.0) == pytest.approx(1.0)


def test_recovery_time_nan_counts_as_violation():
    t = grid()
    dev = np.zeros((t.size, 1))
    dev[t == 6.0] = np.nan
    assert recovery_time(t, dev, np.array([0.5]), 2.0, 10.0) == pytest.approx(4.1)


# ----------------------------------------------------------------------------------------------
# convergence_time
# ----------------------------------------------------------------------------------------------

def test_convergence_time_hand_cases():
    t = grid(5.0, 0.01) + 4.0                      # a window starting at the onset t0 = 4
    err = np.exp(-(t - 4.0))
    # |err| <= 0.1 from t - 4 >= ln 10 = 2.3026, i.e. the sample 2.31 s after onset
    assert convergence_time(t, err, 0.1, 4.0) == pytest.approx(2.31, abs=1e-9)
    assert convergence_time(t, 0.01 * np.ones_like(t), 0.1, 4.0) == 0.0
    bad_end = np.zeros_like(t)
    bad_end[-1] = 1.0
    assert convergence_time(t, bad_end, 0.1, 4.0) is None
    # a late excursion resets convergence
    err2 = np.zeros_like(t)
    err2[t < 4.5] = 1.0
    err2[np.isclose(t, 6.0)] = -0.2
    assert convergence_time(t, err2, 0.1, 4.0) == pytest.approx(2.01, abs=1e-9)


# ----------------------------------------------------------------------------------------------
# chattering_pp
# ----------------------------------------------------------------------------------------------

def test_chattering_constant_and_ramp_are_zero():
    t = grid(20.0, DT)
    assert chattering_pp(t, np.full(t.size, 3.0), (13.0, 15.5)) == pytest.approx(0.0, abs=1e-12)
    # a ramp minus its trailing average is a constant offset: no peak-to-peak
    assert chattering_pp(t, 2.0 * t, (13.0, 15.5)) == pytest.approx(0.0, abs=1e-9)


def test_chattering_alternating_sign():
    t = grid(20.0, DT)
    sig = np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    # 5 ms at 1 ms: a 5-sample trailing average of +-1 is +-0.2, residual +-0.8 -> 1.6
    assert chattering_pp(t, sig, (13.0, 15.5)) == pytest.approx(1.6)
    # only the window counts: a huge excursion outside it changes nothing
    sig2 = sig.copy()
    sig2[t < 10.0] = 1e6
    assert chattering_pp(t, sig2, (13.0, 15.5)) == pytest.approx(1.6)
    # amplitude scales linearly
    assert chattering_pp(t, 0.01 * sig, (13.0, 15.5)) == pytest.approx(0.016)


def test_chattering_degenerate_inputs():
    assert math.isnan(chattering_pp(np.array([0.0]), np.array([1.0]), (0.0, 1.0)))
    t = grid(20.0, DT)
    assert math.isnan(chattering_pp(t, np.zeros_like(t), (30.0, 31.0)))


# ----------------------------------------------------------------------------------------------
# evaluate()
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def s1_metrics(s1_runs):
    res, base = s1_runs
    return ff.evaluate(res, base, windows=ff.paper.paper_windows(res.scenario))


def _num_or_none(v):
    return v is None or (isinstance(v, float) and math.isfinite(v))


def test_evaluate_schema_types(s1_metrics):
    m = s1_metrics
    assert isinstance(m, Metrics)
    assert isinstance(m.t_detect_s, float)
    assert m.t_detect_s == pytest.approx(4.02, abs=0.05)          # theory §8
    assert isinstance(m.windows, list) and len(m.windows) == 1
    w = m.windows[0]
    assert set(w) == {"sensor", "t0", "t1", "t_conv_s", "rms_error", "rms_fault"}
    assert w["sensor"] == "gamma" and isinstance(w["sensor"], str)
    assert w["t0"] == 4.0 and w["t1"] == 20.0                    # clipped to the horizon
    for k in ("t0", "t1", "rms_error", "rms_fault"):
        assert isinstance(w[k], float) and math.isfinite(w[k])
    assert _num_or_none(w["t_conv_s"])
    assert w["t_conv_s"] <= 0.05                                   # theory §8: 0.004 s
    for k in ("max_false_fhat", "chatter_u_pp", "peak_u"):
        assert isinstance(getattr(m, k), float) and math.isfinite(getattr(m, k))
    assert _num_or_none(m.t_recover_s) and _num_or_none(m.t_recover10_s)
    assert m.t_recover10_s <= m.t_recover_s                        # 2 tol recovers earlier
    assert m.status == "ok" and m.false_flags == []
    assert len(m.peak_dev_4_8) == 3 and len(m.tolerances) == 3


def test_evaluate_reference_values(s1_metrics):
    m = s1_metrics
    # theory §6: tol_j = 0.05 max|x_ff,j| = [0.0114, 0.0014, 0.0050]
    np.testing.assert_allclose(m.tolerances, [0.0114, 0.0014, 0.0050], rtol=0.05)
    # theory §8, S1: RMS 0.0066 (RMS f 0.127); peak dev 4-8 s 0.070, 0.033, 0.032; T_rec 1.24
    assert m.windows[0]["rms_fault"] == pytest.approx(0.127, rel=0.05)
    np.testing.assert_allclose(m.peak_dev_4_8, [0.070, 0.033, 0.032], rtol=0.1)
    assert m.t_recover_s == pytest.approx(1.24, abs=0.05)
    # theory §9: no chattering with g <= 2
    assert m.chatter_u_pp < 1e-6


def test_evaluate_is_consistent_with_the_raw_signals(s1_runs, s1_metrics):
    res, base = s1_runs
    m = s1_metrics
    sel = (res.t >= 4.5) & (res.t < 20.0)
    err = res.f_hat[sel, 0] - res.f[sel, 0]
    assert m.windows[0]["rms_error"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-12)
    assert m.max_false_fhat == pytest.approx(float(np.abs(res.f_hat[:, 1:]).max()), rel=1e-12)
    assert m.peak_u == pytest.approx(float(np.abs(res.u).max()), rel=1e-12)
    assert m.t_detect_s == res.flag_times[0]


def test_metrics_to_dict_is_strict_json(s1_metrics):
    d = s1_metrics.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back["t_detect_s"] == pytest.approx(s1_metrics.t_detect_s)
    assert back["windows"][0]["sensor"] == "gamma"


def test_evaluate_S3_windows():
    scn = paper_case("S3")
    m = ff.evaluate(ff.simulate(scn), ff.simulate(scn.fault_free()))
    # the zero-valued window [10, 12) is not a fault window; the last one is clipped at 20 s
    assert [(w["t0"], w["t1"]) for w in m.windows] == [(4.0, 10.0), (12.0, 20.0)]
    assert all(w["sensor"] == "delta" for w in m.windows)
    # theory §8: RMS f 0.06 / 0.09; t_conv 0.002 / 0.078
    np.testing.assert_allclose([w["rms_fault"] for w in m.windows], [0.06, 0.09], rtol=1e-9)
    assert m.windows[1]["t_conv_s"] == pytest.approx(0.078, abs=0.02)


def test_evaluate_rejects_mismatched_baseline(s1_runs):
    res, base = s1_runs
    coarse = ff.simulate(base.scenario, log_every=10)
    with pytest.raises(ParameterError, match="same times"):
        ff.evaluate(res, coarse)


def test_metric_windows_are_arguments(s1_runs):
    """The window-bound quantities follow MetricWindows; the defaults know nothing of the paper."""
    res, base = s1_runs
    generic = ff.evaluate(res, base)
    assert generic.rms_dev_late is None                              # late window: not asked for
    dev = np.abs((res.x - base.x) @ res.scenario.plant.C[[0, 3, 4]].T)
    np.testing.assert_allclose(generic.peak_dev_4_8, dev.max(axis=0), rtol=1e-12)   # whole run
    w = ff.MetricWindows(chatter=(13.0, 15.5), peak=(5.0, 6.0), late_from=15.0)
    m = ff.evaluate(res, base, windows=w)
    sel = (res.t >= 5.0) & (res.t < 6.0)
    np.testing.assert_allclose(m.peak_dev_4_8, dev[sel].max(axis=0), rtol=1e-12)
    late = (res.x - base.x)[res.t >= 15.0] @ res.scenario.plant.C[0]
    assert m.rms_dev_late == pytest.approx(float(np.sqrt(np.mean(late ** 2))), rel=1e-12)
    # the paper's windows are its protocol's (theory §6)
    assert ff.paper.PAPER_WINDOWS.chatter == (13.0, 15.5) and ff.paper.PAPER_WINDOWS.peak == (4.0, 8.0)
    for bad in ({"chatter": (3.0, 1.0)}, {"peak": (1.0,)}, {"late_from": -1.0}, {"tol_fraction": 0.0}):
        with pytest.raises(ParameterError):
            ff.MetricWindows(**bad)
    with pytest.raises(ff.errors.ArgumentTypeError, match="MetricWindows"):
        ff.evaluate(res, base, windows=(13.0, 15.5))
