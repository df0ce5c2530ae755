"""Offline diagnosis of a recorded truck log in any supported format (:func:`diagnose_log`).

log file --read_log--> channels --signal map--> plant units --resample--> uniform (y, u) on dt
--design_observer(dt), diagnose--> f_hat, flags (latched), the event timeline (theory §4.6.1,
each event with a type guess, :mod:`forklift_ftc.io.fault_type`), verdict;
:meth:`LogDiagnosis.write`: CSV / Parquet of the run, verdict JSON, figures and a self-contained
HTML page (:mod:`forklift_ftc.io.report`).

:func:`calibrate_logs` learns the threshold's scale from healthy logs (theory §4.14): the same
design of each log, its record cut into segments, one score per segment; :func:`apply_calibration`
makes a log's design decide with it (``diagnose_log(..., calibration=...)``, the live monitor).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..sim.scenario import known_disturbance  # noqa: F401  (re-exported: the log diagnosis' H theta(t))
from .logs import CAN_FORMATS, format_of, read_log
from .resample import ResampleReport, default_dt, resample
from .signals import SignalMap, load_signal_map

__all__ = ["LogDiagnosis", "diagnose_log", "known_disturbance", "typed_events", "sensor_verdicts", "calibrate_logs",
           "apply_calibration", "load_calibration", "log_descriptors", "calibration_summary", "DEFAULT_SEGMENT_S"]

#: length of the healthy-log segments a threshold is calibrated on [s] (theory §4.14)
DEFAULT_SEGMENT_S = 20.0


@dataclass(frozen=True, eq=False)
class LogDiagnosis:
    """The result of :func:`diagnose_log`.

    Attributes
    ----------
    diagnosis : forklift_ftc.Diagnosis  (t, f_hat, flags, rho, flag_times, sensors)
    t : (K,) the grid [s]; y : (K, p), u : (K, m) what the observer saw (plant units, NaN = dropout)
    events : list of dict ``{"sensor", "onset_s", "end_s", "cause", "type", "type_guess"}``, by onset:
        every event of the timeline (theory §4.6.1, :func:`typed_events`); ``end_s`` None: still
        active at the end of the log; cause ``"dropout"`` (the sensor's records missing, from the
        first missing sample to the first one back) or ``"threshold"`` (|f_hat| > J for T_d, ended
        by the release rule); ``type`` the guess of :func:`forklift_ftc.io.fault_type.guess_fault_type`
        from the reconstruction over the event's span, ``type_guess`` its parameters and fit quality
    report : ResampleReport
    log, signals, format, dt, sensor_names, input_names, units (plant unit per signal)
    known : (K, p) the known output disturbance H theta(t) the observer removes (zeros without theta
        or in theta mode 2)
    J, T_d : the threshold the decision tests [sensor unit] (the design's ``J``, times the
        calibrated scale with a calibration) and the persistence [s]
    design : dict, the report of :func:`forklift_ftc.sim.diagnose.design_for_log` (the gain chosen
        for the log, the noise and where it came from, the decision smoothing; theory §4.13)
    calibration : dict or None, the calibrated threshold the decision used (:func:`apply_calibration`:
        file, scale, statement, the warnings where the log lies outside the calibrated ranges)
    """

    diagnosis: object
    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    events: list
    report: ResampleReport
    log: str
    signals: str
    format: str
    dt: float
    sensor_names: tuple
    input_names: tuple
    units: dict
    read_info: dict
    known: np.ndarray = None
    J: float = None
    T_d: float = None
    design: dict = None
    calibration: dict = None

    @property
    def flag_times(self) -> dict:
        return {s: (None if not np.isfinite(ft) else float(ft))
                for s, ft in zip(self.diagnosis.sensors, self.diagnosis.flag_times)}

    def faulty(self) -> list[str]:
        """The sensors whose flag latched (their first event; the FTC's decision, theory §4.6)."""
        return self.diagnosis.faulty()

    def verdicts(self) -> dict:
        """Per monitored sensor its verdict line (:func:`sensor_verdicts`)."""
        return sensor_verdicts(self.diagnosis.sensors, self.events)

    def to_dict(self) -> dict:
        """The JSON verdict: flags (latch times), faulty (latched sensors), events (the timeline),
        verdicts (one line per sensor), max |f_hat|, the timeline's rules, resampling report, the
        log's design and the calibration (None without one)."""
        from ..sim.diagnose import log_design_json

        d = self.diagnosis
        info = {k: v for k, v in self.read_info.items() if k not in ("available", "messages")}
        return {"log": self.log, "signals": self.signals, "format": self.format, "dt": self.dt,
                "samples": int(self.t.size), "flags": self.flag_times, "faulty": self.faulty(),
                "events": self.events, "verdicts": self.verdicts(), "timeline": d.rule.to_dict(),
                "max_abs_fhat": {s: float(np.nanmax(np.abs(d.f_hat[:, j]))) if d.f_hat.size else None
                                 for j, s in enumerate(d.sensors)},
                "units": self.units, "read": info, "resampling": self.report.to_dict(),
                "design": log_design_json(self.design), "calibration": self.calibration}

    def to_dataframe(self):
        """The run: t, ``y_<sensor>``, ``u_<input>`` as the observer saw them, then ``fhat_``,
        ``flag_`` (latched), ``active_`` (an event of the timeline is active), ``rho_`` per monitored
        sensor."""
        from ..runtime.events import active_mask

        import pandas as pd

        cols = {f"y_{s}": self.y[:, i] for i, s in enumerate(self.sensor_names)}
        cols.update({f"u_{s}": self.u[:, i] for i, s in enumerate(self.input_names)})
        d = self.diagnosis
        act = active_mask(self.events, d.sensors, d.t)
        for j, s in enumerate(d.sensors):
            cols[f"fhat_{s}"] = d.f_hat[:, j]
            cols[f"flag_{s}"] = d.flags[:, j].astype(bool)
            cols[f"active_{s}"] = act[:, j]
            cols[f"rho_{s}"] = d.rho[:, j]
        return pd.DataFrame(cols, index=pd.Index(self.t, name="t"))

    def write(self, out, *, figures: bool = True) -> dict:
        """Write into the folder ``out``: ``diagnosis.csv`` and ``diagnosis.parquet`` (the run, the same
        columns), ``verdict.json``, and unless ``figures=False`` ``timeline.png`` (the events per
        sensor), ``fhat.png`` (f_hat per monitored sensor with ±J and the flags), ``signals.png``
        (the measured signals) and ``report.html`` (one self-contained page: verdict, timeline,
        events, resampling report, the figures inlined).  Returns ``{"csv", "parquet", "json"[,
        "timeline_png", "fhat_png", "signals_png", "html"]}`` -> path."""
        import json

        from .report import write_field_report

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"csv": out / "diagnosis.csv", "parquet": out / "diagnosis.parquet", "json": out / "verdict.json"}
        df = self.to_dataframe()
        df.to_csv(paths["csv"])
        df.to_parquet(paths["parquet"])
        paths["json"].write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        if figures:
            paths.update(write_field_report(self, out))
        return paths


