"""Gain-scheduled observer/controller over the forklift family.

:func:`design_schedule` designs the joint SMO (Algorithm A, theory §4.3) and the integral SMC
(theory §5) at every point of a grid of speeds x loads of the model family
(:mod:`forklift_ftc.forklift.family`).  :meth:`ScheduledDesign.at` returns the designs for an
operating point ``(v, load_kg)``:

``method="nearest"``
    the design of the nearest grid point, unchanged (nearest per axis; ties go to the lower
    grid value).  Its nominal model is that grid point's plant.
``method="bilinear"`` (default)
    the nominal model is the family plant at ``(v, load_kg)`` itself (evaluated from the
    physical parameters, :func:`~forklift_ftc.forklift.family.family_plant`), and the design
    freedoms are interpolated bilinearly between the (up to) four surrounding grid designs:

    * observer: the healthy-sensor gain ``Lo`` (n x |Hs|, theory §4.3 step 2);
      ``design_observer(plant, monitored, dt=dt, Lo=Lo, **observer_options)`` on the point's own
      plant then runs steps 3-7 of Algorithm A (``L_ES``, ``L``, ``P``, ``D``, ``Dt``, ``Wf`` per
      ``fhat_mode``) and every check of a grid design (``Lambda_o = eig(A + a_f Lo C_h)``, which
      must be Hurwitz and is close to, not equal to, the grid's poles; ``P Fb = Cb^T D^T``,
      ``P > 0``, Lyapunov inequality, sampled error system at ``dt``, loop gain, adaptive-law
      settings), and designs the threshold and the parity relations the options ask for, so the
      scheduled observer is the design ``design_observer`` reports with the same options;
    * controller: ``K0`` and ``K``; :func:`~forklift_ftc.design.controller.design_controller`
      is then called with these explicit gains on the point's plant, which recomputes
      ``A_s = A - B K0``, ``N0`` (unit DC gain to delta on the point's model), ``B_s`` and
      re-runs every check of theory §5 (A_s and A_s - B K Hurwitz, faulty loops).

    If any check fails, :meth:`~ScheduledDesign.at` falls back and says so in
    :attr:`ScheduledPoint.note` (and in the report's failed check): with the schedule's
    ``fallback="nearest"`` (default) to the nearest grid design; with ``fallback="point"`` to the
    designs made at the point itself (``design_observer`` and ``design_controller`` on the point's
    plant with the schedule's options, as at a grid point: method ``"point"``), and to the nearest
    grid design only where those fail too.  "point" keeps the designs' model the truth's
    everywhere (what a run across the envelope wants, :mod:`forklift_ftc.sim.envelope`);
    "nearest" keeps every design one of a finite table (what an ECU's lookup table holds).  The same happens
    for grid observers that are not Algorithm A designs (no ``Lo`` to interpolate).  At a grid point
    the grid design is returned unchanged (``method == "grid"``).

For a run at constant ``(v, load_kg)`` the scheduled design is picked once, before the
simulation starts, and stays fixed for the whole run.  A run whose speed or load changes follows
an operating profile with :func:`~forklift_ftc.sim.envelope.simulate_envelope` (theory §6.2): the
schedule is its family (``plant_at`` for the truth, ``at`` for the designs), sampled once per
scheduling period, every state carried from one period to the next.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass

import numpy as np

from .._validate import as_float, as_vector
from ..errors import ArgumentTypeError, DesignError, ParameterError
from ..design.controller import ControllerDesign, design_controller
from ..design.observer import ObserverDesign, design_observer
from ..design.options import ControllerOptions, DesignOptions, ObserverOptions
from ..design.report import Check, DesignReport
from ..models.plant import LinearPlant
from .family import family_plant, forklift_params

__all__ = ["design_schedule", "ScheduledDesign", "ScheduledPoint", "observer_from_gain",
           "DEFAULT_SCHEDULE_SPEEDS", "DEFAULT_SCHEDULE_LOADS", "SCHEDULE_METHODS", "SCHEDULE_FALLBACKS"]

#: Default grid of the schedule: speeds [m/s] (step 0.5) and loads [kg] (step 875).  A coarser
#: grid (e.g. speeds 1, 2, 3, 4) makes bilinear K0 interpolation fail more often for the light
#: truck at low speed, where the pole-placement gains change fastest.
DEFAULT_SCHEDULE_SPEEDS = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
DEFAULT_SCHEDULE_LOADS = (0.0, 875.0, 1750.0, 2625.0, 3500.0)
SCHEDULE_METHODS = ("bilinear", "nearest")
#: what :meth:`ScheduledDesign.at` does where the bilinear designs fail a check
SCHEDULE_FALLBACKS = ("nearest", "point")
#: controller options that choose the gains (dropped when the gains are interpolated)
_GAIN_OPTIONS = ("reference_poles", "error_poles", "K0", "K")


@dataclass(frozen=True, eq=False)
class ScheduledPoint:
    """The designs selected for one operating point by :meth:`ScheduledDesign.at`.

    Attributes
    ----------
    v : float                  speed [m/s]
    load_kg : float            cargo mass [kg]
    plant : LinearPlant        nominal model of the designs (what ``Scenario.plant`` must be)
    observer : ObserverDesign
    controller : ControllerDesign
    method : str               what was used: "grid", "bilinear", "point" or "nearest"
    requested : str            what was asked: "bilinear" or "nearest"
    corners : tuple of ((float, float), float)
        Grid points ``(v_i, load_j)`` and their bilinear weights (sum 1); one entry for "grid" /
        "nearest".
    note : str                 why a fallback happened ("" otherwise)
    report : DesignReport      checks of the selected designs at this point
    """

    v: float
    load_kg: float
    plant: LinearPlant
    observer: ObserverDesign
    controller: ControllerDesign
    method: str
    requested: str
    corners: tuple
    note: str
    report: DesignReport

    @property
    def fell_back(self) -> bool:
        """True when bilinear interpolation was asked for but a check failed (the point's own
        designs or the nearest grid design used)."""
        return self.requested == "bilinear" and self.method in ("nearest", "point")


@dataclass(frozen=True, eq=False)
class ScheduledDesign:
    """Observer and controller designs on a grid of speeds x loads (frozen).

    Attributes
    ----------
    speeds : tuple of float, shape (nv,)     grid speeds [m/s], increasing
    loads : tuple of float, shape (nl,)      grid loads [kg], increasing
    monitored : tuple                        monitored sensors (names or indices, as given)
    dt : float                               step the observers were designed for [s]
    aligning_sign : float                    +1 printed / -1 physical steering row (theory §1.3)
    family_options : dict                    keyword options of ``forklift_params``
    observer_options, controller_options : dict   options used at every grid point
    plants : tuple of tuple of LinearPlant, [i][j] = (speeds[i], loads[j])
    observers : tuple of tuple of ObserverDesign, same indexing
    controllers : tuple of tuple of ControllerDesign, same indexing
    fallback : {"nearest", "point"}          where bilinear designs fail (module text)
    """

    speeds: tuple
    loads: tuple
    monitored: tuple
    dt: float
    aligning_sign: float
    family_options: dict
    observer_options: dict
    controller_options: dict
    plants: tuple
    observers: tuple
    controllers: tuple
    fallback: str = "nearest"

    def with_fallback(self, fallback: str) -> "ScheduledDesign":
        """This schedule with another ``fallback`` (module text); the grid designs are shared."""
        if fallback not in SCHEDULE_FALLBACKS:
            raise ParameterError(f"fallback must be one of {SCHEDULE_FALLBACKS}, got {fallback!r}")
        return dataclasses.replace(self, fallback=fallback)

    @property
    def shape(self) -> tuple[int, int]:
        """``(nv, nl)``."""
        return len(self.speeds), len(self.loads)

    def plant_at(self, v: float, load_kg: float) -> LinearPlant:
        """The family plant at ``(v, load_kg)`` with the schedule's sign and family options."""
        return family_plant(v, load_kg, aligning_sign=self.aligning_sign, H=self.plants[0][0].H,
                            **self.family_options)

    def grid_point(self, i: int, j: int) -> ScheduledPoint:
        """The designs of grid point ``(speeds[i], loads[j])``, unchanged."""
        nv, nl = self.shape
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < nv:
            raise ParameterError(f"i must be a speed index in 0..{nv - 1}, got {i!r}")
        if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < nl:
            raise ParameterError(f"j must be a load index in 0..{nl - 1}, got {j!r}")
        obs, ctrl = self.observers[i][j], self.controllers[i][j]
        rep = DesignReport(title=f"grid design at v = {self.speeds[i]:g} m/s, load = {self.loads[j]:g} kg",
                           checks=tuple(obs.report.checks) + tuple(ctrl.report.checks),
                           quantities={"corners": [((self.speeds[i], self.loads[j]), 1.0)]})
        return ScheduledPoint(v=self.speeds[i], load_kg=self.loads[j], plant=self.plants[i][j], observer=obs,
                              controller=ctrl, method="grid", requested="grid",
                              corners=(((self.speeds[i], self.loads[j]), 1.0),), note="", report=rep)

    def at(self, v: float, load_kg: float, *, method: str = "bilinear") -> ScheduledPoint:
        """Designs for the operating point ``(v, load_kg)`` (see the module docstring).

        Parameters
        ----------
        v : float
            Speed [m/s], within ``[speeds[0], speeds[-1]]`` (no extrapolation).
        load_kg : float
            Cargo [kg], within ``[loads[0], loads[-1]]``.
        method : {"bilinear", "nearest"}

        Returns
        -------
        ScheduledPoint

        Raises
        ------
        ParameterError
            ``v`` or ``load_kg`` outside the grid, or an unknown ``method``.
        """
        if method not in SCHEDULE_METHODS:
            raise ParameterError(f"method must be one of {SCHEDULE_METHODS}, got {method!r}")
        v = as_float("v", v)
        load_kg = as_float("load_kg", load_kg)
        (iv, tv), (jl, tl) = _locate("v", v, self.speeds, "m/s"), _locate("load_kg", load_kg, self.loads, "kg")
        near = (iv + (1 if tv > 0.5 else 0), jl + (1 if tl > 0.5 else 0))
        corners = []
        for di, wv in ((0, 1.0 - tv), (1, tv)):
            for dj, wl in ((0, 1.0 - tl), (1, tl)):
                w = wv * wl
                if w > 0.0:
                    corners.append(((iv + di, jl + dj), w))
        if len(corners) == 1:
            (i, j), _ = corners[0]
            out = self.grid_point(i, j)
            out = _replace(out, requested=method)
        elif method == "nearest":
            out = _replace(self.grid_point(*near), v=v, load_kg=load_kg, method="nearest", requested="nearest")
        else:
            out = self._interpolate(v, load_kg, corners, near)
        return out

    # ------------------------------------------------------------------------------------------
    def _interpolate(self, v, load_kg, corners, near) -> ScheduledPoint:
        wsum = sum(w for _, w in corners)
        weights = [((self.speeds[i], self.loads[j]), w / wsum) for (i, j), w in corners]
        plant = self.plant_at(v, load_kg)
        if not all(getattr(self.observers[i][j], "method", "A") == "A"
                   and "Lo_columns_healthy" in self.observers[i][j].report.quantities for (i, j), _ in corners):
            return self._fallback(v, load_kg, weights, near, "observer: the grid observers are not Algorithm A "
                                  "designs, whose gain Lo is what gets interpolated")
        Lo = sum(w * self.observers[i][j].report.quantities["Lo_columns_healthy"] for (i, j), w in corners) / wsum
        K0 = sum(w * self.controllers[i][j].K0 for (i, j), w in corners) / wsum
        K = sum(w * self.controllers[i][j].K for (i, j), w in corners) / wsum
        title = f"bilinear design at v = {v:g} m/s, load = {load_kg:g} kg"
        obs, obs_fail = _observer_at(plant, self.monitored, Lo, dt=self.dt, options=self.observer_options)
        ctrl, ctrl_fail = None, ""
        if not obs_fail:
            opts = {k: val for k, val in self.controller_options.items() if k not in _GAIN_OPTIONS}
            opts.setdefault("monitored", self.monitored)
            try:
                ctrl = design_controller(plant, K0=K0, K=K, **opts)
            except DesignError as exc:
                ctrl_fail = f"controller: {exc}"
        fail = obs_fail or ctrl_fail
        if fail:
            return self._fallback(v, load_kg, weights, near, fail)
        rep = DesignReport(title=title, checks=tuple(obs.report.checks) + tuple(ctrl.report.checks),
                           quantities={"corners": weights,
                                       "max_abs_A_minus_nearest_grid_A": float(np.abs(
                                           plant.A - self.plants[near[0]][near[1]].A).max())})
        return ScheduledPoint(v=v, load_kg=load_kg, plant=plant, observer=obs, controller=ctrl, method="bilinear",
                              requested="bilinear", corners=tuple(weights), note="", report=rep)

    def _fallback(self, v, load_kg, weights, near, fail) -> ScheduledPoint:
        if self.fallback == "point":
            own = self._designed_at(v, load_kg, weights, fail)
            if own is not None:
                return own
        base = self.grid_point(*near)
        note = (f"bilinear interpolation failed at v = {v:g} m/s, load = {load_kg:g} kg ({fail}); fell back "
                f"to the nearest grid design (v = {self.speeds[near[0]]:g} m/s, "
                f"load = {self.loads[near[1]]:g} kg)")
        fb = Check("bilinear interpolation meets the design contract", False, fail, "every check passes",
                   "§4.3, §5", note)
        rep = DesignReport(title=f"nearest grid design (fallback) for v = {v:g} m/s, load = {load_kg:g} kg",
                           checks=(fb,) + tuple(base.report.checks),
                           quantities={"corners": weights, "nearest": (self.speeds[near[0]], self.loads[near[1]])})
        return _replace(base, v=v, load_kg=load_kg, method="nearest", requested="bilinear", note=note,
                        report=rep)

    def _designed_at(self, v, load_kg, weights, fail) -> ScheduledPoint | None:
        """The designs made at ``(v, load_kg)`` itself (as at a grid point), or None where they fail."""
        plant = self.plant_at(v, load_kg)
        try:
            obs = design_observer(plant, self.monitored, dt=self.dt, **self.observer_options)
            ctrl = design_controller(plant, monitored=self.monitored, **self.controller_options)
        except DesignError:
            return None
        note = (f"bilinear interpolation failed at v = {v:g} m/s, load = {load_kg:g} kg ({fail}); designed at "
                "the point itself")
        fb = Check("bilinear interpolation meets the design contract", False, fail, "every check passes",
                   "§4.3, §5", note)
        rep = DesignReport(title=f"designs at v = {v:g} m/s, load = {load_kg:g} kg (fallback)",
                           checks=(fb,) + tuple(obs.report.checks) + tuple(ctrl.report.checks),
                           quantities={"corners": weights})
        return ScheduledPoint(v=v, load_kg=load_kg, plant=plant, observer=obs, controller=ctrl, method="point",
                              requested="bilinear", corners=tuple(weights), note=note, report=rep)

    def failed_checks(self) -> list[tuple[float, float, str]]:
        """``(v, load_kg, check name)`` of every grid check that did not pass.

        Only checks that do not raise can appear (e.g. the faulty-loop check of theory §5.5 when
        ``controller_options`` holds ``check_faulty_loops=False``).
        """
        out = []
        for i, v in enumerate(self.speeds):
            for j, lk in enumerate(self.loads):
                for c in self.observers[i][j].report.checks + self.controllers[i][j].report.checks:
                    if not c.passed:
                        out.append((v, lk, c.name))
        return out


