"""Thresholds calibrated on healthy logs (theory §4.14), checked on the example truck's logs.

    python scripts/log_calibration_check.py [--out DIR] [--logs 8] [--noise 0.001] [--segment 10]
                                            [--alpha 0.05] [--mode pac] [--delta 0.1] [--seed 0]

1. ``--logs`` healthy MF4 logs of the example truck (the paper's forklift at 1 kHz, as
   ``scripts/make_example_logs.py`` writes them): no fault, the ISMC loop as in the paper's runs
   (T_r = 8 s), a random
   sequence of steering steps (every 4 to 10 s, values in +-0.12, from 2 s to 4 s before the end),
   120 to 150 s each, white noise of sd ``--noise`` on every sensor with seeds of their own;
2. ``forklift-ftc calibrate --logs <the first half> --signals examples/logs/mf4.toml --segment S
   --alpha A --mode M --delta D --out DIR/cal.json`` (the command line itself);
3. ``diagnose_log`` of the other healthy half and of the fault logs (the paper's S1-S6, S8 at
   1 kHz with the ISMC, 20 s, the same noise on every sensor, other seeds) without and with the
   calibration: the threshold events per sensor, the first one's delay after the fault's onset.

Prints the table of docs/field_logs.md ("Calibrated thresholds from healthy logs").
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "examples" / "logs" / "mf4.toml"
SCENARIOS = ("S1", "S2", "S3", "S4", "S5", "S6", "S8")
SENSORS = ("gamma", "beta", "psi", "p", "delta", "delta_dot")


def _make_logs_module():
    spec = importlib.util.spec_from_file_location("make_example_logs", ROOT / "scripts" / "make_example_logs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _noise(sd: float, seed: int):
    from forklift_ftc.faults import Noise

    return tuple(Noise(s, sd=sd, seed=seed + j) for j, s in enumerate(SENSORS))


def healthy_scenario(i: int, *, noise: float, seed: int):
    """Healthy log i: the paper's truck and ISMC loop, no fault, random steering steps, 120-150 s."""
    import forklift_ftc as ff
    from forklift_ftc.sim.scenario import Step

    rng = np.random.default_rng(seed + 7919 * (i + 1))
    horizon = float(np.round(rng.uniform(120.0, 150.0), 1))
    ends = 2.0 + np.cumsum(rng.uniform(4.0, 10.0, 64))
    ends = ends[ends < horizon - 4.0]
    starts = np.r_[2.0, ends[:-1]]
    ref = tuple(Step(float(a), float(b), float(rng.uniform(-0.12, 0.12))) for a, b in zip(starts, ends))
    return ff.paper.paper_scenario("S1", dt=1e-3, horizon=horizon, reference=ref,
                                   faults=_noise(noise, 1000 * (seed + i + 1))).replace(name=f"healthy{i}")


def fault_scenario(name: str, *, noise: float, seed: int):
    """The paper's scenario at 1 kHz (ISMC, 20 s) with the healthy logs' noise on every sensor."""
    import forklift_ftc as ff

    base = ff.paper.paper_scenario(name, dt=1e-3)
    return base.replace(faults=base.faults + _noise(noise, 1000 * (seed + 100 + SCENARIOS.index(name))))


def fault_onsets(faults) -> dict:
    """sensor -> the first time one of ``faults`` acts on it."""
    out = {}
    for f in faults:
        for t0, _ in f.windows():
            out[f.sensor] = min(out.get(f.sensor, np.inf), t0)
    return out


def events_of(d) -> dict:
    """sensor -> [(onset, cause)] of a LogDiagnosis' events."""
    out = {}
    for e in d.events:
        out.setdefault(e["sensor"], []).append((e["onset_s"], e["cause"]))
    return out