def typed_events(diag, y, sensor_names, known=None) -> list:
    """The events of a diagnosis' timeline (:attr:`forklift_ftc.Diagnosis.events`, theory §4.6.1) as
    JSON-ready dicts ``{"sensor", "onset_s", "end_s", "cause", "type", "type_guess"}``, each typed by
    :func:`~forklift_ftc.io.fault_type.guess_fault_type` over its own span: from the onset for up to
    2 s, cut at the start of the release hold of an event that ended (where the reconstruction fell
    below the release level) or at its end; a dropout is typed ``dropout``.

    Parameters
    ----------
    diag : Diagnosis
    y : (K, p) the sensors as the observer saw them (NaN = missing), on ``diag.t``
    sensor_names : the plant's sensor names (the columns of ``y``)
    known : (K, p) or None, the known output disturbance H theta(t) per sensor
    """
    from .fault_type import guess_fault_type

    col = {s: i for i, s in enumerate(sensor_names)}
    j_of = {s: j for j, s in enumerate(diag.sensors)}
    out = []
    for e in diag.events:
        c, j = col[e.sensor], j_of[e.sensor]
        stop = e.quiet_s if e.quiet_s is not None else e.end_s
        window = 2.0 if stop is None else max(0.0, min(2.0, stop - e.onset_s - 0.5 * diag.rule.dt))
        g = guess_fault_type(diag.t, diag.f_hat[:, j], y[:, c], e.onset_s, window=window,
                             known=None if known is None else known[:, c])
        typ = "dropout" if e.cause == "dropout" else g["type"]
        out.append({**e.to_dict(), "type": typ, "type_guess": g})
    return out


