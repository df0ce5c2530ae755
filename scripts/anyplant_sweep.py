"""The design defaults with no tuning argument (theory §4.7, §5.7-§5.9) on plants the project was
not tuned on: the literature plants, and a seeded random-plant sweep.

    python scripts/anyplant_sweep.py                      # literature table (about 20 s)
    python scripts/anyplant_sweep.py --random 200 --seed 0   # random sweep (about 20 min on 2 cores)
    python scripts/anyplant_sweep.py --random 200 --plants random-0-75,random-0-104:y3 --verbose   # a few cases
    python scripts/anyplant_sweep.py --random 40 --seed 12 --fault gain   # a gain fault (x 0.5) instead of the bias
    python scripts/anyplant_sweep.py --random 40 --seed 12 --fault drift  # a ramp through the bias at T_r

Literature: for each plant of ``forklift_ftc.models.literature`` and each of its sensors: the existence
check; where it passes, ``design_observer(plant, [s], dt=dt)`` and ``design_controller(plant,
monitored=[s], T_r=T_r, dt=dt)``; a run with a bias on that sensor from ``t_f`` and a reference step
on every input; the steady-state reconstruction error (last 20 % of the run after the fault), the
flag time, T_rec (against the fault-free run without FTC), and which faulty-loop method the
controller took.  A pair passes when the error is <= 2 %, the flag falls in (t_f, T_r) and the loop
recovers after T_r.  The table in ``docs/any_plant.md`` is this script's output.

Random (``--random N``): every sensor of the N plants of
``forklift_ftc.models.random_plants.random_plants(seed, N)`` through
``forklift_ftc.anyplant.check_case`` (its module text says what is drawn and what a pass is); the
pass rate over the feasible cases and every failure with its reason.
"""

from __future__ import annotations

import math
import sys
import time

import warnings

import numpy as np

import forklift_ftc as ff
from forklift_ftc.faults import Bias
from forklift_ftc.models import literature as lit

#: plant -> (dt [s], reference per input, bias, fault start t_f [s], T_r [s], horizon [s])
CASES = {
    "dc-motor": (1e-3, 1.0, 0.05, 2.0, 4.0, 8.0),
    "pitch": (1e-3, 0.1, 0.05, 5.0, 10.0, 25.0),
    "b747": (1e-2, 0.05, 0.05, 10.0, 30.0, 80.0),
    "b747-heading": (1e-2, 0.05, 0.05, 10.0, 30.0, 80.0),
    "quadruple-tank": (0.1, 1.0, 0.2, 100.0, 300.0, 800.0),
    "pendulum": (1e-3, 0.0, 0.05, 1.0, 2.0, 6.0),
    "helicopter": (1e-2, 0.5, 0.05, 10.0, 30.0, 80.0),
    "mass-chain": (1e-2, 0.5, 0.05, 10.0, 30.0, 80.0),
}


def run_pair(plant, s, dt, ref, bias, t_f, T_r, horizon) -> dict:
    """One plant and monitored sensor: the verdict and the figures (see the module text)."""
    out = {"plant": plant.name, "n": plant.n_states, "sensor": s}
    if not ff.check_existence(plant, [s]).passed:
        return {**out, "verdict": "existence fails"}
    try:
        obs = ff.design_observer(plant, [s], dt=dt)
        ctrl = ff.design_controller(plant, monitored=[s], T_r=T_r, dt=dt)
    except ff.DesignError as exc:
        return {**out, "verdict": "design refused", "why": exc.condition}
    steps = tuple(ff.Step(0.0, math.inf, ref, channel=j) for j in range(plant.n_inputs)) if ref else ()
    scn = ff.Scenario(plant=plant, faults=(Bias(s, bias, start=t_f),), monitored=(s,), dt=dt, horizon=horizon,
                      theta=None, T_r=T_r, reference=steps)
    res = ff.simulate(scn, observer=obs, controller=ctrl)
    base = ff.simulate(scn.fault_free(), observer=obs, controller=ctrl.with_variant("noftc"))
    synth = ctrl.report.quantities.get("faulty_loop_synthesis", {}).get("method", "pole placement")
    out["loop"] = synth.split(" (")[0]
    out["source"] = ctrl.state_source
    if res.status != "ok":
        return {**out, "verdict": f"run {res.status}"}
    late = res.t >= horizon - 0.2 * (horizon - t_f)
    err = float(np.abs(res.f_hat[late, 0] - bias).max() / bias)
    ev = ff.evaluate(res, base)
    flag = res.flag_times[0]
    good = (err <= 0.02 and ev.t_recover_s is not None and ev.t_recover_s < horizon - T_r
            and np.isfinite(flag) and t_f < flag < T_r)
    return {**out, "err": err, "flag": float(flag), "delay": float(flag - t_f), "T_rec": ev.t_recover_s,
            "verdict": "pass" if good else "FAIL"}


