"""Live operation (forklift_ftc.io.live.Monitor, ``forklift-ftc monitor``).

The S1 CAN log (scripts/make_example_logs.py, dt = 1e-3) from 1.9 s, while the truck is still at
rest (the observer starts from zero, as offline), to 4.5 s, across the yaw-rate gain fault at
4 s: replayed in real time onto a python-can ``virtual`` bus it gives the flags, flag times and
f_hat of the offline diagnosis of the same frames (``diagnose_log``); the replayer killed mid-run
gives dropouts; garbage frames are counted; the published frames decode with the shipped DBC.
The other tests drive the monitor faster than real time with a bus and a clock of their own.
"""

from __future__ import annotations

import gc
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import can
import numpy as np
import pytest

from forklift_ftc.io.field import diagnose_log
from forklift_ftc.io.live import Monitor
from forklift_ftc.io.logs import load_dbc

from tests.helpers import ROOT, assert_one_line_error, run_cli
from tests.io_logs.conftest import LOGS, load_script

DT = 1e-3
MAP = LOGS / "can.toml"
DBC = LOGS / "forklift.dbc"
T0, T1 = 1.9, 4.5           # the replayed window [s] of the 20 s S1 log


@pytest.fixture(scope="module")
def window(tmp_path_factory, s1_runs):
    """The window's frames as a candump log read back (the replayed log), and its offline diagnosis."""
    script = load_script()
    frames = [f for f in script.can_frames(s1_runs[0]) if T0 <= f.timestamp < T1]
    path = script.write_can_log(tmp_path_factory.mktemp("live") / "s1_window.log", frames, "candump")
    return {"script": script, "path": path, "frames": list(can.LogReader(str(path))),
            "offline": diagnose_log(path, MAP), "sim": s1_runs[0]}


class FakeClock:
    def __init__(self, t):
        self.t = float(t)

    def __call__(self):
        return self.t


class ListBus:
    """A bus that delivers ``frames`` at their timestamps on a FakeClock and waits by moving the
    clock: the monitor runs faster than real time.  Sent frames are kept."""

    def __init__(self, frames, clock):
        self.frames, self.i, self.clock, self.sent = list(frames), 0, clock, []

    def recv(self, timeout=None):
        if self.i < len(self.frames) and self.frames[self.i].timestamp <= self.clock.t + (timeout or 0.0):
            m = self.frames[self.i]
            self.i += 1
            self.clock.t = max(self.clock.t, m.timestamp)
            return m
        self.clock.t += timeout or 0.0
        return None

    def send(self, msg):
        self.sent.append(msg)


def _decode(db, name, frames):
    m = db.get_message_by_name(name)
    return [m.decode(f.data) for f in frames if f.arbitration_id == m.frame_id]


def _replayer(channel, frames, kill, sent, head=0.1, listeners=0):
    """Send ``frames`` onto the virtual bus at their times (from now + head, once ``listeners``
    other buses are on the channel), keeping their timestamps (as a bus stamps received frames),
    until ``kill`` is set."""
    from can.interfaces import virtual

    def run():
        bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        t_wait = time.time() + 20
        while len(virtual.channels.get(channel, ())) < 1 + listeners and time.time() < t_wait:
            time.sleep(0.01)
        start = time.time() + head - frames[0].timestamp
        try:
            for f in frames:
                if kill.is_set():
                    return
                wait = start + f.timestamp - time.time()
                if wait > 0:
                    time.sleep(wait)
                bus.send(f)
                sent.append(f)
        finally:
            bus.shutdown()
    return threading.Thread(target=run, daemon=True)


