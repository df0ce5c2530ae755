"""Bad field logs and signal maps through the command line: exit code 2 and one error line that
names the file and the channel / line / frame, no traceback (forklift_ftc.cli.main)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from tests.helpers import assert_one_line_error, run_cli
from tests.io_logs.conftest import LOGS, load_script

CAN_MAP = (LOGS / "can.toml").read_text()


@pytest.fixture(scope="module")
def script():
    return load_script()


@pytest.fixture(scope="module")
def small(tmp_path_factory, script):
    """0.1 s of made-up sensor data at 1 kHz as an ASC, candump and TRC log and an MF4."""
    out = tmp_path_factory.mktemp("small")
    rng = np.random.default_rng(3)
    K = 100
    res = SimpleNamespace(t=np.arange(K) * 1e-3, y=rng.normal(0, 0.01, (K, 6)), u=rng.normal(0, 0.01, (K, 1)))
    frames = script.can_frames(res)
    files = {f: script.write_can_log(out / f"small{suf}", frames, f)
             for f, suf in (("asc", ".asc"), ("candump", ".log"), ("trc", ".trc"))}
    files["mf4"] = script.write_mf4(out / "small.mf4", res)
    files["frames"] = frames
    return files


def _diag(*argv):
    return run_cli(["diagnose", *argv])


def _write(path, text):
    path.write_text(text)
    return path


def test_truncated_mf4(example_logs, tmp_path):
    src = example_logs["files"]["mf4"].read_bytes()
    for n, cut in (("half", len(src) // 2), ("head", 3000)):
        bad = tmp_path / f"{n}.mf4"
        bad.write_bytes(src[:cut])
        assert_one_line_error(*_diag("--log", bad, "--signals", LOGS / "mf4.toml"),
                              rf"{bad}: cannot read MF4 \(truncated or corrupt\?\)", "diagnose")
    junk = _write(tmp_path / "junk.mf4", "not an mdf file")
    assert_one_line_error(*_diag("--log", junk, "--signals", LOGS / "mf4.toml"), "not an MDF file", "diagnose")


def test_dbc_that_does_not_match_the_frames(small, tmp_path):
    dbc = (LOGS / "forklift.dbc").read_text()
    other = _write(tmp_path / "other.dbc", dbc.replace("BO_ 256 ", "BO_ 1280 ").replace("BO_ 257 ", "BO_ 1281 ")
                   .replace("BO_ 512 ", "BO_ 1536 ").replace("SG_ 256 ", "SG_ 1280 ").replace("SG_ 257 ", "SG_ 1281 "))
    assert_one_line_error(*_diag("--log", small["asc"], "--signals", LOGS / "can.toml", "--dbc", other),
                          rf"{small['asc']}: the DBC {other} decodes none of its 201 frame\(s\) \(ids 0x100, 0x101, "
                          r"0x200\); expected ids it defines: 0x500 IMU_RATES", "diagnose")
    # the frames are 8 bytes; a DBC whose IMU_RATES is 8 bytes but laid out past them
    longer = _write(tmp_path / "long.dbc", dbc.replace("BO_ 256 IMU_RATES: 8 IMU", "BO_ 256 IMU_RATES: 16 IMU")
                    .replace("SG_ roll_angle : 48|16", "SG_ roll_angle : 112|16"))
    assert_one_line_error(*_diag("--log", small["asc"], "--signals", LOGS / "can.toml", "--dbc", longer),
                          r"frame 0x100 at t = .* does not decode as IMU_RATES of .*long.dbc \(it has 8 data byte\(s\), "
                          r"the DBC expects 16\)", "diagnose")
    broken = _write(tmp_path / "broken.dbc", 'VERSION ""\nBO_ x IMU_RATES: 8 IMU\n')
    assert_one_line_error(*_diag("--log", small["asc"], "--signals", LOGS / "can.toml", "--dbc", broken),
                          rf"{broken}: not a valid DBC file: .*Invalid syntax at line 2", "diagnose")


@pytest.mark.parametrize("old, new, pattern", [
    ('"IMU_RATES.yaw_rate"', '"IMU_RATES.yaw_rat"',
     r"no channel 'IMU_RATES.yaw_rat' \(expected by .*can.toml: \[sensors\] gamma\); did you mean IMU_RATES.yaw_rate"),
    ('"IMU_RATES.yaw_rate"', '"VEHICLE.speed"', r"\[sensors\] gamma: the map's unit 'deg/s' against the unit 'km/h' of channel 'VEHICLE.speed' in .*: "
     r"cannot convert 'km/h' \(speed\) to 'deg/s' \(angular rate\)"),
    ('unit = "deg/s", delay', 'unit = "deg/sec2", delay', r"can.toml: \[sensors.gamma.unit\] unknown unit 'deg/sec2'"),
    ('gamma = {', 'yaw = {', r"\[sensors\] 'yaw' is not a sensor of the plant .*expected one of \['gamma'"),
    ('u = { channel = "STEER.motor_cmd", delay = 0.0003 }', '',
     r"\[inputs\] no channel for the plant's input\(s\) \['u'\]"),
])
def test_bad_signal_maps(small, tmp_path, old, new, pattern):
    assert old in CAN_MAP
    m = _write(tmp_path / "can.toml", CAN_MAP.replace(old, new).replace('dbc = "forklift.dbc"',
                                                                       f'dbc = "{LOGS / "forklift.dbc"}"'))
    assert_one_line_error(*_diag("--log", small["asc"], "--signals", m), pattern, "diagnose")


def test_map_naming_a_message_the_log_lacks(small, tmp_path, script):
    only_imu = [f for f in small["frames"] if f.arbitration_id != 0x101]
    log = script.write_can_log(tmp_path / "imu_only.asc", only_imu, "asc")
    assert_one_line_error(*_diag("--log", log, "--signals", LOGS / "can.toml"),
                          r"no channel 'STEER.angle' \(expected by .*\[sensors\] delta\); the log holds no frame of "
                          r"message STEER \(0x101\)", "diagnose")
    m = _write(tmp_path / "m.toml", (LOGS / "mf4.toml").read_text().replace('"roll_rate"', '"roll_rte"'))
    assert_one_line_error(*_diag("--log", small["mf4"], "--signals", m),
                          rf"{small['mf4']}: no channel 'roll_rte' .*did you mean roll_rate", "diagnose")


@pytest.mark.parametrize("fmt, where, garbage, pattern", [
    ("asc", 8, "this is not a frame", r"line 8: expected an ASC header or event line"),
    ("asc", 9, " 0.0015 1  1zz  Rx  d 8 00 00", r"python-can cannot read it as a asc CAN log"),
    ("candump", 5, "(0.004000) vcan0 100#00112233 garbage", r"line 5: expected a candump record"),
    ("candump", 3, "garbage", r"line 3: expected a candump record"),
    ("trc", 30, "      12  abc DT  1  0100 Rx -  8    00 01 02", r"python-can cannot read it as a trc CAN log \(after 11 frame\(s\)\): could not convert"),
    ("trc", 30, "garbage", r"line 30: expected a TRC comment"),
])
def test_can_log_with_garbage_lines(small, tmp_path, fmt, where, garbage, pattern):
    lines = small[fmt].read_text().splitlines()
    lines.insert(where - 1, garbage)
    bad = _write(tmp_path / f"bad{small[fmt].suffix}", "\n".join(lines) + "\n")
    assert_one_line_error(*_diag("--log", bad, "--signals", LOGS / "can.toml"), rf"{bad}: .*{pattern}", "diagnose")


def test_timestamps_going_backwards(tmp_path):
    rows = ["time_ms;yaw_rate [deg/s];roll_rate [deg/s];sideslip [deg];roll_angle [deg];steer_angle [deg];"
            "steer_rate [rad/s];motor_cmd"]
    for k, t in enumerate([0, 1, 2, 3, 2.5, 5, 6, 7, 8, 9]):
        rows.append(f"{t};0;0;0;0;0;0;{0.001 * k}")
    log = _write(tmp_path / "back.csv", "\n".join(rows) + "\n")
    assert_one_line_error(*_diag("--log", log, "--signals", LOGS / "csv.toml", "--strict-order"),
                          rf"{log}: channel 'yaw_rate' \(sensors.gamma\), record 5: the timestamp goes back from 0.003000 to "
                          r"0.002500 s",
                          "diagnose")
    # without --strict-order the records are sorted and counted; within the tolerance, too
    for extra in ([], ["--strict-order", "--order-tolerance", "0.001"]):
        code, out, err = _diag("--log", log, "--signals", LOGS / "csv.toml", "--json", *extra)
        assert code == 0, err
        assert '"reordered": 7' in out.replace("\n", "").replace("  ", "")


def test_timestamp_far_from_the_others(small, tmp_path):
    """One candump frame stamped 99999999.0051 s among frames of 0 .. 0.1 s: the grid from 0 to 1e8 s
    (1e11 samples, 745 GiB) is refused before it is built, naming the record."""
    lines = small["candump"].read_text().splitlines()
    i = next(i for i, ln in enumerate(lines) if i > 40 and " 100#" in ln)           # an IMU_RATES frame
    lines[i] = "(99999999.005100)" + lines[i][lines[i].index(")") + 1:]
    bad = _write(tmp_path / "far.log", "\n".join(lines) + "\n")
    assert_one_line_error(*_diag("--log", bad, "--signals", LOGS / "can.toml"),
                          rf"{bad}: the grid of dt = 0.001 s from t = 0 to 1e\+08 s would hold \d+ samples, more than "
                          r"100 per record of the channel with the most records .*; the largest gap between two records: "
                          r"channel 'IMU_RATES\.\w+' \(sensors\.\w+, delay 0.00015 s\), record \d+ at t = 99999999.005 s",
                          "diagnose")


def test_dbc_in_the_map_of_a_csv_log(tmp_path):
    """[log] dbc applies to CAN logs only: in the map of a CSV log it is an error, not ignored."""
    rows = ["time_ms;yaw_rate [deg/s];roll_rate [deg/s];sideslip [deg];roll_angle [deg];steer_angle [deg];"
            "steer_rate [rad/s];motor_cmd"] + [f"{k};0;0;0;0;0;0;0" for k in range(10)]
    log = _write(tmp_path / "log.csv", "\n".join(rows) + "\n")
    m = _write(tmp_path / "csv.toml", (LOGS / "csv.toml").read_text().replace("[log]\n", '[log]\ndbc = "nope.dbc"\n'))
    assert_one_line_error(*_diag("--log", log, "--signals", m),
                          rf"{m}: \[log\] dbc applies to CAN logs \(asc, blf, candump, trc\), {log} is a csv file",
                          "diagnose")


def test_options_and_formats(small, tmp_path):
    assert_one_line_error(*_diag("--log", small["mf4"], "--signals", LOGS / "mf4.toml", "--dbc", LOGS / "forklift.dbc"),
                          "only for CAN logs", "diagnose")
    assert_one_line_error(*_diag("--log", small["asc"], "--dt", "0.001"), r"--dt need --signals", "diagnose")
    odd = _write(tmp_path / "log.xyz", "t,a\n0,1\n")
    assert_one_line_error(*_diag("--log", odd, "--signals", LOGS / "mf4.toml"),
                          r"cannot tell the log format from the suffix '.xyz'", "diagnose")
    nodbc = _write(tmp_path / "nodbc.toml", CAN_MAP.replace('dbc = "forklift.dbc"', ""))
    assert_one_line_error(*_diag("--log", small["asc"], "--signals", nodbc), r"needs a DBC", "diagnose")
    assert_one_line_error(*_diag("--log", tmp_path / "missing.asc", "--signals", LOGS / "can.toml"),
                          r"missing.asc: cannot read log: no such file", "diagnose")
    badmap = _write(tmp_path / "bad.toml", "[sensors\ngamma = 1\n")
    assert_one_line_error(*_diag("--log", small["asc"], "--signals", badmap), r"bad.toml: not valid TOML", "diagnose")
    typo = _write(tmp_path / "typo.toml", CAN_MAP.replace("[log]", "[logs]"))
    assert_one_line_error(*_diag("--log", small["asc"], "--signals", typo), r"unknown table\(s\) \['logs'\]", "diagnose")