def _fmt(evs) -> str:
    if not evs:
        return "-"
    s = ", ".join(f"{t:.3f}" + ("d" if c == "dropout" else "") for t, c in evs[:3])
    return s + (f" (+{len(evs) - 3})" if len(evs) > 3 else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "log_calibration")
    ap.add_argument("--logs", type=int, default=8, help="healthy logs (half calibrate, half test)")
    ap.add_argument("--noise", type=float, default=0.001)
    ap.add_argument("--segment", type=float, default=10.0)
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--mode", default="pac")
    ap.add_argument("--delta", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    import forklift_ftc as ff
    from forklift_ftc.cli import main as cli
    from forklift_ftc.io.field import diagnose_log

    mk = _make_logs_module()
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    healthy = []
    for i in range(a.logs):
        scn = healthy_scenario(i, noise=a.noise, seed=a.seed)
        path = a.out / f"healthy{i}.mf4"
        res = ff.simulate(scn)
        if np.isfinite(res.flag_times).any():
            print(f"note: the simulation's own observer flags {path.stem} at {res.flag_times}")
        mk.write_mf4(path, res)
        healthy.append((path, ()))
    faulty = []
    for name in SCENARIOS:
        scn = fault_scenario(name, noise=a.noise, seed=a.seed)
        path = a.out / f"{name.lower()}.mf4"
        mk.write_mf4(path, ff.simulate(scn))
        faulty.append((path, ff.paper.paper_scenario(name).faults))
    t_sim = time.perf_counter() - t0
    half = a.logs // 2
    cal_path = a.out / "cal.json"
    argv_cal = ["calibrate", "--logs", *[str(p) for p, _ in healthy[:half]], "--signals", str(MAP),
                "--segment", str(a.segment), "--alpha", str(a.alpha), "--mode", a.mode, "--delta", str(a.delta),
                "--out", str(cal_path)]
    print("forklift-ftc " + " ".join(Path(x).name if x.endswith(".mf4") else x for x in argv_cal[:]))
    t1 = time.perf_counter()
    code = cli(argv_cal)
    t_cal = time.perf_counter() - t1
    if code != 0:
        return code
    cal = json.loads(cal_path.read_text())
    print(f"q = {cal['scale']:.4g}, rank {cal['k']} of {cal['n']}; score quantiles 50/90/100 %: "
          f"{np.quantile(cal['scores'], 0.5):.3g} / {np.quantile(cal['scores'], 0.9):.3g} / {max(cal['scores']):.3g}")
    rows, false_flags, missed, tested_segments = [], 0, 0, 0
    t2 = time.perf_counter()
    J0 = None
    for path, faults in healthy[half:] + faulty:
        d0 = diagnose_log(path, MAP)
        d1 = diagnose_log(path, MAP, calibration=cal_path)
        onset = fault_onsets(faults)
        J0 = d0.J
        e0, e1 = events_of(d0), events_of(d1)
        row = {"log": path.stem, "fault": ", ".join(f"{s} {t:g}" for s, t in onset.items()) or "none"}
        for key, ev in (("uncal", e0), ("cal", e1)):
            row[key] = {s: _fmt(ev.get(s)) for s in d0.diagnosis.sensors}
        delays = []
        for s, t in onset.items():
            got = []
            for ev in (e0, e1):
                first = [x for x, _ in ev.get(s, []) if x >= t - 1e-9]
                got.append("missed" if not first else f"{first[0] - t:.3f}")
            delays.append(f"{s} {got[0]} / {got[1]}")
            if got[1] == "missed":
                missed += 1
        row["delays"] = "; ".join(delays)
        wrong = sum(1 for s, ev in e1.items() for x, c in ev
                    if c == "threshold" and (s not in onset or x < onset[s] - 1e-9))
        false_flags += wrong
        if not onset:
            tested_segments += int(d1.t.size * d1.dt // a.segment)
        row["false_cal"] = wrong
        row["warnings"] = ", ".join(w.split(" spans")[0] for w in d1.calibration["warnings"]) or "-"
        rows.append(row)
    t_diag = time.perf_counter() - t2
    sens = ("gamma", "p", "delta")
    print(f"\n| log | fault (sensor, onset s) | threshold events, J = {J0:g} (gamma / p / delta) | "
          f"calibrated, q J = {cal['scale'] * J0:.3g} | delay of the first event, J / q J [s] | "
          "false events (calibrated) | outside the calibrated ranges |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['log']} | {r['fault']} | {' / '.join(r['uncal'][s] for s in sens)} | "
              f"{' / '.join(r['cal'][s] for s in sens)} | {r['delays'] or '-'} | {r['false_cal']} | {r['warnings']} |")
    print(f"\n{false_flags} false threshold event(s) with the calibration (healthy test logs: {tested_segments} "
          f"segments of {a.segment:g} s); {missed} fault(s) not found with it")
    print(f"time: simulate {t_sim:.0f} s, calibrate {t_cal:.0f} s, diagnose {t_diag:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