def test_real_time_replay_equals_the_offline_diagnosis_and_a_killed_replayer_gives_dropouts(window):
    channel = f"live-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    lines = io.StringIO()
    kill, sent = threading.Event(), []
    t_kill = 4.2                                    # log time at which the replayer is killed
    try:
        # lag: a tick waits up to 0.25 s for late frames (a stalled replayer thread), so that the
        # real-time run sees what the offline diagnosis sees
        mon = Monitor(bus, MAP, dt=DT, lag=0.25, lines=lines)
        gc.collect()
        rep = _replayer(channel, window["frames"], kill, sent)
        rep.start()
        threading.Timer(0.1 + t_kill - T0, kill.set).start()
        summary = mon.run(duration=0.1 + (t_kill - T0) + 0.25 + 0.3)
        rep.join(5)
        diag = []
        while (f := listener.recv(0)) is not None:
            diag.append(f)
    finally:
        bus.shutdown()
        listener.shutdown()
    assert not rep.is_alive()
    off = window["offline"]
    # the offline diagnosis of the window flags gamma as the simulation does, and only gamma
    assert off.flag_times == {"gamma": pytest.approx(window["sim"].flag_times[0]), "p": None, "delta": None}
    t_last = max(f.timestamp for f in sent)
    assert 4.1 < t_last < t_kill + 0.01 and len(sent) < len(window["frames"])
    # gamma: the offline event, at the same sample, ended by the dropout of every sensor after the kill
    ev = {}
    for e in summary["events"]:
        ev.setdefault(e["sensor"], []).append(e)
    stale = {}
    for s, fid, delay in (("p", 0x100, 0.00015), ("delta", 0x101, 0.0003)):    # delays of can.toml
        last = max(f.timestamp for f in sent if f.arbitration_id == fid) - delay
        stale[s] = (np.floor((last + summary["timeout_s"]) / DT) + 1) * DT        # rule 5
    assert off.events[0]["onset_s"] == off.flag_times["gamma"]
    assert ev["gamma"] == [{"sensor": "gamma", "onset_s": pytest.approx(off.flag_times["gamma"], abs=DT / 2),
                            "end_s": pytest.approx(stale["p"], abs=DT / 2), "cause": "threshold"},
                           {"sensor": "gamma", "onset_s": pytest.approx(stale["p"], abs=DT / 2), "end_s": None,
                            "cause": "dropout"}]
    for s in ("p", "delta"):
        assert ev[s] == [{"sensor": s, "onset_s": pytest.approx(stale[s], abs=DT / 2), "end_s": None,
                          "cause": "dropout"}]
    assert summary["active"] == {"gamma": True, "p": True, "delta": True}
    # every sample up to the kill: the offline f_hat and flags, tick by tick
    recs = [json.loads(x) for x in lines.getvalue().splitlines()]
    assert len(recs) == summary["ticks"] == summary["sent"] // 2 and summary["send_errors"] == 0   # FTC_DIAG, FTC_STATE
    t = np.array([r["t"] for r in recs])
    k_off = np.round(off.t / DT).astype(int)
    k_live = np.round(t / DT).astype(int)
    assert k_live[0] == k_off[0] and np.all(np.diff(k_live) == 1)
    covered = min(max(f.timestamp for f in sent if f.arbitration_id == fid) - delay
                  for fid, delay in ((0x100, 0.00015), (0x101, 0.0003)))
    common = k_live[k_live <= np.ceil(covered / DT - 1e-6)]      # samples whose frames were all sent
    assert common.size > 2000
    i_off = common - k_off[0]
    i_live = common - k_live[0]
    fh = np.array([[r["fhat"][s] for s in ("gamma", "p", "delta")] for r in recs])
    fl = np.array([[r["flags"][s] for s in ("gamma", "p", "delta")] for r in recs])
    np.testing.assert_allclose(fh[i_live], off.diagnosis.f_hat[i_off], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(fl[i_live], off.diagnosis.flags[i_off] > 0.5)
    assert all(r["tick"] == "event" for r in recs[:i_live[-1] + 1])          # no frame was missing before the kill
    assert summary["frames"]["late"] == 0 and summary["frames"]["malformed"] == 0
    assert summary["totals"]["dropped"] > 0 and summary["ticks_by_deadline"] > 0
    # the published frames decode with the shipped DBC: one FTC_DIAG per sample, in order
    db = load_dbc(DBC)
    d = _decode(db, "FTC_DIAG", diag)
    assert len(d) == summary["ticks"]
    assert [x["diag_counter"] for x in d] == [i % 256 for i in range(len(d))]
    np.testing.assert_allclose([x["fhat_gamma"] for x in d], fh[:, 0], rtol=0, atol=0.6e-4)
    assert [bool(x["flag_gamma"]) for x in d] == list(fl[:, 0])
    assert not any(x["dropout_p"] for x in d[:i_live[-1] + 1]) and d[-1]["dropout_p"] == 1
    st = _decode(db, "FTC_STATE", diag)
    assert len(st) == summary["ticks"] and [x["state_counter"] for x in st[:300]] == list(range(256)) + list(range(44))
    assert [bool(x["active_p"]) for x in st] == [r["active"]["p"] for r in recs]
    assert summary["latency"]["n"] > 2000 and summary["latency"]["p50_us"] < 5000


def test_garbage_frames_are_counted_and_the_loop_goes_on(window):
    """A frame of an unknown id is counted; an IMU_RATES frame of 3 bytes is counted and is a
    dropout of its sensors at the sample that holds it (gamma, p flagged: cause dropout)."""
    frames = [f for f in window["frames"] if f.timestamp < 2.5]
    imu = [i for i, f in enumerate(frames) if f.arbitration_id == 0x100 and 2.2 < f.timestamp < 2.2002]
    assert len(imu) == 1
    bad = frames[imu[0]]
    frames[imu[0]] = can.Message(timestamp=bad.timestamp, arbitration_id=0x100, data=bad.data[:3], is_extended_id=False)
    frames.insert(imu[0] + 1, can.Message(timestamp=bad.timestamp + 1e-5, arbitration_id=0x7FF, data=bytes(8),
                                          is_extended_id=False))
    clock = FakeClock(frames[0].timestamp)
    bus = ListBus(frames, clock)
    mon = Monitor(bus, MAP, dt=DT, clock=clock)
    s = mon.run(duration=2.5 - T0)
    assert s["frames"]["unknown_id"] == 1 and s["unknown_ids"] == ["0x7FF"]
    assert s["frames"]["malformed"] == 1 and s["malformed_by_message"] == {"IMU_RATES": 1}
    assert s["channels"]["sensors.gamma"]["malformed"] == 1 and s["channels"]["sensors.gamma"]["dropped"] == 1
    assert s["events"] == [{"sensor": "gamma", "onset_s": pytest.approx(2.2), "end_s": pytest.approx(2.201),
                            "cause": "dropout"},
                           {"sensor": "p", "onset_s": pytest.approx(2.2), "end_s": pytest.approx(2.201),
                            "cause": "dropout"}]
    assert s["faulty"] == ["gamma", "p"] and s["active"] == {"gamma": False, "p": False, "delta": False}
    assert s["flags"]["delta"] is None
    # the loop went on to the last frame, every sample event-driven (no frame missing)
    assert s["t_first"] == pytest.approx(T0) and s["t_last"] == pytest.approx(2.499)
    assert s["ticks_by_deadline"] == 0
    assert s["ticks"] == round((s["t_last"] - s["t_first"]) / DT) + 1 == s["sent"] // 2
    assert "1 unknown id, 1 malformed" in mon.summary_text()


def test_a_gap_then_a_fault_live_gives_the_offline_timeline(window):
    """The window without IMU frames (gamma, p) for 60 ms at 2.5 s, then S1's gain fault of gamma
    at 4 s, on a bus faster than real time: the monitor's events are the offline diagnosis' of the
    same frames (theory §4.6.1: the same tracker, fed per tick), the dropouts end when the frames
    come back and gamma's fault is a new event; FTC_DIAG keeps the latch, FTC_STATE the state."""
    script = window["script"]
    frames = [f for f in window["frames"] if not (f.arbitration_id == 0x100 and 2.5 <= f.timestamp < 2.56)]
    path = script.write_can_log(window["path"].with_name("s1_gap.log"), frames, "candump")
    off = diagnose_log(path, MAP)
    clock = FakeClock(frames[0].timestamp)
    bus = ListBus(frames, clock)
    mon = Monitor(bus, MAP, dt=DT, clock=clock)
    s = mon.run(duration=frames[-1].timestamp - frames[0].timestamp)       # to the last frame, as offline
    key = ("sensor", "onset_s", "end_s", "cause")
    assert [{k: e[k] for k in key} for e in off.events] == s["events"]
    assert [(e["sensor"], e["cause"], e["end_s"] is None) for e in s["events"]] == [
        ("gamma", "dropout", False), ("p", "dropout", False), ("gamma", "threshold", True)]
    assert 0.055 <= s["events"][0]["end_s"] - s["events"][0]["onset_s"] <= 0.06
    assert s["events"][2]["onset_s"] == pytest.approx(window["sim"].flag_times[0], abs=DT / 2)
    assert s["verdicts"]["p"].startswith("p: healthy, dropout 2.50") and s["faulty"] == ["gamma", "p"]
    assert "sensors: gamma: dropout 2.50" in mon.summary_text() and "latched: gamma, p" in mon.summary_text()
    db = load_dbc(DBC)
    diag, st = _decode(db, "FTC_DIAG", bus.sent), _decode(db, "FTC_STATE", bus.sent)
    assert len(diag) == len(st) == s["ticks"]
    k = round((3.0 - s["t_first"]) / DT)                         # after the gap, before the fault
    assert diag[k]["flag_p"] == 1 and st[k]["active_p"] == 0 and st[-1]["active_gamma"] == 1


def test_ftc_publishes_the_corrected_command(window):
    """With ftc=True the ISMC runs on the live samples: its command (FTC_CMD) is the simulation's
    ISMC command to the resolution of the CAN signals, and the flags are the offline ones."""
    frames = [f for f in window["frames"] if f.timestamp < 4.2]
    clock = FakeClock(frames[0].timestamp)
    bus = ListBus(frames, clock)
    lines = io.StringIO()
    mon = Monitor(bus, MAP, dt=DT, clock=clock, ftc=True, lines=lines, every=10)
    s = mon.run(duration=4.2 - T0)
    assert s["ftc"] and s["flags"] == {"gamma": pytest.approx(4.021), "p": None, "delta": None}
    cmd = _decode(load_dbc(DBC), "FTC_CMD", bus.sent)
    assert len(cmd) == s["ticks"] and len(_decode(load_dbc(DBC), "FTC_DIAG", bus.sent)) == s["ticks"]
    k0 = round(s["t_first"] / DT)
    u_sim = window["sim"].u[k0:k0 + len(cmd), 0]
    u_live = np.array([c["cmd_u"] for c in cmd])
    assert np.abs(u_sim).max() > 0.1
    np.testing.assert_allclose(u_live, u_sim, rtol=0, atol=1e-3)
    recs = [json.loads(x) for x in lines.getvalue().splitlines()]
    assert len(recs) == -(-s["ticks"] // 10) + 1        # every 10th sample and the one where gamma latches
    assert [r for r in recs if "events" in r][0]["events"] == [{"sensor": "gamma", "onset_s": pytest.approx(4.021),
                                                                "end_s": None, "cause": "threshold"}]
    assert all(set(r) >= {"t", "tick", "fhat", "flags", "active", "dropouts", "u"} for r in recs)


def test_monitor_command_line_on_a_virtual_bus(window):
    channel = f"live-{uuid.uuid4().hex}"
    kill, sent = threading.Event(), []
    rep = _replayer(channel, [f for f in window["frames"] if f.timestamp < 2.2], kill, sent, head=0.05, listeners=1)
    rep.start()
    code, out, err = run_cli(["monitor", "--interface", "virtual", "--channel", channel, "--signals", MAP,
                              "--dt", "1e-3", "--duration", "0.6", "--every", "5"])
    rep.join(5)
    assert code == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    summary = lines[-1]["summary"]
    assert summary["stopped_by"] == "duration" and summary["frames"]["received"] == len(sent) > 500
    # a line every 5 samples and at each start or end of an event (the dropouts once the replayer has
    # stopped, and those of a replayer thread stalled by a busy machine, which end when its frames come)
    ev = summary["events"]
    assert summary["ticks"] > 290 and {e["cause"] for e in ev} == {"dropout"}
    assert [(e["sensor"], e["end_s"]) for e in ev[-3:]] == [("gamma", None), ("p", None), ("delta", None)]
    assert all(e["end_s"] is not None for e in ev[:-3])
    changes = len({e["onset_s"] for e in ev}) + len({e["end_s"] for e in ev[:-3]})
    assert -(-summary["ticks"] // 5) <= len(lines) - 1 <= -(-summary["ticks"] // 5) + changes
    assert lines[0]["t"] == pytest.approx(T0) and lines[0]["flags"] == {"gamma": False, "p": False, "delta": False}
    assert err.splitlines()[0].startswith("forklift-ftc monitor: listening on virtual")
    assert err.splitlines()[-1].startswith(f"monitor: {summary['ticks']} ticks of dt = 0.001 s")


@pytest.mark.slow
def test_sigterm_stops_the_monitor_with_its_summary(tmp_path):
    """A monitor process on a silent bus: SIGTERM ends it with the summary (exit 0)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    proc = subprocess.Popen([sys.executable, "-m", "forklift_ftc.cli", "monitor", "--interface", "virtual",
                             "--channel", "silent", "--signals", str(MAP), "--dt", "1e-3"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        first = proc.stderr.readline()
        assert first.startswith("forklift-ftc monitor: listening on virtual silent"), first
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads(out.splitlines()[-1])["summary"]
    assert summary["stopped_by"] == "SIGTERM" and summary["ticks"] == 0 and summary["frames"]["received"] == 0
    assert err.startswith("monitor: 0 ticks")


def test_bad_monitor_inputs(tmp_path):
    base = ["monitor", "--channel", "x", "--signals", MAP]
    assert_one_line_error(*run_cli(base + ["--interface", "nosuch", "--dt", "1e-3"]),
                          r"cannot open CAN interface 'nosuch' channel 'x'", "monitor")
    assert_one_line_error(*run_cli(base + ["--interface", "virtual"]),
                          r"can.toml: give the sample time \(dt, --dt\)", "monitor")
    nodiag = tmp_path / "nodiag.dbc"
    nodiag.write_text(DBC.read_text().replace("FTC_DIAG", "OTHER_DIAG"))
    assert_one_line_error(*run_cli(base + ["--interface", "virtual", "--dt", "1e-3", "--dbc", nodiag]),
                          r"nodiag.dbc: defines no message 'FTC_DIAG'", "monitor")
    # FTC_STATE is optional (a DBC without it: no state frames), but one that names other sensors is an error
    badstate = tmp_path / "badstate.dbc"
    badstate.write_text(DBC.read_text().replace("active_p", "active_q"))
    assert_one_line_error(*run_cli(base + ["--interface", "virtual", "--dt", "1e-3", "--dbc", badstate]),
                          r"badstate.dbc: message FTC_STATE has no signal\(s\) \['active_p'\]", "monitor")
    assert_one_line_error(*run_cli(base + ["--interface", "virtual", "--dt", "1e-3", "--every", "0"]),
                          r"every must be >= 1", "monitor")


def test_a_decoded_value_beyond_the_limit_is_a_counted_dropout_live_and_an_error_offline(window, tmp_path):
    """A map that scales the steering angle by 1e8 (so every angle of 0.573 deg or more is 1e6 rad
    or more, the engine's state limit): offline the log is refused by name; live each such record
    is counted ``beyond_limit`` and is a dropout of delta (NaN: the observer holds), and the loop
    goes on to its last frame."""
    from forklift_ftc.errors import ConfigError

    text = MAP.read_text().replace('delta = { channel = "STEER.angle", delay = 0.0003 }',
                                   'delta = { channel = "STEER.angle", delay = 0.0003, scale = 1e8 }')
    text = text.replace('dbc = "forklift.dbc"', f'dbc = "{DBC.as_posix()}"')
    assert "scale = 1e8" in text
    bad_map = tmp_path / "can_scaled.toml"
    bad_map.write_text(text)
    with pytest.raises(ConfigError, match="delta.*1e\\+06 rad"):
        diagnose_log(window["path"], bad_map)
    frames = window["frames"]
    steer = load_dbc(DBC).get_message_by_name("STEER")
    angles = [steer.decode(f.data)["angle"] for f in frames if f.arbitration_id == steer.frame_id]
    beyond = sum(abs(np.deg2rad(1e8 * a)) >= 1e6 for a in angles)
    assert 100 < beyond < len(angles)
    clock = FakeClock(frames[0].timestamp)
    mon = Monitor(ListBus(frames, clock), bad_map, dt=DT, clock=clock)
    s = mon.run(duration=frames[-1].timestamp - frames[0].timestamp)
    ch = s["channels"]["sensors.delta"]
    assert ch["beyond_limit"] == beyond and s["channels"]["sensors.gamma"]["beyond_limit"] == 0
    assert beyond - 5 <= ch["dropped"] <= beyond + 5            # one tick per record, give or take the hold
    assert s["t_last"] == pytest.approx(T1 - DT)
    assert ("delta", "dropout") in [(e["sensor"], e["cause"]) for e in s["events"]]
    assert f"{beyond} beyond the value limit" in mon.summary_text()