def sensor_verdicts(sensors, events) -> dict:
    """``{sensor: line}``: what happened to each sensor, from its events
    (:func:`forklift_ftc.runtime.events.sensor_verdict`: "gamma: healthy, dropout 7.515-7.575 s",
    "p: stuck from 9.02 s")."""
    from ..runtime.events import sensor_verdict

    return {s: sensor_verdict(s, events) for s in sensors}


def resolve_design_inputs(*, scenario, plant, monitored, theta, observer_options, discretisation) -> tuple:
    """What a log's observer is designed from: ``(scenario, plant, monitored, theta, observer_options,
    discretisation)``, each given value kept, the rest from ``scenario``.

    Without a scenario and a plant: the registered default log scenario
    (:func:`~forklift_ftc.sim.scenario.default_scenario`, the paper's S1: the forklift with its
    known theta), as ``forklift-ftc diagnose`` / ``monitor`` without ``--config``.  ``plant``
    alone: no theta.  Used by :func:`diagnose_log` and :class:`forklift_ftc.io.live.Monitor`.
    """
    if scenario is None and plant is None:
        from ..sim.scenario import default_scenario

        scenario = default_scenario()
        if scenario is None:
            raise ConfigError("no scenario and no plant: give scenario=... or plant=... (no default log scenario "
                              "is registered)")
    if plant is None:
        plant = scenario.plant
        if theta is None:
            theta = scenario.theta
    if monitored is None:
        monitored = scenario.monitored if scenario is not None else None
    if not monitored:
        raise ConfigError("no monitored sensors: give monitored=... (or a scenario)")
    if observer_options is None:
        observer_options = dict(scenario.observer_options) if scenario is not None else {}
    if discretisation is None:
        discretisation = scenario.discretisation if scenario is not None else "zoh"
    return scenario, plant, monitored, theta, observer_options, discretisation


def _read_mapped(log, smap: SignalMap, plant, *, dbc, format, dt, timeout, strict_order, order_tolerance):
    """A log read through a signal map onto its grid: ``(t (K,), y (K, p), u (K, m), dt, report,
    raw log, resolved channels, format)`` (:func:`diagnose_log`'s reading)."""
    fmt = format_of(log, format if format is not None else smap.log.get("format"))
    dbc_path = dbc if dbc is not None else (smap.dbc_path() if fmt in CAN_FORMATS else None)
    if dbc is not None and fmt not in CAN_FORMATS:
        raise ConfigError(f"{log}: --dbc is only for CAN logs ({', '.join(CAN_FORMATS)}); this is a {fmt} file")
    if "dbc" in smap.log and fmt not in CAN_FORMATS:
        raise ConfigError(f"{smap.source}: [log] dbc applies to CAN logs ({', '.join(CAN_FORMATS)}), {log} is a {fmt} "
                          f"file")
    opts = {k: smap.log[k] for k in ("sep", "time_column", "time_unit", "rate") if k in smap.log}
    if opts and fmt not in ("csv", "parquet"):
        raise ConfigError(f"{smap.source}: [log] {sorted(opts)} apply to CSV / Parquet logs, this is a {fmt} file")
    raw = read_log(log, format=fmt, dbc=dbc_path, channels=smap.channels(), **opts)
    resolved = smap.resolve(plant, raw)
    rs = smap.resample
    dt = rs.get("dt") if dt is None else dt
    if dt is None:
        dt = default_dt([r.t for r in resolved])
    sensors = {r.spec.key for r in resolved if r.spec.role == "sensors"}
    tg, vals, rep = resample({r.spec.key: (r.t, r.v) for r in resolved}, dt, sensors=sensors,
                             timeout=rs.get("timeout") if timeout is None else timeout,
                             strict_order=bool(rs.get("strict_order", False) if strict_order is None else strict_order),
                             order_tolerance=float(rs.get("order_tolerance", 0.0) if order_tolerance is None
                                                   else order_tolerance), source=str(log),
                             **{k: rs[k] for k in ("max_rate_ratio", "max_empty_fraction") if k in rs},
                             labels={r.spec.key: f"channel {r.spec.channel!r} ({r.spec.key}"
                                     + (f", delay {r.spec.delay:g} s" if r.spec.delay else "") + ")"
                                     for r in resolved})
    empty = raw.info.get("empty_cells", {})
    for r in resolved:
        rep.channels[r.spec.key] = {"channel": r.spec.channel, "log_unit": r.log_unit, "plant_unit": r.plant_unit,
                                    "factor": r.factor, "delay_s": r.spec.delay, **rep.channels[r.spec.key],
                                    "empty_cells": int(empty.get(r.spec.channel, 0))}
    y = np.column_stack([vals[f"sensors.{s}"] for s in plant.sensor_names])
    u = np.column_stack([vals[f"inputs.{s}"] for s in plant.input_names])
    return tg, y, u, float(dt), rep, raw, resolved, fmt