def literature() -> int:
    t0 = time.perf_counter()
    rows = []
    for key, builder in lit.LITERATURE_PLANTS.items():
        plant = builder()
        for s in plant.sensor_names:
            rows.append(run_pair(plant, s, *CASES[key]))
    print("| plant | n | sensor | verdict | bias error | flag delay [s] | T_rec [s] | faulty loops | x_c |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "err" in r:
            print(f"| {r['plant']} | {r['n']} | {r['sensor']} | {r['verdict']} | {100 * r['err']:.2g} % | "
                  f"{r['delay']:.3f} | {r['T_rec']:.2f} | {r['loop']} | {r['source']} |")
        else:
            print(f"| {r['plant']} | {r['n']} | {r['sensor']} | {r['verdict']} | {r.get('why', '')} | | | "
                  f"{r.get('loop', '')} | {r.get('source', '')} |")
    tried = [r for r in rows if r["verdict"] != "existence fails"]
    passed = [r for r in tried if r["verdict"] == "pass"]
    print(f"\n{len(passed)}/{len(tried)} plant-sensor pairs pass where the existence check passes "
          f"({len(rows) - len(tried)} pairs fail the existence check); {time.perf_counter() - t0:.0f} s")
    return 0


def random_sweep(count: int, seed: int, verbose: bool, cases=None, fault: str = "bias", gain: float = 0.5) -> int:
    warnings.filterwarnings("ignore", message='Input "a" has an eigenvalue pair')     # scipy's Schur solvers
    from forklift_ftc.anyplant import sweep

    t0 = time.perf_counter()

    def show(v):
        if verbose:
            f = v.figures
            print(f"  {v.plant} n={v.n} m={v.m} p={v.p} {v.sensor} dt={v.dt:.2e}: {v.verdict}"
                  + (f" (err {f['err']:.2g}, {f['loop']}, x_c {f['source']}"
                     + (" fallback" if f.get("source_why") else "") + ")" if "err" in f else "")
                  + (f": {v.why}" if v.why else ""), flush=True)

    rows = sweep(seed, count, progress=show, cases=cases, fault=fault, gain=gain)
    feasible = [v for v in rows if v.feasible]
    inapplicable = [v for v in rows if v.verdict == "inapplicable"]
    passed = [v for v in feasible if v.passed]
    structural = [v for v in feasible if v.verdict == "refused (structural)"]
    fails = [v for v in feasible if not v.passed]
    plants = {v.plant for v in rows}
    what = f"gain fault x{gain:g}" if fault == "gain" else f"{fault} fault"
    print(f"random sweep, seed {seed}, {what}: {len(plants)} plants, {len(rows)} plant-sensor cases, "
          f"{len(feasible)} feasible (existence check passes), {len(rows) - len(feasible) - len(inapplicable)} infeasible"
          + (f", {len(inapplicable)} inapplicable (the gain fault's signal near zero)" if inapplicable else ""))
    print(f"pass: {len(passed)}/{len(feasible)} = {100 * len(passed) / max(1, len(feasible)):.1f} % of the feasible "
          f"cases ({len(structural)} of them structural refusals); {time.perf_counter() - t0:.0f} s")
    if fails:
        print("\n| plant | n | m | p | sensor | dt [s] | reason |\n|---|---|---|---|---|---|---|")
        for v in fails:
            why = v.why.replace("|", "/")
            print(f"| {v.plant} | {v.n} | {v.m} | {v.p} | {v.sensor} | {v.dt:.2e} | {why[:400]} |")
    return 0


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--random", type=int, default=0, metavar="N", help="run the random sweep over N plants")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--verbose", action="store_true", help="one line per case as it is made")
    ap.add_argument("--fault", choices=("bias", "gain", "drift"), default="bias",
                    help="with --random: the fault injected on the monitored sensor (a gain fault scales the reading by --gain)")
    ap.add_argument("--gain", type=float, default=0.5, help="with --fault gain: the reading's factor (default 0.5)")
    ap.add_argument("--plants", default=None, metavar="LIST",
                    help="with --random: only these cases, comma-separated plant names (every sensor) or "
                         "plant:sensor, e.g. random-0-75,random-0-104:y3")
    a = ap.parse_args(argv)
    if a.gain != 0.5 and a.fault != "gain":
        ap.error("--gain is the gain fault's factor: give --fault gain too")
    if a.plants is not None and not a.random:
        ap.error("--plants selects cases of the random sweep: give --random N too")
    if a.random:
        cases = None if a.plants is None else [c.strip() for c in a.plants.split(",") if c.strip()]
        return random_sweep(a.random, a.seed, a.verbose, cases, a.fault, a.gain)
    return literature()


if __name__ == "__main__":
    sys.exit(main())
