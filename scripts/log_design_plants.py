"""The default design of a log (theory §4.13) on plants it was not written on: the literature
models that are stable in open loop, driven by input steps and sines scaled so that the outputs
peak at 1 (the truth exact, ZOH at 1e-4 s), recorded at ``--rate``, white noise of sd ``--noise``
on every sensor, and a bias of 0.1 on the first monitored sensor from 6 s; each seed also as a
healthy twin (the same noise, no fault).  Prints per plant the threshold events of every log.

    python scripts/log_design_plants.py [--rate 100] [--noise 0.005] [--seeds 5]

docs/field_logs.md quotes its output.
"""

from __future__ import annotations

import argparse

import numpy as np

from forklift_ftc.errors import DesignError
from forklift_ftc.models import literature as L
from forklift_ftc.models.discrete import zoh
from forklift_ftc.sim.diagnose import design_for_log, diagnose

PLANTS = {"dc_motor": L.ctms_dc_motor, "pitch": L.ctms_pitch, "b747_lateral": L.b747_lateral,
          "quadruple_tank": L.quadruple_tank, "mass_chain_4": lambda: L.mass_chain(4)}
FINE, HORIZON, T_FAULT, BIAS = 1e-4, 12.0, 6.0, 0.1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--noise", type=float, default=0.005)
    ap.add_argument("--seeds", type=int, default=5)
    a = ap.parse_args(argv)
    for name, build in PLANTS.items():
        pl = build()
        A, B, C = (np.asarray(M, dtype=float) for M in (pl.A, pl.B, pl.C))
        n, m = B.shape
        if np.max(np.linalg.eigvals(A).real) > 1e-9:
            print(f"{name}: unstable in open loop, skipped")
            continue
        Ad, Bd = zoh(A, B, FINE)
        K = int(round(HORIZON / FINE))
        step = int(round(1.0 / (a.rate * FINE)))
        t = np.arange(K) * FINE
        u = np.column_stack([(t >= 1.0 + j) + 0.5 * np.sin(0.7 * t + j) for j in range(m)])
        x, Y = np.zeros(n), np.zeros((K, C.shape[0]))
        for k in range(K):
            Y[k] = C @ x
            x = Ad @ x + Bd @ u[k]
        s = 1.0 / np.max(np.abs(Y))
        y0, ul, tl = Y[::step] * s, u[::step] * s, t[::step]
        mon = (0,) if C.shape[0] <= 3 else (0, 1)
        out = []
        for seed in range(a.seeds):
            noise = np.random.default_rng(seed).normal(0.0, a.noise, y0.shape)
            for faulty in (True, False):
                y = y0 + noise
                if faulty:
                    y[tl >= T_FAULT, mon[0]] += BIAS
                try:
                    obs, rep = design_for_log(pl, mon, dt=1.0 / a.rate, y=y, u=ul)
                except DesignError as exc:
                    out = [f"design refused: {exc}"]
                    break
                ev = [f"{e.sensor} {e.onset_s:.2f}" for e in diagnose(obs, y, ul).events if e.cause == "threshold"]
                out.append(("fault: " if faulty else "healthy: ") + (", ".join(ev) or "-"))
            else:
                continue
            break
        print(f"{name}: " + " | ".join(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
