"""How closely the engines agree: the numba scalar kernel (the reference), the lane kernels printed
for a single run (one lane) and for a batch, and the C print of the step (``engine="c"``).

The real-time stepper (``RealtimeFTC``) is checked on S1-S8 too, sample by sample over each
run's measurements.  Every target computes the step in the definition's order with IEEE rounding and the step's own
sine and tanh (theory §6.1), so the expected answer is 0: the same bits.  Cases: the paper's
S1-S8 (each alone, and all eight in one lane batch, which mixes their fault kinds, sensors and
windows per lane); a noisy campaign chunk (48 runs of S1 with white noise on every sensor and a
fault of a random kind on a random sensor at a random time); the quadruple tank (two inputs,
theta through H).  For every signal of a run the largest difference is divided by that signal's
peak over the run (and, as the tests measure it, by max(1, peak)); flags and flag times must be
equal.  Beside each case, the conditioning: how far the scalar kernel's own run moves when one
input moves by one ulp (theta's amplitude), the size of difference that any rounding apart
would make.

    python scripts/engines_agree.py [--dt 1e-3] [--runs 48]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

import numpy as np

import forklift_ftc as ff
from forklift_ftc.faults import Bias, Drift, Dropout, Gain, Noise, Saturation, Stuck
from forklift_ftc.models.literature import quadruple_tank
from forklift_ftc.paper import paper_scenario
from forklift_ftc.sim.batch import simulate_batch

SIGNALS = ("x", "y", "f", "f_hat", "rho", "u", "r", "xs", "sigma", "nu", "J", "f_obs")


def worst(a, b) -> tuple:
    """(largest difference as a fraction of the signal's peak, its signal, whether flags and flag
    times are equal, largest difference relative to max(1, peak) as the tests measure it) of run
    ``a`` against the reference run ``b``."""
    out, where, unit = 0.0, "", 0.0
    for f in SIGNALS:
        x, y = np.asarray(getattr(a, f), float), np.asarray(getattr(b, f), float)
        both = np.isnan(x) & np.isnan(y)
        if np.any(np.isnan(x) != np.isnan(y)):
            return math.inf, f + " (NaN)", False
        peak = np.max(np.abs(np.where(both, 0.0, y)), initial=0.0)
        d = np.max(np.abs(np.where(both, 0.0, x - y)), initial=0.0)
        r = d / peak if peak > 0 else d
        unit = max(unit, d / max(1.0, peak))
        if r > out:
            out, where = r, f
    same = np.array_equal(a.flags, b.flags) and np.array_equal(a.flag_times, b.flag_times, equal_nan=True)
    return out, where, same, unit


def report(name, pairs):
    rows = [worst(a, b) for a, b in pairs]
    r = max(rows, key=lambda t: t[0])
    ok = all(t[2] for t in rows)
    unit = max(t[3] for t in rows)
    print(f"  {name:<34s} worst {r[0]:.2e} of the peak ({r[1]}), {unit:.1e} of max(1, peak); flags and flag "
          f"times {'equal' if ok else 'DIFFER'} in {sum(t[2] for t in rows)}/{len(rows)} runs")
    return r[0], ok


def one_ulp(s):
    """``s`` with one input moved by one ulp: theta's amplitude, else the first noise's sd."""
    if s.theta is not None:
        th = s.theta
        return s.replace(theta=dataclasses.replace(th, amplitude=float(np.nextafter(th.amplitude, math.inf))))
    return s.replace(faults=tuple(dataclasses.replace(f, sd=float(np.nextafter(f.sd, math.inf)))
                                  if isinstance(f, Noise) else f for f in s.faults))


def conditioning(name, scns, refs, **designs):
    r = max(worst(ff.simulate(one_ulp(s), **designs), b)[0] for s, b in zip(scns, refs))
    print(f"  {name:<34s} {r:.2e} of the peak")
    return r


def realtime(scns):
    """RealtimeFTC (the step printed for the design, one sample at a time) over each run's
    measurements against the scalar kernel's u, f_hat and flags at every step."""
    worst_r, same = 0.0, True
    for s in scns:
        r = ff.simulate(s, log_every=1)
        rt = ff.RealtimeFTC.from_scenario(s, r.observer, r.controller)
        Y = np.ascontiguousarray(r.y)
        U, F, FL = np.empty_like(r.u), np.empty_like(r.f_hat), np.empty_like(r.flags)
        for k in range(r.t.size):
            U[k] = rt.step(Y[k], k * s.dt)
            F[k], FL[k] = rt.f_hat, rt.flags
        for a, b in ((U, r.u), (F, r.f_hat)):
            peak = np.max(np.abs(b))
            worst_r = max(worst_r, np.max(np.abs(a - b)) / (peak if peak > 0 else 1.0))
        same = same and np.array_equal(FL, r.flags) and np.array_equal(rt.flag_times, r.flag_times, equal_nan=True)
    print(f"  {'RealtimeFTC, sample by sample':<34s} worst {worst_r:.2e} of the peak (u, f_hat); flags and flag "
          f"times {'equal' if same else 'DIFFER'} in {len(scns)} runs")
    return worst_r, same


