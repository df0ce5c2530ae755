"""The paper's experiment: S1-S8 under every FTC variant plus the fault-free baseline, measured
in the paper's metric windows (theory §6, §8).  No file I/O here (see ``io`` and ``plots``)."""

from __future__ import annotations

from ..comparison import CaseResult, decimate, metrics_document, metrics_table, run_case
from ..errors import ParameterError
from ..sim.simulate import check_engine
from .scenarios import PAPER_SCENARIOS, paper_scenario, paper_windows

__all__ = ["SPEC_REFERENCE", "reproduce", "paper_metrics_table", "metrics_document", "metrics_table", "run_case",
           "CaseResult", "decimate"]

#: Acceptance figures of theory §8 (printed A, dA/dB on, theta known, dt = 1e-4), as
#: (RMS error per window, T_rec [s], detection time [s] or None).  Source: the table of docs/theory.md §8.
SPEC_REFERENCE = {
    "S1": {"rms_error": [0.0066], "t_recover_s": 1.24, "t_detect_s": 4.02},
    "S2": {"rms_error": [0.0014], "t_recover_s": 1.28, "t_detect_s": 4.02},
    "S3": {"rms_error": [0.0020, 0.0026], "t_recover_s": 1.50, "t_detect_s": 4.02},
    "S4": {"rms_error": [0.0074], "t_recover_s": 1.13, "t_detect_s": 4.64},
    "S5": {"rms_error": [0.0054], "t_recover_s": 0.0, "t_detect_s": None},
    "S6": {"rms_error": [0.0043], "t_recover_s": 1.67, "t_detect_s": 9.00},
    "S7": {"rms_error": [0.011], "t_recover_s": 2.38, "t_detect_s": None},
    "S8": {"rms_error": [0.0060, 0.0014, 0.0020, 0.0026], "t_recover_s": 1.58, "t_detect_s": 4.02},
}


def reproduce(scenarios=("all",), *, dt: float = 1e-4, variants=None, plot_every: int | None = None,
              engine: str = "scalar", **scenario_changes) -> dict:
    """Run the paper's scenarios (theory §8).

    Parameters
    ----------
    scenarios : sequence of {"S1".."S8", "all"}
    dt : float
        Euler step [s].
    variants : sequence of str, optional
        FTC variants compared (default ismc, smc, noftc).
    plot_every : int, optional
        Decimation of the kept trajectories (default: a 1 ms log).
    engine : {"scalar", "simd"}
        The single-run engine (:func:`run_case`): ``"simd"`` compiles a kernel per scenario and
        variant structure the first time (about 4 s each, cached on disk), then runs faster.
    **scenario_changes
        Passed to :func:`paper_scenario` (e.g. ``physical=True``, ``uncertainty=False``).

    Returns
    -------
    dict[str, CaseResult]
    """
    check_engine(engine)                   # say so before running anything
    names = []
    for s in scenarios:
        names.extend(PAPER_SCENARIOS if str(s).lower() == "all" else [str(s).upper()])
    unknown = [s for s in names if s not in PAPER_SCENARIOS]
    if unknown:                        # say so before running anything
        raise ParameterError(f"unknown paper scenario(s) {unknown}; known: {', '.join(PAPER_SCENARIOS)}")
    if plot_every is None:
        plot_every = max(1, int(round(1e-3 / dt)))
    out = {}
    for name in names:
        scn = paper_scenario(name, dt=dt, **scenario_changes)
        out[name] = run_case(scn, variants=variants, plot_every=plot_every, engine=engine, windows=paper_windows(scn))
    return out


def paper_metrics_table(cases: dict) -> str:
    """:func:`~forklift_ftc.comparison.metrics_table` with the §8 reference figures beside."""
    return metrics_table(cases, reference=SPEC_REFERENCE)
