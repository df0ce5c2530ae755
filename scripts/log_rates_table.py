"""The paper's scenarios recorded at a bus's rate: S1-S6, S8 simulated at 10 kHz, decimated to
1 kHz, 500, 200 and 100 Hz (with and without white noise of sd 0.001 on every sensor) and diagnosed
with the default design of a log (theory §4.13; no option), against the 10 kHz run's own flags.

    python scripts/log_rates_table.py [--noise 0.001] [--seed 1]

A case passes when exactly the sensors the 10 kHz run flags are flagged, each within 2 T_d + one
log sample of the 10 kHz flag (S4, a slow drift: within 0.25 s).  Prints one line per case and
the count; the table of docs/field_logs.md is its output.
"""

from __future__ import annotations

import argparse

import numpy as np

import forklift_ftc as ff
from forklift_ftc.paper.scenarios import paper_scenario
from forklift_ftc.sim.diagnose import design_for_log, diagnose

SCENARIOS = ("S1", "S2", "S3", "S4", "S5", "S6", "S8")
RATES = (1000, 500, 200, 100)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noise", type=float, default=0.001, help="sd of the white noise added in the second pass")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    passed = total = 0
    for name in SCENARIOS:
        scn = paper_scenario(name)                       # dt = 1e-4, the ISMC loop
        res = ff.simulate(scn)
        plant = scn.plant
        ref = {s: (None if not np.isfinite(f) else float(f)) for s, f in zip(res.monitored_names, res.flag_times)}
        for noise in (0.0, a.noise):
            for rate in RATES:
                step = int(round(1.0 / (rate * scn.dt)))
                t, y, u = res.t[::step], res.y[::step].copy(), res.u[::step]
                if noise:
                    y += np.random.default_rng(a.seed + rate).normal(0.0, noise, y.shape)
                obs, rep = design_for_log(plant, scn.monitored, dt=1.0 / rate, observer_options=scn.observer_options,
                                          y=y, u=u, theta=scn.theta, discretisation=scn.discretisation)
                d = diagnose(obs, y, u, theta=scn.theta, t0=float(t[0]), discretisation=scn.discretisation)
                got = {s: (None if not np.isfinite(f) else float(f)) for s, f in zip(d.sensors, d.flag_times)}
                tol = 0.25 if name == "S4" else 2 * obs.T_d + 1.0 / rate
                ok = all((got[s] is None) == (ref[s] is None) and (ref[s] is None or abs(got[s] - ref[s]) <= tol + 1e-9)
                         for s in got)
                passed += ok
                total += 1
                fmt = {s: ("-" if v is None else f"{v:.3f}") for s, v in got.items()}
                sm = ", ".join(f"{w:.3g}" for w in rep["smoothing_rad_s"])
                print(f"{name} noise {noise:g} {rate:5d} Hz {'ok  ' if ok else 'FAIL'} flags {fmt} "
                      f"(10 kHz: {ref}); smoothing [{sm}] rad/s", flush=True)
    print(f"{passed}/{total} cases pass")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
