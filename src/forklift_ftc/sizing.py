"""Run and campaign defaults sized to a linear plant (``docs/campaigns.md``, "Defaults sized to the
plant"; scenario files: :mod:`forklift_ftc.io.config`).

The forklift's campaign defaults (a 20 s run at ``dt`` = 1e-4 s, FTC from 8 s, faults from 3-6 s, a
bias of 0.02-0.12 rad, ``J`` = 0.02, a reference of 0.1 rad) are sized to the forklift.  On a
user's plant they would be wrong by orders of magnitude in both time and size: a quadruple tank
settles in minutes, a pressure loop reads thousands of pascals.  Wherever a campaign on a linear
plant (or a scenario file on one, for its times and reference) leaves one of these keys out,
:func:`size_to_plant` derives it from the plant and its default designs, by one rule:

* ``dt`` (time): ``0.04 / (15 omega_p)`` rounded down to 1, 2 or 5 times a power of ten, with
  ``omega_p = max |eig(A)|`` (theory §4.7): the fastest observer eigenvalue of the default rule
  (``kappa = 15 omega_p``) then stays within the cap of 0.04 of the sample rate, so the sample time
  does not slow the default design down;
* the times follow the designed loop (:func:`forklift_ftc.anyplant.loop_time_constant`: ``tau``, the
  slowest decay of the observer error and of the nominal loop, designed at that ``dt``), as in the
  any-plant checks: ``T_r = 20 tau``, fault onsets uniform in ``[T_r / 5, 2 T_r / 5]`` (``4 tau`` to
  ``8 tau``), ``horizon = max(45 tau, T_r + 25 tau)``, ``log_dt`` the multiple of ``dt`` nearest
  ``tau / 50``, the reference from 0 s to the horizon; the horizon also reaches ``25 tau`` past the
  latest event a scenario gives (a fault's start or end, a reference step).  At most :data:`MAX_STEPS` samples per run:
  beyond that the times shrink together, and :attr:`Sizing.notes` says so;
* sizes follow the signals: the reference value is scaled so that the monitored sensors' fault-free
  peak is 1 sensor unit (one fault-free run without FTC over ``20 tau`` with reference 1 on the reference input
  measures it, or 1e-4, 1e-8 where that one leaves the runs' state limit; where the monitored sensors move less than 1e-3 of the largest output, the outputs'
  peak is used).  With a given reference the peak ``y_s`` of that run at the reference's largest
  value is measured instead.  The forklift's magnitudes then apply in units of ``y_s``: stuck
  values ``U(0, 0.1) y_s``, biases ``U(0.02, 0.12) y_s``, noise faults' sd ``logU(0.002, 0.02) y_s``,
  saturation limits ``U(0.02, 0.1) y_s``, drift rates ``logU(0.02, 0.2) y_s / (T_r - t_on)`` (2-20 % of
  the signal by ``T_r`` from the latest onset ``t_on``), ``J = 0.02 y_s``; gain losses (a fraction)
  and dropouts keep theirs.

Every derived value is rounded to two significant digits (the times also to whole samples), so that
the spec (and its hash, which names a campaign directory's results) does not move with the last bits
of a design on another machine.  The forklift's campaigns keep their documented defaults.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ForkliftFTCError, ParameterError

#: most samples of one run with the derived times (as :func:`forklift_ftc.anyplant.check_case`)
MAX_STEPS = 400_000
#: the keys a campaign on a linear plant may leave to :func:`size_to_plant`
SIZED_KEYS = ("dt", "horizon", "T_r", "log_dt", "reference.value", "reference.start", "reference.end",
              "faults.onset", "detection.J", "faults.magnitude.stuck", "faults.magnitude.bias",
              "faults.magnitude.drift", "faults.magnitude.noise", "faults.magnitude.saturation")
#: the forklift's default magnitudes, in units of the signal scale ``y_s`` (module text)
RELATIVE_MAGNITUDES = {
    "stuck": ("uniform", 0.0, 0.1),
    "bias": ("uniform", 0.02, 0.12),
    "noise": ("loguniform", 0.002, 0.02),
    "saturation": ("uniform", 0.02, 0.1),
}
#: drift rates: reaching this share of ``y_s`` by ``T_r`` from the latest onset
DRIFT_REACH = (0.02, 0.2)
#: the threshold, in units of ``y_s``
RELATIVE_J = 0.02


@dataclass(frozen=True)
class Sizing:
    """The plant-sized campaign defaults (module text); TOML values, as the spec file would give them.

    Attributes
    ----------
    values : dict     key of :data:`SIZED_KEYS` -> value (a number, or a distribution table)
    tau : float       the designed loop's time constant [s] (shrunk with the times where they
                      exceed MAX_STEPS samples; see notes)
    y_s : float       the signal scale [sensor unit]: the monitored sensors' fault-free peak
    omega_p : float   max |eig(A)| [rad/s]
    notes : tuple of str
    """

    values: dict
    tau: float
    y_s: float
    omega_p: float
    notes: tuple = field(default=())


def nice(x: float) -> float:
    """``x`` > 0 rounded to two significant digits."""
    return float(f"{x:.2g}")


def nice_floor_step(x: float) -> float:
    """The largest of 1, 2, 5 times a power of ten that is <= ``x`` (> 0)."""
    e = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0 ** e <= x * (1 + 1e-12):
            return float(f"{m}e{e}")
    return float(f"1e{e - 1}")            # pragma: no cover - m = 1 always fits


def _on_grid(x: float, dt: float) -> float:
    """``nice(x)`` on whole samples of ``dt`` (at least one), printed short."""
    k = max(1, round(nice(x) / dt))
    return float(f"{k * dt:.12g}")


def _largest(dist) -> float:
    """The largest |value| a reference distribution gives (its support; a normal's mean + 2 sd)."""
    lo, hi = dist.support()
    if math.isfinite(lo) and math.isfinite(hi):
        return max(abs(float(lo)), abs(float(hi)))
    mean, sd = float(getattr(dist, "mean", 0.0)), float(getattr(dist, "sd", 0.0))
    return abs(mean) + 2.0 * sd


def describe_sized(values: dict) -> str:
    """One line of the sized keys and values (``key = value``, distributions as ``U(lo, hi)``)."""
    def fmt(v):
        if isinstance(v, dict):
            tag = {"uniform": "U", "loguniform": "logU"}.get(v.get("dist"), v.get("dist"))
            return f"{tag}({v['low']:g}, {v['high']:g})"
        return f"{v:g}" if isinstance(v, float) else str(v)
    return ", ".join(f"{k} = {fmt(v)}" for k, v in values.items())


_CACHE: dict = {}


def size_to_plant(plant, monitored, *, given: dict, channel: int = 0, observer_options: dict | None = None,
                  controller_options: dict | None = None, latest_event: float = 0.0) -> Sizing:
    """The plant-sized defaults of the keys a campaign leaves out (module text).

    Parameters
    ----------
    plant : LinearPlant
    monitored : sequence of str
    given : dict
        The values the spec gives, by the key names of :data:`SIZED_KEYS` (``dt``, ``T_r``,
        ``horizon`` [s]; ``reference.value`` a distribution, ``reference.start``/``end`` [s]); the
        derived ones take them into account (the times follow a given ``dt``, the sizes a given
        reference).  A key whose value the sizing does not read (``detection.J``, a magnitude, or
        one of a fault type the campaign does not draw) may map to ``True``: it is then not sized.
    channel : int                 the reference's input index
    observer_options, controller_options : dict, optional   the spec's ``[observer]`` and
                                  ``[controller_design]`` tables (the designs that set ``tau``)
    latest_event : float          the latest finite time [s] the run must cover (0: none)

    Returns
    -------
    Sizing
        Its ``values`` holds every key of :data:`SIZED_KEYS` not in ``given``.

    Raises
    ------
    ParameterError
        Where the default designs are refused, or the fault-free loop with the reference moves no
        sensor or diverges (the caller names the keys to give instead).
    """
    from .anyplant import loop_time_constant
    from .design.controller import design_controller
    from .design.defaults import plant_frequency
    from .design.observer import design_observer
    from .sim.scenario import Scenario, Step
    from .sim.simulate import simulate

    monitored = tuple(monitored)
    obs_o, ctl_o = dict(observer_options or {}), dict(controller_options or {})
    ref_dist = given.get("reference.value")
    key = json.dumps([plant.A.tolist(), plant.B.tolist(), plant.C.tolist(),
                      None if plant.H is None else np.asarray(plant.H).tolist(), monitored, channel,
                      {k: (v.to_dict() if hasattr(v, "to_dict") else v) for k, v in given.items()},
                      obs_o, ctl_o, latest_event], sort_keys=True, default=repr)
    if key in _CACHE:
        return _CACHE[key]
    omega_p = plant_frequency(plant.A)[0]
    out, notes = {}, []
    dt = given.get("dt")
    if dt is None:
        dt = nice_floor_step(0.04 / (15.0 * omega_p))
        out["dt"] = dt
    try:
        obs = design_observer(plant, monitored, dt=dt, **{k: v for k, v in obs_o.items() if k != "uncertainty"})
        ctrl = design_controller(plant, monitored=monitored, T_r=1.0, dt=dt, **ctl_o)
    except ForkliftFTCError as exc:
        raise ParameterError(f"the default designs at dt = {dt:g} s are refused, so the times and sizes cannot "
                             f"follow them ({' '.join(str(exc).split())})") from None
    tau = loop_time_constant(obs, ctrl, dt=dt)
    T_r_given, hz_given = given.get("T_r"), given.get("horizon")
    span = max(45.0 * tau, (T_r_given if T_r_given is not None and math.isfinite(T_r_given) else 20.0 * tau) + 25 * tau)
    if hz_given is None and span / dt > MAX_STEPS:
        notes.append(f"the designed loop's times (tau = {tau:.3g} s, a horizon of {span:.3g} s) exceed "
                     f"{MAX_STEPS} samples of dt = {dt:g} s: shrunk together to fit")
        tau *= MAX_STEPS * dt / span
        span = MAX_STEPS * dt
    if hz_given is None:
        out["horizon"] = _on_grid(max(span, latest_event + 25.0 * tau), dt)
    horizon = out.get("horizon", hz_given)
    if T_r_given is None:
        out["T_r"] = min(_on_grid(20.0 * tau, dt), horizon)
    T_r = out.get("T_r", T_r_given)
    if "log_dt" not in given:
        out["log_dt"] = _on_grid(tau / 50.0, dt)
    if "reference.start" not in given:
        out["reference.start"] = 0.0
    if "reference.end" not in given:
        out["reference.end"] = math.inf
    t_sw = T_r if math.isfinite(T_r) else horizon
    if "faults.onset" not in given:
        out["faults.onset"] = {"dist": "uniform", "low": _on_grid(t_sw / 5.0, dt), "high": _on_grid(2.0 * t_sw / 5.0, dt)}
        t_on = out["faults.onset"]["high"]
    else:
        g = given["faults.onset"]
        t_on = float(g.support()[1]) if hasattr(g, "support") else t_sw      # True: not read
    r0 = out.get("reference.start", given.get("reference.start"))
    r1 = out.get("reference.end", given.get("reference.end"))

    def peak(value):
        span_p = min(horizon, r0 + 20.0 * tau)       # the step's transient (decayed to e^-20 by then)
        scn = Scenario(plant=plant, monitored=monitored, dt=dt, horizon=span_p, theta=None, T_r=math.inf,
                       reference=(Step(r0, r1, float(value), channel=channel),), controller="noftc")
        res = simulate(scn, observer=obs, controller=ctrl.with_variant("noftc"), log_every=max(1, round(tau / (50 * dt))))
        if res.status != "ok":
            raise ParameterError(f"the fault-free loop without FTC with a reference of {value:g} on input "
                                 f"{plant.input_names[channel]!r} {res.status}")
        y = np.abs(np.asarray(res.y))
        mon = [plant.sensor_index(s) for s in monitored]
        p_all, p_mon = float(y.max()), float(y[:, mon].max())
        return p_mon if p_mon >= 1e-3 * p_all else p_all

    size_keys = ["reference.value", "detection.J", "faults.magnitude.drift",
                 *(f"faults.magnitude.{t}" for t in RELATIVE_MAGNITUDES)]
    if all(k in given for k in size_keys):          # times only: no signal scale needed
        y_s = math.nan
    elif ref_dist is None:
        for v in (1.0, 1e-4, 1e-8):                 # a unit reference beyond the runs' state limit: smaller
            try:
                p1 = peak(v) / v
                break
            except ParameterError:
                if v == 1e-8:
                    raise
        if not (math.isfinite(p1) and p1 > 0):
            raise ParameterError(f"a reference on input {plant.input_names[channel]!r} moves no sensor in the "
                                 "fault-free loop")
        out["reference.value"] = nice(1.0 / p1)
        y_s = peak(out["reference.value"])
    else:
        v = _largest(ref_dist)
        y_s = peak(v) if v > 0 else 0.0
        if not (math.isfinite(y_s) and y_s > 0):
            raise ParameterError(f"the given reference (largest {v:g}) moves no sensor in the fault-free loop, so "
                                 "there is no signal scale")
    for t, (dist, lo, hi) in RELATIVE_MAGNITUDES.items():
        k = f"faults.magnitude.{t}"
        if k not in given:
            out[k] = {"dist": dist, "low": nice(lo * y_s) if lo > 0 else 0.0, "high": nice(hi * y_s)}
    if "faults.magnitude.drift" not in given:
        gap = max(t_sw - t_on, dt)
        out["faults.magnitude.drift"] = {"dist": "loguniform", "low": nice(DRIFT_REACH[0] * y_s / gap),
                                         "high": nice(DRIFT_REACH[1] * y_s / gap)}
    if "detection.J" not in given:
        out["detection.J"] = nice(RELATIVE_J * y_s)
    sizing = Sizing(out, tau, y_s, omega_p, tuple(notes))
    if len(_CACHE) > 64:
        _CACHE.clear()
    _CACHE[key] = sizing
    return sizing
