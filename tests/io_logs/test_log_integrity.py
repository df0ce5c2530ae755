"""No logged record is silently lost, ignored or altered: negative times, repeated column names,
Inf, truncated rows, values beyond the engine's state limit and delays that move a channel off
the log, and timestamps that do not fill the grid (one far from the others, a time unit wrong by
1000) are one-line errors naming the file and the column / key / record; empty cells and the
records the grid does not use are counted in the resampling report (forklift_ftc.io)."""

from __future__ import annotations

import numpy as np
import pytest

from forklift_ftc.errors import ConfigError
from forklift_ftc.io.config import load_log_csv
from forklift_ftc.io.field import _read_mapped
from forklift_ftc.io.logs import VALUE_LIMIT, read_log
from forklift_ftc.io.resample import resample
from forklift_ftc.io.signals import signal_map_from_dict
from forklift_ftc.models import LinearPlant
from forklift_ftc.runtime.schema import DIVERGENCE_LIMIT
from tests.helpers import assert_one_line_error, run_cli, write_toml
from tests.io_logs.conftest import LOGS

PLANT = LinearPlant(A=[[-1.0, 0.0], [0.0, -2.0]], B=[[1.0], [1.0]], C=np.eye(2), sensor_names=["rate", "speed"],
                    input_names=["cmd"], units={"rate": "rad/s", "speed": "m/s"})
MAP = {"sensors": {"rate": "yaw", "speed": "v"}, "inputs": {"cmd": "cmd"}}
#: the header of the jittered truck log that examples/logs/csv.toml maps (';', time in ms)
TRUCK = ("time_ms;yaw_rate [deg/s];roll_rate [deg/s];sideslip [deg];roll_angle [deg];steer_angle [deg];"
         "steer_rate [rad/s];motor_cmd;speed [km/h]")
#: a plain-layout log (forklift-ftc diagnose --plant) of a two-sensor plant
PLAIN_PLANT = """\
    A = [[-1.0, 1.0], [0.0, -2.0]]
    B = [[0.0], [1.0]]
    C = [[1.0, 0.0], [0.0, 1.0]]
    sensor_names = ["a", "b"]
    monitored = ["b"]
    """
PLAIN = "t,y_a,y_b,u_u1\n" + "".join(f"{k * 1e-3:.3f},0.0,0.0,0.0\n" for k in range(6))


def _truck(rows=20, t0_ms=0.25):
    """A short truck log in the layout of examples/logs/csv.toml, 1 kHz, as lines (header first)."""
    return [TRUCK] + [f"{t0_ms + k:.4f};0.1;0.2;0.3;0.4;0.5;0.6;0.01;7.2" for k in range(rows)]


