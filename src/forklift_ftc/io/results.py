"""Writing results: metrics.json and per-run CSV logs."""

from __future__ import annotations

import json
from pathlib import Path


def write_metrics_json(doc: dict, out_dir) -> Path:
    """Write ``doc`` (see :func:`forklift_ftc.paper.reproduce.metrics_document`) to ``out_dir/metrics.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "metrics.json"
    path.write_text(json.dumps(doc, indent=2, allow_nan=False), encoding="utf-8")
    return path


def write_case_outputs(case, out_dir, *, csv: bool = False) -> list[Path]:
    """Write a case's trajectories (decimated) as CSV when ``csv``; returns the written paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    if csv:
        for variant, res in case.runs.items():
            p = out / f"{case.scenario.name}_{variant}.csv"
            res.to_dataframe().to_csv(p)
            paths.append(p)
    return paths
