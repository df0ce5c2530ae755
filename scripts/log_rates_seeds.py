"""The noisy half of scripts/log_rates_table.py over several noise draws: S1-S5, S8 simulated at
10 kHz, decimated to 1 kHz, 500, 200 and 100 Hz, white noise of sd 0.001 on every sensor with the
seeds ``100 s + rate`` (s = 0 .. seeds-1), diagnosed with the default design of a log (theory
§4.13), against the 10 kHz run's own flags (the same pass rule as the table).

    python scripts/log_rates_seeds.py [--seeds 5] [--noise 0.001]

Prints each failing case, then the count with its 95 % Wilson interval and, per scenario and rate,
the worst margin (lateness less the tolerance; > 0 fails).  docs/field_logs.md quotes its output.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

import forklift_ftc as ff
from forklift_ftc.paper.scenarios import paper_scenario
from forklift_ftc.sim.diagnose import design_for_log, diagnose

SCENARIOS = ("S1", "S2", "S3", "S4", "S5", "S8")
RATES = (1000, 500, 200, 100)


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95 % Wilson score interval of a proportion k / n."""
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--noise", type=float, default=0.001)
    a = ap.parse_args(argv)
    passed = total = 0
    worst = {}
    for name in SCENARIOS:
        scn = paper_scenario(name)
        res = ff.simulate(scn)
        ref = dict(zip(res.monitored_names, res.flag_times))
        for rate in RATES:
            step = int(round(1.0 / (rate * scn.dt)))
            t, y0, u = res.t[::step], res.y[::step], res.u[::step]
            for s in range(a.seeds):
                y = y0 + np.random.default_rng(100 * s + rate).normal(0.0, a.noise, y0.shape)
                obs, _ = design_for_log(scn.plant, scn.monitored, dt=1.0 / rate, observer_options=scn.observer_options,
                                        y=y, u=u, theta=scn.theta, discretisation=scn.discretisation)
                d = diagnose(obs, y, u, theta=scn.theta, t0=float(t[0]), discretisation=scn.discretisation)
                tol = 0.25 if name == "S4" else 2 * obs.T_d + 1.0 / rate
                got = dict(zip(d.sensors, d.flag_times))
                ok = True
                for sen, g in got.items():
                    if np.isnan(ref[sen]) != np.isnan(g):
                        ok = False
                    elif not np.isnan(ref[sen]):
                        worst[(name, rate)] = max(worst.get((name, rate), -math.inf), abs(g - ref[sen]) - tol)
                        ok &= abs(g - ref[sen]) <= tol + 1e-9
                passed += ok
                total += 1
                if not ok:
                    print(f"FAIL {name} {rate:5d} Hz seed {s}: flags "
                          f"{ {k: (None if np.isnan(v) else round(float(v), 3)) for k, v in got.items()} }", flush=True)
    lo, hi = wilson(passed, total)
    print(f"{passed}/{total} cases pass (95 % Wilson interval {100 * lo:.1f} to {100 * hi:.1f} %)")
    print("worst margin [s]: " + ", ".join(f"{k[0]} {k[1]} Hz {v:+.3f}" for k, v in worst.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
