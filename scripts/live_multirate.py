"""The live monitor on a multi-rate truck bus, against the offline diagnosis of the same frames.

    python scripts/live_multirate.py [--out DIR] [--horizon 14] [--seed 0] [--no-live] [--no-gap]

A two-fault case (a wheel-angle bias of 0.07 rad from 6 s, then the roll-rate sensor stuck at
0.05 rad/s from 9 s) simulated at 1 kHz and put on the bus as a truck's bus carries it: IMU_RATES
at 100 Hz, STEER at 200 Hz, each frame stamped at its sample time with +-0.5 ms of uniform jitter,
quantised by ``examples/logs/forklift.dbc``, VEHICLE at 10 Hz beside them and (unless ``--no-gap``)
60 ms without IMU frames from 7.5 s.  The observer: the default design of a log (theory §4.13) from
the scenario, at dt = 5 ms, with no option.  Writes DIR/truck.asc and its signal map, diagnoses
the log offline (``diagnose_log``), then replays the frames in real time by a thread onto a
python-can ``virtual`` bus read by a :class:`~forklift_ftc.io.live.Monitor`, and prints one JSON
object: frames, ticks, late frames, latency (frame received -> diagnostic frame sent, p50 / p99 /
max over the event-driven samples), the offline and live events and whether the live f_hat and
flags equal the offline ones sample by sample.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import io
import json
import threading
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DT = 5e-3
RATES = {"IMU_RATES": 1e-2, "STEER": 5e-3}     # frame period per message [s]
JITTER = 0.5e-3                                # +- [s], uniform
SCENARIO = {
    "name": "truck-two-faults", "plant": "paper", "dt": 1e-3, "horizon": 14.0, "T_r": 8.0, "controller": "ismc",
    "monitored": ["gamma", "p", "delta"], "uncertainty": 0.1, "theta": {"amplitude": 1.0, "omega": 2.0},
    "reference": [{"start": 2.0, "end": 12.0, "value": 0.1}],
    "faults": [{"type": "bias", "sensor": "delta", "value": 0.07, "start": 6.0},
               {"type": "stuck", "sensor": "p", "value": 0.05, "start": 9.0}],
}
MAP = """# the truck log of scripts/live_multirate.py: frames stamped at their sample times (no delay)
[log]
dbc = "{dbc}"

[sensors]
gamma = {{ channel = "IMU_RATES.yaw_rate", unit = "deg/s" }}
p = {{ channel = "IMU_RATES.roll_rate", unit = "deg/s", sign = -1 }}
beta = "IMU_RATES.sideslip"
psi = "IMU_RATES.roll_angle"
delta = "STEER.angle"
delta_dot = "STEER.rate"

