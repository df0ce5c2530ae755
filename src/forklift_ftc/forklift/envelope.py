"""The forklift across its speed/load envelope within one run: fixed against scheduled designs.

:func:`envelope_study` runs one scenario along an :class:`~forklift_ftc.sim.envelope.OperatingProfile`
of speed ``v`` [m/s] and cargo ``load_kg`` [kg] (theory §6.2) with

* **scheduled** designs: the gain schedule's designs at the operating point of each scheduling
  period (:func:`~forklift_ftc.forklift.schedule.design_schedule` with ``fallback="point"``, so
  that the designs' model is the truth's at every point);
* **fixed** designs: those of one operating point (default the profile's start) for the whole run,

each with its fault-free baseline (the same run without faults, FTC off, theory §6), and
certifies the schedule over the envelope the profile visits
(:func:`~forklift_ftc.design.envelope.envelope_certificate` on the schedule's grid values within
the profile's bounds, the midpoints between them and the bounds, at the profile's largest rates).

No file I/O or plotting here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..design.envelope import envelope_certificate, memoised
from ..design.report import DesignReport
from ..errors import ArgumentTypeError, ParameterError
from ..metrics import Metrics, evaluate
from ..sim.envelope import EnvelopeResult, OperatingProfile, simulate_envelope
from ..sim.scenario import Scenario
from .schedule import ScheduledDesign, design_schedule

__all__ = ["envelope_study", "EnvelopeStudy", "EnvelopeRun", "check_grid"]

#: the profile's channels for the forklift family
CHANNELS = ("v", "load_kg")


@dataclass(frozen=True, eq=False)
class EnvelopeRun:
    """One design mode across the profile.

    Attributes
    ----------
    designs : str                 "scheduled" or "fixed"
    run, baseline : EnvelopeResult   the faulty run and its fault-free, FTC-off baseline
    metrics : Metrics             theory §6 metrics of ``run`` against ``baseline`` (status
                                  "diverged" where either stopped early)
    healthy_flags : tuple of str  monitored sensors flagged in the fault-free baseline (false alarms)
    """

    designs: str
    run: EnvelopeResult
    baseline: EnvelopeResult
    metrics: Metrics | None
    healthy_flags: tuple

    @property
    def status(self) -> str:
        return "ok" if self.run.result.status == "ok" and self.baseline.result.status == "ok" else "diverged"


@dataclass(frozen=True, eq=False)
class EnvelopeStudy:
    """:func:`envelope_study`'s result: both design modes and the certificate."""

    scenario: str
    profile: OperatingProfile
    period: float
    fixed_point: dict
    scheduled: EnvelopeRun
    fixed: EnvelopeRun
    certificate: DesignReport

    def to_dict(self) -> dict:
        def run(r: EnvelopeRun):
            res = r.run.result
            names = res.monitored_names
            return {"designs": r.designs, "status": r.status,
                    "t_end_s": float(res.t[-1]) if res.t.size else 0.0,
                    "flag_times": {n: (None if np.isnan(t) else float(t)) for n, t in zip(names, res.flag_times)},
                    "healthy_flags": list(r.healthy_flags),
                    "metrics": r.metrics.to_dict() if r.metrics is not None else None,
                    "segments": len(r.run.segments),
                    "segment_methods": sorted({s.method for s in r.run.segments}),
                    "fallbacks": len(r.run.fallbacks)}
        return {"scenario": self.scenario, "period_s": self.period,
                "profile": {"times": list(self.profile.times), **{k: list(v) for k, v in self.profile.channels}},
                "max_rates": self.profile.max_rates(), "fixed_point": self.fixed_point,
                "scheduled": run(self.scheduled), "fixed": run(self.fixed),
                "certificate": self.certificate.to_dict()}

    def table(self) -> str:
        """A text summary: per design mode the detections, false alarms and reconstruction, then
        the certificate's checks."""
        lines = [f"scenario {self.scenario}: speed/load profile over {self.profile.times[-1]:g} s "
                 f"(max rates: " + ", ".join(f"{k} {v:.3g}/s" for k, v in self.profile.max_rates().items())
                 + f"), scheduling period {self.period * 1e3:g} ms; fixed designs at "
                 + ", ".join(f"{k} = {v:g}" for k, v in self.fixed_point.items())]
        head = f"{'designs':<10}{'status':<20}{'flags (faulty run)':<36}{'false alarms (healthy)':<24}{'RMS error':>12}"
        lines += [head, "-" * len(head)]
        for r in (self.scheduled, self.fixed):
            res = r.run.result
            flags = ", ".join(f"{n} {t:.2f}s" for n, t in zip(res.monitored_names, res.flag_times)
                              if np.isfinite(t)) or "none"
            rmss = [w["rms_error"] for w in r.metrics.windows] if r.metrics is not None else []
            st = r.status if r.status == "ok" else f"diverged @{res.t[-1]:.2f}s"
            lines.append(f"{r.designs:<10}{st:<20}{flags:<36}{', '.join(r.healthy_flags) or 'none':<24}"
                         f"{' / '.join(f'{x:.3g}' for x in rmss) or '-':>12}")
        lines += ["", self.certificate.to_text()]
        return "\n".join(lines)