def diagnose_log(log, signals, *, scenario=None, plant=None, monitored=None, observer_options=None, theta=None,
                 dbc=None, format=None, dt=None, timeout=None, strict_order=None, order_tolerance=None,
                 input_hold: str = "zoh", discretisation: str | None = None, calibration=None) -> LogDiagnosis:
    """Diagnose a recorded log: read it (any format of :mod:`forklift_ftc.io.logs`), map its channels
    onto the plant's sensors and inputs (:mod:`forklift_ftc.io.signals`), resample onto ``dt``
    (:mod:`forklift_ftc.io.resample`), design the observer for ``dt`` and run it.

    Parameters
    ----------
    log : path of the log file.
    signals : path of a signal-map TOML or a :class:`SignalMap`.
    scenario : Scenario, optional
        Gives plant, monitored sensors, observer options, theta, the discretisation and its
        calibration.  Without it and without ``plant``: the paper's S1 scenario (the forklift with
        its known theta), as ``forklift-ftc diagnose`` without ``--config``.
    plant, monitored, observer_options, theta : override the scenario's (``plant`` alone: no theta).
    dbc, format : override the map's ``[log]`` table.
    dt, timeout, strict_order, order_tolerance : override the map's ``[resample]`` table; ``dt``
        default: the median record interval of the fastest mapped channel (3 significant digits).
    input_hold, discretisation : as :func:`forklift_ftc.diagnose`.
    calibration : ThresholdCalibration or the path of its file, optional
        Decide with the threshold calibrated on healthy logs (theory §4.14, :func:`calibrate_logs`;
        default: the scenario's ``calibration``); the verdict's ``"calibration"`` says which, and
        where this log lies outside the ranges it was calibrated on.
    """
    from ..sim.diagnose import design_for_log, diagnose

    smap = signals if isinstance(signals, SignalMap) else load_signal_map(signals)
    _, plant, monitored, theta, observer_options, discretisation = resolve_design_inputs(
        scenario=scenario, plant=plant, monitored=monitored, theta=theta, observer_options=observer_options,
        discretisation=discretisation)
    smap.check_plant(plant)
    if calibration is None and scenario is not None:
        calibration = getattr(scenario, "calibration", None)
    calibration = load_calibration(calibration)           # a bad file fails before the log is read
    tg, y, u, dt, rep, raw, resolved, fmt = _read_mapped(log, smap, plant, dbc=dbc, format=format, dt=dt,
                                                         timeout=timeout, strict_order=strict_order,
                                                         order_tolerance=order_tolerance)
    obs, design_info = design_for_log(plant, tuple(monitored), dt=dt, observer_options=observer_options,
                                      y=y, u=u, noise_sd=smap.noise_sd(plant),
                                      loop_dt=None if scenario is None else scenario.dt, theta=theta,
                                      discretisation=discretisation)
    obs, cal = apply_calibration(obs, calibration, descriptors=log_descriptors(
        plant, obs.monitored_names, dt=dt, y=y, u=u, noise_sd=design_info["noise_sd"]))
    diag = diagnose(obs, y, u, theta=theta, t0=float(tg[0]), discretisation=discretisation, input_hold=input_hold)
    units = {r.spec.target: r.plant_unit for r in resolved}
    known = known_disturbance(plant, theta, tg, obs.theta_mode)
    from ..design.calibration import decision_scale

    return LogDiagnosis(diagnosis=diag, t=tg, y=y, u=u, events=typed_events(diag, y, plant.sensor_names, known),
                        report=rep, log=str(log), signals=smap.source, format=fmt, dt=dt,
                        sensor_names=tuple(plant.sensor_names), input_names=tuple(plant.input_names), units=units,
                        read_info=dict(raw.info), known=known, J=decision_scale(obs) * float(obs.J),
                        T_d=float(obs.T_d), design=design_info, calibration=cal)