def noisy_chunk(runs: int, dt: float):
    rng = np.random.default_rng(11)
    base = paper_scenario("S1", dt=dt).replace(horizon=3.0)
    sensors = base.plant.sensor_names
    kinds = (lambda s, t: Bias(s, float(rng.uniform(-0.1, 0.1)), start=t),
             lambda s, t: Gain(s, gain=float(rng.uniform(0.2, 0.9)), start=t),
             lambda s, t: Stuck(s, value=float(rng.uniform(-0.05, 0.05)), start=t),
             lambda s, t: Drift(s, rate=float(rng.uniform(-0.05, 0.05)), start=t),
             lambda s, t: Dropout(s, start=t, end=t + 0.2),
             lambda s, t: Saturation(s, limit=float(rng.uniform(0.005, 0.05)), start=t))
    out = []
    for r in range(runs):
        s = sensors[int(rng.integers(len(sensors)))]
        fault = kinds[int(rng.integers(len(kinds)))](s, float(rng.uniform(0.5, 2.0)))
        noise = tuple(Noise(x, sd=1e-3, seed=100 * r + j) for j, x in enumerate(sensors))
        out.append(base.replace(faults=(fault,) + noise))
    return out


def tank():
    """The quadruple tank with the levels as sensors, theta through H, a bias on h3 and the default
    designs of the scenario."""
    pl = quadruple_tank(kc=1.0).replace(sensor_names=("h1", "h2", "h3", "h4"), H=[[0.1], [0.0], [0.05], [0.0]])
    scn = ff.Scenario(plant=pl, monitored=["h3"], controller="ismc", theta=ff.Theta(amplitude=0.2, omega=0.05),
                      horizon=60.0, dt=1e-2, T_r=30.0, faults=(Bias("h3", 0.5, start=20.0),),
                      reference=(ff.Step(5.0, 60.0, 1.0, 0), ff.Step(5.0, 60.0, 0.5, 1)))
    return (scn,) + ff.sim.designs_for_scenario(scn)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--runs", type=int, default=48)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    worst_all, all_ok = 0.0, True

    def add(res):
        nonlocal worst_all, all_ok
        worst_all, all_ok = max(worst_all, res[0]), all_ok and res[1]

    names = [f"S{i}" for i in range(1, 9)]
    scns = [paper_scenario(nm, dt=args.dt) for nm in names]
    ref = [ff.simulate(s) for s in scns]
    print(f"paper S1-S8 at dt = {args.dt:g}, against the numba scalar kernel:")
    add(report("lanes, one run each (1 lane)", zip([ff.simulate(s, engine="simd") for s in scns], ref)))
    add(report("lanes, the eight in one batch", zip(simulate_batch(scns, engine="simd", log_every=1), ref)))
    add(report("C (double), engine='c'", zip([ff.simulate(s, engine="c") for s in scns], ref)))
    add(realtime(scns))
    conditioning("1 ulp of theta's amplitude", scns, ref)

    chunk = noisy_chunk(args.runs, args.dt)
    ref = [ff.simulate(s) for s in chunk]
    print(f"noisy campaign chunk: {len(chunk)} runs of S1, noise on every sensor, a random fault each:")
    add(report("lanes, one batch", zip(simulate_batch(chunk, engine="simd", log_every=1), ref)))
    add(report("scalar batch", zip(simulate_batch(chunk, engine="scalar", log_every=1), ref)))
    add(report("C (double), one batch", zip(simulate_batch(chunk, engine="c", log_every=1), ref)))
    conditioning("1 ulp of theta's amplitude", chunk[:8], ref[:8])

    scn, obs, ctrl = tank()
    ref = ff.simulate(scn, observer=obs, controller=ctrl)
    print("quadruple tank (two inputs, theta through H):")
    add(report("lanes (1 lane)", [(ff.simulate(scn, observer=obs, controller=ctrl, engine="simd"), ref)]))
    add(report("C (double)", [(ff.simulate(scn, observer=obs, controller=ctrl, engine="c"), ref)]))
    conditioning("1 ulp of theta's amplitude", [scn], [ref], observer=obs, controller=ctrl)
    print(f"worst of all: {worst_all:.2e} of a signal's peak; flags and flag times "
          f"{'equal everywhere' if all_ok else 'DIFFER somewhere'} ({time.perf_counter() - t0:.0f} s)")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