def _replace(point: ScheduledPoint, **changes) -> ScheduledPoint:
    return dataclasses.replace(point, **changes)


def _locate(name: str, x: float, grid: tuple, unit: str) -> tuple[int, float]:
    """Interval index and fraction of ``x`` in an increasing ``grid`` (no extrapolation)."""
    lo, hi = grid[0], grid[-1]
    tol = 1e-12 * max(1.0, abs(hi))
    if not lo - tol <= x <= hi + tol:
        raise ParameterError(f"{name} must lie within the schedule grid [{lo:g}, {hi:g}] {unit} (no "
                             f"extrapolation), got {x:g}")
    if len(grid) == 1:
        return 0, 0.0
    x = min(max(x, lo), hi)
    i = int(np.searchsorted(grid, x, side="right")) - 1
    i = min(max(i, 0), len(grid) - 2)
    t = (x - grid[i]) / (grid[i + 1] - grid[i])
    if abs(t) <= 1e-12:
        t = 0.0
    elif abs(t - 1.0) <= 1e-12:
        t = 1.0
    return i, float(t)


def _observer_at(plant: LinearPlant, monitored, Lo, *, dt: float, options: dict):
    """``(design_observer(plant, monitored, dt=dt, Lo=Lo, **options), "")``, or ``(None, why)``
    where the design fails one of its hard checks."""
    try:
        return design_observer(plant, monitored, dt=dt, Lo=Lo, **options), ""
    except DesignError as exc:
        return None, f"observer: {exc}"


