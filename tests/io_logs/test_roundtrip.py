"""Each log format round-trips: the S1 run (dt = 1e-3) written by scripts/make_example_logs.py as
MF4, Parquet, a jittered CSV and a CAN log (asc, blf, candump, trc) with examples/logs/forklift.dbc,
diagnosed through the shipped signal maps, gives the simulation's detection events: gamma flagged
within 2 T_d + one sample of the simulation's flag, p and delta healthy (theory §4.6, §6)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from forklift_ftc.io.field import diagnose_log

from tests.helpers import run_cli
from tests.io_logs.conftest import ALL_FORMATS, LOGS, MAP_OF, load_script

T_D = 0.02      # detection persistence of the default observer (theory §4.6)
DT = 1e-3


@pytest.mark.parametrize("fmt", ALL_FORMATS)
def test_format_gives_the_simulations_events(example_logs, fmt, tmp_path):
    sim_flag = example_logs["flag_times"]
    assert sim_flag["gamma"] is not None and sim_flag["p"] is None and sim_flag["delta"] is None
    out = tmp_path / "out"
    # the figures and report.html: tests/io_logs/test_report_and_types.py
    code, stdout, err = run_cli(["diagnose", "--log", example_logs["files"][fmt], "--signals", LOGS / MAP_OF[fmt],
                                 "--out", out, "--json", "--no-figures"])
    assert code == 0, err
    verdict = json.loads(stdout)
    assert verdict["format"] == fmt and verdict["dt"] == DT
    assert verdict["faulty"] == ["gamma"]
    assert verdict["flags"]["p"] is None and verdict["flags"]["delta"] is None
    assert abs(verdict["flags"]["gamma"] - sim_flag["gamma"]) <= 2 * T_D + DT
    assert [e["sensor"] for e in verdict["events"]] == ["gamma"]
    assert verdict["events"][0]["cause"] == "threshold" and verdict["events"][0]["onset_s"] == verdict["flags"]["gamma"]
    # the gain fault ends by the release rule once the truck drives straight again (reference off at 16 s:
    # the yaw rate and with it f_hat = (g - 1) gamma go to 0)
    assert 16.0 < verdict["events"][0]["end_s"] < 19.0
    assert verdict["verdicts"]["p"] == "p: healthy" and verdict["verdicts"]["gamma"].startswith("gamma: gain 4.02")
    # the healthy channels stay far below the threshold J = 0.02
    assert verdict["max_abs_fhat"]["p"] < 0.01 and verdict["max_abs_fhat"]["delta"] < 0.01
    # outputs: the run as CSV and the verdict with its resampling report
    assert json.loads((out / "verdict.json").read_text()) == verdict
    run = pd.read_csv(out / "diagnosis.csv")
    assert {"t", "y_gamma", "u_u", "fhat_gamma", "flag_gamma", "rho_delta"} <= set(run.columns)
    assert len(run) == verdict["samples"] == verdict["resampling"]["samples"]


def test_exact_formats_replay_the_simulation_to_the_sample(example_logs, s1_runs):
    """MF4 and Parquet keep the sample times and float64 values: the flag is the simulation's, and
    f_hat equals the simulation's to rounding of the deg -> rad conversion: given the scenario,
    the log is at its loop's rate (its input held over each sample), so the design is the
    simulation's (theory §4.13)."""
    res = s1_runs[0]
    for fmt in ("mf4", "parquet"):
        d = diagnose_log(example_logs["files"][fmt], LOGS / "mf4.toml", scenario=res.scenario)
        assert "loop's own rate" in d.design["gain"]
        assert d.flag_times == example_logs["flag_times"]
        assert d.report.totals()["held"] == 0 and d.report.totals()["dropped"] == 0
        np.testing.assert_allclose(d.y, res.y, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d.diagnosis.f_hat, res.f_hat, rtol=0, atol=1e-8)


def test_jittered_csv_report_counts_what_was_done(example_logs):
    """The jittered CSV: rows swapped (reordered), single rows missing (held, not dropouts), 50 ms
    without sideslip (a dropout of the unmonitored beta: NaN, no flag), a latency < 0.4 dt (less
    than dt / 2: each row is its own sample's, rule 4, and the flag is the simulation's)."""
    d = diagnose_log(example_logs["files"]["csv"], LOGS / "csv.toml")
    ch = d.report.channels
    assert ch["sensors.gamma"]["reordered"] == 20 and ch["sensors.gamma"]["dropped"] == 0
    assert ch["sensors.gamma"]["held"] >= 20
    assert 45 <= ch["sensors.beta"]["dropped"] <= 51
    assert np.isnan(d.y[:, 1]).sum() == ch["sensors.beta"]["dropped"]
    assert ch["sensors.gamma"]["log_unit"] == "deg/s" and ch["sensors.gamma"]["plant_unit"] == "rad/s"
    assert ch["sensors.delta_dot"]["log_unit"] == "rad/s"
    assert d.flag_times["gamma"] == pytest.approx(example_logs["flag_times"]["gamma"], abs=1e-9)


def test_can_log_delays_and_sign(example_logs, s1_runs):
    """The CAN map subtracts each message's latency bound (delay) and flips roll_rate (sign = -1):
    the grid values are the simulation's sensors to the DBC's resolution."""
    d = diagnose_log(example_logs["files"]["asc"], LOGS / "can.toml")
    res = s1_runs[0]
    K = d.t.size
    np.testing.assert_array_equal(d.t, res.t[:K])
    res_deg = np.deg2rad([0.001, 0.0001, 0.0001, 0.0001, 0.001, 0.001])    # DBC factors, deg -> rad
    assert (np.abs(d.y - res.y[:K]) <= res_deg / 2 + 1e-12).all()
    assert np.abs(d.u[:, 0] - res.u[:K, 0]).max() <= 0.5e-5 + 1e-12
    assert d.read_info["frames_unknown_id"] == 0 and d.read_info["frames"] == 2 * 20000 + 200
    assert d.flag_times == example_logs["flag_times"]


