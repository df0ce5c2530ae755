"""Campaign defaults sized to a linear plant (forklift_ftc.sizing, docs/campaigns.md)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from forklift_ftc.campaign import campaign_from_dict, load_results, run_campaign
from forklift_ftc.campaign.designs import linear_table
from forklift_ftc.sizing import SIZED_KEYS, describe_sized, nice, nice_floor_step
from forklift_ftc.campaign.stats import detection_stats
from forklift_ftc.errors import ConfigError
from forklift_ftc.models import literature as lit


def _spec(plant, **extra):
    d = {"runs": 8, "seed": 3, "plant": linear_table(plant), "monitored": [plant.sensor_names[0]],
         "controllers": ["ismc"], "faults": {"type": {"dist": "choice", "values": ["bias", "stuck", "drift", "gain"]}}}
    for k, v in extra.items():
        tab, _, name = k.rpartition(".")
        t = d
        for part in tab.split(".") if tab else ():
            t = t.setdefault(part, {})
        t[name] = v
    return campaign_from_dict(d, source="sized")


def _scaled(plant, *, time=1.0, sensor=1.0):
    """The plant ``time`` times slower, its readings in units ``1 / sensor`` times as large."""
    return dataclasses.replace(plant, A=plant.A / time, B=plant.B / time, C=plant.C * sensor)


def test_rounding_helpers():
    assert nice(0.0123456) == 0.012 and nice(987.0) == 990.0
    assert nice_floor_step(0.0027) == 0.002 and nice_floor_step(0.0049) == 0.002 and nice_floor_step(0.05) == 0.05
    assert nice_floor_step(7e-4) == 5e-4


def test_a_linear_plant_left_to_the_defaults_gets_every_key_sized_and_consistent():
    plant = lit.ctms_dc_motor()
    spec = _spec(plant)
    drawn = {"bias", "stuck", "drift"}                        # gain losses keep their fraction
    want = {k for k in SIZED_KEYS if not k.startswith("faults.magnitude.") or k.rpartition(".")[2] in drawn}
    assert set(spec.sized) == want
    # the values are the spec's own
    assert spec.dt == spec.sized["dt"] and spec.T_r == spec.sized["T_r"] and spec.horizon == spec.sized["horizon"]
    assert spec.detection.J.value == spec.sized["detection.J"]
    lo, hi = spec.faults.onset.support()
    # the schedule: onsets before T_r before the horizon, all on whole samples
    assert 0 < lo < hi < spec.T_r < spec.horizon
    for v in (spec.T_r, spec.horizon, lo, hi, spec.log_dt):
        assert abs(v / spec.dt - round(v / spec.dt)) < 1e-6
    # omega_p's rule: kappa = 15 omega_p stays within 0.04 of the sample rate
    omega_p = float(np.abs(np.linalg.eigvals(plant.A)).max())
    assert 15 * omega_p * spec.dt <= 0.04 < 15 * omega_p * spec.dt * 2.5 + 1e-12
    # the reference scaled so that the monitored sensor peaks at 1: J and the bias at the forklift's sizes
    assert spec.detection.J.value == pytest.approx(0.02, rel=0.06)
    assert spec.faults.magnitude["bias"].support() == pytest.approx((0.02, 0.12), rel=0.06)
    assert "sized to" not in describe_sized({}) and "dt = " in describe_sized(spec.sized)
    # the hash names the values, not where they came from
    explicit = _spec(plant, **{k: v for k, v in spec.sized.items()})
    assert explicit.sized == {} and explicit.spec_hash == spec.spec_hash


def test_the_times_follow_a_slower_plant_and_the_sizes_follow_the_sensor_units():
    plant = lit.ctms_dc_motor()
    ref = {"dist": "uniform", "low": 0.05, "high": 0.2}
    base = _spec(plant, **{"reference.value": ref})
    slow = _spec(_scaled(plant, time=10.0), **{"reference.value": ref})
    for k in ("dt", "T_r", "horizon", "log_dt"):
        assert slow.sized[k] == pytest.approx(10 * base.sized[k], rel=0.06), k
    milli = _spec(_scaled(plant, sensor=1000.0), **{"reference.value": ref})
    assert milli.sized["dt"] == base.sized["dt"] and milli.T_r == base.T_r
    assert milli.detection.J.value == pytest.approx(1000 * base.detection.J.value, rel=0.06)
    for t in ("bias", "stuck", "drift"):
        assert milli.faults.magnitude[t].support()[1] == pytest.approx(1000 * base.faults.magnitude[t].support()[1],
                                                                        rel=0.06), t


def test_given_keys_are_kept_and_the_rest_follow_them():
    plant = lit.ctms_dc_motor()
    spec = _spec(plant, dt=1e-3, T_r=3.0, **{"detection.J": 0.05})
    assert "dt" not in spec.sized and "T_r" not in spec.sized and "detection.J" not in spec.sized
    assert spec.dt == 1e-3 and spec.T_r == 3.0 and spec.detection.J.value == 0.05
    lo, hi = spec.faults.onset.support()
    assert (lo, hi) == pytest.approx((0.6, 1.2))                 # T_r / 5 .. 2 T_r / 5
    assert spec.horizon > spec.T_r


def test_the_forklift_keeps_its_defaults():
    spec = campaign_from_dict({"runs": 4, "seed": 1}, source="forklift")
    assert spec.sized == {} and spec.dt == 1e-4 and spec.T_r == 8.0 and spec.detection.J.value == 0.02


def test_a_reference_that_moves_no_sensor_is_a_one_line_error():
    with pytest.raises(ConfigError, match=r"sized to a linear plant.*moves no sensor.*give them in the spec") as e:
        _spec(lit.ctms_dc_motor(), **{"reference.value": 0.0})
    assert "\n" not in str(e.value) and "detection.J" in str(e.value)


@pytest.mark.slow
def test_a_campaign_left_to_the_defaults_detects_on_a_plant_of_another_time_and_unit_scale(tmp_path):
    """The DC motor 100 times slower and read in milli-units, the reference given: no tuning key
    but the fault types and the reference; every fault-free run quiet, every detectable fault
    found before T_r (the forklift's absolute defaults would put the biases at 1e-3 of this signal
    and the onsets inside the first fifth of the loop's time constant)."""
    plant = _scaled(lit.ctms_dc_motor(), time=100.0, sensor=1000.0)
    spec = _spec(plant, runs=12, **{"reference.value": {"dist": "uniform", "low": 0.05, "high": 0.2}})
    assert spec.dt == pytest.approx(100 * 2e-4) and spec.detection.J.value > 1.0
    run_campaign(spec, tmp_path / "c", progress=False)
    df = load_results(tmp_path / "c")
    assert (df["status"] == "ok").all()
    st = detection_stats(df)
    assert st["far"]["k"] == 0 and st["far"]["n"] >= 2
    pd = st["pd_detectable"]
    assert pd["n"] >= 6 and pd["k"] == pd["n"]
    assert math.isfinite(st["detection_delay"]["median"]) and st["detection_delay"]["median"] < spec.T_r


EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.slow
def test_the_cli_prints_what_it_sized_and_a_bad_reference_is_exit_2(tmp_path, capsys):
    from forklift_ftc.cli import main

    (tmp_path / "motor.toml").write_text((EXAMPLES / "dc_motor_plant.toml").read_text())
    spec = tmp_path / "c.toml"
    spec.write_text('runs = 4\nseed = 1\ncontrollers = ["ismc"]\n[plant]\nfile = "motor.toml"\n'
                    '[faults]\ntype = "bias"\n')
    assert main(["campaign", "run", str(spec), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "sized to the plant" in x)
    assert "dt = 0.0002" in line and "detection.J = " in line and "faults.magnitude.bias = U(" in line
    assert "faults.magnitude.stuck" not in line                 # a type the campaign does not draw
    assert json.loads((tmp_path / "out" / "campaign.json").read_text())["sized"]["dt"] == 0.0002
    spec.write_text(spec.read_text() + "[reference]\nvalue = 0.0\n")
    assert main(["campaign", "run", str(spec), "--out", str(tmp_path / "out2"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "moves no sensor" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
