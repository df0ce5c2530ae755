"""The default design of a recorded log (theory §4.13, ``sim.diagnose.design_for_log``): the noise
estimate, the input-robust gain where the log may be slower than its loop, and the decision
smoothing in the scalar kernel."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.signal import lfilter

import forklift_ftc as ff
from forklift_ftc.errors import ConfigError, ParameterError
from forklift_ftc.io.signals import signal_map_from_dict
from forklift_ftc.sim.diagnose import design_for_log, diagnose, estimate_noise

from tests.helpers import MON

DT = 1e-2


def test_noise_estimate_recovers_white_noise_and_ignores_a_later_noisy_fault():
    """A smooth signal plus noise of sd 0.001, then sd 0.01 on the second half of sensor 1: the
    estimate is the healthy floor, within 15 % (30 windows of 200 samples: each window's MAD
    estimate scatters by about 6 %, and their 20 % quantile reads about that much low)."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 60.0, DT)
    y = np.column_stack([np.sin(0.5 * t), np.cos(0.3 * t)]) + rng.normal(0.0, 0.001, (t.size, 2))
    y[t.size // 2:, 1] += rng.normal(0.0, 0.01, t.size - t.size // 2)
    y[100:106, 0] = np.nan                                     # a dropout is skipped
    sd = estimate_noise(y, DT)
    np.testing.assert_allclose(sd, [0.001, 0.001], rtol=0.15)
    assert np.all(estimate_noise(np.column_stack([np.sin(0.5 * t)] * 2), DT) < 1e-5)   # smooth: no noise


def test_quantised_channel_adds_its_lsb():
    t = np.arange(0.0, 30.0, DT)
    lsb = 0.01
    y = (np.round(np.sin(0.7 * t) / lsb) * lsb)[:, None]
    sd = estimate_noise(y, DT)[0]
    assert lsb / np.sqrt(12.0) <= sd <= 2 * lsb / np.sqrt(12.0)


def test_log_design_gain_and_the_smoothing_is_the_two_stage_filter_of_f_hat():
    """Without a loop rate the gain is the input-robust one (§4.9 with the input directions); at
    the loop's own rate the options' gain; with noise the kernel decides on the two low-pass stages
    of the unsmoothed f_hat, to rounding."""
    plant = ff.paper.paper_plant()
    K = 1500
    rng = np.random.default_rng(7)
    y = rng.normal(0.0, 0.001, (K, plant.n_sensors))
    u = np.zeros((K, 1))
    same, rep0 = design_for_log(plant, MON, dt=DT, y=y, u=u, loop_dt=DT)
    assert "loop's own rate" in rep0["gain"]
    np.testing.assert_array_equal(same.L, ff.design_observer(plant, MON, dt=DT).L)
    obs, rep = design_for_log(plant, MON, dt=DT, y=y, u=u)
    assert obs.report.quantities["gain_synthesis"]["input_weight"] > 0
    assert rep["noise_source"] == "estimated from the log" and np.all(rep["noise_sd"] > 0)
    assert obs.decision_eps is not None and any(e > 0 for e in obs.decision_eps)
    assert np.all(rep["decision_noise"][np.asarray(obs.decision_eps) > 0] <= obs.J)
    raw = diagnose(dataclasses.replace(obs, decision_eps=None), y, u)
    sm = diagnose(obs, y, u)
    for i, e in enumerate(obs.decision_eps):
        want = raw.f_hat[:, i] if e == 0 else lfilter([1 - e], [1, -e], lfilter([1 - e], [1, -e], raw.f_hat[:, i]))
        np.testing.assert_allclose(sm.f_hat[:, i], want, rtol=0, atol=1e-12)
    given, rep_g = design_for_log(plant, MON, dt=DT, u=u, noise_sd=0.0)
    assert rep_g["noise_source"] == "given" and given.decision_eps is None
    with pytest.raises(ParameterError, match="noise_sd"):
        design_for_log(plant, MON, dt=DT, noise_sd=-1.0)


def test_signal_map_noise_sd():
    plant = ff.paper.paper_plant()
    d = {"sensors": {s: {"channel": s} for s in plant.sensor_names}, "inputs": {"u": "u"}}
    d["sensors"]["p"]["noise_sd"] = 0.002
    m = signal_map_from_dict(d, source="m.toml")
    np.testing.assert_array_equal(m.noise_sd(plant), [0, 0, 0, 0.002, 0, 0])
    d["sensors"]["p"]["noise_sd"] = -1
    with pytest.raises(ConfigError, match=r"m.toml: \[sensors.p.noise_sd\] expected a standard deviation >= 0"):
        signal_map_from_dict(d, source="m.toml")


def test_a_decimated_log_is_diagnosed_right_with_the_scenario_alone():
    """S1 simulated at 10 kHz, recorded at 100 Hz: the log's default design flags gamma alone, within
    2 T_d + one sample of the simulation's flag; the scenario's own (pole-placed) gain, which
    ignores the input moving within the log's samples, flags more than that."""
    scn = ff.paper.paper_scenario("S1", horizon=6.0)       # dt = 1e-4
    res = ff.simulate(scn)
    ref = res.flag_times[0]
    k = 100
    y, u, t = res.y[::k], res.u[::k], res.t[::k]
    obs, rep = design_for_log(scn.plant, scn.monitored, dt=k * scn.dt, observer_options=scn.observer_options,
                              y=y, u=u)
    d = diagnose(obs, y, u, theta=scn.theta, t0=float(t[0]))
    assert d.faulty() == ["gamma"]
    assert abs(d.flag_times[0] - ref) <= 2 * obs.T_d + k * scn.dt + 1e-9
    plain, _ = design_for_log(scn.plant, scn.monitored, dt=k * scn.dt, observer_options=scn.observer_options,
                              y=y, u=u, loop_dt=k * scn.dt)     # as if the input were held over each sample
    dp = diagnose(plain, y, u, theta=scn.theta, t0=float(t[0]))
    assert dp.faulty() != ["gamma"] or dp.flag_times[0] < ref - 0.5