def observer_from_gain(plant: LinearPlant, Lo, template: ObserverDesign, *, title: str | None = None,
                       options: dict | None = None):
    """Algorithm A steps 3-7 (theory §4.3) for a given healthy-sensor gain ``Lo``, with its checks:
    ``design_observer(plant, template.monitored, dt=template.dt, Lo=Lo, **options)``.

    Parameters
    ----------
    plant : LinearPlant
        Nominal model (n states, p sensors).
    Lo : array_like, shape (n, |Hs|)
        Gain on the healthy filtered outputs (e.g. interpolated between grid designs).
    template : ObserverDesign
        Supplies the monitored set and ``dt``, and, where ``options`` is None, the options: its
        ``a_f``, ``kappa``, adaptive law, ``J``, ``T_d``, ``theta_mode`` and ``fhat_mode`` (no
        threshold or parity options: pass ``options`` for those).
    title : str, optional
        Report title (default: that of :func:`design_observer`).
    options : dict, optional
        Keyword options of :func:`design_observer` (e.g. the schedule's ``observer_options``).

    Returns
    -------
    (ObserverDesign or None, str)
        The design and ``""``, or ``None`` and a description of the first failed check.

    Raises
    ------
    ParameterError, DimensionError
        Invalid options, or ``Lo`` not of shape (n, |Hs|).
    """
    if options is None:
        t = template
        options = {"method": "A", "a_f": t.aug.a_f, "kappa": t.kappa, "delta": t.delta, "lam": t.lam,
                   "eps_l": t.eps_l, "eta": t.eta, "rho0": t.rho0, "rho_min": t.rho_min, "rho_max": t.rho_max,
                   "J": t.J, "T_d": t.T_d, "theta_mode": t.theta_mode, "fhat_mode": t.fhat_mode}
    obs, why = _observer_at(plant, template.monitored, Lo, dt=template.dt, options=options)
    if obs is not None and title is not None:
        obs = dataclasses.replace(obs, report=dataclasses.replace(obs.report, title=title))
    return obs, why


