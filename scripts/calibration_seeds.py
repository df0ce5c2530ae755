"""Does the calibrated threshold's guarantee hold where its assumption does? (theory §4.14)

    python scripts/calibration_seeds.py SPEC.toml [--seeds 20] [--first-seed 1] [--shift dA_radius=0.2]
                                        [--threads N] [--json OUT.json]

1. The test set: the campaign's own fault-free draws (its master seed), simulated with the
   threshold shape the calibration scales; their scores (``campaign.calibrate.healthy_scores``).
2. ``--seeds`` calibrations, each from ``[calibration] runs`` healthy draws of its own seed
   (``[calibration] seed = first-seed + j``): the scale q_j, and the test false-alarm rate at q_j =
   the share of test scores above q_j (exactly the kernel's decision at that scale: a run's
   trajectory does not depend on the scale before its first alarm), with its Wilson interval.
3. The statement checked: with ``mode = "pac"`` at most a share ``delta`` of the calibrations may
   have a false-alarm probability above alpha (binomial count), no test rate's Wilson interval may
   lie above alpha, and the mean over seeds must match the Beta law's mean.
4. ``--shift KEY=VALUE`` (an ``[uncertainty]`` key, e.g. dA_radius=0.2): the same for a test set
   drawn outside the calibration's range (larger model error than calibrated), with the range
   check's lines: the guarantee is not claimed there, and the report says so.

The figures of docs/campaigns.md ("Calibrated thresholds") come from this script.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np


def main(argv=None) -> int:
    from scipy.stats import binom

    from forklift_ftc.campaign import load_campaign_spec, wilson_interval
    from forklift_ftc.campaign.calibrate import calibration_seed, healthy_scores
    from forklift_ftc.campaign.draws import is_fault_free
    from forklift_ftc.design.calibration import calibrate_threshold, conformal_rank, far_law

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--shift", action="append", default=[], help="[uncertainty] KEY=VALUE of a shifted test set")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    spec = load_campaign_spec(a.spec)
    c = spec.calibration
    t0 = time.perf_counter()
    ids = [i for i in range(spec.runs) if is_fault_free(spec.fault_free_share, i)]
    test = healthy_scores(spec, ids, draw_spec=spec, threads=a.threads)
    ts = test["scores"].max(axis=1)
    print(f"test set: {ts.size} fault-free draws of {spec.name} (seed {spec.seed}), {time.perf_counter() - t0:.0f} s")
    shifted = None
    if a.shift:
        unc = spec.uncertainty
        for kv in a.shift:
            k, v = kv.split("=")
            unc = dataclasses.replace(unc, **{k: type(getattr(unc, k))(float(v))})
        sspec = spec.replace(uncertainty=unc)
        sh = healthy_scores(spec, ids, draw_spec=sspec, threads=a.threads)
        shifted = {"scores": sh["scores"].max(axis=1), "columns": sh["columns"], "shift": a.shift}
    rows = []
    for j in range(a.seeds):
        s = a.first_seed + j
        cs = spec.replace(calibration=dataclasses.replace(c, seed=s))
        t1 = time.perf_counter()
        out = healthy_scores(cs, threads=a.threads)
        cal = calibrate_threshold(out["scores"], alpha=c.alpha, mode=c.mode, delta=c.delta, sensors=spec.monitored,
                                  unit_s=spec.horizon, ranges=out["columns"])
        k = int((ts > cal.scale).sum())
        lo, hi = wilson_interval(k, ts.size)
        row = {"seed": s, "scale": cal.scale, "test_fa": k, "test_n": int(ts.size), "far": k / ts.size, "lo": lo,
               "hi": hi, "s": time.perf_counter() - t1}
        if shifted is not None:
            ks = int((shifted["scores"] > cal.scale).sum())
            row["shifted_far"] = ks / shifted["scores"].size
            row["shifted_warnings"] = cal.check_range(**shifted["columns"])
            row["test_warnings"] = cal.check_range(**test["columns"])
        rows.append(row)
        print(f"seed {s:3d}: q = {cal.scale:.4f}, test FAR {k}/{ts.size} = {k / ts.size:.4f} [{lo:.4f}, {hi:.4f}]"
              + (f", shifted FAR {row['shifted_far']:.4f}" if shifted is not None else "") + f" ({row['s']:.0f} s)")
    fars = np.array([r["far"] for r in rows])
    law = far_law(c.runs, conformal_rank(c.runs, c.alpha, mode=c.mode, delta=c.delta))
    above = int((fars > c.alpha).sum())
    wilson_above = int(sum(r["lo"] > c.alpha for r in rows))
    summary = {"spec": a.spec, "alpha": c.alpha, "mode": c.mode, "delta": c.delta, "n": c.runs, "seeds": a.seeds,
               "test_n": int(ts.size), "far_mean": float(fars.mean()), "far_max": float(fars.max()),
               "law_mean": law["mean"], "law_q95": law["q95"], "seeds_far_above_alpha": above,
               "seeds_wilson_above_alpha": wilson_above, "rows": rows}
    if c.mode == "pac":
        # at most delta of the calibrations may exceed alpha: P(count >= above) under Binomial(seeds, delta)
        summary["p_value_count_above"] = float(binom.sf(above - 1, a.seeds, c.delta)) if above else 1.0
    print(f"mean test FAR over {a.seeds} calibration seeds {fars.mean():.4f} (Beta law mean {law['mean']:.4f}, "
          f"95th pct {law['q95']:.4f}); max {fars.max():.4f}; seeds with FAR > alpha = {c.alpha:g}: {above}"
          f" (Wilson interval above alpha: {wilson_above})")
    if shifted is not None:
        sf = np.array([r["shifted_far"] for r in rows])
        summary["shifted_far_mean"] = float(sf.mean())
        summary["shifted_warnings"] = rows[0]["shifted_warnings"]
        summary["test_warnings"] = rows[0]["test_warnings"]
        print(f"shifted test set ({', '.join(a.shift)}): mean FAR {sf.mean():.4f}; range check: "
              + ("; ".join(rows[0]["shifted_warnings"]) or "none")
              + f"; unshifted test set's range check: {'; '.join(rows[0]['test_warnings']) or 'none'}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(summary, f, indent=1)
    print(f"total {time.perf_counter() - t0:.0f} s; calibration seed of the spec itself: {calibration_seed(spec)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
