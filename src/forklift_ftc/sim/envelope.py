"""Runs across an operating envelope: the plant changes during the run, the designs follow it.

A linear model holds at one operating point (for a vehicle: one speed, one load).  A run across
the envelope -- a truck that speeds up, slows down and picks up a pallet within one run -- has a
truth that changes with the operating point ``p(t)`` and, with a gain-scheduled diagnoser,
designs that change with it.  :func:`simulate_envelope` runs it (theory §6.2):

* the operating point follows an :class:`OperatingProfile` (piecewise linear in time);
* time is cut into **scheduling periods** of ``period`` seconds (a whole number of steps).  At
  the start ``t_k`` of period k the profile is sampled, ``p_k = profile.at(t_k)``, and held for
  the period: the truth runs the family's plant at ``p_k`` (its exact ZOH discretisation, plus
  the scenario's own model error), and the diagnoser and the controller run the designs the
  schedule gives for ``p_k`` (``"scheduled"``) or one design for a fixed point (``"fixed"``);
* every evolving quantity -- plant, filter and observer states, adaptive gains, reference model,
  surface integral, threshold filters, latched flags and flag times -- carries over from one
  period to the next unchanged (:class:`~forklift_ftc.sim.simulate.SimState`); only the
  parameters change, as in an ECU that reads the speed and the load once per period and
  updates its gains.

The truth is therefore piecewise constant in the operating point, with the period as its
resolution: a profile that changes by ``dp`` over one period moves the truth in steps of ``dp``.

The family is any object with two methods (a protocol; the forklift's
:class:`~forklift_ftc.forklift.schedule.ScheduledDesign` is one):

``plant_at(**point) -> LinearPlant``
    the truth's plant at the operating point;
``at(**point)``
    the designs for the operating point: an object with ``plant`` (their nominal model),
    ``observer`` (ObserverDesign), ``controller`` (ControllerDesign), and optionally ``method``
    and ``note`` (how they were obtained), as :class:`~forklift_ftc.forklift.schedule.ScheduledPoint`.

The keyword names of ``point`` are the profile's channel names (the forklift's: ``v`` [m/s] and
``load_kg`` [kg]).  No file I/O or plotting here.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._validate import as_float, as_int
from ..design.envelope import memoised
from ..errors import ArgumentTypeError, ParameterError
from ..models.plant import LinearPlant, Uncertainty
from .scenario import Scenario
from .simulate import SimResult, SimState, simulate

__all__ = ["OperatingProfile", "EnvelopeSegment", "EnvelopeResult", "simulate_envelope", "DESIGN_MODES"]

#: how the designs of an envelope run follow the operating point
DESIGN_MODES = ("scheduled", "fixed")


@dataclass(frozen=True)
class OperatingProfile:
    """An operating-point trajectory, piecewise linear between knots (held beyond the last).

    Parameters
    ----------
    times : sequence of float, shape (K,)
        Knot times [s], strictly increasing, the first at 0.
    channels : dict of str -> sequence of float, each shape (K,) (or a scalar: constant)
        The operating parameters at the knots, by the keyword names the family takes (the
        forklift's ``v`` [m/s] and ``load_kg`` [kg]).

    Examples
    --------
    >>> prof = OperatingProfile((0.0, 4.0, 8.0), {"v": (1.5, 3.5, 3.5), "load_kg": 0.0})
    >>> prof.at(2.0)
    {'v': 2.5, 'load_kg': 0.0}
    """

    times: tuple
    channels: tuple

    def __init__(self, times, channels):
        t = np.asarray(times, dtype=float).ravel() if not np.isscalar(times) else np.array([float(times)])
        if t.size == 0 or not np.all(np.isfinite(t)):
            raise ParameterError(f"profile times must be finite and not empty, got {list(t)}")
        if t[0] != 0.0:
            raise ParameterError(f"profile times must start at 0 s, got {t[0]:g}")
        if np.any(np.diff(t) <= 0):
            raise ParameterError(f"profile times must be strictly increasing, got {t.tolist()}")
        if not isinstance(channels, dict) or not channels:
            raise ArgumentTypeError(f"profile channels must be a non-empty dict of name -> values, got "
                                    f"{type(channels).__name__}")
        out = []
        for name, vals in channels.items():
            if not isinstance(name, str) or not name.isidentifier():
                raise ParameterError(f"profile channel names must be identifiers (the family's keywords), got {name!r}")
            arr = np.asarray(vals, dtype=float)
            if arr.ndim == 0:
                arr = np.full(t.size, float(arr))
            arr = arr.ravel()
            if arr.size != t.size:
                raise ParameterError(f"profile channel {name!r} has {arr.size} values, expected one per knot ({t.size})")
            if not np.all(np.isfinite(arr)):
                raise ParameterError(f"profile channel {name!r} must be finite, got {arr.tolist()}")
            out.append((name, tuple(float(x) for x in arr)))
        object.__setattr__(self, "times", tuple(float(x) for x in t))
        object.__setattr__(self, "channels", tuple(out))

    @property
    def names(self) -> tuple:
        """The channel names, in order."""
        return tuple(name for name, _ in self.channels)

    def at(self, t: float) -> dict:
        """The operating point at time ``t`` [s]: ``{name: value}`` (linear between knots)."""
        return {name: float(np.interp(t, self.times, vals)) for name, vals in self.channels}

    def bounds(self) -> dict:
        """``{name: (min, max)}`` over the profile."""
        return {name: (min(vals), max(vals)) for name, vals in self.channels}

    def max_rates(self) -> dict:
        """``{name: max |dp/dt|}`` over the profile's segments [unit/s] (0 for one knot)."""
        t = np.asarray(self.times)
        if t.size < 2:
            return {name: 0.0 for name in self.names}
        return {name: float(np.max(np.abs(np.diff(vals) / np.diff(t)))) for name, vals in self.channels}

    @classmethod
    def parse(cls, specs: dict) -> "OperatingProfile":
        """A profile from text specs ``{name: "T:V,T:V,..." or "V"}`` (the CLI's ``--speed``,
        ``--load``): knots of each channel at their own times, merged on the union of the times
        (each channel linear between its own knots)."""
        knots = {}
        for name, text in specs.items():
            pts = []
            for part in str(text).split(","):
                part = part.strip()
                if not part:
                    continue
                if ":" in part:
                    ts, vs = part.split(":", 1)
                else:
                    ts, vs = "0", part
                try:
                    pts.append((float(ts), float(vs)))
                except ValueError:
                    raise ParameterError(f"profile {name!r}: expected 'T:VALUE,T:VALUE,...' or one VALUE, "
                                         f"got {text!r}") from None
            if not pts:
                raise ParameterError(f"profile {name!r} is empty: expected 'T:VALUE,...' or one VALUE")
            ts = [p[0] for p in pts]
            if ts[0] != 0.0 or any(b <= a for a, b in zip(ts, ts[1:])):
                raise ParameterError(f"profile {name!r}: knot times must start at 0 and increase, got {ts}")
            knots[name] = pts
        times = sorted({t for pts in knots.values() for t, _ in pts})
        return cls(times, {name: np.interp(times, [p[0] for p in pts], [p[1] for p in pts])
                           for name, pts in knots.items()})


@dataclass(frozen=True)
class EnvelopeSegment:
    """One scheduling period of an envelope run.

    Attributes
    ----------
    t0, t1 : float            start and end [s]
    point : dict              the operating point held over the period (the truth's)
    design_point : dict       the point the designs were made for (``point`` when scheduled)
    method : str              how the designs were obtained ("grid", "bilinear", "nearest", "fixed", ...)
    note : str                the family's note (a fallback), "" otherwise
    """

    t0: float
    t1: float
    point: dict
    design_point: dict
    method: str
    note: str


@dataclass(frozen=True, eq=False)
class EnvelopeResult:
    """An envelope run: the whole run's log and its scheduling periods.

    Attributes
    ----------
    result : SimResult
        The log of the whole run (the periods concatenated; ``result.scenario`` is the scenario
        with the first period's design plant, ``result.observer`` / ``controller`` the first
        period's designs, which give the monitored sensors and the log's columns).
    segments : tuple of EnvelopeSegment
    designs : str                    "scheduled" or "fixed"
    profile : OperatingProfile
    period : float                   the scheduling period [s]
    """

    result: SimResult
    segments: tuple
    designs: str
    profile: OperatingProfile
    period: float

    @property
    def fallbacks(self) -> tuple:
        """The segments whose designs fell back (a non-empty note)."""
        return tuple(s for s in self.segments if s.note)


def simulate_envelope(scenario: Scenario, *, family, profile: OperatingProfile, period: float = 0.01,
                      designs: str = "scheduled", fixed_point: dict | None = None,
                      log_every: int = 1) -> EnvelopeResult:
    """Run ``scenario`` across the operating envelope ``profile`` (module text, theory §6.2).

    Parameters
    ----------
    scenario : Scenario
        Supplies everything but the plant: faults, horizon, dt, theta, reference, the controller
        variant and T_r, and a model error (``uncertainty``, added to the family's truth in every
        period).  Its plant must have the family's dimensions (it is replaced period by period).
    family : object with ``plant_at(**point)`` and ``at(**point)``
        The truth and the designs at an operating point (module text), e.g. a forklift
        :class:`~forklift_ftc.forklift.schedule.ScheduledDesign`.  Its observers must be designed
        for ``scenario.dt``.
    profile : OperatingProfile
        The operating point over time; its channel names are ``family``'s keywords.
    period : float
        Scheduling period [s] (default 10 ms), rounded to a whole number (>= 1) of steps ``dt``.
    designs : {"scheduled", "fixed"}
        "scheduled": each period runs ``family.at(**p_k)``; "fixed": every period runs the designs
        of ``fixed_point`` (default the profile's start point) while the truth follows the profile.
    fixed_point : dict, optional
        The operating point of the fixed designs (only with ``designs="fixed"``).
    log_every : int
        Log decimation (record every k-th step).

    Returns
    -------
    EnvelopeResult

    Raises
    ------
    ParameterError
        A bad period, mode or point, a scenario with a calibration (the calibration is made for
        one design), designs made for another dt, variant or T_r than the scenario's.
    ArgumentTypeError
        A scenario, family or profile of the wrong type.
    """
    if not isinstance(scenario, Scenario):
        raise ArgumentTypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(profile, OperatingProfile):
        raise ArgumentTypeError(f"profile must be an OperatingProfile, got {type(profile).__name__}")
    family = memoised(family)            # each point's designs and truth made once
    if designs not in DESIGN_MODES:
        raise ParameterError(f"designs must be one of {DESIGN_MODES}, got {designs!r}")
    if fixed_point is not None and designs != "fixed":
        raise ParameterError("fixed_point is the point of the fixed designs: pass designs='fixed' with it")
    if scenario.calibration is not None:
        raise ParameterError(f"scenario {scenario.name!r} has a calibration, which is made for one design; an "
                             "envelope run's designs change with the operating point: run it without calibration")
    period = as_float("period", period, low=0.0, low_open=True)
    log_every = as_int("log_every", log_every, low=1)
    dt = scenario.dt
    steps = max(1, int(round(period / dt)))
    n_steps = scenario.n_steps
    if fixed_point is not None:
        if not isinstance(fixed_point, dict) or set(fixed_point) != set(profile.names):
            raise ParameterError(f"fixed_point must be a dict with the profile's channels {list(profile.names)}, "
                                 f"got {fixed_point!r}")
        fixed_point = {k: as_float(f"fixed_point[{k!r}]", v) for k, v in fixed_point.items()}
    unc = scenario.uncertainty

    def designs_at(point):
        d = family.at(**point)
        ctrl = d.controller
        if ctrl is not None and scenario.controller is not None and ctrl.variant != scenario.controller:
            ctrl = ctrl.with_variant(scenario.controller)
        return d.plant, d.observer, ctrl, str(getattr(d, "method", designs)), str(getattr(d, "note", ""))

    fixed = designs_at(fixed_point if fixed_point is not None else profile.at(0.0)) if designs == "fixed" else None
    state: SimState | None = None
    parts, segments = [], []
    first = None
    k = 0
    while k < n_steps:
        k1 = min(k + steps, n_steps)
        t0 = k * dt
        point = profile.at(t0)
        X, obs, ctrl, method, note = fixed if fixed is not None else designs_at(point)
        if designs == "fixed":
            method = "fixed"
        Y = family.plant_at(**point)
        if not isinstance(Y, LinearPlant) or Y.A.shape != X.A.shape or Y.B.shape != X.B.shape:
            raise ParameterError(f"family.plant_at({point}) must give a LinearPlant with the designs' A "
                                 f"{X.A.shape} and B {X.B.shape}")
        dA = Y.A - X.A + (unc.dA if unc is not None else 0.0)
        dB = Y.B - X.B + (unc.dB if unc is not None else 0.0)
        if X.A.shape != scenario.plant.A.shape or X.C.shape != scenario.plant.C.shape:
            raise ParameterError(f"the family's plants have A {X.A.shape}, C {X.C.shape}; scenario "
                                 f"{scenario.name!r} has A {scenario.plant.A.shape}, C {scenario.plant.C.shape}")
        T_r = ctrl.T_r if ctrl is not None else scenario.T_r
        seg = scenario.replace(plant=X, uncertainty=Uncertainty(dA=dA, dB=dB), T_r=T_r)
        if ctrl is not None and ctrl.variant != "noftc" and not math.isclose(T_r, scenario.T_r, rel_tol=1e-12):
            raise ParameterError(f"the family's controllers are designed with T_r = {T_r} s, scenario "
                                 f"{scenario.name!r} has T_r = {scenario.T_r} s; design the schedule with the "
                                 "scenario's T_r")
        res = simulate(seg, observer=obs, controller=ctrl, log_every=log_every, t_end=k1 * dt,
                       initial_state=state)
        if first is None:
            first = res
        parts.append(res)
        segments.append(EnvelopeSegment(t0=t0, t1=k1 * dt, point=point,
                                        design_point=(fixed_point or profile.at(0.0)) if designs == "fixed" else point,
                                        method=method, note=note))
        state = res.final_state
        if res.status != "ok":
            break
        k = int(state.k)
    whole = _concatenate(parts, scenario.replace(plant=first.scenario.plant, uncertainty=scenario.uncertainty))
    return EnvelopeResult(result=whole, segments=tuple(segments), designs=designs, profile=profile,
                          period=steps * dt)


_LOG_FIELDS = ("t", "x", "y", "f", "f_hat", "flags", "rho", "u", "r", "xs", "sigma", "nu", "J", "f_obs")


def _concatenate(parts, scenario: Scenario) -> SimResult:
    """One SimResult of consecutive split runs (each continuing the last one's final state)."""
    last = parts[-1]
    cols = {name: np.concatenate([getattr(r, name) for r in parts], axis=0) for name in _LOG_FIELDS}
    return dataclasses.replace(parts[0], scenario=scenario, flag_times=last.flag_times, status=last.status,
                               final_state=last.final_state, **cols)