def check_grid(schedule: ScheduledDesign, profile: OperatingProfile) -> dict:
    """Check values per channel: the schedule's grid values within the profile's bounds, the
    midpoints between consecutive ones, and the bounds themselves."""
    out = {}
    grids = {"v": schedule.speeds, "load_kg": schedule.loads}
    for k, (lo, hi) in profile.bounds().items():
        vals = sorted({lo, hi, *(g for g in grids[k] if lo < g < hi)})
        mids = [(a + b) / 2 for a, b in zip(vals, vals[1:])]
        out[k] = tuple(sorted(set(vals) | set(mids)))
    return out


def _run(scenario, schedule, profile, period, mode, fixed_point) -> EnvelopeRun:
    kw = dict(family=schedule, profile=profile, period=period, designs=mode,
              fixed_point=fixed_point if mode == "fixed" else None)
    run = simulate_envelope(scenario, **kw)
    base_scn = scenario.fault_free()
    if scenario.controller is not None:
        base_scn = base_scn.replace(controller="noftc")
    base = simulate_envelope(base_scn, **kw)
    res, b = run.result, base.result
    healthy = tuple(n for n, t in zip(b.monitored_names, b.flag_times) if np.isfinite(t))
    metrics = None
    if res.status == "ok" and b.status == "ok":
        metrics = evaluate(res, b)
    return EnvelopeRun(designs=mode, run=run, baseline=base, metrics=metrics, healthy_flags=healthy)


def envelope_study(scenario: Scenario, profile: OperatingProfile, *, schedule: ScheduledDesign | None = None,
                   fixed_point: dict | None = None, period: float = 0.01, controller_options: dict | None = None,
                   grid: dict | None = None) -> EnvelopeStudy:
    """Fixed against scheduled designs along ``profile``, with the schedule's certificate.

    Parameters
    ----------
    scenario : Scenario
        Faults, horizon, dt, theta, reference, controller and model error (module text); its plant
        must be a forklift family plant's size (6 states).
    profile : OperatingProfile
        Channels ``v`` [m/s] and ``load_kg`` [kg], within the schedule's grid.
    schedule : ScheduledDesign, optional
        Default: :func:`design_schedule` on its default grid with ``scenario``'s monitored
        sensors, dt, observer options and T_r, ``controller_options`` and ``fallback="point"``.
    fixed_point : dict, optional
        ``{"v": ..., "load_kg": ...}`` of the fixed designs (default the profile's start).
    period : float
        Scheduling period [s] (default 10 ms).
    controller_options : dict, optional
        Options of the default schedule's controllers (default: the faulty-loop check of theory
        §5.5 reported, not enforced, as the schedule's comparison does).
    grid : dict, optional
        The certificate's check values per channel (default :func:`check_grid`).

    Returns
    -------
    EnvelopeStudy
    """
    if not isinstance(scenario, Scenario):
        raise ArgumentTypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(profile, OperatingProfile):
        raise ArgumentTypeError(f"profile must be an OperatingProfile, got {type(profile).__name__}")
    if set(profile.names) != set(CHANNELS):
        raise ParameterError(f"the forklift's profile has the channels {list(CHANNELS)}, got {list(profile.names)}")
    if schedule is None:
        copts = {"check_faulty_loops": False, **(controller_options or {}), "T_r": scenario.T_r}
        schedule = design_schedule(monitored=scenario.monitored, dt=scenario.dt,
                                   observer_options=dict(scenario.observer_options), controller_options=copts,
                                   fallback="point")
    elif controller_options is not None:
        raise ParameterError("controller_options apply to the default schedule; a schedule was given")
    fixed_point = dict(fixed_point) if fixed_point is not None else profile.at(0.0)
    family = memoised(schedule)            # the four runs and the certificate share each point's designs
    sched = _run(scenario, family, profile, period, "scheduled", None)
    fixed = _run(scenario, family, profile, period, "fixed", fixed_point)
    cert = envelope_certificate(family, grid if grid is not None else check_grid(schedule, profile),
                                rates=profile.max_rates())
    return EnvelopeStudy(scenario=scenario.name, profile=profile, period=sched.run.period, fixed_point=fixed_point,
                         scheduled=sched, fixed=fixed, certificate=cert)
