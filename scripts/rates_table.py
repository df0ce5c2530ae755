"""The paper's scenarios across sample times, with the truth exact (ZOH), as a Markdown table.

Run: ``.venv/bin/python scripts/rates_table.py [--out docs/sample_rates.md]``.  For each sample
time it runs ``forklift_ftc.paper.reproduce`` (the same as ``forklift-ftc reproduce --sample-time
T``) and tabulates the detection time, the reconstruction RMS of each fault window and T_rec of
the ISMC, next to the theory §8 reference (dt = 1e-4), and the observer's slowest valid sample
time from its design report.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import forklift_ftc as ff
from forklift_ftc.paper import SPEC_REFERENCE, reproduce

RATES = (1e-4, 1e-3, 2e-3, 5e-3, 1e-2)


def _f(v, fmt="{:.2f}"):
    return "never" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def within(m, ref) -> bool:
    """The acceptance tolerances of tests/paper/test_acceptance.py: every reference RMS within
    max(25 %, 0.002) and T_rec within 0.3 s."""
    got = [w["rms_error"] for w in m.windows]
    if len(got) < len(ref["rms_error"]) or m.t_recover_s is None:
        return False
    ok = all(abs(g - r) <= max(0.25 * r, 0.002) for g, r in zip(got, ref["rms_error"]))
    return ok and abs(m.t_recover_s - ref["t_recover_s"]) <= 0.3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/sample_rates.md"))
    args = ap.parse_args()
    rows, slowest = {}, {}
    t0 = time.perf_counter()
    for dt in RATES:
        cases = reproduce(("all",), dt=dt, variants=("ismc",))
        for name, case in cases.items():
            m = case.metrics["ismc"]
            rows.setdefault(name, {})[dt] = m
        obs = ff.design_observer(ff.paper.paper_plant(), ("gamma", "p", "delta"), dt=dt)
        slowest[dt] = obs.report.quantities["max_sample_time_s"]
    lines = ["# The paper's scenarios across sample times (truth exact)", "",
             "Made by `scripts/rates_table.py` (`forklift-ftc reproduce --sample-time T` for each T): the truth "
             "advances exactly over each sample with the input held (ZOH), the sensors are read, the observer and "
             "the ISMC run and the command is held once per sample time T. Each cell: detection time [s] / "
             "reconstruction RMS of f_hat - f per fault window / T_rec [s]. Reference: theory §8 at 1e-4. The last "
             "column is the slowest T up to which every rate keeps the acceptance tolerances (each reference RMS "
             "within max(25 %, 0.002), T_rec within 0.3 s).", "",
             "| scenario | reference | " + " | ".join(f"T = {dt:g} s" for dt in RATES) + " | slowest T within tolerance |",
             "|---|---|" + "---|" * (len(RATES) + 1)]
    for name, per in rows.items():
        ref = SPEC_REFERENCE.get(name, {})
        rtxt = (f"{_f(ref.get('t_detect_s'))} / " + ", ".join(f"{x:.4f}" for x in ref.get("rms_error", []))
                + f" / {_f(ref.get('t_recover_s'))}")
        cells = []
        for dt in RATES:
            m = per[dt]
            rms = ", ".join(f"{w['rms_error']:.4f}" for w in m.windows) or "-"
            cells.append(f"{_f(m.t_detect_s, '{:.3f}')} / {rms} / {_f(m.t_recover_s)}")
        ok = [dt for dt in RATES if within(per[dt], ref)] if ref else []
        slow = "none" if not ok or ok[0] != RATES[0] else f"{max(d for i, d in enumerate(RATES) if all(x in ok for x in RATES[:i + 1])):g} s"
        lines.append(f"| {name} | {rtxt} | " + " | ".join(cells) + f" | {slow} |")
    lines += ["", "Slowest valid sample time of the default observer (design report `max_sample_time_s`: the "
              f"sampled error system stable and the loop gain g <= 2 at rho_min): {min(slowest.values()):.3g} s; "
              "slower sample times are refused with that figure in the message.",
              "", f"Wall time {time.perf_counter() - t0:.0f} s."]
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