def _write(tmp_path, lines, name="log.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


def _diag_mapped(log, smap=LOGS / "csv.toml"):
    return run_cli(["diagnose", "--log", log, "--signals", smap])


def _mapped(tmp_path, text, smap=None, **kw):
    """The log ``text`` read through a map of PLANT: (t, y, u, dt, report, ...) of _read_mapped."""
    log = tmp_path / "m.csv"
    log.write_text(text, encoding="utf-8")
    smap = signal_map_from_dict(smap or MAP, source="m.toml")
    return _read_mapped(log, smap, PLANT, dbc=None, format=None, dt=kw.get("dt", 1e-3), timeout=None,
                        strict_order=None, order_tolerance=None)


# 1. negative times -------------------------------------------------------------------------------

def test_negative_time_in_a_mapped_log_is_an_error(tmp_path):
    """Every time shifted by -100 ms: the records before 0 were dropped without a count."""
    log = _write(tmp_path, _truck(t0_ms=-5.75))
    assert_one_line_error(*_diag_mapped(log), rf"{log}: column 'time_ms', row 1: expected times >= 0, got -5.75 ms",
                          "diagnose")
    with pytest.raises(ConfigError, match=r"column 't', row 2: expected times >= 0, got -0.001 s"):
        read_log(_write(tmp_path, ["t,yaw", "0.0,1", "-0.001,2", "0.002,3"], "b.csv"))


# 2. a repeated column name -------------------------------------------------------------------------

def test_repeated_column_name_is_an_error(tmp_path):
    lines = _truck()
    dup = [lines[0] + ";yaw_rate [deg/s]"] + [ln + ";9" for ln in lines[1:]]
    log = _write(tmp_path, dup)
    assert_one_line_error(*_diag_mapped(log), rf"{log}: two columns are named 'yaw_rate \[deg/s\]' \(columns 2 and 10\)",
                          "diagnose")
    plant = write_toml(tmp_path, PLAIN_PLANT, "plant.toml")
    rows = PLAIN.splitlines()
    plain = _write(tmp_path, [rows[0] + ",y_a"] + [r + ",5.0" for r in rows[1:]], "plain.csv")
    assert_one_line_error(*run_cli(["diagnose", "--plant", plant, "--log", plain, "--out", tmp_path / "o"]),
                          rf"{plain}: two columns are named 'y_a' \(columns 2 and 5\)", "diagnose")


# 3. Inf, truncated rows, empty cells -------------------------------------------------------------

def test_inf_in_a_mapped_log_is_an_error(tmp_path):
    lines = _truck()
    lines[8] = lines[8].replace(";0.1;", ";inf;", 1)
    log = _write(tmp_path, lines)
    assert_one_line_error(*_diag_mapped(log), rf"{log}: column 'yaw_rate', row 8: expected a number or an empty cell.*"
                                              r"got inf", "diagnose")


def test_truncated_row_is_an_error_in_both_readers(tmp_path):
    lines = _truck()
    lines[5] = ";".join(lines[5].split(";")[:3])
    log = _write(tmp_path, lines)
    assert_one_line_error(*_diag_mapped(log), rf"{log}: line 6: expected 9 fields as in the header, got 3", "diagnose")
    with pytest.raises(ConfigError, match=r"line 4: expected 3 fields as in the header, got 1"):   # sniffed ','
        read_log(_write(tmp_path, ["t,yaw,v", "0,1,2", "0.001,1,2", "0.002", "0.003,1,2"], "b.csv"))
    read_log(_write(tmp_path, ["t,yaw,v", "0,1,2", "", "0.001,,2"], "c.csv"))      # a blank line, an empty cell: ok
    plant = LinearPlant(A=[[-1.0, 0.0], [0.0, -2.0]], B=[[1.0], [1.0]], C=np.eye(2), sensor_names=["a", "b"],
                        input_names=["u1"])
    rows = PLAIN.splitlines()
    rows[3] = "0.002,0.0"
    with pytest.raises(ConfigError, match=r"plain.csv: line 4: expected 4 fields as in the header, got 2"):
        load_log_csv(_write(tmp_path, rows, "plain.csv"), plant)


def test_empty_cells_are_counted_per_channel(tmp_path):
    """An empty (or NaN) cell is no record (docs/field_logs.md): held, and the report says so per column."""
    rows = "t,yaw,v,cmd\n" + "".join(f"{k * 1e-3:.3f},{0.1 * k},{'nan' if k == 4 else 1},{'' if k in (3, 5) else 2}\n"
                                     for k in range(10))
    tg, y, u, dt, rep, raw, *_ = _mapped(tmp_path, rows)
    assert raw.info["empty_cells"] == {"v": 1, "cmd": 2}
    ch = rep.channels
    assert (ch["sensors.rate"]["empty_cells"], ch["sensors.speed"]["empty_cells"], ch["inputs.cmd"]["empty_cells"]) \
        == (0, 1, 2)
    assert rep.totals()["empty_cells"] == 3 and ch["inputs.cmd"]["held"] == 2
    assert "empty cells (no record: the record before is held" in rep.summary()
    assert "v (sensors.speed) 1, cmd (inputs.cmd) 2" in rep.summary()
    assert np.isfinite(u).all() and np.isfinite(y).all()


# 4. values beyond the engine's state limit --------------------------------------------------------

def test_huge_value_is_an_error_in_both_readers(tmp_path):
    assert VALUE_LIMIT == DIVERGENCE_LIMIT
    rows = "t,yaw,v,cmd\n" + "".join(f"{k * 1e-3:.3f},{'1e308' if k == 3 else 0.1},1,2\n" for k in range(10))
    with pytest.raises(ConfigError, match=r"m.csv: channel 'yaw' \(expected by m.toml: \[sensors\] rate\), "
                                          r"t = 0.003 s: expected \|value\| < 1e\+06 rad/s.*got 1e\+308"):
        _mapped(tmp_path, rows)
    # the limit is in the plant's unit: 1e5 km/h is below it, 1e4 after a scale of 1000 is not
    ok = rows.replace("1e308", "0.1").replace(",1,2\n", ",100000,2\n")
    _mapped(tmp_path, ok)
    # an input enters only through B: 2e6 in the plant's unit is valid, beyond INPUT_LIMIT it is not
    _mapped(tmp_path, ok, {**MAP, "inputs": {"cmd": {"channel": "cmd", "scale": 1e6}}})
    with pytest.raises(ConfigError, match=r"channel 'cmd'.*expected \|value\| < 1e\+150.*got 2 \(= 2e\+150 after the "
                                          r"map's conversion\)"):
        _mapped(tmp_path, ok, {**MAP, "inputs": {"cmd": {"channel": "cmd", "scale": 1e150}}})
    plant = write_toml(tmp_path, PLAIN_PLANT, "plant.toml")
    plain = _write(tmp_path, PLAIN.replace("0.002,0.0", "0.002,1e308").splitlines(), "plain.csv")
    assert_one_line_error(*run_cli(["diagnose", "--plant", plant, "--log", plain, "--out", tmp_path / "o"]),
                          rf"{plain}: column y_a, line 4: expected \|value\| < 1e\+06.*got 1e\+308", "diagnose")


# 5. delays ----------------------------------------------------------------------------------------

def test_negative_delay_is_an_error():
    with pytest.raises(ConfigError, match=r"m.toml: \[sensors.rate.delay\] expected a number >= 0, got -0.1"):
        signal_map_from_dict({**MAP, "sensors": {"rate": {"channel": "yaw", "delay": -0.1}, "speed": "v"}},
                             source="m.toml")


def test_delay_that_moves_a_channel_off_the_log_is_an_error(tmp_path):
    rows = "t,yaw,v,cmd\n" + "".join(f"{k * 1e-3:.3f},0.1,1,2\n" for k in range(10))
    smap = {**MAP, "sensors": {"rate": {"channel": "yaw", "delay": 1e9}, "speed": "v"}}
    with pytest.raises(ConfigError, match=r"m.csv: channel 'yaw' \(sensors.rate, delay 1e\+09 s\): its records .* "
                                          r"all lie more than the timeout 0.0025 s before the first grid time"):
        _mapped(tmp_path, rows, smap)
    log = _write(tmp_path, _truck())
    huge = write_toml(tmp_path, (LOGS / "csv.toml").read_text().replace('gamma = "yaw_rate"',
                                                                        'gamma = { channel = "yaw_rate", delay = 1e9 }'),
                      "huge.toml")
    assert_one_line_error(*_diag_mapped(log, huge), r"channel 'yaw_rate' \(sensors.gamma, delay 1e\+09 s\)", "diagnose")


def test_records_outside_the_grid_are_counted():
    """A channel that starts before the others or ends after the grid, a record moved before t = 0
    by its delay: counted (every record is held at a grid time, superseded or outside the grid)."""
    a = (np.array([-0.0012, 0.0, 0.001, 0.002, 0.003, 0.0034]), np.arange(6.0))
    b = (np.array([0.0015, 0.0025, 0.0031]), np.arange(3.0))
    tg, v, rep = resample({"a": a, "b": b}, 1e-3, sensors={"a", "b"})
    assert list(tg) == pytest.approx([0.002, 0.003])
    c = rep.channels
    assert list(v["a"]) == [3, 4] and list(v["b"]) == [0, 2]
    assert (c["a"]["outside_grid"], c["a"]["superseded"]) == (4, 0)         # -1.2, 0, 1 ms before; 3.4 ms after
    assert (c["b"]["outside_grid"], c["b"]["superseded"]) == (0, 1)         # 2.5 ms: 3.1 ms is nearer to 3 ms
    for k in ("a", "b"):
        assert c[k]["records"] == len(set(v[k])) + c[k]["superseded"] + c[k]["outside_grid"], k
    assert rep.totals()["outside_grid"] == 4 and "4 records outside the grid" in rep.summary()


# 6. records that do not fill the grid -------------------------------------------------------------

def test_timestamp_far_from_the_others_is_an_error(tmp_path):
    """The last row at 1e7 ms: a grid of 1e7 samples, nearly all dropouts (1e9 ms: the process was
    killed for memory); refused before the grid is built, naming the record."""
    lines = _truck()
    lines[-1] = "1e7" + lines[-1][lines[-1].index(";"):]
    log = _write(tmp_path, lines)
    assert_one_line_error(*_diag_mapped(log),
                          rf"{log}: the grid of dt = 0.001 s from t = 0.001 to 10000 s would hold 10000000 samples, "
                          r"more than 100 per record of the channel with the most records \(channel 'yaw_rate' "
                          r"\(sensors.gamma\): 20 records, .*; the largest gap between two records: channel 'yaw_rate' "
                          r"\(sensors.gamma\), record 20 at t = 10000 s, 1e\+04 s after the record before", "diagnose")


def test_time_unit_wrong_by_1000_is_an_error(tmp_path):
    """The map's time_unit "s" on a log in ms: one record per 1000 grid samples (else 19001 samples,
    nearly all dropouts, without a complaint); "us": 1000 records per grid sample (else 3 s of log
    diagnosed on 2 samples, the other records superseded)."""
    csv_map = (LOGS / "csv.toml").read_text()
    seconds = write_toml(tmp_path, csv_map.replace('time_unit = "ms"', 'time_unit = "s"'), "s.toml")
    assert_one_line_error(*_diag_mapped(_write(tmp_path, _truck()), seconds),
                          r"from t = 0.25 to 19.25 s would hold 19001 samples, more than 100 per record of the channel "
                          r"with the most records \(channel 'yaw_rate' \(sensors.gamma\): 20 records, median record "
                          r"interval 1 s\)", "diagnose")
    micro = write_toml(tmp_path, csv_map.replace('time_unit = "ms"', 'time_unit = "us"'), "us.toml")
    log = _write(tmp_path, _truck(rows=3000), "long.csv")
    assert_one_line_error(*_diag_mapped(log, micro),
                          rf"{log}: the grid of dt = 0.001 s from t = 0.001 to 0.002 s would hold 2 samples for 1000 "
                          r"records of channel 'yaw_rate' \(sensors.gamma\) in its span, more than 100 per sample "
                          r"\(median record interval 1e-06 s\): all but one per sample would be superseded; expected",
                          "diagnose")


def test_grid_mostly_without_records_is_an_error():
    """Every channel at 100 Hz on a grid of 1 ms with the default timeout (2.5 ms): each without a
    record over 3/4 of the grid; an error.  With a timeout that fits the records, or with one
    channel that fills the grid (the other's dropouts are the diagnosis'), the grid is built."""
    t = np.arange(50) * 1e-2
    slow = {"a": (t, np.zeros(50)), "b": (t, np.ones(50))}
    with pytest.raises(ConfigError, match=r"x.csv: the grid of dt = 0.001 s from t = 0 to 0.49 s would hold 491 "
                                          r"samples for 100 records, and every channel is without a record \(one "
                                          r"within the timeout 0.0025 s\) over most of it: the most complete, channel "
                                          r"'a', over 75 % \(its median record interval 0.01 s\); the largest gap"):
        resample(slow, 1e-3, sensors={"a", "b"}, source="x.csv")
    tg, v, rep = resample(slow, 1e-3, sensors={"a", "b"}, timeout=0.0101)
    assert tg.size == 491 and rep.totals()["dropped"] == 0
    fast = np.arange(500) * 1e-3
    tg, v, rep = resample({"a": (fast, np.zeros(500)), "b": slow["b"]}, 1e-3, sensors={"a", "b"})
    assert tg.size == 500 and rep.channels["b"]["dropped"] == np.count_nonzero(np.isnan(v["b"])) == 350

def test_a_log_that_pauses_or_is_decimated_on_purpose_passes_with_the_bounds_raised(tmp_path):
    """The grid-fit bounds are the default, not a wall: a log whose channels pause over 0.3 s of its
    0.5 s is refused, and read with ``max_empty_fraction`` raised, its grid times without a record
    NaN and counted as dropouts; a channel with 1000 records per grid sample is refused, and read
    with ``max_rate_ratio`` raised, the records no grid time picks counted as superseded.  The
    signal map's ``[resample]`` keys reach ``diagnose`` (the same log and map, through the CLI);
    values out of range are one-line errors naming the key."""
    t = np.concatenate([np.arange(100) * 1e-3, 0.4 + np.arange(100) * 1e-3])      # 0.1 s, a 0.3 s pause, 0.1 s
    paused = {"a": (t, np.zeros(t.size)), "b": (t, np.ones(t.size))}
    with pytest.raises(ConfigError, match=r"over 59.8 % .*max_rate_ratio / max_empty_fraction relax the check"):
        resample(paused, 1e-3, sensors={"a", "b"}, source="x.csv")
    tg, v, rep = resample(paused, 1e-3, sensors={"a", "b"}, max_empty_fraction=0.9)
    gap = np.isnan(v["a"])
    assert tg.size == 500 and rep.channels["a"]["dropped"] == np.count_nonzero(gap) == 298
    assert np.all(np.isnan(v["b"]) == gap) and not gap[:100].any() and not gap[-100:].any()
    fast = {"a": (np.arange(20000) * 1e-6, np.arange(20000) * 1.0)}                  # 1 MHz on a 1 ms grid
    with pytest.raises(ConfigError, match=r"more than 100 per sample"):
        resample(fast, 1e-3, sensors={"a"})
    tg, v, rep = resample(fast, 1e-3, sensors={"a"}, max_rate_ratio=2000)
    c = rep.channels["a"]
    assert tg.size == 20 and np.array_equal(v["a"], np.arange(20) * 1000.0)
    assert c["records"] == tg.size + c["superseded"] + c["outside_grid"]
    for bad, msg in (({"max_rate_ratio": 0.5}, r"\[resample.max_rate_ratio\] expected a number >= 1, got 0.5"),
                     ({"max_empty_fraction": 2}, r"\[resample.max_empty_fraction\] expected a fraction in \[0, 1\], got 2"),
                     ({"max_empty_fraction": "yes"}, r"\[resample.max_empty_fraction\] expected a finite number, got 'yes'")):
        with pytest.raises(ConfigError, match=msg):
            signal_map_from_dict({**MAP, "resample": bad}, source="m.toml")
    for kw in ({"max_rate_ratio": 0.0}, {"max_empty_fraction": -0.1}, {"max_rate_ratio": True}):
        with pytest.raises(ConfigError, match=f"x.csv: {next(iter(kw))} must be"):
            resample(paused, 1e-3, source="x.csv", **kw)
    # through the map and the CLI: the truck log paused over 300 of its 400 ms
    lines = _truck(rows=100)
    lines = lines[:51] + [f"{350.25 + k:.4f}" + ln[ln.index(";"):] for k, ln in enumerate(lines[51:])]
    log = _write(tmp_path, lines)
    code, _, err = _diag_mapped(log)
    assert code == 2 and "max_empty_fraction" in err
    relaxed = write_toml(tmp_path, (LOGS / "csv.toml").read_text().replace(
        "timeout = 0.0025", "timeout = 0.0025\nmax_empty_fraction = 0.9"), "relaxed.toml")
    code, out, err = _diag_mapped(log, relaxed)
    assert code == 0, err


# 7. plain CSV logs: unknown y_ / u_ columns, line numbers, NA strings -------------------------------

def _plain(tmp_path, rows, name="plain.csv"):
    """``forklift-ftc diagnose --plant`` (PLAIN_PLANT) of the plain-layout log ``rows``."""
    plant = write_toml(tmp_path, PLAIN_PLANT, "plant.toml")
    log = _write(tmp_path, rows, name)
    return log, run_cli(["diagnose", "--plant", plant, "--log", log, "--out", tmp_path / "o"])


def test_unknown_sensor_or_input_column_is_an_error(tmp_path):
    """A y_ / u_ column of a signal the plant does not have was ignored; simulate's other columns are
    not read."""
    rows = PLAIN.splitlines()
    for extra, pattern in (("y_bogus", r"column y_bogus: the plant has no sensor 'bogus'; expected sensors "
                                       r"\['a', 'b'\]"),
                           ("u_u2", r"column u_u2: the plant has no input 'u2'; expected inputs \['u1'\]")):
        log, res = _plain(tmp_path, [rows[0] + f",{extra}"] + [r + ",1.0" for r in rows[1:]])
        assert_one_line_error(*res, rf"{log}: {pattern}", "diagnose")
    code, _, err = _plain(tmp_path, [rows[0] + ",x_a,f_b,fhat_b"] + [r + ",1.0,0.0,0.0" for r in rows[1:]])[1]
    assert code == 0, err


def test_line_numbers_count_blank_lines(tmp_path):
    """After two blank lines the bad cell on line 6 was reported on line 4 (the row's index + 2)."""
    rows = PLAIN.splitlines()
    rows[3:3] = ["", ""]
    rows[5] = rows[5].replace(",0.0,", ",abc,", 1)
    log, res = _plain(tmp_path, rows)
    assert_one_line_error(*res, rf"{log}: column y_a, line 6: expected a number, got 'abc'", "diagnose")
    rows[5] = rows[5].replace("abc", "inf")
    log, res = _plain(tmp_path, rows)
    assert_one_line_error(*res, rf"{log}: column y_a, line 6: expected a number or an empty cell", "diagnose")


@pytest.mark.parametrize("cell", ["NA", "null", "N/A", "#N/A", "None", "NULL", "n/a", "<NA>"])
def test_na_strings_are_not_dropouts(tmp_path, cell):
    """pandas reads NA, null, N/A, ... as NaN: a dropout (an empty record in a mapped log) made up
    from text; they are errors as 'abc' is, in both readers.  An empty cell and nan / NaN stay
    the documented dropout (no record)."""
    rows = PLAIN.splitlines()
    log, res = _plain(tmp_path, rows[:3] + [rows[3].replace(",0.0,", f",{cell},", 1)] + rows[4:])
    assert_one_line_error(*res, rf"{log}: column y_a, line 4: expected a number, got '{cell}'", "diagnose")
    with pytest.raises(ConfigError, match=rf"b.csv: column 'yaw', row 2: expected a number, got '{cell}'"):
        read_log(_write(tmp_path, ["t,yaw,v", "0,1,2", f"0.001,{cell},2", "0.002,1,2"], "b.csv"))


def test_empty_and_nan_cells_stay_dropouts_in_a_plain_log(tmp_path):
    """An empty cell, nan and NaN: the documented dropout (NaN in y)."""
    rows = PLAIN.splitlines()
    for k, cell in ((2, ""), (3, "nan"), (4, "NaN")):
        rows[k] = rows[k].replace(",0.0,", f",{cell},", 1)
    plant = LinearPlant(A=[[-1.0, 0.0], [0.0, -2.0]], B=[[1.0], [1.0]], C=np.eye(2), sensor_names=["a", "b"],
                        input_names=["u1"])
    _, y, _ = load_log_csv(_write(tmp_path, rows, "plain.csv"), plant)
    assert list(np.isnan(y[:, 0])) == [False, True, True, True, False, False]
