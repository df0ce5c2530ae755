"""Sensor fault library (theory §2): every fault type produces its documented reading in a
simulation, and malformed fault inputs raise ForkliftFTC errors.

The signal tests run the Hurwitz A_phys open loop (``controller=None``, a Step input) with the
output disturbance theta = sin 2t on, so that the order "fault on c, then + H theta" is
exercised: ``c = x_i`` (C = I), ``y_i = phi_i(c, t) + H_i theta`` and ``f_i = phi_i(c, t) - c``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import ArgumentTypeError, ForkliftFTCError, NonFiniteError, ParameterError, UnknownNameError
from forklift_ftc.faults import (Bias, Drift, Dropout, Gain, Noise, Saturation, Stuck, compile_faults,
                                 fault_from_dict)

from tests.helpers import DT, MON, TOL

IDX = {"gamma": 0, "beta": 1, "psi": 2, "p": 3, "delta": 4, "delta_dot": 5}


def zero(a):
    """A fault signal that is zero up to the rounding of (c + H theta) - c - H theta."""
    return bool(np.all(np.abs(a) <= 1e-15))


def run(faults, *, horizon=3.0, u=0.005, controller=None, **kw):
    plant = kw.pop("plant", ff.paper.paper_plant(physical=True))
    scn = ff.Scenario(plant=plant, faults=tuple(faults), monitored=MON, dt=DT, horizon=horizon,
                      theta=ff.Theta(), uncertainty=None, reference=(ff.Step(0.0, math.inf, u),),
                      controller=controller, **kw)
    res = ff.simulate(scn)
    assert res.status == "ok"
    return res


def hth(res, i):
    """H_i theta(t) of the run (theta = sin 2t, theory §1.4)."""
    return res.scenario.plant.H[i, 0] * np.sin(2.0 * res.t)


def inside(res, t0, t1):
    return (res.t >= t0 - 1e-12) & (res.t < t1 - 1e-12)


# ----------------------------------------------------------------------------------------------
# signals of each fault type
# ----------------------------------------------------------------------------------------------

def test_fault_free_run_has_zero_fault_and_y_equals_Cx_plus_Htheta():
    res = run([])
    assert zero(res.f)
    np.testing.assert_allclose(res.y, res.x + res.scenario.plant.H[:, 0][None, :] * np.sin(2 * res.t)[:, None],
                               atol=TOL)


def test_gain_fault():
    res = run([Gain("gamma", gain=0.3, start=1.0, end=2.0)])
    i = IDX["gamma"]
    c = res.x[:, i]
    win = inside(res, 1.0, 2.0)
    assert win.sum() == 1000
    assert np.abs(c[win]).min() > 1e-4                      # a non-trivial signal to scale
    np.testing.assert_allclose(res.f[win, i], (0.3 - 1.0) * c[win], atol=TOL)
    np.testing.assert_allclose(res.y[win, i] - hth(res, i)[win], 0.3 * c[win], atol=TOL)
    assert zero(res.f[~win, i])
    assert zero(np.delete(res.f, i, axis=1))         # other sensors untouched


def test_gain_zero_is_signal_lost():
    res = run([Gain("p", gain=0.0, start=0.5)])
    i = IDX["p"]
    win = res.t >= 0.5
    np.testing.assert_allclose(res.y[win, i], hth(res, i)[win], atol=TOL)
    np.testing.assert_allclose(res.f[win, i], -res.x[win, i], atol=TOL)


def test_stuck_fault():
    res = run([Stuck("p", value=0.04, start=1.0)])
    i = IDX["p"]
    win = res.t >= 1.0
    # the reading is the constant; the output disturbance is added afterwards (theory §2)
    np.testing.assert_allclose(res.y[win, i] - hth(res, i)[win], 0.04, atol=TOL)
    np.testing.assert_allclose(res.f[win, i], 0.04 - res.x[win, i], atol=TOL)
    assert zero(res.f[~win, i])


def test_intermittent_bias_windows():
    wins = ((0.5, 1.0, 0.06), (1.0, 1.5, 0.0), (1.5, 2.2, 0.09))
    res = run([Bias("delta", windows=wins)])
    i = IDX["delta"]
    for t0, t1, v in wins:
        sel = inside(res, t0, t1)
        assert sel.sum() == round((t1 - t0) / DT)
        np.testing.assert_allclose(res.f[sel, i], v, atol=TOL)
    outside = (res.t < 0.5 - 1e-12) | (res.t >= 2.2 - 1e-12)
    assert zero(res.f[outside, i])
    # the zero-valued window is not an active fault window
    assert Bias("delta", windows=wins).windows() == [(0.5, 1.0), (1.5, 2.2)]


def test_bias_from_value_and_unsorted_windows():
    b = Bias("gamma", 0.1, start=1.0, end=2.0)
    assert b.windows() == [(1.0, 2.0)]
    b2 = Bias("gamma", windows=((3.0, 4.0, 0.2), (1.0, 2.0, 0.1)))
    assert b2.windows() == [(1.0, 2.0), (3.0, 4.0)]
    assert b2.start == 1.0 and b2.end == 4.0


def test_drift_fault():
    res = run([Drift("gamma", rate=0.02, start=1.0)])
    i = IDX["gamma"]
    win = res.t >= 1.0
    np.testing.assert_allclose(res.f[win, i], 0.02 * (res.t[win] - 1.0), atol=TOL)
    assert zero(res.f[~win, i])


def test_noise_fault_reproducible_and_sd():
    sd = 0.005
    fault = Noise("p", sd=sd, start=0.5, seed=7)
    a = run([fault])
    b = run([Noise("p", sd=sd, start=0.5, seed=7)])
    c = run([Noise("p", sd=sd, start=0.5, seed=8)])
    i = IDX["p"]
    win = a.t >= 0.5
    np.testing.assert_array_equal(a.y, b.y)                  # same seed: identical run
    np.testing.assert_array_equal(a.f, b.f)
    assert not np.allclose(a.f[win, i], c.f[win, i])         # other seed: other samples
    assert zero(a.f[~win, i])
    e = a.f[win, i]
    assert e.size == 2500
    # sample sd of 2500 white samples: within ~6 standard errors of sd
    assert abs(e.std(ddof=1) - sd) < 0.1 * sd
    assert abs(e.mean()) < 4 * sd / math.sqrt(e.size)
    # white: lag-1 autocorrelation small
    assert abs(np.corrcoef(e[:-1], e[1:])[0, 1]) < 0.1
    # one standard-normal sample per step k, drawn from the seed (Noise.samples)
    k = np.round(a.t[win] / DT).astype(int)
    np.testing.assert_allclose(e, sd * fault.samples(a.scenario.n_steps)[k], atol=TOL)


def test_dropout_nan_hold_and_immediate_flag():
    t0, t1 = 1.0, 1.5
    res = run([Dropout("delta", start=t0, end=t1)])
    i = IDX["delta"]
    j = MON.index("delta")
    win = inside(res, t0, t1)
    assert np.all(np.isnan(res.y[win, i]))                   # result.y is never altered
    assert np.all(np.isfinite(res.y[~win, i]))
    assert np.all(np.isfinite(res.f))                        # f is the conditioned signal's fault
    # conditioned signal = f + c + H theta holds the last valid sample
    k_on = int(np.argmax(win))
    held = res.y[k_on - 1, i]
    conditioned = res.f[win, i] + res.x[win, i] + hth(res, i)[win]
    np.testing.assert_allclose(conditioned, held, atol=TOL)
    # flagged at once, at the onset sample, and latched afterwards (theory §4.6)
    assert res.flag_times[j] == pytest.approx(t0, abs=1e-12)
    assert res.flags[k_on, j] == 1 and res.flags[k_on - 1, j] == 0
    assert np.all(res.flags[k_on:, j] == 1)
    # after the window the reading is valid again: no fault
    after = res.t >= t1 - 1e-12
    assert zero(res.f[after, i])
    # the other monitored channels see no NaN and are not flagged
    assert np.isnan(res.flag_times[[0, 1]]).all()


def test_saturation_clips_the_raw_signal():
    lim = 0.05
    res = run([Saturation("delta", limit=lim)], u=0.02)
    i = IDX["delta"]
    raw = res.x[:, i] + hth(res, i)
    assert np.abs(raw).max() > 1.5 * lim                     # the clip is active somewhere
    assert np.all(np.abs(res.y[:, i]) <= lim + 1e-12)
    np.testing.assert_allclose(res.y[:, i], np.clip(raw, -lim, lim), atol=TOL)
    free = np.abs(raw) < lim
    assert free.any()
    np.testing.assert_allclose(res.f[free, i], 0.0, atol=TOL)


def test_several_faults_on_different_sensors():
    faults = [Gain("gamma", gain=0.3, start=0.5), Stuck("p", value=0.04, start=1.0),
              Bias("delta", 0.06, start=1.5, end=2.5)]
    res = run(faults)
    g, p, d = IDX["gamma"], IDX["p"], IDX["delta"]
    w1, w2, w3 = res.t >= 0.5, res.t >= 1.0, inside(res, 1.5, 2.5)
    np.testing.assert_allclose(res.f[w1, g], -0.7 * res.x[w1, g], atol=TOL)
    np.testing.assert_allclose(res.f[w2, p], 0.04 - res.x[w2, p], atol=TOL)
    np.testing.assert_allclose(res.f[w3, d], 0.06, atol=TOL)
    assert zero(res.f[~w1, g]) and zero(res.f[~w2, p]) and zero(res.f[~w3, d])
    for h in ("beta", "psi", "delta_dot"):
        assert zero(res.f[:, IDX[h]])


def test_faults_on_one_sensor_compose_in_order():
    # documented in faults.py: on one sensor they compose in the order given
    res = run([Gain("gamma", gain=0.5, start=1.0), Bias("gamma", 0.02, start=1.0)])
    i = IDX["gamma"]
    win = res.t >= 1.0
    np.testing.assert_allclose(res.y[win, i] - hth(res, i)[win], 0.5 * res.x[win, i] + 0.02, atol=TOL)
    res2 = run([Bias("gamma", 0.02, start=1.0), Gain("gamma", gain=0.5, start=1.0)])
    np.testing.assert_allclose(res2.y[win, i] - hth(res2, i)[win], 0.5 * (res2.x[win, i] + 0.02), atol=TOL)


def test_sensor_given_by_index():
    res = run([Stuck(3, value=0.01, start=1.0)])
    win = res.t >= 1.0
    np.testing.assert_allclose(res.y[win, 3] - hth(res, 3)[win], 0.01, atol=TOL)


def test_compile_faults_table(paper):
    table, noise = compile_faults([Gain("gamma", gain=0.3, start=4.0),
                                   Bias("delta", windows=((1, 2, 0.1), (3, 4, 0.2))),
                                   Noise("p", sd=0.1, seed=1)], paper, 100)
    assert table.shape == (4, 6)
    assert noise.shape == (100, 1)
    np.testing.assert_array_equal(table[:, 1], [0, 4, 4, 3])
    table0, noise0 = compile_faults([Gain("gamma", gain=0.3, start=4.0),      # the table alone (the packers)
                                     Bias("delta", windows=((1, 2, 0.1), (3, 4, 0.2))),
                                     Noise("p", sd=0.1, seed=1)], paper, 0)
    np.testing.assert_array_equal(table0, table)
    assert noise0.shape == (0, 1)


# ----------------------------------------------------------------------------------------------
# dict round trip (TOML form)
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("fault", [
    Gain("gamma", gain=0.3, start=4.0),
    Stuck("p", value=0.04, start=4.0, end=9.0),
    Bias("delta", windows=((4.0, 10.0, 0.06), (10.0, 12.0, 0.0), (12.0, math.inf, 0.09))),
    Drift("gamma", rate=0.02, start=4.0),
    Noise("p", sd=0.005, start=4.0, seed=5),
    Dropout("delta", start=9.0, end=9.5),
    Saturation("delta", limit=0.05),
])
def test_fault_dict_round_trip(fault):
    d = fault.to_dict()
    assert d["type"] == type(fault).__name__.lower()
    back = fault_from_dict(d)
    assert type(back) is type(fault)
    assert back.to_dict() == d
    assert back.windows() == fault.windows()


# ----------------------------------------------------------------------------------------------
# bad fault inputs
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make, exc, word", [
    (lambda: Gain("gamma", gain=0.3, start=5.0, end=5.0), ParameterError, "end"),
    (lambda: Gain("gamma", gain=0.3, start=5.0, end=4.0), ParameterError, "end"),
    (lambda: Stuck("p", value=0.1, start=-1.0), ParameterError, "start"),
    (lambda: Bias("delta", windows=((1.0, 3.0, 0.1), (2.0, 4.0, 0.2))), ParameterError, "overlap"),
    (lambda: Bias("delta", windows=()), ParameterError, "empty"),
    (lambda: Bias("delta"), ParameterError, "value"),
    (lambda: Bias("delta", 0.1, windows=((1.0, 2.0, 0.1),)), ParameterError, "either"),
    (lambda: Bias("delta", windows=((1.0, 2.0),)), ArgumentTypeError, "windows"),
    (lambda: Bias("delta", windows=((2.0, 1.0, 0.1),)), ParameterError, "end"),
    (lambda: Noise("p", sd=-0.1), ParameterError, "sd"),
    (lambda: Noise("p", sd=0.1, seed=-1), ParameterError, "seed"),
    (lambda: Noise("p", sd=0.1, seed=1.5), ArgumentTypeError, "seed"),
    (lambda: Saturation("delta", limit=0.0), ParameterError, "limit"),
    (lambda: Gain("gamma", gain=float("nan")), NonFiniteError, "gain"),
    (lambda: Drift("gamma", rate="fast"), ArgumentTypeError, "rate"),
    (lambda: Gain(True, gain=0.3), ArgumentTypeError, "sensor"),
    (lambda: Gain(1.5, gain=0.3), ArgumentTypeError, "sensor"),
    (lambda: fault_from_dict({"type": "spike", "sensor": "gamma"}), ParameterError, "type"),
    (lambda: fault_from_dict({"type": "gain", "gain": 0.3}), ParameterError, "sensor"),
    (lambda: fault_from_dict({"type": "gain", "sensor": "gamma", "gian": 0.3}), ParameterError, "gain"),
])
def test_bad_fault_inputs(make, exc, word):
    with pytest.raises(exc) as info:
        make()
    assert isinstance(info.value, ForkliftFTCError)
    assert isinstance(info.value, (ValueError, TypeError))
    assert word in str(info.value)


def test_unknown_sensor_rejected_at_scenario_construction(paper):
    with pytest.raises(UnknownNameError, match="gyro"):
        ff.Scenario(plant=paper, faults=(Gain("gyro", gain=0.3),), dt=DT, horizon=1.0)
    with pytest.raises(UnknownNameError, match="out of range"):
        ff.Scenario(plant=paper, faults=(Stuck(6, value=0.0),), dt=DT, horizon=1.0)
    with pytest.raises(ArgumentTypeError, match="faults"):
        ff.Scenario(plant=paper, faults=("gain",), dt=DT, horizon=1.0)
