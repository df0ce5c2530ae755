"""The event timeline's rules (theory §4.6.1, forklift_ftc.runtime.events) on synthetic statistics:
the onset is the kernel's persistence rule, a threshold event ends by the release rule (hysteresis
and hold), a dropout ends when the records come back and the channel is watched again after the
settling window, a later fault is a new event, a parity relation's warm-up is waited for."""

from __future__ import annotations

import numpy as np
import pytest

from forklift_ftc.errors import DimensionError, ParameterError
from forklift_ftc.runtime.events import (EventTracker, TimelineRule, active_mask, sensor_verdict, timeline,
                                         timeline_rule)

DT = 1e-3
J = 0.02


def _rule(**kw):
    base = dict(sensors=("a", "b"), columns=(0, 2), dt=DT, T_d=0.02, release=0.5, hold=0.1, settle=0.05)
    base.update(kw)
    return TimelineRule(**base)


def _run(rule, stat, missing=None, p=3):
    K = stat.shape[0]
    t = np.arange(K) * DT
    miss = np.zeros((K, p), dtype=bool) if missing is None else missing
    return [(e.sensor, round(e.onset_s, 6), None if e.end_s is None else round(e.end_s, 6), e.cause)
            for e in timeline(rule, t, stat, np.full(stat.shape, J), miss)]


def test_onset_by_persistence_and_release_with_hysteresis_and_hold():
    K = 1000
    s = np.zeros((K, 2))
    s[100:110, 0] = 0.03          # above J for 10 ms < T_d: no event
    s[200:600, 0] = 0.03          # a fault from 0.2 s: onset after T_d = 20 ms
    s[300:350, 0] = 0.015         # a dip between J / 2 and J: the release needs |stat| < J / 2
    s[400:450, 0] = 0.001         # below J / 2 for 50 ms < hold: no release
    # after 0.6 s: below J / 2, released 0.1 s later; then a second fault is a new event
    s[800:, 0] = -0.05
    assert _run(_rule(), s) == [("a", 0.22, 0.7, "threshold"), ("a", 0.82, None, "threshold")]
    ev = timeline(_rule(), np.arange(K) * DT, s, np.full(s.shape, J), np.zeros((K, 3), bool))
    assert ev[0].quiet_s == pytest.approx(0.6)         # where the hold began: the end of the fault's span


def test_dropout_ends_with_the_records_then_settles_then_a_fault_is_a_new_event():
    K = 1000
    s = np.zeros((K, 2))
    miss = np.zeros((K, 3), dtype=bool)
    miss[100:160, 0] = True                  # sensor column 0 (channel a) missing for 60 ms
    s[100:200, 0] = 0.05                     # its reconstruction off while held and re-converging
    s[500:, 0] = 0.05                        # then a fault
    miss[300:310, 1] = True                  # a sensor no channel reads: nothing
    assert _run(_rule(), s, miss) == [("a", 0.1, 0.16, "dropout"), ("a", 0.52, None, "threshold")]
    # without the settling window the re-convergence itself would be a threshold event
    assert _run(_rule(settle=0.0), s, miss)[1] == ("a", 0.18, 0.3, "threshold")
    # a stat above J throughout the window starts counting at its end: onset = end + settle + T_d
    s2 = np.zeros((K, 2))
    s2[160:, 0] = 0.05
    assert _run(_rule(), s2, miss) == [("a", 0.1, 0.16, "dropout"), ("a", 0.23, None, "threshold")]


def test_a_dropout_ends_an_active_threshold_event():
    K = 600
    s = np.zeros((K, 2))
    s[100:, 1] = 0.05
    miss = np.zeros((K, 3), dtype=bool)
    miss[300:, 2] = True                     # channel b's sensor (column 2) stops for good
    assert _run(_rule(), s, miss) == [("b", 0.12, 0.3, "threshold"), ("b", 0.3, None, "dropout")]


def test_the_first_onset_is_the_kernel_latch_for_T_d_zero_and_one_sample():
    s = np.zeros((100, 2))
    s[10, 0] = 0.03
    assert _run(_rule(T_d=0.0), s)[0][:2] == ("a", 0.01)
    assert _run(_rule(T_d=DT), s) == []                  # one sample above, T_d = one sample: not held
    s[11, 0] = 0.03
    assert _run(_rule(T_d=DT), s)[0][:2] == ("a", 0.011)


