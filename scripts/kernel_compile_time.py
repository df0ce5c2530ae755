"""First-use compile time of the generated kernels, and engine auto's break-even.

Usage::

    python scripts/kernel_compile_time.py [--noise] [--runs N]

Times, in a fresh kernel directory (nothing cached), the first simd batch of 16 runs of paper S1
(10 ms each: the time is the lane kernel's compile) and the construction of a ``RealtimeFTC`` (its
printed step's compile).  With ``--noise`` every sensor has white noise (the kernel draws it).
With ``--runs N`` it then times N runs of S1 x 20 s through the scalar and the simd engine, the
simd one with its compile (a second fresh directory): the end-to-end check of
``sim.batch.AUTO_SIMD_STEPS``.
"""

import argparse
import os
import sys
import tempfile
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--noise", action="store_true", help="white noise on every sensor")
    ap.add_argument("--runs", type=int, default=0, help="also time N runs x 20 s, scalar against simd")
    args = ap.parse_args(argv)
    os.environ["FORKLIFT_FTC_KERNEL_DIR"] = tempfile.mkdtemp(prefix="ftc_kernels_")
    import forklift_ftc as ff
    from forklift_ftc.realtime import RealtimeFTC
    from forklift_ftc.sim.batch import AUTO_SIMD_STEPS, simulate_batch

    dt = 1e-4
    scn = ff.paper.paper_scenario("S1", dt=dt)
    obs = ff.design_observer(scn.plant, scn.monitored, dt=dt)
    ctrl = ff.design_controller(scn.plant, monitored=scn.monitored)
    rng = np.random.default_rng(0)
    scns = [scn.replace(horizon=0.01, faults=(ff.faults.Gain("gamma", gain=float(g), start=0.5),))
            for g in rng.uniform(0.2, 0.9, 16)]
    if args.noise:
        scns = [s.replace(faults=s.faults + tuple(ff.faults.Noise(x, sd=1e-3, seed=7 * r + j)
                                                  for j, x in enumerate(scn.plant.sensor_names)))
                for r, s in enumerate(scns)]
    simulate_batch(scns[:1], observers=[obs], controllers=[ctrl], engine="scalar")   # the scalar kernel loaded
    t = time.perf_counter()
    simulate_batch(scns, observers=[obs] * 16, controllers=[ctrl] * 16, engine="simd")
    lanes = time.perf_counter() - t
    t = time.perf_counter()
    RealtimeFTC.from_scenario(scn, obs, ctrl)
    rt = time.perf_counter() - t
    print(f"first use, fresh kernel directory: lane kernel {lanes:.1f} s, real-time step {rt:.1f} s"
          f"{' (noise on every sensor)' if args.noise else ''}")
    if args.runs > 0:
        os.environ["FORKLIFT_FTC_KERNEL_DIR"] = tempfile.mkdtemp(prefix="ftc_kernels_")
        from forklift_ftc.runtime import batch_kernel as BK

        BK._LOADED.clear()
        runs = [scn.replace(horizon=20.0, faults=(ff.faults.Bias("delta", float(b), start=5.0),))
                for b in np.random.default_rng(1).uniform(0.01, 0.05, args.runs)]
        steps = sum(s.n_steps for s in runs)
        for eng in ("scalar", "simd"):
            t = time.perf_counter()
            simulate_batch(runs, observers=[obs] * args.runs, controllers=[ctrl] * args.runs, engine=eng)
            print(f"{args.runs} runs x 20 s ({steps:.2e} steps; auto takes simd from {AUTO_SIMD_STEPS:.0e}): "
                  f"{eng} {time.perf_counter() - t:.1f} s{' with its compile' if eng == 'simd' else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
