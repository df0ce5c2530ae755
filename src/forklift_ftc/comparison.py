"""A scenario under every FTC variant plus its fault-free baseline, with metrics (theory §6).

:func:`run_case` designs the observer and controller once from the scenario, runs the variants
("ismc", "smc", "noftc") on the same design and the fault-free baseline, and measures each run
with :func:`~forklift_ftc.metrics.evaluate`.  No file I/O here (see ``io`` and ``plots``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .design.controller import VARIANTS
from .errors import ParameterError
from .metrics import Metrics, MetricWindows, evaluate
from .sim.scenario import Scenario
from .sim.simulate import SimResult, check_engine, designs_for_scenario, simulate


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


def run_case(scenario: Scenario, *, variants=None, plot_every: int = 10, engine: str = "scalar",
             windows: MetricWindows | None = None) -> CaseResult:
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
    windows : MetricWindows, optional
        Where :func:`evaluate` measures (default ``MetricWindows()``).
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
    obs, ctrl = designs_for_scenario(scenario)
    base_scn = scenario.fault_free()
    base = simulate(base_scn, observer=obs, controller=None if ctrl is None else ctrl.with_variant("noftc"),
                    engine=engine)
    runs, metrics = {}, {}
    for v in variants:
        scn_v = scenario if v is None else scenario.replace(controller=v)
        res = simulate(scn_v, observer=obs, controller=None if ctrl is None else ctrl.with_variant(v), engine=engine)
        key = v or "open-loop"
        metrics[key] = evaluate(res, base, windows=windows)
        runs[key] = decimate(res, plot_every)
    return CaseResult(scenario=scenario, runs=runs, baseline=decimate(base, plot_every), metrics=metrics)


def decimate(result: SimResult, every: int) -> SimResult:
    """Keep every ``every``-th logged sample of ``result`` (for plots and storage)."""
    if every <= 1:
        return result
    arrays = {k: getattr(result, k)[::every] for k in ("t", "x", "y", "f", "f_hat", "flags", "rho", "u", "r", "xs",
                                                        "sigma", "nu")}
    return dataclasses.replace(result, log_every=result.log_every * every, **arrays)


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


def metrics_table(cases: dict, *, reference: dict | None = None) -> str:
    """A text table like theory §8 (main variant), with reference values where given
    (``{name: {"rms_error": [...], "t_recover_s": float}}``, e.g. the paper's ``SPEC_REFERENCE``)."""
    head = (f"{'scn':<5}{'t_detect':>9}{'t_conv':>15}{'RMS err (RMS f)':>33}{'max false':>10}{'T_rec':>7}"
            f"{'T_rec10':>8}{'peak u':>9}{'chatter u':>10}{'  T_rec smc/noftc':>18}   §8 RMS / T_rec")
    lines = [head, "-" * len(head)]
    for name, case in cases.items():
        m: Metrics = case.metrics[case.main]
        w = m.windows
        rms = " / ".join(f"{x['rms_error']:.4f} ({x['rms_fault']:.3f})" for x in w[:2]) or "-"
        tc = " / ".join("-" if x["t_conv_s"] is None else f"{x['t_conv_s']:.3f}" for x in w[:2]) or "-"
        other = " / ".join(_f(case.metrics[v].t_recover_s) for v in ("smc", "noftc") if v in case.metrics)
        ref = reference.get(name) if reference else None
        rtxt = "" if ref is None else (" / ".join(f"{x:.4f}" for x in ref["rms_error"][:2]) + f"  {ref['t_recover_s']:.2f}")
        lines.append(f"{name:<5}{_f(m.t_detect_s):>9}{tc:>15}{rms:>33}{_fixed(m.max_false_fhat, 4):>10}{_f(m.t_recover_s):>7}"
                     f"{_f(m.t_recover10_s):>8}{_fixed(m.peak_u, 3):>9}{m.chatter_u_pp:>10.2g}{other:>18}   {rtxt}"
                     + ("" if m.status == "ok" else f"   (run {m.status})"))
    return "\n".join(lines)


def _f(v) -> str:
    return "never" if v is None else f"{v:.2f}"


def _fixed(v: float, digits: int) -> str:
    """``v`` with ``digits`` decimals where that fits a table column, else in 3 significant digits
    (a diverged run's peak input)."""
    return f"{v:.{digits}f}" if abs(v) < 1e4 else f"{v:.3g}"
