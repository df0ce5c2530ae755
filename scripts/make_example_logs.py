"""Write example field logs of a simulated paper scenario (default S1 at 1 kHz), deterministic.

    python scripts/make_example_logs.py [--out DIR] [--scenario S1] [--dt 1e-3] [--seed 0]
                                        [--formats mf4,csv,asc] [--horizon T]

writes into DIR (default out/logs):

* ``<scn>.mf4``        ASAM MDF4: an IMU group (yaw_rate, roll_rate [rad/s], sideslip, roll_angle
                       [rad]), a steering group (steer_angle [deg], steer_rate [deg/s], motor_cmd),
                       a vehicle group (speed [km/h], 10 Hz); exact sample times
* ``<scn>_jitter.csv`` ';'-separated, time in ms with a logging latency of 0 .. 0.4 dt per row,
                       header units ``name [unit]``, some rows missing (single-sample gaps), some
                       pairs of rows swapped (out of order), a 50 ms blank in the sideslip column
* ``<scn>.asc``        Vector ASC CAN log of the frames of ``examples/logs/forklift.dbc``: IMU_RATES
                       and STEER every dt with a bus latency (100 + 0..50 us, 250 + 0..50 us),
                       VEHICLE every 100 ms from t = 0; roll_rate with the opposite sign
                       (also ``.blf``, ``.log`` candump and ``.trc`` with --formats)
* ``<scn>.parquet``    (with --formats) the MF4's channels as one table, units in the field metadata

The signal maps for them are ``examples/logs/{mf4,csv,can}.toml``.  ``make_example_logs()`` returns
the paths and the simulation's flag times; the tests (tests/io_logs/) call it into a temporary
folder.  Nothing here is committed as data: the files are made on demand.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "examples" / "logs"
DBC = LOGS / "forklift.dbc"
R2D = 180.0 / math.pi
#: plant sensor -> (CAN message, signal) of forklift.dbc, and the factor plant unit -> bus value
CAN_SIGNALS = {"gamma": ("IMU_RATES", "yaw_rate", R2D), "p": ("IMU_RATES", "roll_rate", -R2D),
               "beta": ("IMU_RATES", "sideslip", R2D), "psi": ("IMU_RATES", "roll_angle", R2D),
               "delta": ("STEER", "angle", R2D), "delta_dot": ("STEER", "rate", R2D)}
CAN_LATENCY = {"IMU_RATES": 100e-6, "STEER": 250e-6}
CAN_JITTER = 50e-6
CAN_FORMAT_SUFFIX = {"asc": ".asc", "blf": ".blf", "candump": ".log", "trc": ".trc"}


def simulate(scenario: str = "S1", dt: float = 1e-3, horizon: float | None = None):
    """(result, scenario) of the paper scenario at ``dt`` (the ISMC loop, as the paper runs it)."""
    import forklift_ftc as ff

    kw = {} if horizon is None else {"horizon": horizon}
    scn = ff.paper.paper_scenario(scenario, dt=dt, **kw)
    return ff.simulate(scn), scn


def _speed(t):
    return 7.2 + 0.5 * np.sin(0.3 * t)        # km/h, a plausible creep of the truck (not in the model)


def write_mf4(path, res) -> Path:
    from asammdf import MDF, Signal

    t = res.t
    y, u = res.y, res.u[:, 0]
    mdf = MDF(version="4.10")
    imu = [Signal(y[:, 0], t, name="yaw_rate", unit="rad/s"), Signal(y[:, 3], t, name="roll_rate", unit="rad/s"),
           Signal(y[:, 1], t, name="sideslip", unit="rad"), Signal(y[:, 2], t, name="roll_angle", unit="rad")]
    steer = [Signal(y[:, 4] * R2D, t, name="steer_angle", unit="deg"),
             Signal(y[:, 5] * R2D, t, name="steer_rate", unit="deg/s"), Signal(u, t, name="motor_cmd", unit="")]
    tv = np.arange(0.0, t[-1] + 1e-9, 0.1)
    mdf.append(imu, comment="IMU")
    mdf.append(steer, comment="steering")
    mdf.append([Signal(_speed(tv), tv, name="speed", unit="km/h")], comment="vehicle")
    mdf.save(path, overwrite=True)
    mdf.close()
    return Path(path)


def write_parquet(path, res) -> Path:
    """The MF4's channels as one Parquet table (time column ``t`` [s]), units in the field metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    y, u = res.y, res.u[:, 0]
    cols = {"t": (res.t, "s"), "yaw_rate": (y[:, 0], "rad/s"), "roll_rate": (y[:, 3], "rad/s"),
            "sideslip": (y[:, 1], "rad"), "roll_angle": (y[:, 2], "rad"), "steer_angle": (y[:, 4] * R2D, "deg"),
            "steer_rate": (y[:, 5] * R2D, "deg/s"), "motor_cmd": (u, "")}
    fields = [pa.field(k, pa.float64(), metadata={"unit": un} if un else None) for k, (_, un) in cols.items()]
    table = pa.table([pa.array(v) for v, _ in cols.values()], schema=pa.schema(fields))
    pq.write_table(table, path)
    return Path(path)