# ----------------------------------------------------------------------------------------------
# thresholds calibrated on healthy logs (theory §4.14)

def log_descriptors(plant, monitored, *, dt: float, y, u, noise_sd=None) -> dict:
    """What a calibration's ranges hold of a log (or a segment of one), each as a list of values:

    ``dt`` the sample time [s]; ``noise_sd.<sensor>`` the noise the design used (given or
    estimated, theory §4.13) per sensor [sensor unit]; ``abs_u.<input>`` [0, max |u|] per input and
    ``abs_y.<sensor>`` [0, max |y|] per monitored sensor [plant unit] (from 0: a log quieter than
    the calibration logs lies inside them).

    Parameters
    ----------
    plant : LinearPlant; monitored : sequence of sensor names
    dt : float [s]; y : (K, p), u : (K, m) in plant units (NaN = dropout); noise_sd : (p,) or None
    """
    Y = np.asarray(y, dtype=float)
    U = np.asarray(u, dtype=float).reshape(Y.shape[0], -1)
    out = {"dt": [float(dt)]}
    if noise_sd is not None:
        sd = np.broadcast_to(np.asarray(noise_sd, dtype=float), (plant.n_sensors,))
        out.update({f"noise_sd.{s}": [float(v)] for s, v in zip(plant.sensor_names, sd)})

    def peak(col):
        col = np.abs(col[np.isfinite(col)])
        return [0.0, float(col.max())] if col.size else []

    out.update({f"abs_u.{s}": peak(U[:, j]) for j, s in enumerate(plant.input_names)})
    idx = {s: i for i, s in enumerate(plant.sensor_names)}
    out.update({f"abs_y.{s}": peak(Y[:, idx[s]]) for s in monitored})
    return out


def load_calibration(calibration) -> tuple:
    """``(ThresholdCalibration or None, its file or None)`` of a calibration given as an object, the
    path of its file or a ``(calibration, file)`` pair (this function's own result, passed on)."""
    from ..design.calibration import ThresholdCalibration
    from ..errors import ArgumentTypeError

    if calibration is None:
        return None, None
    if (isinstance(calibration, tuple) and len(calibration) == 2
            and (calibration[0] is None or isinstance(calibration[0], ThresholdCalibration))):
        return calibration
    if isinstance(calibration, (str, Path)):
        return ThresholdCalibration.load(calibration), str(calibration)
    if isinstance(calibration, ThresholdCalibration):
        return calibration, None
    raise ArgumentTypeError(f"calibration must be a ThresholdCalibration, a file path or None, got "
                            f"{type(calibration).__name__}")


def apply_calibration(observer, calibration, *, descriptors=None) -> tuple:
    """``observer`` deciding with a calibrated threshold (theory §4.14), and the entry that records it.

    Parameters
    ----------
    observer : ObserverDesign (the log's design, :func:`forklift_ftc.sim.diagnose.design_for_log`)
    calibration : ThresholdCalibration, the path of its file (``forklift-ftc calibrate``), what
        :func:`load_calibration` returned, or None
    descriptors : dict, optional, the data's :func:`log_descriptors`: checked against the ranges
        the calibration covered (:meth:`ThresholdCalibration.check_range`)

    Returns
    -------
    (ObserverDesign, dict or None)
        The design (unchanged without a calibration) and ``{"file" (None: given as an object),
        "source" (the data it was learnt from), "scale", "shape", "alpha", "mode", "delta", "n", "k",
        "unit", "unit_s", "statement", "warnings"}`` (None without one).

    Raises
    ------
    ConfigError
        The file cannot be read, or the calibration is for another kind of threshold or other
        sensors than the design's (the message names the file).
    """
    from ..design.calibration import with_calibration
    from ..errors import ParameterError

    cal, file = load_calibration(calibration)
    if cal is None:
        return observer, None
    try:
        obs = with_calibration(observer, cal)
    except ParameterError as exc:
        raise ConfigError(f"{file or 'the calibration'}: {exc}") from None
    warns = cal.check_range(**descriptors) if descriptors else []
    cus = getattr(observer, "decision_cusum", None)
    if cus is not None and any(h > 0 for h in cus):
        warns = warns + ["the log design's sequential decision (theory §4.13) is off: the calibration's score is the "
                         "persistence rule's"]
    entry = {"file": file, "source": cal.source, "scale": cal.scale, "shape": cal.shape, "alpha": cal.alpha, "mode": cal.mode,
             "delta": cal.delta, "n": cal.n, "k": cal.k, "unit": cal.unit, "unit_s": cal.unit_s,
             "statement": cal.statement(), "warnings": warns}
    return obs, entry