[inputs]
u = "STEER.motor_cmd"
"""


def _make_logs_module():
    spec = importlib.util.spec_from_file_location("make_example_logs", ROOT / "scripts" / "make_example_logs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def truck_frames(res, *, seed: int = 0, gap=(7.5, 7.56), rates=RATES, jitter: float = JITTER):
    """The run's frames (python-can Messages, by timestamp): each message every ``rates[name]`` s
    with the sample at its nominal time, stamped with +-``jitter`` s; no IMU frame in ``gap``."""
    import can
    import cantools

    mk = _make_logs_module()
    db = cantools.database.load_file(str(mk.DBC), strict=True)
    rng = np.random.default_rng(seed)
    col = {s: i for i, s in enumerate(("gamma", "beta", "psi", "p", "delta", "delta_dot"))}
    dt_sim = float(res.t[1] - res.t[0])
    frames = []
    for name, period in rates.items():
        m = db.get_message_by_name(name)
        step = int(round(period / dt_sim))
        idx = np.arange(0, res.t.size, step)
        cols = {sig: res.y[idx, col[s]] * k for s, (msg, sig, k) in mk.CAN_SIGNALS.items() if msg == name}
        if name == "STEER":
            cols["motor_cmd"] = res.u[idx, 0]
            cols["counter"] = np.arange(idx.size) % 256
        for sig in m.signals:
            if sig.name in cols and sig.minimum is not None:
                cols[sig.name] = np.clip(cols[sig.name], sig.minimum, sig.maximum)
        ts = res.t[idx] + rng.uniform(-jitter, jitter, idx.size)
        for i in range(idx.size):
            if name == "IMU_RATES" and gap is not None and gap[0] <= res.t[idx[i]] < gap[1]:
                continue
            data = m.encode({n: float(v[i]) for n, v in cols.items()}, scaling=True, strict=False)
            frames.append(can.Message(timestamp=float(ts[i]), arbitration_id=m.frame_id, data=data,
                                      is_extended_id=False, dlc=m.length, channel=1))
    veh = db.get_message_by_name("VEHICLE")
    for tv in np.arange(res.t[0], res.t[-1] + 1e-9, 0.1):
        data = veh.encode({"speed": float(mk._speed(tv)), "load": 1200.0}, scaling=True, strict=False)
        frames.append(can.Message(timestamp=float(tv), arbitration_id=veh.frame_id, data=data, is_extended_id=False,
                                  dlc=veh.length, channel=1))
    frames.sort(key=lambda f: f.timestamp)
    return frames


def replay_live(frames, monitor_factory, *, head: float = 0.2, tail: float = 0.3) -> tuple:
    """Replay ``frames`` in real time (a thread sending each at its timestamp, kept) onto a fresh
    python-can virtual channel read by ``monitor_factory(bus, lines)``; returns (monitor, summary,
    JSON lines)."""
    import can

    channel = f"multirate-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    lines = io.StringIO()
    try:
        mon = monitor_factory(bus, lines)

        def run():
            out = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
            start = time.time() + head - frames[0].timestamp
            try:
                for f in frames:
                    wait = start + f.timestamp - time.time()
                    if wait > 0:
                        time.sleep(wait)
                    out.send(f)
            finally:
                out.shutdown()

        gc.collect()
        th = threading.Thread(target=run, daemon=True)
        th.start()
        summary = mon.run(duration=head + frames[-1].timestamp - frames[0].timestamp + tail)
        th.join(5)
    finally:
        bus.shutdown()
    return mon, summary, [json.loads(x) for x in lines.getvalue().splitlines()]


def compare(off, recs) -> dict:
    """Sample by sample: the live f_hat and flags against the offline diagnosis (common samples)."""
    sens = list(off.diagnosis.sensors)
    k_off = np.round(off.t / DT).astype(int)
    k_live = np.round(np.array([r["t"] for r in recs]) / DT).astype(int)
    common, i_off, i_live = np.intersect1d(k_off, k_live, return_indices=True)
    fh = np.array([[r["fhat"][s] for s in sens] for r in recs])[i_live]
    fl = np.array([[r["flags"][s] for s in sens] for r in recs])[i_live]
    err = float(np.nanmax(np.abs(fh - off.diagnosis.f_hat[i_off]))) if common.size else None
    return {"samples_offline": int(k_off.size), "samples_live": int(k_live.size), "common": int(common.size),
            "max_abs_fhat_difference": err,
            "flag_mismatches": int(np.count_nonzero(fl != (off.diagnosis.flags[i_off] > 0.5)))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "multirate")
    ap.add_argument("--horizon", type=float, default=14.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-gap", action="store_true", help="no 60 ms IMU gap")
    ap.add_argument("--no-live", action="store_true", help="write and diagnose the log only")
    a = ap.parse_args(argv)
    import forklift_ftc as ff
    from forklift_ftc.io.config import scenario_from_dict
    from forklift_ftc.io.field import diagnose_log
    from forklift_ftc.io.live import Monitor

    mk = _make_logs_module()
    scn = scenario_from_dict({**SCENARIO, "horizon": a.horizon}, source="live_multirate")
    res = ff.simulate(scn)
    frames = truck_frames(res, seed=a.seed, gap=None if a.no_gap else (7.5, 7.56))
    a.out.mkdir(parents=True, exist_ok=True)
    log = mk.write_can_log(a.out / "truck.asc", frames, "asc")
    smap = a.out / "truck.toml"
    smap.write_text(MAP.format(dbc=mk.DBC.as_posix()), encoding="utf-8")
    off = diagnose_log(log, smap, scenario=scn, dt=DT)
    key = ("sensor", "onset_s", "cause")
    out = {"frames": len(frames), "log": str(log), "offline_events": [{k: e[k] for k in key} for e in off.events]}
    if not a.no_live:
        mon, summary, recs = replay_live(frames, lambda bus, lines: Monitor(bus, smap, scenario=scn, dt=DT,
                                                                             lines=lines))
        lat = np.sort(np.asarray(mon._lat)) * 1e3
        # the monitor runs on past the last frame (then everything drops out): the log's span only
        ev_live = [{k: e[k] for k in key} for e in summary["events"] if e["onset_s"] <= off.t[-1] + DT / 2]
        same = (len(ev_live) == len(out["offline_events"])
                and all(x["sensor"] == y["sensor"] and x["cause"] == y["cause"] and abs(x["onset_s"] - y["onset_s"])
                        < DT / 2 for x, y in zip(sorted(ev_live, key=lambda e: (e["onset_s"], e["sensor"])),
                                                 sorted(out["offline_events"],
                                                        key=lambda e: (e["onset_s"], e["sensor"])))))
        out.update(live_events=ev_live, events_equal=same, received=summary["frames"]["received"],
                   late=summary["frames"]["late"], ticks=summary["ticks"],
                   ticks_by_deadline=summary["ticks_by_deadline"], latency_us=summary["latency"],
                   latency_over_1ms=int(np.count_nonzero(lat > 1.0)),
                   latency_largest_ms=[round(float(x), 2) for x in lat[-5:]],
                   per_sample=compare(off, recs))
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
