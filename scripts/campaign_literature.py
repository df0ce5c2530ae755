"""Campaigns on the literature plants (forklift_ftc.models.literature), one per plant and
monitored sensor that passes the existence check, with the campaign defaults for a linear plant.

    python scripts/campaign_literature.py [--runs N] [--ball R] [--noise SD] [--out DIR]

Each campaign: N runs (a quarter fault-free), faults of every additive type (bias, stuck, drift) and
gain losses on the monitored sensor, sized as the any-plant sweep's bias for that plant
(``scripts/anyplant_sweep.py`` CASES: dt, reference, bias, fault start, T_r, horizon), ISMC, the
reference on input 0; with ``--sized``, all of these left to the campaign's plant-sized defaults
(:mod:`forklift_ftc.sizing`), the fault types only given.  ``--ball R``: a model-error ball of radius R ||A|| (dA) and R ||B|| (dB),
with the default calibrated threshold; otherwise no model error and the adaptive threshold.
Prints one row per campaign: runs that ran, false alarms, missed detections, Pd of the
detectable faults (Wilson 95 % intervals) and the median delay.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from anyplant_sweep import CASES  # noqa: E402

from forklift_ftc import check_existence  # noqa: E402
from forklift_ftc.campaign import campaign_from_dict, load_results, run_campaign  # noqa: E402
from forklift_ftc.campaign.designs import linear_table  # noqa: E402
from forklift_ftc.campaign.stats import detection_stats, rate  # noqa: E402
from forklift_ftc.errors import ForkliftFTCError  # noqa: E402
from forklift_ftc.models import literature as lit  # noqa: E402


def spec_for(key, plant, sensor, runs, ball, noise, sized=False):
    dt, ref, bias, t_f, T_r, horizon = CASES[key]
    d = {"name": f"{key}-{sensor}", "runs": runs, "seed": 11, "fault_free_share": 0.25, "dt": dt,
         "horizon": horizon, "T_r": T_r, "log_dt": dt, "controllers": ["ismc"], "monitored": [sensor],
         "plant": linear_table(plant),
         "reference": {"value": ref, "start": 0.0, "end": math.inf},
         "detection": {"J": bias / 5},
         "faults": {"type": {"dist": "choice", "values": ["bias", "stuck", "drift", "gain"]},
                    "onset": {"dist": "uniform", "low": 0.5 * t_f, "high": t_f},
                    "magnitude": {"bias": {"dist": "uniform", "low": bias / 2, "high": 2 * bias},
                                  "stuck": {"dist": "uniform", "low": 0.0, "high": 2 * bias},
                                  "drift": {"dist": "uniform", "low": bias / (T_r - t_f), "high": 4 * bias / (T_r - t_f)}}}}
    if sized:                                 # the library's plant-sized defaults instead of CASES
        d = {k: v for k, v in d.items() if k not in ("dt", "horizon", "T_r", "log_dt", "reference", "detection")}
        d["faults"] = {"type": d["faults"]["type"]}
        bias = 2.5 * campaign_from_dict(d, source=f"{key}-{sensor}").detection.J.value   # 0.05 y_s
    if ball:
        d["uncertainty"] = {"model": "ball", "dA_radius": ball * float(np.linalg.norm(plant.A, 2)),
                            "dB_radius": ball * float(np.linalg.norm(plant.B, 2))}
        d["calibration"] = {"runs": 300}
    if noise:
        d["noise"] = {"sd": noise * bias}
    return campaign_from_dict(d, source=f"{key}-{sensor}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--ball", type=float, default=0.0, help="model-error radius relative to ||A||, ||B||")
    ap.add_argument("--noise", type=float, default=0.0, help="sensor noise sd relative to the plant's bias")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--sized", action="store_true",
                    help="leave dt, the times, the reference, J and the magnitudes to the campaign's plant-sized "
                         "defaults (forklift_ftc.sizing) instead of the sweep's CASES")
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="campaign-literature-"))
    print("| plant | sensor | ran | false alarms | missed | Pd, detectable | median delay [s] | s |")
    print("|---|---|---|---|---|---|---|---|")
    for key, build in lit.LITERATURE_PLANTS.items():
        plant = build()
        for s in plant.sensor_names:
            if not check_existence(plant, [s]).passed:
                continue
            t0 = time.perf_counter()
            try:
                spec = spec_for(key, plant, s, args.runs, args.ball, args.noise, args.sized)
                run_campaign(spec, out / spec.name, progress=False)
            except ForkliftFTCError as exc:
                print(f"| {key} | {s} | refused: {' '.join(str(exc).split())[:300]} | | | | | |")
                continue
            df = load_results(out / spec.name)
            ok = df[df["status"] == "ok"]
            st = detection_stats(ok)

            def fmt(r):                       # the report's own form: p [lo, hi] (k/n)
                return str(rate(r["k"], r["n"])) if r and r.get("n") else "-"
            delay = (st.get("detection_delay") or {}).get("median")
            delay = float("nan") if delay is None else float(delay)
            print(f"| {key} | {s} | {len(ok)}/{len(df)} | {fmt(st['far'])} | {fmt(st['mdr'])} | "
                  f"{fmt(st.get('pd_detectable'))} | {delay:.3g} | "
                  f"{time.perf_counter() - t0:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