def _grid(name: str, values, unit: str) -> tuple:
    arr = as_vector(name, values)
    if arr.size == 0:
        raise ParameterError(f"{name} is empty: expected at least one value [{unit}]")
    if np.any(np.diff(arr) <= 0):
        raise ParameterError(f"{name} must be strictly increasing, got {arr.tolist()}")
    return tuple(float(x) for x in arr)


def _options(name: str, opts, names, reserved) -> dict:
    """``opts`` (dict or None) checked against the option ``names`` (a DesignOptions class or a set)."""
    if opts is None:
        return {}
    if not isinstance(opts, dict):
        raise ArgumentTypeError(f"{name} must be a dict or None, got {type(opts).__name__}")
    if isinstance(names, type) and issubclass(names, DesignOptions):
        names.check_keys(opts, what=name, reserved=reserved, reserved_by="design_schedule itself")
        return dict(opts)
    allowed = set(names) - set(reserved)
    bad = sorted(set(opts) - allowed)
    if bad:
        taken = [b for b in bad if b in reserved]
        hint = f" ({', '.join(taken)} come(s) from design_schedule itself)" if taken else ""
        raise ParameterError(f"{name} has unknown option(s) {bad}{hint}; known: {sorted(allowed)}")
    return dict(opts)


def design_schedule(speeds=DEFAULT_SCHEDULE_SPEEDS, loads=DEFAULT_SCHEDULE_LOADS, *, monitored, dt: float,
                    observer_options: dict | None = None, controller_options: dict | None = None,
                    aligning_sign: float = 1.0, family_options: dict | None = None,
                    fallback: str = "nearest") -> ScheduledDesign:
    """Design the observer and the controller at every grid point of the forklift family.

    Parameters
    ----------
    speeds : sequence of float, shape (nv,)
        Grid speeds [m/s], strictly increasing, each valid for
        :func:`~forklift_ftc.forklift.family.forklift_params` (default 1 to 4 in steps of 0.5).
    loads : sequence of float, shape (nl,)
        Grid loads [kg], strictly increasing, in [0, 3500] (default 0 to 3500 in steps of 875).
    monitored : sequence of str or int
        Monitored sensors S (theory §2), e.g. ``("gamma", "p", "delta")``.
    dt : float
        Simulation step [s] the observers are designed for (loop-gain check, theory §4.4).
    observer_options : dict, optional
        Keyword options of :func:`design_observer` used at every point (default: theory §7).
    controller_options : dict, optional
        Keyword options of :func:`design_controller` used at every point (default: theory §7,
        with the mandatory faulty-loop check; pass ``check_faulty_loops=False`` to record a
        failing §5.5 check in the reports instead of raising).
    aligning_sign : {+1, -1}
        Aligning-torque sign of the steering row (theory §1.3).
    family_options : dict, optional
        Keyword options of ``forklift_params`` (load geometry, tyre exponent, ...).
    fallback : {"nearest", "point"}
        Where :meth:`ScheduledDesign.at`'s bilinear designs fail a check: the nearest grid design
        (default), or the designs made at the point itself (module text).

    Returns
    -------
    ScheduledDesign

    Raises
    ------
    DesignError
        A grid design fails; the message names the grid point ``(v, load_kg)``.
    ParameterError
        Invalid grid, options or operating point (e.g. a speed above the critical speed).
    """
    if fallback not in SCHEDULE_FALLBACKS:
        raise ParameterError(f"fallback must be one of {SCHEDULE_FALLBACKS}, got {fallback!r}")
    vs = _grid("speeds", speeds, "m/s")
    ls = _grid("loads", loads, "kg")
    dt = as_float("dt", dt, low=0.0, low_open=True)
    if aligning_sign not in (1, -1, 1.0, -1.0):
        raise ParameterError(f"aligning_sign must be +1 (printed) or -1 (physical), got {aligning_sign!r}")
    oopts = _options("observer_options", observer_options, ObserverOptions, ())
    copts = _options("controller_options", controller_options, ControllerOptions.names() | {"T_r", "variant"}, ())
    fopts = _options("family_options", family_options, inspect.signature(forklift_params).parameters, ("v", "load_kg"))
    if isinstance(monitored, (str, int)):
        monitored = (monitored,)
    monitored = tuple(monitored)
    plants, observers, controllers = [], [], []
    for v in vs:
        prow, orow, crow = [], [], []
        for lk in ls:
            plant = family_plant(v, lk, aligning_sign=aligning_sign, **fopts)
            try:
                obs = design_observer(plant, monitored, dt=dt, **oopts)
                ctrl = design_controller(plant, monitored=monitored, **copts)
            except DesignError as exc:
                raise DesignError(f"schedule grid point v = {v:g} m/s, load_kg = {lk:g} kg: {exc}",
                                  condition=exc.condition, details={**exc.details, "v": v, "load_kg": lk}) from None
            prow.append(plant)
            orow.append(obs)
            crow.append(ctrl)
        plants.append(tuple(prow))
        observers.append(tuple(orow))
        controllers.append(tuple(crow))
    return ScheduledDesign(speeds=vs, loads=ls, monitored=monitored, dt=dt, aligning_sign=float(aligning_sign),
                           family_options=fopts, observer_options=oopts, controller_options=copts,
                           plants=tuple(plants), observers=tuple(observers), controllers=tuple(controllers),
                           fallback=fallback)