def test_api_returns_what_the_cli_prints(example_logs, tmp_path):
    d = diagnose_log(example_logs["files"]["asc"], LOGS / "can.toml")
    code, stdout, err = run_cli(["diagnose", "--log", example_logs["files"]["asc"], "--signals", LOGS / "can.toml",
                                 "--json"])
    assert code == 0, err
    assert json.loads(stdout) == json.loads(json.dumps(d.to_dict()))
    code, stdout, _ = run_cli(["diagnose", "--log", example_logs["files"]["asc"], "--signals", LOGS / "can.toml"])
    end = d.events[0]["end_s"]
    assert code == 0 and f"gamma: gain 4.021-{end:g} s  (flag latched at 4.0210 s" in stdout
    assert f"event: gamma 4.0210-{end:.4f} s (threshold); type guess gain" in stdout
    assert "           p: healthy  (max |f_hat|" in stdout
    assert "resampled 7 channel(s)" in stdout


def test_format_option_overrides_the_suffix(example_logs, tmp_path):
    src = example_logs["files"]["candump"]
    odd = tmp_path / "s1.txt"
    odd.write_bytes(src.read_bytes())
    code, stdout, err = run_cli(["diagnose", "--log", odd, "--signals", LOGS / "can.toml", "--format", "candump",
                                 "--json"])
    assert code == 0, err
    assert json.loads(stdout)["faulty"] == ["gamma"]


@pytest.fixture(scope="module")
def s1_100hz():
    import forklift_ftc as ff

    return ff.simulate(ff.paper.paper_scenario("S1", dt=1e-2))


def test_100hz_logs(s1_100hz, tmp_path):
    """S1 simulated at 100 Hz: (a) logged at 1 kHz by a logger that repeats each sample (another
    rate than the observer's: 9 of 10 records superseded) and diagnosed at dt = 10 ms gives the
    simulation's flag; (b) the jittered 100 Hz CSV, its dt inferred from the records."""
    from types import SimpleNamespace

    script = load_script()
    res = s1_100hz
    sim_gamma = float(res.flag_times[0])
    assert np.isnan(res.flag_times[1:]).all()
    t1k = np.arange(res.t.size * 10) * 1e-3
    fast = SimpleNamespace(t=t1k, y=np.repeat(res.y, 10, axis=0), u=np.repeat(res.u, 10, axis=0))
    mf4 = script.write_mf4(tmp_path / "s1_1khz_of_100hz.mf4", fast)
    d = diagnose_log(mf4, LOGS / "mf4.toml", dt=1e-2)
    assert d.t.size == res.t.size and d.report.channels["sensors.gamma"]["superseded"] == 9 * (res.t.size - 1)
    assert d.flag_times == {"gamma": sim_gamma, "p": None, "delta": None}
    csv = script.write_jittered_csv(tmp_path / "s1_100hz.csv", res)
    code, stdout, err = run_cli(["diagnose", "--log", csv, "--signals", LOGS / "csv.toml", "--dt", "0.01",
                                 "--timeout", "0.025", "--json"])
    assert code == 0, err
    v = json.loads(stdout)
    assert v["dt"] == 0.01 and v["faulty"] == ["gamma"]
    assert abs(v["flags"]["gamma"] - sim_gamma) <= 2 * T_D + 1e-2
    assert v["resampling"]["channels"]["sensors.gamma"]["dropped"] == 0


def test_a_gap_longer_than_the_timeout_is_a_dropout_event(s1_runs, tmp_path):
    """The first 2 s of S1 (no fault yet) as a CSV with 10 ms without roll-rate records: p becomes
    NaN after the timeout, is flagged at once (theory §4.6) and the event says 'dropout'."""
    res = s1_runs[0]
    K = 2000
    y, u = res.y[:K], res.u[:K, 0]
    roll = pd.Series(np.rad2deg(y[:, 3]))
    roll.iloc[1000:1010] = np.nan
    df = pd.DataFrame({"time_ms": res.t[:K] * 1e3, "yaw_rate [deg/s]": np.rad2deg(y[:, 0]), "roll_rate [deg/s]": roll,
                       "sideslip [deg]": np.rad2deg(y[:, 1]), "roll_angle [deg]": np.rad2deg(y[:, 2]),
                       "steer_angle [deg]": np.rad2deg(y[:, 4]), "steer_rate [rad/s]": y[:, 5], "motor_cmd": u})
    log = tmp_path / "gap.csv"
    df.to_csv(log, sep=";", index=False, float_format="%.17g")
    d = diagnose_log(log, LOGS / "csv.toml")
    # records at 999 ms, then 1010 ms: at the grid times 1002 .. 1009 ms the record is older than 2.5 ms
    assert d.report.channels["sensors.p"]["dropped"] == 8
    assert [{k: e[k] for k in ("sensor", "onset_s", "end_s", "cause", "type")} for e in d.events] == [
        {"sensor": "p", "onset_s": pytest.approx(1.002), "end_s": pytest.approx(1.010), "cause": "dropout",
         "type": "dropout"}]
    assert d.events[0]["type_guess"]["samples"] == 8
    # the flag latches at the dropout (the FTC's decision); the timeline says the sensor is healthy
    assert d.faulty() == ["p"] and d.verdicts()["p"] == "p: healthy, dropout 1.002-1.01 s"