def test_parity_warm_up_is_waited_for():
    """A channel decided by a parity relation (theory §4.12) is tested once ``warm + 1`` samples in
    a row had every sensor of the relation (the kernel's ``age >= warm``); a gap restarts it."""
    K = 400
    s = np.full((K, 2), 0.0)
    s[:, 0] = 0.05                            # above J from the start
    rule = _rule(warm=(30, 0), uses=((0, 1), ()))
    # the warm-up: tested from sample 30 (t = 0.03 s), held T_d: onset 0.05 s
    assert _run(rule, s)[0] == ("a", 0.05, None, "threshold")
    miss = np.zeros((K, 3), dtype=bool)
    miss[5, 1] = True                          # a sensor of the relation (not the channel's own)
    assert _run(rule, s, miss)[0] == ("a", 0.056, None, "threshold")


def test_live_tracker_equals_the_offline_loop_and_reports_changes():
    rng = np.random.default_rng(3)
    K = 3000
    s = np.where(rng.random((K, 2)) < 0.5, 0.0, 0.03) * (np.arange(K)[:, None] % 700 < 350)
    s[:, 1] = np.where(np.arange(K) % 900 < 400, 0.05, 0.0)
    miss = np.zeros((K, 3), dtype=bool)
    miss[1500:1540, 0] = True
    rule = _rule(T_d=0.0)
    t = np.arange(K) * DT
    off = [e.to_dict() for e in timeline(rule, t, s, np.full(s.shape, J), miss)]
    tr, live = EventTracker(rule), []
    for k in range(K):
        for e in tr.update(t[k], s[k], [J, J], miss[k]):
            if e.index == len(live):
                live.append(e.to_dict())
            else:
                live[e.index]["end_s"] = e.end_s
    assert live == off and len(off) >= 4
    # the state: active from the onset's sample to the one before the end
    act = active_mask(off, rule.sensors, t)
    for e in off:
        j, k0 = rule.sensors.index(e["sensor"]), round(e["onset_s"] / DT)
        assert act[k0, j] and (k0 == 0 or not act[k0 - 1, j] or e["cause"] == "dropout")
        if e["end_s"] is not None:
            k1 = round(e["end_s"] / DT)
            assert act[k1 - 1, j] and not (act[k1, j] and all(x["onset_s"] != e["end_s"] for x in off))
    assert tr.active == act[-1].tolist() == [any(e["sensor"] == x and e["end_s"] is None for e in off)
                                             for x in rule.sensors]


def test_sensor_verdict_lines():
    ev = [{"sensor": "gamma", "onset_s": 7.515, "end_s": 7.575, "cause": "dropout"},
          {"sensor": "p", "onset_s": 7.515, "end_s": 7.575, "cause": "dropout"},
          {"sensor": "p", "onset_s": 9.02, "end_s": None, "cause": "threshold", "type": "stuck"},
          {"sensor": "delta", "onset_s": 4.0213, "end_s": 10.5, "cause": "threshold", "type": "unknown"}]
    assert sensor_verdict("gamma", ev) == "gamma: healthy, dropout 7.515-7.575 s"
    assert sensor_verdict("p", ev) == "p: dropout 7.515-7.575 s, stuck from 9.02 s"
    assert sensor_verdict("delta", ev) == "delta: fault 4.0213-10.5 s"
    assert sensor_verdict("beta", ev) == "beta: healthy"


def test_rule_from_an_observer_and_bad_rules():
    import forklift_ftc as ff

    obs = ff.design_observer(ff.paper.paper_plant(), ("gamma", "p", "delta"), dt=DT)
    r = timeline_rule(obs)
    assert r.sensors == ("gamma", "p", "delta") and r.columns == (0, 3, 4)
    assert r.hold == pytest.approx(25 * obs.T_d) and r.release == 0.5
    ev = np.linalg.eigvals(obs.aug.Ab - obs.L @ obs.aug.Cb)
    assert r.settle == pytest.approx(1.0 / np.abs(ev.real).min())
    assert timeline_rule(obs, hold=0.3, settle=0.0).hold == 0.3
    with pytest.raises(ParameterError, match="release must be in"):
        _rule(release=1.5)
    with pytest.raises(ParameterError, match="hold must be a finite number"):
        _rule(hold=-1.0)
    with pytest.raises(DimensionError, match="one entry per sensor"):
        _rule(warm=(1,))
    with pytest.raises(DimensionError, match="stat and J must be"):
        timeline(_rule(), np.arange(3) * DT, np.zeros((3, 1)), np.zeros((3, 1)), np.zeros((3, 3), bool))
