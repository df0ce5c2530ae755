"""The paper's experiment and user scenarios: runs every FTC variant plus the fault-free
baseline and computes the metrics (theory §6, §8).  No file I/O here (see ``io`` and ``plots``)."""

from __future__ import annotations

from dataclasses import dataclass

from .design.controller import VARIANTS, design_controller
from .design.observer import design_observer
from .errors import ParameterError
from .metrics import Metrics, evaluate
from .sim.scenario import PAPER_SCENARIOS, Scenario, paper_scenario
from .sim.simulate import SimResult, check_engine, simulate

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


@dataclass(frozen=True, eq=False)
class CaseResult:
    """One scenario run under several FTC variants plus its fault-free baseline.

    Attributes
    ----------
    scenario : Scenario
    runs : dict[str, SimResult]       variant -> run (decimated by ``plot_every``)
    baseline : SimResult              fault-free, FTC off (decimated)
    metrics : dict[str, Metrics]      variant -> metrics (computed at full resolution)
    """

    scenario: Scenario
    runs: dict
    baseline: SimResult
    metrics: dict

    @property
    def main(self) -> str:
        """The variant the scenario asked for (first of runs)."""
        return next(iter(self.runs))


def run_case(scenario: Scenario, *, variants=None, plot_every: int = 10, engine: str = "scalar") -> CaseResult:
    """Simulate ``scenario`` for each FTC variant and the fault-free baseline, with metrics.

    Parameters
    ----------
    scenario : Scenario
        Its ``controller`` variant runs first; None runs it open loop (no variants).
    variants : sequence of {"ismc", "smc", "noftc"}, optional
        Variants to compare (default: the scenario's own, then the other two).
    plot_every : int
        Decimation of the kept trajectories (metrics use every step).
    engine : {"scalar", "simd"}
        The single-run engine of :func:`simulate`.
    """
    check_engine(engine)
    if scenario.controller is None:
        variants = [None]
    elif variants is None:
        variants = [scenario.controller] + [v for v in VARIANTS if v != scenario.controller]
    else:
        variants = list(variants)
        bad = [v for v in variants if v not in VARIANTS]
        if bad or not variants:
            raise ParameterError(f"variants must be a non-empty subset of {VARIANTS}, got {variants}")
    obs = design_observer(scenario.plant, scenario.monitored, dt=scenario.dt, **scenario.observer_options)
    ctrl = None
    if scenario.controller is not None:
        opts = dict(monitored=scenario.monitored, T_r=scenario.T_r, variant=scenario.controller)
        opts.update(scenario.controller_options)
        ctrl = design_controller(scenario.plant, **opts)
    base_scn = scenario.fault_free()
    base = simulate(base_scn, observer=obs, controller=None if ctrl is None else ctrl.with_variant("noftc"),
                    engine=engine)
    runs, metrics = {}, {}
    for v in variants:
        scn_v = scenario if v is None else scenario.replace(controller=v)
        res = simulate(scn_v, observer=obs, controller=None if ctrl is None else ctrl.with_variant(v), engine=engine)
        key = v or "open-loop"
        metrics[key] = evaluate(res, base)
        runs[key] = decimate(res, plot_every)
    return CaseResult(scenario=scenario, runs=runs, baseline=decimate(base, plot_every), metrics=metrics)


def decimate(result: SimResult, every: int) -> SimResult:
    """Keep every ``every``-th logged sample of ``result`` (for plots and storage)."""
    import dataclasses

    if every <= 1:
        return result
    arrays = {k: getattr(result, k)[::every] for k in ("t", "x", "y", "f", "f_hat", "flags", "rho", "u", "r", "xs",
                                                        "sigma", "nu")}
    return dataclasses.replace(result, log_every=result.log_every * every, **arrays)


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
        variant structure the first time (about 13 s each, cached on disk), then runs faster.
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
    return {name: run_case(paper_scenario(name, dt=dt, **scenario_changes), variants=variants,
                           plot_every=plot_every, engine=engine) for name in names}


def metrics_document(cases: dict, *, dt: float) -> dict:
    """The ``metrics.json`` document: ``{"dt": dt, "scenarios": {name: metrics of the main variant,
    plus "variants": {variant: metrics}}}``."""
    doc = {"dt": float(dt), "scenarios": {}}
    for name, case in cases.items():
        main = case.metrics[case.main].to_dict()
        main["controller"] = case.main
        main["variants"] = {k: m.to_dict() for k, m in case.metrics.items()}
        doc["scenarios"][name] = main
    return doc


def metrics_table(cases: dict, *, reference: dict | None = SPEC_REFERENCE) -> str:
    """A text table like theory §8 (main variant), with its reference values where known."""
    head = (f"{'scn':<5}{'t_detect':>9}{'t_conv':>15}{'RMS err (RMS f)':>33}{'max false':>10}{'T_rec':>7}"
            f"{'T_rec10':>8}{'peak u':>8}{'chatter u':>10}{'  T_rec smc/noftc':>18}   §8 RMS / T_rec")
    lines = [head, "-" * len(head)]
    for name, case in cases.items():
        m: Metrics = case.metrics[case.main]
        w = m.windows
        rms = " / ".join(f"{x['rms_error']:.4f} ({x['rms_fault']:.3f})" for x in w[:2]) or "-"
        tc = " / ".join("-" if x["t_conv_s"] is None else f"{x['t_conv_s']:.3f}" for x in w[:2]) or "-"
        other = " / ".join(_f(case.metrics[v].t_recover_s) for v in ("smc", "noftc") if v in case.metrics)
        ref = reference.get(name) if reference else None
        rtxt = "" if ref is None else (" / ".join(f"{x:.4f}" for x in ref["rms_error"][:2]) + f"  {ref['t_recover_s']:.2f}")
        lines.append(f"{name:<5}{_f(m.t_detect_s):>9}{tc:>15}{rms:>33}{m.max_false_fhat:>10.4f}{_f(m.t_recover_s):>7}"
                     f"{_f(m.t_recover10_s):>8}{m.peak_u:>8.3f}{m.chatter_u_pp:>10.2g}{other:>18}   {rtxt}")
    return "\n".join(lines)


def _f(v) -> str:
    return "never" if v is None else f"{v:.2f}"