def write_jittered_csv(path, res, seed: int = 0) -> Path:
    import pandas as pd

    rng = np.random.default_rng(seed)
    dt = float(res.t[1] - res.t[0])
    K = res.t.size
    t_ms = (res.t + rng.uniform(0.0, 0.4 * dt, K)) * 1e3
    y, u = res.y, res.u[:, 0]
    df = pd.DataFrame({"time_ms": np.round(t_ms, 4), "yaw_rate [deg/s]": y[:, 0] * R2D,
                       "roll_rate [deg/s]": y[:, 3] * R2D, "sideslip [deg]": y[:, 1] * R2D,
                       "roll_angle [deg]": y[:, 2] * R2D, "steer_angle [deg]": y[:, 4] * R2D,
                       "steer_rate [rad/s]": y[:, 5], "motor_cmd": u, "speed [km/h]": _speed(res.t)})
    blank = slice(K // 3, K // 3 + max(1, int(round(0.05 / dt))))
    df.loc[df.index[blank], "sideslip [deg]"] = np.nan        # 50 ms without sideslip records
    inner = np.arange(10, K - 10, 3)
    drop = np.sort(rng.choice(inner, size=min(20, inner.size // 4), replace=False))   # single-row gaps
    keep = np.setdiff1d(np.arange(K), drop)
    df = df.iloc[keep].reset_index(drop=True)
    order = np.arange(len(df))
    for i in rng.choice(np.arange(10, len(df) - 10, 5), size=min(20, len(df) // 10), replace=False):
        order[i], order[i + 1] = order[i + 1], order[i]                                 # out of order
    df = df.iloc[order]
    df.to_csv(path, sep=";", index=False, float_format="%.12g")
    return Path(path)


def can_frames(res, seed: int = 0, dbc=DBC):
    """The CAN frames (python-can Messages, by time) of the run, encoded with the DBC."""
    import can
    import cantools

    db = cantools.database.load_file(str(dbc), strict=True)
    rng = np.random.default_rng(seed + 1)
    frames = []
    sensor_names = ("gamma", "beta", "psi", "p", "delta", "delta_dot")
    col = {s: i for i, s in enumerate(sensor_names)}
    t = res.t
    for mname in ("IMU_RATES", "STEER"):
        m = db.get_message_by_name(mname)
        lat = CAN_LATENCY[mname] + rng.uniform(0.0, CAN_JITTER, t.size)
        cols = {}
        for s, (msg, sig, k) in CAN_SIGNALS.items():
            if msg == mname:
                cols[sig] = res.y[:, col[s]] * k
        if mname == "STEER":
            cols["motor_cmd"] = res.u[:, 0]
            cols["counter"] = np.arange(t.size) % 256
        for sig in m.signals:
            if sig.name in cols and sig.minimum is not None:
                cols[sig.name] = np.clip(cols[sig.name], sig.minimum, sig.maximum)
        for i in range(t.size):
            data = m.encode({n: float(v[i]) for n, v in cols.items()}, scaling=True, strict=False)
            frames.append(can.Message(timestamp=float(t[i] + lat[i]), arbitration_id=m.frame_id, data=data,
                                      is_extended_id=False, dlc=m.length, channel=1))
    veh = db.get_message_by_name("VEHICLE")
    for tv in np.arange(0.0, t[-1] + 1e-9, 0.1):
        data = veh.encode({"speed": float(_speed(tv)), "load": 1200.0}, scaling=True, strict=False)
        frames.append(can.Message(timestamp=float(tv), arbitration_id=veh.frame_id, data=data,
                                  is_extended_id=False, dlc=veh.length, channel=1))
    frames.sort(key=lambda f: f.timestamp)
    return frames


def write_can_log(path, frames, format: str | None = None) -> Path:
    import can

    path = Path(path)
    fmt = format or {v: k for k, v in CAN_FORMAT_SUFFIX.items()}[path.suffix.lower()]
    writer = {"asc": can.ASCWriter, "blf": can.BLFWriter, "candump": can.CanutilsLogWriter,
              "trc": can.TRCWriter}[fmt](str(path))
    for f in frames:
        writer.on_message_received(f)
    writer.stop()
    return path


def make_example_logs(out, *, scenario: str = "S1", dt: float = 1e-3, seed: int = 0, formats=("mf4", "csv", "asc"),
                      horizon: float | None = None, result=None) -> dict:
    """Write the example logs into ``out``; returns ``{"files": {format: path}, "flag_times": {...},
    "dt": dt, "scenario": name}`` (the simulation's flag times, None = never)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if result is None:
        res, scn = simulate(scenario, dt, horizon)
        monitored = scn.monitored
    else:
        res, monitored = result, ("gamma", "p", "delta")
    files = {}
    name = scenario.lower()
    if "mf4" in formats:
        files["mf4"] = write_mf4(out / f"{name}.mf4", res)
    if "parquet" in formats:
        files["parquet"] = write_parquet(out / f"{name}.parquet", res)
    if "csv" in formats:
        files["csv"] = write_jittered_csv(out / f"{name}_jitter.csv", res, seed)
    can_fmts = [f for f in formats if f in CAN_FORMAT_SUFFIX]
    if can_fmts:
        frames = can_frames(res, seed)
        for f in can_fmts:
            files[f] = write_can_log(out / f"{name}{CAN_FORMAT_SUFFIX[f]}", frames, f)
    flags = {s: (None if not np.isfinite(ft) else float(ft))
             for s, ft in zip(monitored, res.flag_times)}
    return {"files": files, "flag_times": flags, "dt": float(dt), "scenario": scenario}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "logs")
    ap.add_argument("--scenario", default="S1")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--horizon", type=float, default=None)
    ap.add_argument("--formats", default="mf4,csv,asc", help="comma-separated: mf4, csv, asc, blf, candump, trc, parquet")
    a = ap.parse_args(argv)
    info = make_example_logs(a.out, scenario=a.scenario, dt=a.dt, seed=a.seed, horizon=a.horizon,
                             formats=tuple(f.strip() for f in a.formats.split(",") if f.strip()))
    print(json.dumps({**info, "files": {k: str(v) for k, v in info["files"].items()}}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
