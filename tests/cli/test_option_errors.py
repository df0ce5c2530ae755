"""Errors of the command line that name the option (or file and key) at fault: an --out that is a
file, options that need --signals, calibrate's --alpha / --delta, a log given twice to calibrate,
monitor's --every / --lag, a calibration file that contradicts itself, a dt too small for double
precision.  Each is one line on stderr and exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forklift_ftc.design.calibration import calibrate_threshold

from tests.helpers import assert_one_line_error, run_cli, write_toml

PLANT = """\
A = [[-10.0, 1.0], [-0.02, -2.0]]
B = [[0.0], [2.0]]
C = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]
input_names = ["voltage"]
sensor_names = ["speed", "current", "sum"]
monitored = ["speed"]
"""
LOG = "t,y_speed,y_current,y_sum,u_voltage\n0.0,0,0,0,0\n0.001,0,0,0,0\n0.002,0,0,0,0\n"


@pytest.fixture
def files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_toml(tmp_path, PLANT, "plant.toml")
    (tmp_path / "a.csv").write_text(LOG, encoding="utf-8")
    (tmp_path / "afile").write_text("not a directory\n", encoding="utf-8")
    (tmp_path / "adir").mkdir()
    return tmp_path


@pytest.mark.parametrize("argv", [
    ["codegen", "--plant", "plant.toml"],
    ["simulate", "--config", "case.toml"],
    ["reproduce"],
    ["diagnose", "--log", "a.csv", "--plant", "plant.toml"],
    ["campaign", "run", "spec.toml"],
])
def test_out_must_be_a_directory(files, argv):
    command = " ".join(argv[:2]) if argv[0] == "campaign" else argv[0]
    r = run_cli(argv + ["--out", "afile"])
    assert_one_line_error(*r, r"argument --out: must be a directory, given a file: afile$", command)
    r = run_cli(argv + ["--out", "afile/sub"])
    assert_one_line_error(*r, r"argument --out: must be a directory, given afile/sub under the file afile$", command)
    assert (files / "afile").read_text() == "not a directory\n"


def test_calibrate_out_must_be_a_file(files):
    r = run_cli(["calibrate", "--logs", "a.csv", "--plant", "plant.toml", "--out", "adir"])
    assert_one_line_error(*r, r"argument --out: must be a file to write, given a directory: adir$", "calibrate")


@pytest.mark.parametrize("extra, named", [
    (["--dt", "0.01"], "--dt needs"),
    (["--format", "csv", "--timeout", "1"], "--format, --timeout need"),
])
def test_calibrate_field_log_options_need_signals(files, extra, named):
    r = run_cli(["calibrate", "--logs", "a.csv", "--plant", "plant.toml", "--out", "c.json"] + extra)
    assert_one_line_error(*r, f"^forklift-ftc calibrate: error: {named} --signals MAP.toml", "calibrate")
    assert not (files / "c.json").exists()


@pytest.mark.parametrize("extra, pattern", [
    (["--alpha", "5"], r"error: --alpha must lie in \(0, 1\), got 5$"),
    (["--delta", "1"], r"error: --delta must lie in \(0, 1\), got 1$"),
])
def test_calibrate_probabilities_name_their_option(files, extra, pattern):
    r = run_cli(["calibrate", "--logs", "a.csv", "--plant", "plant.toml", "--out", "c.json"] + extra)
    assert_one_line_error(*r, pattern, "calibrate")


@pytest.mark.parametrize("logs, shown", [
    (["a.csv", "a.csv"], r"given a.csv twice$"),
    (["a.csv", "adir/../a.csv"], r"given a.csv twice \(also as adir/../a.csv\)$"),
])
def test_calibrate_refuses_a_log_given_twice(files, logs, shown):
    r = run_cli(["calibrate", "--logs", *logs, "--plant", "plant.toml", "--out", "c.json"])
    assert_one_line_error(*r, r"logs must name each healthy log once, " + shown, "calibrate")   # io.field.calibrate_logs
    assert not (files / "c.json").exists()


@pytest.mark.parametrize("extra, pattern", [
    (["--every", "0"], r"error: --every must be >= 1, got 0$"),
    (["--lag", "-1"], r"error: argument --lag: must be a finite number >= 0, got -1$"),
])
def test_monitor_every_and_lag_name_their_option(files, extra, pattern):
    r = run_cli(["monitor", "--interface", "virtual", "--channel", "x", "--signals", "none.toml",
                 "--plant", "plant.toml"] + extra)
    assert_one_line_error(*r, pattern, "monitor")


def test_diagnose_refuses_a_self_contradicting_calibration_file(files):
    cal = calibrate_threshold(np.linspace(0.01, 0.02, 20), alpha=0.06, mode="marginal", sensors=("speed",),
                              unit="segment", unit_s=0.5, shape="fixed")
    for change, pattern in (({"alpha": 5}, r"bad.json: alpha must lie in \(0, 1\), got 5$"),
                            ({"k": 100}, r"bad.json: k must be a rank 1 <= k <= n = 20, got 100$"),
                            ({"scale": 1.0}, r"bad.json: scale must be the rank-k score scores\[19\] = 0.02 "
                                             r"\(k = 20\), got 1.0$"),
                            ({"bogus": 1}, r"bad.json: unknown keys \['bogus'\]")):
        (files / "bad.json").write_text(json.dumps({**cal.to_dict(), **change}))
        r = run_cli(["diagnose", "--log", "a.csv", "--plant", "plant.toml", "--calibration", "bad.json"])
        assert_one_line_error(*r, pattern, "diagnose")


@pytest.mark.parametrize("dt", ["1e-17", "1e-300"])
def test_design_dt_below_double_precision_is_not_too_slow(files, dt):
    r = run_cli(["design", "--plant", "plant.toml", "--dt", dt])
    assert_one_line_error(*r, rf"dt = {dt} s is too small to represent this observer's dynamics in double "
                              r"precision: .* rounds to 1; sample slower", "design")
    assert "too slow" not in r[2] and "sample faster" not in r[2]


@pytest.mark.parametrize("argv, pattern, cmd", [
    (["diagnose", "--log", "a.csv", "--plant", "plant.toml", "--no-figures"],
     r"error: --no-figures skips the figures diagnose --signals --out writes: it does nothing without both$",
     "diagnose"),
    (["monitor", "--interface", "virtual", "--channel", "x", "--signals", "none.toml", "--plant", "plant.toml",
      "--every", "5", "--no-lines"], r"error: --every 5 sets how often a JSON line is printed: it does nothing with "
                                     r"--no-lines$", "monitor"),
])
def test_options_that_would_do_nothing_are_refused(files, argv, pattern, cmd):
    r = run_cli(argv)
    assert_one_line_error(*r, pattern, cmd)
