"""The live monitor on a bus whose messages come at different rates (IMU_RATES at 100 Hz, STEER at
200 Hz, each frame stamped with +-0.5 ms of jitter; dt = 5 ms; scripts/live_multirate.py builds the
frames): driven faster than real time by a bus and a clock of the test's own, no tick waits for the
slower message's next frame, and the samples, f_hat, flags and events are the offline diagnosis's
of the same frames (rule 4 of forklift_ftc.io.resample, shared by both)."""

from __future__ import annotations

import importlib.util
import io
import json
from types import SimpleNamespace

import numpy as np
import pytest

from forklift_ftc.io.field import diagnose_log
from forklift_ftc.io.live import Monitor

from tests.helpers import ROOT
from tests.io_logs.conftest import load_script
from tests.io_logs.test_live import FakeClock, ListBus

DT = 5e-3
T0, T1 = 1.9, 2.6            # the window [s] of the S1 run at 1 kHz: at rest, then the reference step at 2 s
GAP = (2.4, 2.44)            # no IMU frame here: gamma and p drop out


def _multirate():
    spec = importlib.util.spec_from_file_location("live_multirate", ROOT / "scripts" / "live_multirate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class TimedBus(ListBus):
    """A ListBus that keeps the clock time at which each frame was sent."""

    def __init__(self, frames, clock):
        super().__init__(frames, clock)
        self.sent_at = []

    def send(self, msg):
        super().send(msg)
        self.sent_at.append(self.clock.t)


@pytest.fixture(scope="module")
def multirate(tmp_path_factory, s1_runs):
    mr = _multirate()
    res = s1_runs[0]
    k0, k1 = round(T0 / 1e-3), round(T1 / 1e-3)
    win = SimpleNamespace(t=res.t[k0:k1], y=res.y[k0:k1], u=res.u[k0:k1])
    frames = mr.truck_frames(win, seed=3, gap=GAP)
    out = tmp_path_factory.mktemp("multirate")
    smap = out / "truck.toml"
    smap.write_text(mr.MAP.format(dbc=(ROOT / "examples" / "logs" / "forklift.dbc").as_posix()), encoding="utf-8")
    log = load_script().write_can_log(out / "truck.log", frames, "candump")
    return {"frames": frames, "map": smap, "offline": diagnose_log(log, smap, dt=DT)}


def test_no_tick_waits_for_the_slower_message_and_live_equals_offline(multirate):
    frames, off = multirate["frames"], multirate["offline"]
    ts = np.array([f.timestamp for f in frames])
    imu = np.array([f.arbitration_id == 0x100 for f in frames])
    assert np.median(np.diff(ts[imu])) == pytest.approx(0.01, abs=1e-3)
    assert np.median(np.diff(ts[~imu & (np.array([f.arbitration_id for f in frames]) == 0x101)])) == pytest.approx(
        DT, abs=1e-3)
    clock = FakeClock(frames[0].timestamp)
    bus = TimedBus(frames, clock)
    lines = io.StringIO()
    mon = Monitor(bus, multirate["map"], dt=DT, clock=clock, lines=lines)
    s = mon.run(duration=ts[-1] - ts[0] + 1e-4)
    recs = [json.loads(x) for x in lines.getvalue().splitlines()]
    t = np.array([r["t"] for r in recs])
    # the grid and every sample of it: the offline diagnosis's (f_hat to rounding, flags, dropouts)
    np.testing.assert_allclose(t, off.t[:t.size], rtol=0, atol=1e-9)
    assert t.size >= off.t.size - 1 and s["frames"]["late"] == 0
    fh = np.array([[r["fhat"][x] for x in ("gamma", "p", "delta")] for r in recs])
    fl = np.array([[r["flags"][x] for x in ("gamma", "p", "delta")] for r in recs])
    np.testing.assert_allclose(fh, off.diagnosis.f_hat[:t.size], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(fl, off.diagnosis.flags[:t.size] > 0.5)
    assert [(e["sensor"], e["cause"]) for e in s["events"]] == [(e["sensor"], e["cause"]) for e in off.events]
    assert [e["onset_s"] for e in s["events"]] == pytest.approx([e["onset_s"] for e in off.events], abs=1e-9)
    assert {e["sensor"] for e in off.events} >= {"gamma", "p"}          # the IMU gap: dropouts
    for key, c in off.report.channels.items():                           # the IMU held every other sample
        assert (s["channels"][key]["held"], s["channels"][key]["dropped"]) == (c["held"], c["dropped"]), key
    assert off.report.channels["sensors.gamma"]["held"] > 50
    # no tick waits: each diagnostic frame goes out before the bus passes its sample time by the
    # jitter (the old rule waited for the IMU's next frame, 5 ms later, on every other sample);
    # only the first samples, while the messages' periods are learned, and the gap's (by deadline) wait
    sent = np.array(bus.sent_at)[:t.size] - t
    steady = (t >= T0 + 0.05) & ((t < GAP[0]) | (t > GAP[1] + 0.01))
    assert steady.sum() > 100 and sent[steady].max() <= 0.5e-3 + 1e-9
    assert [r["tick"] for r, k in zip(recs, steady) if k] == ["event"] * int(steady.sum())
    assert 0 < s["ticks_by_deadline"] <= round((GAP[1] - GAP[0]) / DT) + 1
