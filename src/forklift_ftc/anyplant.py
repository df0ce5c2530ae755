"""The design defaults on plants the project has never seen: one plant-sensor case checked end to
end, and the seeded random-plant sweep (theory §4.7, §5.7-§5.9; ``docs/any_plant.md``,
``scripts/anyplant_sweep.py``).

:func:`check_case` takes a plant, a monitored sensor and a sample time and, with no tuning
argument:

1. runs :func:`~forklift_ftc.design.checks.check_existence`; where it fails the case is
   *infeasible* (no observer of this kind exists) and nothing else is asked;
2. designs the observer and the controller by their defaults.  A :class:`DesignError` is a
   *structural refusal* where it proves that no design of this form exists (the faulty-loop
   diagnosis "no controller of this form exists": a mode the remaining sensors cannot detect);
   any other refusal fails the case;
3. simulates the closed loop (ISMC) with a fault on the monitored sensor from ``t_f`` (by default
   a constant bias; ``fault="gain"``: the reading scaled by ``gain``, a fault that follows the
   signal and changes the loop's gain before ``T_r``; ``fault="drift"``: a ramp from ``t_f`` at the
   rate ``bias / (T_r - t_f)``, so that it equals the bias at ``T_r`` and keeps growing to the
   horizon: 37/12 of the bias there, more where the adaptive gain's settling sets the horizon),
   and the fault-free loop without FTC as the
   baseline, with reference steps from 0 s.  The times
   follow the designed loop, not the plant: ``tau = 1 / sigma`` with ``sigma`` the slowest decay
   rate of the observer error system and of the nominal loop ``A - B K_tot`` (both continuous;
   the sampled loop's ``-log(radius) / dt`` where the error gain was designed for the ZOH plant),
   ``t_f = 8 tau``, ``T_r = t_f + 12 tau``, horizon ``T_r + 25 tau`` or, where longer, ``t_f`` plus
   ten times the adaptive gain's settling time ``(rho_max - rho_min) / (eta lam)`` (theory §4.4:
   the law moves ``rho`` at most ``eta lam`` = 1 per second with the defaults, whatever the plant,
   and ``f_hat`` is off by some 0.1 % until it has settled); at most ``max_steps`` samples (the case
   says when that bound shortened it).  The reference ``r`` (steps from 0 s on
   every input) is the least-norm input direction that gives the monitored sensor a steady-state
   output (where it has no DC gain, the direction of the largest), scaled so that the outputs'
   fault-free peak is 1 (a first fault-free run measures it): the bias of ``bias = 0.1`` sensor
   units is then a tenth of the signals' scale and ``J = 0.02`` below it, whatever the plant;
4. passes when (a) the steady-state reconstruction error (last 20 % of the time after the
   fault) is at most 2 % of the bias (of a gain fault or a drift: of the largest true fault ``f``
   over the same window, for a gain fault the additive equivalent ``(gain - 1) y``), (b) the flag falls in ``(t_f, T_r)``, (c) the monitored
   output recovers after ``T_r`` (``Metrics.t_recover_s``: within 5 % of its fault-free peak up to
   the horizon) and (d) the loop stays bounded: the largest state deviation from the baseline
   over the last fifth of the run is no larger than over the fifth before it (or below 1e-6 of
   the baseline's peak).

A gain fault needs a signal to scale.  Its reference is the bias case's, scaled again so that the
monitored output is 1 at ``t_f`` in the fault-free run (a gain of 0.5 is then a fault of -0.5 at
its onset), or less where that would take the run's largest state above ``GAIN_STATE_LIMIT`` =
1e4 (a hundredth of the runs' divergence limit).  Where that output is below ``GAIN_OPERATING_POINT`` = 1e-3 of the outputs' peak (the
reference direction gives it no steady state), or the true fault's largest value over the last
20 % is below ``2 J``, the case is *inapplicable* and left out of the pass rate, as an infeasible
one is.

:func:`sweep` runs every sensor of every plant of
:func:`~forklift_ftc.models.random_plants.random_plants`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .design.checks import check_existence
from .design.controller import design_controller
from .design.observer import design_observer
from .errors import DesignError
from .errors import ParameterError
from .faults import Bias, Drift, Gain
from .metrics import evaluate
from .sim.scenario import Scenario, Step
from .sim.simulate import simulate

#: refusal texts that prove no design of this form exists (module text, step 2)
STRUCTURAL_REFUSALS = ("no controller of this form exists",)


@dataclass(frozen=True)
class CaseVerdict:
    """One plant and monitored sensor (module text).

    Attributes
    ----------
    plant : str, sensor : str, n : int, m : int, p : int, dt : float
    verdict : str        "pass", "infeasible", "refused (structural)", "inapplicable" (a gain
                         fault on an output that settles near zero) or "FAIL"
    why : str            the failed existence checks, the refusal, or what failed ("" on a pass)
    figures : dict       err (relative), flag_delay_s, t_recover_s, growth, t_f, T_r, horizon,
                         loop (the faulty-loop method), source (x_c), source_why (why x_c is the
                         estimate where the corrected measurement was refused, else ""), wall_s
    """

    plant: str
    sensor: str
    n: int
    m: int
    p: int
    dt: float
    verdict: str
    why: str = ""
    figures: dict = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """The existence check passed and the fault applies (the case counts in the pass rate)."""
        return self.verdict not in ("infeasible", "inapplicable")

    @property
    def passed(self) -> bool:
        """A pass or a structural refusal."""
        return self.verdict in ("pass", "refused (structural)")


def _reference(plant, ctrl, s: int) -> np.ndarray:
    """The reference of the module text (step 3), shape (m,)."""
    G = -plant.C @ np.linalg.solve(ctrl.As, ctrl.Bs)              # y_ss = G r
    g = G[s]
    if np.linalg.norm(g) > 1e-3 * np.linalg.norm(G, 2):
        return g / float(g @ g)
    _, _, Vt = np.linalg.svd(G)
    r = Vt[0]
    return r / float(np.abs(G @ r).max())


def loop_time_constant(observer, controller, *, dt: float) -> float:
    """The designed loop's time constant ``tau = 1 / sigma`` [s] (module text, step 3).

    ``sigma`` [1/s] is the slowest decay rate of the observer's error system (its achieved poles)
    and of the nominal loop ``A - B K_tot`` (continuous), or, where the error gain was designed for
    the ZOH plant (theory §5.8), the sampled loop's ``-log(radius) / dt``.  The times of
    :func:`check_case` and the plant-sized campaign defaults
    (:func:`forklift_ftc.sizing.size_to_plant`) follow it.

    Parameters
    ----------
    observer : ObserverDesign
    controller : ControllerDesign     designed for the observer's plant
    dt : float                        the sample time [s]
    """
    plant = observer.plant
    sig_obs = -float(np.real(observer.report.quantities["achieved_poles"]).max())
    sampled = controller.report.quantities["defaults"].get("sampled_design", {})
    if "radius" in sampled:                          # the error gain designed for the ZOH plant (§5.8)
        sig_loop = -math.log(sampled["radius"]) / dt
    else:
        sig_loop = -float(np.linalg.eigvals(plant.A - plant.B @ controller.K_tot).real.max())
        if not sig_loop > 0:                         # rounding of a large K_tot: the design's own form
            sig_loop = -float(np.linalg.eigvals(controller.As - plant.B @ controller.K).real.max())
    return 1.0 / min(sig_obs, sig_loop)


#: the fault kinds :func:`check_case` injects
FAULTS = ("bias", "gain", "drift")
#: a gain fault's case: the least monitored output at t_f, relative to the outputs' peak, that is
#: scaled up to 1 (module text)
GAIN_OPERATING_POINT = 1e-3
#: a gain fault's case: the largest state the rescaled fault-free run may reach (a hundredth of the
#: runs' divergence limit of 1e6, so that the fault's transient has room)
GAIN_STATE_LIMIT = 1e4


def check_case(plant, sensor, *, dt: float, bias: float = 0.1, fault: str = "bias", gain: float = 0.5,
               max_steps: int = 400_000) -> CaseVerdict:
    """Check one plant-sensor case end to end (module text).

    Parameters
    ----------
    plant : LinearPlant
    sensor : str or int          the monitored sensor
    dt : float                   sample time [s]
    bias : float                 the constant sensor bias [sensor unit] (``fault="bias"``)
    fault : {"bias", "gain", "drift"}   the fault injected from ``t_f`` (module text, step 3)
    gain : float                 the gain fault's factor (``fault="gain"``): the reading is
                                 ``gain * y`` [-]
    max_steps : int              most samples of one run

    Returns
    -------
    CaseVerdict
    """
    if fault not in FAULTS:
        raise ParameterError(f"fault must be one of {', '.join(FAULTS)}, got {fault!r}")
    if fault == "gain" and not (math.isfinite(gain) and gain != 1.0):
        raise ParameterError(f"gain must be a finite factor other than 1, got {gain!r}")
    t0 = time.perf_counter()
    s = plant.sensor_index(sensor)
    name = plant.sensor_names[s]
    head = dict(plant=plant.name, sensor=name, n=plant.n_states, m=plant.n_inputs, p=plant.n_sensors, dt=dt)
    ex = check_existence(plant, [name])
    if not ex.passed:
        return CaseVerdict(**head, verdict="infeasible", why="; ".join(c.name for c in ex.failed()))
    try:
        obs = design_observer(plant, [name], dt=dt)
        ctrl = design_controller(plant, monitored=[name], T_r=1.0, dt=dt)
    except DesignError as exc:
        text = str(exc)
        structural = any(k in text for k in STRUCTURAL_REFUSALS)
        return CaseVerdict(**head, verdict="refused (structural)" if structural else "FAIL",
                           why=f"design refused [{exc.condition}]: {text}",
                           figures={"wall_s": time.perf_counter() - t0})
    tau = loop_time_constant(obs, ctrl, dt=dt)
    t_f, T_r = 8.0 * tau, 20.0 * tau
    # the adaptive injection gain settles at the law's own rate, at most eta lam per second (theory
    # §4.4; not sized to the plant): the run covers ten times its range at that rate (it slows as
    # |s| falls below lam)
    t_adapt = (obs.rho_max - obs.rho_min) / (obs.eta * obs.lam) if obs.eta > 0 and obs.lam > 0 else 0.0
    horizon = max(45.0 * tau, t_f + 10.0 * t_adapt)
    capped = horizon / dt > max_steps
    if capped:
        t_f, T_r = (v * max_steps * dt / horizon for v in (t_f, T_r))
        horizon = max_steps * dt
    t_f, T_r, horizon = (round(v / dt) * dt for v in (t_f, T_r, horizon))
    import dataclasses

    ctrl = dataclasses.replace(ctrl, T_r=T_r)
    fig = {"t_f": t_f, "T_r": T_r, "horizon": horizon, "horizon_capped": capped, "source": ctrl.state_source,
           "source_why": ctrl.report.quantities["defaults"].get("state_source", ""),
           "loop": ctrl.report.quantities.get("faulty_loop_synthesis", {}).get("method", "pole placement").split(" (")[0]}
    if fig["source_why"]:                            # the corrected measurement refused: no faulty loop of its own
        fig["loop"] = "none (x_c = estimate)"

    def scenario(r, faults):
        steps = tuple(Step(0.0, math.inf, float(r[j]), channel=j) for j in range(plant.n_inputs))
        return Scenario(plant=plant, faults=faults, monitored=(name,), dt=dt, horizon=horizon, theta=None,
                        T_r=T_r, reference=steps)

    r = _reference(plant, ctrl, s)
    try:                                             # the outputs' fault-free peak set to 1
        for _ in range(3):                           # a reference too large for the +-1e6 state limit: smaller
            base = simulate(scenario(r, ()).fault_free(), observer=obs, controller=ctrl.with_variant("noftc"))
            if base.status == "ok":
                break
            r = r * 1e-4
        peak_y = float(np.abs(base.y).max()) if base.status == "ok" else math.nan
        if base.status == "ok" and np.isfinite(peak_y) and peak_y > 0:
            r = r / peak_y
            base = simulate(scenario(r, ()).fault_free(), observer=obs, controller=ctrl.with_variant("noftc"))
        if fault == "gain" and base.status == "ok":  # the monitored output at the fault's onset set to 1
            y_on = float(np.abs(base.y[np.searchsorted(base.t, t_f), s]))
            if not y_on >= GAIN_OPERATING_POINT:
                fig.update(y_onset=y_on, wall_s=time.perf_counter() - t0)
                return CaseVerdict(**head, verdict="inapplicable", figures=fig,
                                   why=f"the monitored output at t_f is {y_on:.3g} of the outputs' peak (below "
                                       f"{GAIN_OPERATING_POINT:g}): no operating point for a gain fault")
            # at most so far that the baseline's largest state stays a hundredth of the divergence limit
            x_peak = float(np.abs(base.x).max())
            scale = min(1.0 / y_on, GAIN_STATE_LIMIT / x_peak) if x_peak > 0 else 1.0 / y_on
            if scale > 1.0:
                r = r * scale
                base = simulate(scenario(r, ()).fault_free(), observer=obs, controller=ctrl.with_variant("noftc"))
        inject = (Bias(name, bias, start=t_f) if fault == "bias" else Gain(name, gain=gain, start=t_f)
                  if fault == "gain" else Drift(name, rate=bias / (T_r - t_f), start=t_f))
        res = simulate(scenario(r, (inject,)), observer=obs, controller=ctrl)
    except DesignError as exc:                       # simulate's loop check (estimate source)
        fig["wall_s"] = time.perf_counter() - t0
        return CaseVerdict(**head, verdict="FAIL", why=f"loop check refused [{exc.condition}]: {exc}", figures=fig)
    fig["wall_s"] = time.perf_counter() - t0
    if base.status != "ok":
        return CaseVerdict(**head, verdict="FAIL", why=f"fault-free run {base.status}", figures=fig)
    if res.status != "ok":
        return CaseVerdict(**head, verdict="FAIL", why=f"run {res.status}", figures=fig)
    t = res.t
    late = t >= horizon - 0.2 * (horizon - t_f)
    if fault == "bias":
        err = float(np.abs(res.f_hat[late, 0] - bias).max() / bias)
    else:
        f_true = res.f[late, s]
        size = float(np.abs(f_true).max())
        if not size >= 2.0 * obs.J:
            fig.update(fault_size=size)
            return CaseVerdict(**head, verdict="inapplicable", figures=fig,
                               why=f"the gain fault's largest value {size:.3g} over the last fifth is below 2 J = "
                                   f"{2.0 * obs.J:.3g} (the monitored output settles near zero)")
        err = float(np.abs(res.f_hat[late, 0] - f_true).max() / size)
    flag = float(res.flag_times[0])
    ev = evaluate(res, base)
    dev = np.abs(res.x - base.x)
    peak = np.abs(base.x).max(axis=0)
    last, before = t >= horizon - 0.2 * horizon, (t >= horizon - 0.4 * horizon) & (t < horizon - 0.2 * horizon)
    d_last = (dev[last] / np.maximum(peak, 1e-300)).max()
    d_before = (dev[before] / np.maximum(peak, 1e-300)).max()
    growth = float(d_last / d_before) if d_before > 0 else (0.0 if d_last == 0 else math.inf)
    bounded = d_last <= max(d_before, 1e-6)
    fig.update(err=err, flag_delay_s=flag - t_f, t_recover_s=ev.t_recover_s, growth=growth)
    why = []
    if not err <= 0.02:
        why.append(f"steady-state reconstruction error {100 * err:.3g} % > 2 %")
    if not (np.isfinite(flag) and t_f < flag < T_r):
        why.append(f"flag at {flag:.4g} s not in (t_f, T_r) = ({t_f:.4g}, {T_r:.4g}) s")
    if ev.t_recover_s is None:
        why.append("no recovery after T_r (the monitored output is still off its fault-free path at the horizon)")
    if not bounded:
        why.append(f"the deviation grows {growth:.3g}x over the last fifth of the run")
    return CaseVerdict(**head, verdict="FAIL" if why else "pass", why="; ".join(why), figures=fig)


def sweep(seed: int = 0, count: int = 200, *, progress=None, cases=None, fault: str = "bias",
          gain: float = 0.5) -> list[CaseVerdict]:
    """Every sensor of every plant of ``random_plants(seed, count)`` through :func:`check_case`.

    Parameters
    ----------
    seed, count : int
    progress : callable, optional   called with each CaseVerdict as it is made
    cases : sequence of str, optional
        Only these: a plant name (``"random-0-75"``, every sensor) or a plant and a sensor
        (``"random-0-104:y3"``).  Each must name a plant of the draw (and a sensor of it).
    fault : {"bias", "gain"}   the fault of :func:`check_case`
    gain : float             the gain fault's factor (``fault="gain"``)

    Returns
    -------
    list of CaseVerdict
    """
    from .models.random_plants import random_plants

    plants = random_plants(seed, count)
    wanted = None
    if cases is not None:
        by_name = {rp.plant.name: rp.plant for rp in plants}
        wanted = {}
        for c in cases:
            pname, _, sname = str(c).partition(":")
            if pname not in by_name:
                raise ParameterError(f"cases: {pname!r} is not a plant of random_plants({seed}, {count}) "
                                     f"(random-{seed}-0 .. random-{seed}-{count - 1}), got {c!r}")
            if sname and sname not in by_name[pname].sensor_names:
                raise ParameterError(f"cases: plant {pname!r} has sensors {list(by_name[pname].sensor_names)}, "
                                     f"got {c!r}")
            if sname:
                if wanted.get(pname, set()) is not None:
                    wanted.setdefault(pname, set()).add(sname)
            else:
                wanted[pname] = None                 # every sensor
    out = []
    for rp in plants:
        if wanted is not None and rp.plant.name not in wanted:
            continue
        for name in rp.plant.sensor_names:
            if wanted is not None and wanted[rp.plant.name] is not None and name not in wanted[rp.plant.name]:
                continue
            v = check_case(rp.plant, name, dt=rp.dt, fault=fault, gain=gain)
            out.append(v)
            if progress is not None:
                progress(v)
    return out
