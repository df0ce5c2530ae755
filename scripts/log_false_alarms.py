"""False events of the default design of a log (theory §4.13) on healthy logs: S1 without its fault
(model error and theta included) simulated at 10 kHz, decimated to each rate, white noise of sd
``--noise`` on every sensor (seeds 1000 .. 1000 + logs - 1), diagnosed; counts the threshold events
of the timeline, and how many of them the sequential decision adds (the same log without it).

    python scripts/log_false_alarms.py [--noise 0.001] [--logs 60] [--rates 100,200,500,1000]

docs/field_logs.md quotes its output.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

import forklift_ftc as ff
from forklift_ftc.paper.scenarios import paper_scenario
from forklift_ftc.sim.diagnose import design_for_log, diagnose


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noise", type=float, default=0.001)
    ap.add_argument("--logs", type=int, default=60)
    ap.add_argument("--rates", default="100,200,500,1000")
    a = ap.parse_args(argv)
    scn = paper_scenario("S1", faults=())
    res = ff.simulate(scn)
    for rate in (int(r) for r in a.rates.split(",")):
        step = int(round(1.0 / (rate * scn.dt)))
        t, y0, u = res.t[::step], res.y[::step], res.u[::step]
        events = added = 0
        for s in range(a.logs):
            y = y0 + np.random.default_rng(1000 + s).normal(0.0, a.noise, y0.shape)
            obs, rep = design_for_log(scn.plant, scn.monitored, dt=1.0 / rate, observer_options=scn.observer_options,
                                      y=y, u=u, theta=scn.theta, discretisation=scn.discretisation)
            kw = dict(theta=scn.theta, t0=float(t[0]), discretisation=scn.discretisation)
            n = sum(e.cause == "threshold" for e in diagnose(obs, y, u, **kw).events)
            events += n
            if n and obs.decision_cusum is not None:
                plain = dataclasses.replace(obs, decision_cusum=None)
                added += n - sum(e.cause == "threshold" for e in diagnose(plain, y, u, **kw).events)
        print(f"{rate:5d} Hz: {events} false threshold events in {a.logs * (t[-1] - t[0]):.0f} s of {a.logs} logs "
              f"({added} added by the sequential decision); smoothing {np.round(rep['smoothing_rad_s'], 3)} rad/s, "
              f"CUSUM h {rep['cusum_h']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
