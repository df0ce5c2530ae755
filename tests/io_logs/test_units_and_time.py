"""Signal maps (unit conversion, scale, offset, sign, delay) and the resampling rule of
forklift_ftc.io.resample on small synthetic channels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from forklift_ftc.errors import ConfigError
from forklift_ftc.io.logs import read_log
from forklift_ftc.io.resample import default_dt, resample
from forklift_ftc.io.signals import signal_map_from_dict, unit_factor
from forklift_ftc.models import LinearPlant


@pytest.mark.parametrize("frm, to, k", [
    ("deg", "rad", math.pi / 180), ("rad", "deg", 180 / math.pi), ("deg/s", "rad/s", math.pi / 180),
    ("rad/s", "deg/s", 180 / math.pi), ("km/h", "m/s", 1 / 3.6), ("m/s", "km/h", 3.6), ("rpm", "rad/s", math.pi / 30),
    ("°", "rad", math.pi / 180), ("deg/sec", "rad/s", math.pi / 180), ("kph", "m/s", 1 / 3.6), ("mph", "km/h", 1.609344),
    ("1 (normalised motor current)", "1", 1.0), ("%", "1", 0.01), ("mrad", "deg", 0.18 / math.pi),
])
def test_unit_factors(frm, to, k):
    assert unit_factor(frm, to) == pytest.approx(k, rel=1e-14)
    assert unit_factor(to, frm) == pytest.approx(1 / k, rel=1e-14)


@pytest.mark.parametrize("frm, to, msg", [("km/h", "rad/s", r"cannot convert 'km/h' \(speed\) to 'rad/s'"),
                                          ("deg", "deg/s", "angle"), ("deg/ss", "rad/s", "unknown unit 'deg/ss'")])
def test_unit_errors(frm, to, msg):
    with pytest.raises(ConfigError, match=msg):
        unit_factor(frm, to)


PLANT = LinearPlant(A=[[-1.0, 0.0], [0.0, -2.0]], B=[[1.0], [1.0]], C=np.eye(2), sensor_names=["rate", "speed"],
                    input_names=["cmd"], units={"rate": "rad/s", "speed": "m/s"})


def _csv(tmp_path, text, name="log.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_map_applies_scale_offset_sign_delay_and_units(tmp_path):
    log = _csv(tmp_path, "time_ms,yaw [deg/s],v [km/h],cmd\n0,10,36,1\n10,20,72,2\n20,30,108,3\n")
    smap = signal_map_from_dict({
        "sensors": {"rate": {"channel": "yaw", "sign": -1, "delay": 0.002},
                    "speed": {"channel": "v", "scale": 2.0, "offset": -1.0}},
        "inputs": {"cmd": {"channel": "cmd", "unit": "%", "plant_unit": "1"}}}, source="m.toml")
    raw = read_log(log)
    assert raw["yaw"].unit == "deg/s" and raw["v"].unit == "km/h" and raw["cmd"].unit is None
    np.testing.assert_allclose(raw["yaw"].t, [0.0, 0.01, 0.02])          # ms -> s from the column name
    r = {e.spec.target: e for e in smap.resolve(PLANT, raw)}
    np.testing.assert_allclose(r["rate"].v, -np.deg2rad([10, 20, 30]))
    np.testing.assert_allclose(r["rate"].t, [-0.002, 0.008, 0.018])
    np.testing.assert_allclose(r["speed"].v, (2.0 * np.array([36, 72, 108]) - 1.0) / 3.6)
    np.testing.assert_allclose(r["cmd"].v, [0.01, 0.02, 0.03])


@pytest.mark.parametrize("entry, msg", [
    ({"channel": "yaw", "unit": "rad/s"}, "the map says channel 'yaw' is in 'rad/s'.*says 'deg/s'"),
    ({"channel": "yaw", "unit": "km/h"}, "cannot convert"),
    ({"channel": "yaw", "unit": "dgr/s"}, "unknown unit 'dgr/s'"),
    ({"channel": "yaw", "sign": 2}, "expected 1 or -1"),
    ({"channel": "yaw", "scale": 0}, "nonzero"),
    ({"channel": "yaw", "gain": 1}, r"unknown key\(s\) \['gain'\]"),
    ({"unit": "deg"}, "missing 'channel'"),
    ({"channel": "yawrate"}, "no channel 'yawrate'.*did you mean yaw"),
])
def test_map_errors(tmp_path, entry, msg):
    log = _csv(tmp_path, "t,yaw [deg/s],v [km/h],cmd\n0,1,2,3\n0.01,1,2,3\n")
    with pytest.raises(ConfigError, match=msg):
        smap = signal_map_from_dict({"sensors": {"rate": entry, "speed": "v"}, "inputs": {"cmd": "cmd"}},
                                    source="m.toml")
        smap.resolve(PLANT, read_log(log))


def test_map_checked_against_the_plant():
    with pytest.raises(ConfigError, match=r"\[sensors\] 'yaw' is not a sensor of the plant"):
        signal_map_from_dict({"sensors": {"yaw": "a", "rate": "b", "speed": "c"}, "inputs": {"cmd": "d"}}).check_plant(PLANT)
    with pytest.raises(ConfigError, match=r"no channel for the plant's sensor\(s\) \['speed'\]"):
        signal_map_from_dict({"sensors": {"rate": "b"}, "inputs": {"cmd": "d"}}).check_plant(PLANT)
    with pytest.raises(ConfigError, match=r"no channel for the plant's input\(s\) \['cmd'\]"):
        signal_map_from_dict({"sensors": {"rate": "b", "speed": "c"}}).check_plant(PLANT)


def test_csv_reader_options(tmp_path):
    """Separator sniffed or given, time in s / ms / by index and rate, units in (...) or [...]."""
    a = read_log(_csv(tmp_path, "time\tx (deg)\n0\t1\n0.5\t2\n", "a.tsv"))
    assert a["x"].unit == "deg" and list(a["x"].t) == [0.0, 0.5]
    b = read_log(_csv(tmp_path, "stamp|x\n0|1\n5|2\n", "b.csv"), sep="|", time_column="stamp", time_unit="ms")
    assert list(b["x"].t) == [0.0, 0.005]
    c = read_log(_csv(tmp_path, "x;y\n1;2\n3;\n5;6\n", "c.csv"), rate=100.0)
    assert list(c["x"].t) == [0.0, 0.01, 0.02] and list(c["y"].t) == [0.0, 0.02]    # an empty cell: no record
    with pytest.raises(ConfigError, match="no time column"):
        read_log(_csv(tmp_path, "x;y\n1;2\n", "d.csv"))
    with pytest.raises(ConfigError, match="row 2: expected a number, got 'abc'"):
        read_log(_csv(tmp_path, "t,x\n0,1\n1,abc\n", "e.csv"))


def _grid(ch, dt=1e-3, **kw):
    return resample({k: (np.asarray(t, float), np.asarray(v, float)) for k, (t, v) in ch.items()}, dt, **kw)


def test_hold_and_timeout():
    """The last record at or before each grid time; older than the timeout (2.5 dt): NaN for a
    sensor, held (counted stale) for an input."""
    t = [0.0, 0.001, 0.002, 0.0055, 0.006]                  # a gap after 2 ms
    tg, v, rep = _grid({"y": (t, [0, 1, 2, 3, 4]), "u": (t, [0, 1, 2, 3, 4])}, sensors={"y"})
    np.testing.assert_allclose(tg, [0, 0.001, 0.002, 0.003, 0.004, 0.005, 0.006], atol=1e-15)
    np.testing.assert_array_equal(v["y"], [0, 1, 2, 2, 2, np.nan, 4])     # age 3 ms > 2.5 ms at 5 ms
    np.testing.assert_array_equal(v["u"], [0, 1, 2, 2, 2, 2, 4])
    assert rep.channels["y"]["held"] == 2 and rep.channels["y"]["dropped"] == 1
    assert rep.channels["u"]["stale"] == 1 and rep.channels["u"]["dropped"] == 0
    assert rep.channels["y"]["superseded"] == 1                           # the record at 5.5 ms is never used
    _, v2, _ = _grid({"y": (t, [0, 1, 2, 3, 4])}, sensors={"y"}, timeout=0.0035)
    assert not np.isnan(v2["y"]).any()


def test_jitter_rate_and_order():
    rng = np.random.default_rng(1)
    k = np.arange(200)
    t = k * 1e-3 + rng.uniform(-0.3e-3, 0.3e-3, k.size)
    t[0] = 0.0
    _, v, rep = _grid({"y": (t, k)}, sensors={"y"})
    late = t > k * 1e-3                                     # stamped after their grid time ...
    assert late.sum() > 50
    assert rep.channels["y"]["dropped"] == rep.channels["y"]["held"] == rep.channels["y"]["superseded"] == 0
    np.testing.assert_array_equal(v["y"], k[:v["y"].size])  # ... and still their grid time's (rule 4)
    # a faster channel: its record nearest to each grid time (the earlier of two equally near),
    # never one dt/2 or more after it
    tf = np.arange(8) * 0.3e-3                              # 0, 0.3, ..., 2.1 ms
    _, v, rep = _grid({"y": (tf, np.arange(8))}, sensors={"y"})
    assert list(v["y"]) == [0, 3, 7] and rep.channels["y"]["superseded"] == 5
    _, v, _ = _grid({"y": ([0.0, 0.0007, 0.0013, 0.002], [0, 1, 2, 3])}, sensors={"y"})
    assert list(v["y"]) == [0, 1, 3]                        # 0.3 ms before and after 1 ms: the earlier
    _, v, _ = _grid({"y": ([0.0, 0.0004, 0.0015, 0.002], [0, 1, 2, 3])}, sensors={"y"})
    assert list(v["y"]) == [0, 1, 3]                        # 1.5 ms is dt/2 after 1 ms: not held there
    # records in the wrong order: sorted and counted; strict: an error naming the record
    t2 = np.array([0.0, 0.001, 0.003, 0.002, 0.004])
    _, v, rep = _grid({"y": (t2, [0, 1, 3, 2, 4])}, sensors={"y"})
    np.testing.assert_array_equal(v["y"], [0, 1, 2, 3, 4])
    assert rep.channels["y"]["reordered"] == 1
    with pytest.raises(ConfigError, match=r"channel 'y', record 4: the timestamp goes back from 0.003000 to 0.002000"):
        _grid({"y": (t2, [0, 1, 3, 2, 4])}, strict_order=True, source="x.csv")
    _grid({"y": (t2, [0, 1, 3, 2, 4])}, strict_order=True, order_tolerance=0.0015)     # within tolerance
    # duplicates: the later record wins
    _, v, rep = _grid({"y": ([0.0, 0.001, 0.001, 0.002], [0, 1, 5, 2])}, sensors={"y"})
    assert list(v["y"]) == [0, 5, 2] and rep.channels["y"]["duplicates"] == 1
    # a slower log onto a faster grid: held
    _, v, rep = _grid({"y": (np.arange(5) * 2e-3, np.arange(5))}, sensors={"y"})
    assert list(v["y"]) == [0, 0, 1, 1, 2, 2, 3, 3, 4] and rep.channels["y"]["held"] == 4


def test_grid_start_end_and_epoch_times():
    # starts when every channel has a record, ends at the last record of any channel
    tg, v, rep = _grid({"a": ([0.0, 0.001, 0.002, 0.003], [1, 2, 3, 4]), "b": ([0.0015, 0.0025], [7, 8])}, sensors={"a"})
    np.testing.assert_allclose(tg, [0.002, 0.003])
    epoch = 1.7e9
    tg, v, rep = _grid({"a": (epoch + np.arange(4) * 1e-3, [1, 2, 3, 4])}, sensors={"a"})
    assert rep.time_origin == epoch and tg[0] == 0.0 and list(v["a"]) == [1, 2, 3, 4]
    assert default_dt([np.arange(10) * 1e-3 + 1e-7, np.arange(5) * 2e-3]) == 1e-3