def calibration_summary(entry: dict | None) -> str:
    """One line on a calibration entry (:func:`apply_calibration`): the file, the statement and the
    ranges the data leaves ("" without a calibration)."""
    if not entry:
        return ""
    line = "calibrated threshold" + (f" ({entry['file']})" if entry.get("file") else "") + f": {entry['statement']}"
    w = entry.get("warnings") or []
    return line + ("" if not w else "; outside the calibration: " + " | ".join(w))


def _segments_needed(alpha, mode, delta) -> int:
    """The fewest calibration units for which :func:`conformal_rank` finds a rank."""
    from ..design.calibration import conformal_rank
    from ..errors import DesignError

    def ok(n):
        try:
            conformal_rank(n, alpha, mode=mode, delta=delta)
            return True
        except DesignError:
            return False

    hi = 1
    while not ok(hi):
        hi *= 2
    lo = hi // 2                                 # ok(lo) is False (or lo = 0)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def calibrate_logs(logs, signals=None, *, segment_s: float = DEFAULT_SEGMENT_S, alpha: float = 0.01,
                   mode: str = "pac", delta: float = 0.05, scenario=None, plant=None, monitored=None,
                   observer_options=None, theta=None, dbc=None, format=None, dt=None, timeout=None,
                   strict_order=None, order_tolerance=None, input_hold: str = "zoh",
                   discretisation: str | None = None):
    """Calibrate the detection threshold on healthy logs (theory §4.14).

    Each log is read and diagnosed as :func:`diagnose_log` does it (with ``signals``; without: a
    CSV log of the layout ``t, y_<sensor>, u_<input>``, as ``forklift-ftc diagnose --log`` without
    ``--signals``): the default design of the log (theory §4.13, its own noise and smoothing), run
    over every sample.  Its record is cut into consecutive segments of ``segment_s`` from its first
    sample (a shorter tail is dropped; the calibration's ``source`` says how much); each segment's
    score (:func:`forklift_ftc.design.calibration.run_score`) takes only the persistence windows
    inside it and leaves out the samples the decision does not test (a dropout, the settling after
    it, a parity relation's warm-up: :func:`forklift_ftc.runtime.events.untested_mask`).  The
    scale is the conformal rank of the segment scores
    (:func:`forklift_ftc.design.calibration.calibrate_threshold`, ``unit="segment"``); the ranges
    are the segments' :func:`log_descriptors` (the noise estimated per segment, where a segment
    holds one of :func:`~forklift_ftc.sim.diagnose.estimate_noise`'s windows, else the log's).

    Parameters
    ----------
    logs : path or sequence of paths of healthy logs (no sensor fault anywhere in them)
    signals : signal-map TOML path or :class:`SignalMap`, or None (CSV logs of the plain layout)
    segment_s : float, the length of a calibration unit [s] (default 20 s)
    alpha, mode, delta : the stated false-alarm probability per segment and its form ("pac":
        with probability ``1 - delta`` over the calibration logs; "marginal": on average)
    scenario, plant, monitored, observer_options, theta, dbc, format, dt, timeout, strict_order,
    order_tolerance, input_hold, discretisation : as :func:`diagnose_log` (pass the same as the
    diagnosis that will use the calibration: the design must be the same)

    Returns
    -------
    ThresholdCalibration

    Raises
    ------
    DesignError
        Too few segments for ``alpha`` (and ``delta``): the message says how many segments (hours
        of healthy log) are needed.
    """
    from .._validate import as_float
    from ..design.calibration import calibrate_threshold, persistence_samples, run_score
    from ..errors import DesignError, ParameterError
    from ..runtime.events import untested_mask
    from ..sim.diagnose import design_for_log, diagnose, estimate_noise

    paths = [logs] if isinstance(logs, (str, Path)) else list(logs)
    if not paths:
        raise ParameterError("logs must name at least one healthy log")
    seen = {}                                   # one file given twice would count its segments twice
    for log in paths:
        first = seen.setdefault(Path(log).resolve(), log)
        if first is not log:
            raise ParameterError(f"logs must name each healthy log once, given {first} twice"
                                 + ("" if str(first) == str(log) else f" (also as {log})"))
    segment_s = as_float("segment_s", segment_s, low=0.0, low_open=True)
    smap = None if signals is None else (signals if isinstance(signals, SignalMap) else load_signal_map(signals))
    if smap is None:
        given = [k for k, v in (("dbc", dbc), ("format", format), ("dt", dt), ("timeout", timeout),
                                ("strict_order", strict_order), ("order_tolerance", order_tolerance)) if v is not None]
        if given:
            raise ParameterError(f"{', '.join(given)} need a signal map (signals=...): a CSV log of the plain "
                                 "layout is read as it is")
    _, plant, monitored, theta, observer_options, discretisation = resolve_design_inputs(
        scenario=scenario, plant=plant, monitored=monitored, theta=theta, observer_options=observer_options,
        discretisation=discretisation)
    if smap is not None:
        smap.check_plant(plant)
    loop_dt = None if scenario is None else scenario.dt
    read = []                                   # every log read first: too few segments fail before any design
    for log in paths:
        if smap is not None:
            tg, y, u, ldt, *_ = _read_mapped(log, smap, plant, dbc=dbc, format=format, dt=dt, timeout=timeout,
                                             strict_order=strict_order, order_tolerance=order_tolerance)
            given_sd = smap.noise_sd(plant)
        else:
            from .config import load_log_csv

            tg, y, u = load_log_csv(log, plant)
            ldt, given_sd = float(tg[1] - tg[0]), None
        L = int(round(segment_s / ldt))
        read.append((log, tg, y, u, ldt, given_sd, L, tg.size // L))
    n = sum(r[-1] for r in read)
    total_h = n * segment_s / 3600.0
    if n == 0:
        raise DesignError(f"the logs hold no segment of {segment_s:g} s (each is shorter): give a shorter "
                          "segment_s (--segment) or longer logs")
    need = _segments_needed(alpha, mode, delta)
    if n < need:
        how = f"delta = {delta:g}" if mode == "pac" else "mode marginal"
        raise DesignError(f"{n} segments of {segment_s:g} s ({total_h:.3g} h of healthy log) are too few for "
                          f"alpha = {alpha:g} ({how}): need n >= {need} segments ({need * segment_s / 3600.0:.3g} h), "
                          "or a larger alpha or a shorter segment")
    scores, ranges, parts, shape, names = [], {}, [], None, None
    for log, tg, y, u, ldt, given_sd, L, nseg in read:
        obs, info = design_for_log(plant, tuple(monitored), dt=ldt, observer_options=observer_options, y=y, u=u,
                                   noise_sd=given_sd, loop_dt=loop_dt)
        if L < persistence_samples(obs.T_d, ldt) + 1:
            raise ParameterError(f"segment_s = {segment_s:g} s is shorter than the persistence window of {log} "
                                 f"({obs.T_d:g} s at dt = {ldt:g} s)")
        shape = "adaptive" if obs.threshold is not None else "fixed"
        names = tuple(obs.monitored_names)
        d = diagnose(obs, y, u, theta=theta, t0=float(tg[0]), discretisation=discretisation, input_hold=input_hold)
        skip = untested_mask(d.rule, d.missing)
        tail = (tg.size - nseg * L) * ldt
        for s in range(nseg):
            sl = slice(s * L, (s + 1) * L)
            scores.append(run_score(d.f_hat[sl], d.J[sl], dt=ldt, T_d=obs.T_d, invalid=skip[sl]))
            # the segment's own noise estimate (a segment too short for one of its windows: the log's)
            sd = info["noise_sd"] if given_sd is not None else np.where(
                (est := estimate_noise(y[sl], ldt)) > 0, est, info["noise_sd"])
            for k, v in log_descriptors(plant, names, dt=ldt, y=y[sl], u=u[sl], noise_sd=sd).items():
                ranges.setdefault(k, []).extend(v)
        parts.append(f"{Path(str(log)).name}: {nseg} segments" + (f", {tail:.3g} s tail dropped" if tail > 0 else ""))
    source = (f"{len(paths)} healthy log(s), segments of {segment_s:g} s ({'; '.join(parts)})")
    return calibrate_threshold(np.asarray(scores), alpha=alpha, mode=mode, delta=delta, sensors=names, shape=shape,
                               unit="segment", unit_s=segment_s, ranges=ranges, source=source)
