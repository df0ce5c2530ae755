"""Fixed paper design against the gain-scheduled design on the loaded truck.

:func:`compare_fixed_vs_scheduled` runs the paper's scenarios (theory §2, §6) on the *true*
plant of the model family at ``(v, load_kg)`` — the 6-state model from
:func:`~forklift_ftc.models.family.forklift_params` plus the ΔA, ΔB of theory §1.4 and theta —
with two designs:

* **fixed**: :func:`design_observer` / :func:`design_controller` on :func:`paper_plant` (the
  printed A, aligning sign +1, i.e. the identified truck at 10 km/h without load);
* **scheduled**: :meth:`ScheduledDesign.at` ``(v, load_kg)`` of a schedule over the family.

How a design X runs on a truth Y: the kernel builds the observer (and ``S_s(A_s - B K)``) from
``Scenario.plant`` and simulates the plant with ``Scenario.plant.A + uncertainty.dA``; so the run
is ``Scenario(plant=X, uncertainty=Uncertainty(dA=(Y.A - X.A) + dA_spec, dB=(Y.B - X.B) + dB_spec))``
with the designs made for X.  Both designs see exactly the same truth, faults, theta and
reference.  The fault-free baseline of each design is the same run without faults and with FTC
off (theory §6), as in :func:`~forklift_ftc.experiment.run_case`.

A run that diverges (the kernel stops when the state blows up) is evaluated on the samples it
produced, and its status says ``"diverged"``; its recovery time is then ``None``.

No file I/O or plotting here.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._validate import as_float
from ..design.controller import ControllerDesign, design_controller
from ..design.observer import ObserverDesign, design_observer
from ..errors import ArgumentTypeError, ParameterError
from ..forklift.schedule import DEFAULT_SCHEDULE_LOADS, DEFAULT_SCHEDULE_SPEEDS, ScheduledDesign, _locate, design_schedule
from ..metrics import Metrics, evaluate
from ..models.plant import LinearPlant, Uncertainty
from ..sim.simulate import SimResult, simulate
from .plant import paper_plant, paper_uncertainty
from .scenarios import PAPER_SCENARIOS, paper_scenario, paper_windows

__all__ = ["compare_fixed_vs_scheduled", "Comparison", "ComparisonCase", "DesignRun", "run_design_on_truth",
           "faulty_loop_margins", "MONITORED", "DEFAULT_CONTROLLER_OPTIONS"]

#: Monitored sensors of the paper (theory §2).
MONITORED = ("gamma", "p", "delta")
#: Default controller options of the comparison: the §5.5 faulty-loop check is reported, not
#: enforced (with the default error poles it fails on the loaded truck for the lost wheel-angle
#: signal, see :attr:`DesignRun.faulty_loop_margins`).
DEFAULT_CONTROLLER_OPTIONS = {"check_faulty_loops": False}


@dataclass(frozen=True, eq=False)
class DesignRun:
    """One design run on the truth, with its metrics and diagnostics.

    Attributes
    ----------
    design : str                  "fixed" or "scheduled"
    method : str                  "paper", or the schedule's "grid" / "bilinear" / "nearest"
    note : str                    fallback note of the schedule ("" otherwise)
    metrics : Metrics             theory §6 metrics against this design's own fault-free baseline
    status : str                  "ok", or "diverged" (faulty run or baseline blew up)
    t_end_s : float               last simulated time of the faulty run [s] (< horizon if diverged)
    model_error_rows : tuple of float, shape (6,)
        ``||(Y.A - X.A)[i, :]||`` per state row: the model error of the design's nominal A
        against the truth's, without the ΔA of theory §1.4 (rows gamma, beta, psi, p, delta, delta_dot).
    model_error_B : float         ``||Y.B - X.B||``
    faulty_loop_margins : dict[str, float]
        ``max Re eig(Ap - Bp K_tot M)`` on the truth (``Ap = Y.A + dA``, ``Bp = Y.B + dB``) for the
        nominal loop (``"nominal"``) and each monitored sensor at gain 0 and 0.3 (theory §5.5);
        negative = stable [1/s].
    """

    design: str
    method: str
    note: str
    metrics: Metrics
    status: str
    t_end_s: float
    model_error_rows: tuple
    model_error_B: float
    faulty_loop_margins: dict

    @property
    def rms_error(self) -> list:
        """Reconstruction RMS ``f_hat - f`` per fault window [sensor unit] (theory §6)."""
        return [w["rms_error"] for w in self.metrics.windows]

    @property
    def t_recover_s(self) -> float | None:
        """T_rec after T_r [s] (None: not recovered)."""
        return self.metrics.t_recover_s

    @property
    def t_detect_s(self) -> float | None:
        """First latched flag on a faulty channel [s] (None: not detected)."""
        return self.metrics.t_detect_s


@dataclass(frozen=True, eq=False)
class ComparisonCase:
    """Fixed and scheduled design on one scenario at one operating point."""

    scenario: str
    v: float
    load_kg: float
    fixed: DesignRun
    scheduled: DesignRun

    @property
    def scheduled_better_rms(self) -> bool:
        """True when the scheduled RMS is lower than the fixed one in every fault window
        (a non-finite fixed RMS counts as worse)."""
        fx, sc = self.fixed.rms_error, self.scheduled.rms_error
        if len(fx) != len(sc) or not sc:
            return False
        return all(math.isfinite(s) and (not math.isfinite(f) or s < f) for f, s in zip(fx, sc))


@dataclass(frozen=True, eq=False)
class Comparison:
    """Result of :func:`compare_fixed_vs_scheduled`.

    Attributes
    ----------
    cases : tuple of ComparisonCase    ordered by scenario, then speed
    dt : float                         Euler step [s]
    schedule : ScheduledDesign
    """

    cases: tuple
    dt: float
    schedule: ScheduledDesign

    def case(self, scenario: str, v: float) -> ComparisonCase:
        """The case of ``scenario`` at speed ``v``."""
        for c in self.cases:
            if c.scenario == str(scenario).upper() and math.isclose(c.v, float(v)):
                return c
        raise ParameterError(f"no case for scenario {scenario!r} at v = {v}; have "
                             f"{[(c.scenario, c.v) for c in self.cases]}")

    def to_dict(self) -> dict:
        """Plain (JSON-able) numbers of every case."""
        def run(r: DesignRun) -> dict:
            return {"method": r.method, "note": r.note, "status": r.status, "t_end_s": r.t_end_s,
                    "rms_error": r.rms_error, "t_recover_s": r.t_recover_s, "t_detect_s": r.t_detect_s,
                    "max_false_fhat": r.metrics.max_false_fhat, "false_flags": r.metrics.false_flags,
                    "model_error_rows": list(r.model_error_rows), "model_error_B": r.model_error_B,
                    "faulty_loop_margins": dict(r.faulty_loop_margins), "metrics": r.metrics.to_dict()}
        return {"dt": self.dt, "cases": [{"scenario": c.scenario, "v": c.v, "load_kg": c.load_kg,
                                          "fixed": run(c.fixed), "scheduled": run(c.scheduled),
                                          "scheduled_better_rms": c.scheduled_better_rms} for c in self.cases]}

    def table(self) -> str:
        """A text table: RMS per window, T_rec, detection time and status of both designs."""
        head = (f"{'scn':<4}{'v':>5}{'load':>6} | {'fixed RMS':>20}{'T_rec':>7}{'t_det':>7}  {'status':<18}"
                f"| {'scheduled RMS':>16}{'T_rec':>7}{'t_det':>7}  {'method':<9}{'status':<9}")
        lines = [head, "-" * len(head)]
        for c in self.cases:
            f, s = c.fixed, c.scheduled
            fst = f.status if f.status == "ok" else f"{f.status} @{f.t_end_s:.2f}s"
            lines.append(f"{c.scenario:<4}{c.v:>5g}{c.load_kg:>6.0f} | {_rms(f.rms_error):>20}{_t(f.t_recover_s):>7}"
                         f"{_t(f.t_detect_s):>7}  {fst:<18}| {_rms(s.rms_error):>16}{_t(s.t_recover_s):>7}"
                         f"{_t(s.t_detect_s):>7}  {s.method:<9}{s.status:<9}")
        return "\n".join(lines)


def _rms(vals) -> str:
    return " / ".join(f"{x:.4g}" for x in vals) or "-"


def _t(v) -> str:
    return "never" if v is None else f"{v:.2f}"


def _truncate(result: SimResult, k: int) -> SimResult:
    keys = ("t", "x", "y", "f", "f_hat", "flags", "rho", "u", "r", "xs", "sigma", "nu")
    return dataclasses.replace(result, **{key: getattr(result, key)[:k] for key in keys})


def faulty_loop_margins(Ap: np.ndarray, Bp: np.ndarray, controller: ControllerDesign, plant: LinearPlant,
                        monitored=MONITORED, gains=(0.0, 0.3)) -> dict:
    """``max Re eig(Ap - Bp K_tot C^-1 M C)`` for the nominal loop and each faulty sensor (theory §5.5).

    Parameters
    ----------
    Ap : ndarray (n, n), Bp : ndarray (n, m)   the truth the loop runs on
    controller : ControllerDesign               supplies K_tot and C^-1
    plant : LinearPlant                         supplies C and the sensor names
    monitored : sequence of sensor names        sensors failed one at a time
    gains : sequence of float                   sensor gains tried (0: signal lost)

    Returns
    -------
    dict[str, float]  ``{"nominal": ..., "gamma x0": ..., ...}`` [1/s]
    """
    K = controller.K_tot @ controller.Cinv
    C = plant.C
    out = {"nominal": float(np.linalg.eigvals(Ap - Bp @ K @ C).real.max())}
    for s in monitored:
        i = plant.sensor_index(s)
        for g in gains:
            M = np.eye(C.shape[0])
            M[i, i] = g
            out[f"{plant.sensor_names[i]} x{g:g}"] = float(np.linalg.eigvals(Ap - Bp @ K @ M @ C).real.max())
    return out


def run_design_on_truth(name: str, design_plant: LinearPlant, truth: LinearPlant, observer: ObserverDesign,
                        controller: ControllerDesign, *, dt: float, design: str, method: str,
                        note: str = "") -> DesignRun:
    """Run paper scenario ``name`` with designs made for ``design_plant`` on ``truth`` (+ the ΔA, ΔB of theory §1.4).

    Parameters
    ----------
    name : {"S1", ..., "S8"}
    design_plant : LinearPlant     X, the nominal model of ``observer`` and ``controller``
    truth : LinearPlant            Y, the true plant before the ΔA, ΔB of theory §1.4
    observer, controller           designs for X (observer designed for ``dt``)
    dt : float                     Euler step [s]
    design, method, note : str     labels copied into the result

    Returns
    -------
    DesignRun
    """
    unc = paper_uncertainty()
    if truth.A.shape != design_plant.A.shape or truth.B.shape != design_plant.B.shape:
        raise ParameterError(f"truth has A {truth.A.shape}, B {truth.B.shape}; expected the design plant's "
                             f"A {design_plant.A.shape}, B {design_plant.B.shape}")
    dA = truth.A - design_plant.A + unc.dA
    dB = truth.B - design_plant.B + unc.dB
    scn = paper_scenario(name, dt=dt).replace(plant=design_plant, uncertainty=Uncertainty(dA=dA, dB=dB),
                                              T_r=controller.T_r)
    res = simulate(scn, observer=observer, controller=controller)
    base = simulate(scn.fault_free(), observer=observer, controller=controller.with_variant("noftc"))
    k = min(res.t.size, base.t.size)
    status = "ok" if res.status == "ok" and base.status == "ok" else "diverged"
    metrics = evaluate(_truncate(res, k), _truncate(base, k), windows=paper_windows(scn))
    if status != "ok":
        metrics = dataclasses.replace(metrics, status="diverged")
    return DesignRun(design=design, method=method, note=note, metrics=metrics, status=status,
                     t_end_s=float(res.t[-1]) if res.t.size else 0.0,
                     model_error_rows=tuple(float(x) for x in np.linalg.norm(truth.A - design_plant.A, axis=1)),
                     model_error_B=float(np.linalg.norm(truth.B - design_plant.B)),
                     faulty_loop_margins=faulty_loop_margins(design_plant.A + dA, design_plant.B + dB, controller,
                                                             design_plant))


def compare_fixed_vs_scheduled(scenarios=("S1", "S2", "S3"), speeds=(1.5, 4.0), load_kg: float = 3500.0,
                               dt: float = 1e-4, *, schedule: ScheduledDesign | None = None,
                               method: str = "bilinear", aligning_sign: float = 1.0,
                               observer_options: dict | None = None, controller_options: dict | None = None,
                               family_options: dict | None = None) -> Comparison:
    """Fixed paper design against the scheduled design on the family's true plant.

    Parameters
    ----------
    scenarios : sequence of {"S1", ..., "S8"}
        Paper scenarios (theory §2).
    speeds : sequence of float
        Operating speeds [m/s] (within the schedule's grid).
    load_kg : float
        Cargo mass [kg] of every case.
    dt : float
        Euler step [s] (acceptance: 1e-4).
    schedule : ScheduledDesign, optional
        Default: :func:`design_schedule` on speeds 1..4 m/s (step 0.5) and loads 0..3500 kg
        (step 875) with ``dt``, ``aligning_sign`` and the options below.
    method : {"bilinear", "nearest"}
        How the schedule picks the design at ``(v, load_kg)``.
    aligning_sign : {+1, -1}
        Steering-row sign of the truth and the schedule (ignored when ``schedule`` is given: its
        own sign is used).  The fixed design is always the printed model (+1).
    observer_options, controller_options : dict, optional
        Design options for both the fixed and the scheduled designs.  ``controller_options``
        defaults to ``{"check_faulty_loops": False}`` (see :data:`DEFAULT_CONTROLLER_OPTIONS`).
    family_options : dict, optional
        Options of ``forklift_params`` for the truth and the schedule (ignored with ``schedule``).

    Returns
    -------
    Comparison
    """
    names = [str(s).upper() for s in ([scenarios] if isinstance(scenarios, str) else scenarios)]
    bad = [s for s in names if s not in PAPER_SCENARIOS]
    if bad or not names:
        raise ParameterError(f"scenarios must name paper scenarios {list(PAPER_SCENARIOS)}, got {list(scenarios)}")
    vs = [as_float("speeds", v, low=0.0, low_open=True) for v in np.atleast_1d(np.asarray(speeds, dtype=float))]
    if not vs:
        raise ParameterError("speeds is empty: expected at least one speed [m/s]")
    load_kg = as_float("load_kg", load_kg, low=0.0)
    dt = as_float("dt", dt, low=0.0, low_open=True)
    oopts = dict(observer_options or {})
    copts = dict(DEFAULT_CONTROLLER_OPTIONS if controller_options is None else controller_options)
    if schedule is None:
        for v in vs:               # off the default grid: fail before designing the grid
            _locate("v", v, tuple(DEFAULT_SCHEDULE_SPEEDS), "m/s")
        _locate("load_kg", load_kg, tuple(DEFAULT_SCHEDULE_LOADS), "kg")
        schedule = design_schedule(DEFAULT_SCHEDULE_SPEEDS, DEFAULT_SCHEDULE_LOADS, monitored=MONITORED, dt=dt,
                                   observer_options=oopts, controller_options=copts, aligning_sign=aligning_sign,
                                   family_options=family_options)
    elif not isinstance(schedule, ScheduledDesign):
        raise ArgumentTypeError(f"schedule must be a ScheduledDesign, got {type(schedule).__name__}")
    elif not math.isclose(schedule.dt, dt, rel_tol=1e-9):
        raise ParameterError(f"schedule was designed for dt = {schedule.dt}, expected the comparison's dt = {dt}")
    X_fixed = paper_plant()
    obs_f = design_observer(X_fixed, MONITORED, dt=dt, **oopts)
    ctrl_f = design_controller(X_fixed, monitored=MONITORED, **copts)
    points = {v: schedule.at(v, load_kg, method=method) for v in vs}
    truths = {v: schedule.plant_at(v, load_kg) for v in vs}
    cases = []
    for name in names:
        for v in vs:
            Y, pt = truths[v], points[v]
            fixed = run_design_on_truth(name, X_fixed, Y, obs_f, ctrl_f, dt=dt, design="fixed", method="paper")
            sched = run_design_on_truth(name, pt.plant, Y, pt.observer, pt.controller, dt=dt, design="scheduled",
                                        method=pt.method, note=pt.note)
            cases.append(ComparisonCase(scenario=name, v=v, load_kg=load_kg, fixed=fixed, scheduled=sched))
    return Comparison(cases=tuple(cases), dt=dt, schedule=schedule)

