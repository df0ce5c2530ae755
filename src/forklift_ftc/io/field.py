"""Offline diagnosis of a recorded truck log in any supported format (:func:`diagnose_log`).

log file --read_log--> channels --signal map--> plant units --resample--> uniform (y, u) on dt
--design_observer(dt), diagnose--> f_hat, flags (latched), the event timeline (theory §4.6.1,
each event with a type guess, :mod:`forklift_ftc.io.fault_type`), verdict;
:meth:`LogDiagnosis.write`: CSV / Parquet of the run, verdict JSON, figures and a self-contained
HTML page (:mod:`forklift_ftc.io.report`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .logs import CAN_FORMATS, format_of, read_log
from .resample import ResampleReport, default_dt, resample
from .signals import SignalMap, load_signal_map

__all__ = ["LogDiagnosis", "diagnose_log", "known_disturbance", "typed_events", "sensor_verdicts"]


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
    J, T_d : the observer's threshold [sensor unit] and persistence [s]
    design : dict, the report of :func:`forklift_ftc.sim.diagnose.design_for_log` (the gain chosen
        for the log, the noise and where it came from, the decision smoothing; theory §4.13)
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
        verdicts (one line per sensor), max |f_hat|, the timeline's rules, resampling report."""
        from ..sim.diagnose import log_design_json

        d = self.diagnosis
        info = {k: v for k, v in self.read_info.items() if k not in ("available", "messages")}
        return {"log": self.log, "signals": self.signals, "format": self.format, "dt": self.dt,
                "samples": int(self.t.size), "flags": self.flag_times, "faulty": self.faulty(),
                "events": self.events, "verdicts": self.verdicts(), "timeline": d.rule.to_dict(),
                "max_abs_fhat": {s: float(np.nanmax(np.abs(d.f_hat[:, j]))) if d.f_hat.size else None
                                 for j, s in enumerate(d.sensors)},
                "units": self.units, "read": info, "resampling": self.report.to_dict(),
                "design": log_design_json(self.design)}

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


def known_disturbance(plant, theta, t, theta_mode: int = 0) -> np.ndarray:
    """``H theta(t)`` on the grid ``t``, shape (K, p): what the observer removes from each sensor
    (zeros without theta, and in theta mode 2 where f_hat carries it)."""
    K, p = np.asarray(t).size, plant.n_sensors
    if theta is None or theta_mode == 2 or plant.n_disturbances == 0:
        return np.zeros((K, p))
    tab = theta.table(plant.n_disturbances)
    th = tab[:, 0][None, :] + tab[:, 1][None, :] * np.sin(np.outer(t, tab[:, 2]) + tab[:, 3][None, :])
    return th @ np.asarray(plant.H, dtype=float).T


def resolve_design_inputs(*, scenario, plant, monitored, theta, observer_options, discretisation) -> tuple:
    """What a log's observer is designed from: ``(scenario, plant, monitored, theta, observer_options,
    discretisation)``, each given value kept, the rest from ``scenario``.

    Without a scenario and a plant: the paper's S1 scenario (the forklift with its known theta),
    as ``forklift-ftc diagnose`` / ``monitor`` without ``--config``.  ``plant`` alone: no theta.
    Used by :func:`diagnose_log` and :class:`forklift_ftc.io.live.Monitor`.
    """
    if scenario is None and plant is None:
        from ..paper.scenarios import paper_scenario

        scenario = paper_scenario("S1")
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


def diagnose_log(log, signals, *, scenario=None, plant=None, monitored=None, observer_options=None, theta=None,
                 dbc=None, format=None, dt=None, timeout=None, strict_order=None, order_tolerance=None,
                 input_hold: str = "zoh", discretisation: str | None = None) -> LogDiagnosis:
    """Diagnose a recorded log: read it (any format of :mod:`forklift_ftc.io.logs`), map its channels
    onto the plant's sensors and inputs (:mod:`forklift_ftc.io.signals`), resample onto ``dt``
    (:mod:`forklift_ftc.io.resample`), design the observer for ``dt`` and run it.

    Parameters
    ----------
    log : path of the log file.
    signals : path of a signal-map TOML or a :class:`SignalMap`.
    scenario : Scenario, optional
        Gives plant, monitored sensors, observer options, theta and the discretisation.  Without it
        and without ``plant``: the paper's S1 scenario (the forklift with its known theta), as
        ``forklift-ftc diagnose`` without ``--config``.
    plant, monitored, observer_options, theta : override the scenario's (``plant`` alone: no theta).
    dbc, format : override the map's ``[log]`` table.
    dt, timeout, strict_order, order_tolerance : override the map's ``[resample]`` table; ``dt``
        default: the median record interval of the fastest mapped channel (3 significant digits).
    input_hold, discretisation : as :func:`forklift_ftc.diagnose`.
    """
    from ..sim.diagnose import design_for_log, diagnose

    smap = signals if isinstance(signals, SignalMap) else load_signal_map(signals)
    _, plant, monitored, theta, observer_options, discretisation = resolve_design_inputs(
        scenario=scenario, plant=plant, monitored=monitored, theta=theta, observer_options=observer_options,
        discretisation=discretisation)
    smap.check_plant(plant)
    fmt = format_of(log, format if format is not None else smap.log.get("format"))
    dbc_path = dbc if dbc is not None else (smap.dbc_path() if fmt in CAN_FORMATS else None)
    if dbc is not None and fmt not in CAN_FORMATS:
        raise ConfigError(f"{log}: --dbc is only for CAN logs ({', '.join(CAN_FORMATS)}); this is a {fmt} file")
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
                             labels={r.spec.key: f"channel {r.spec.channel!r} ({r.spec.key})" for r in resolved})
    for r in resolved:
        rep.channels[r.spec.key] = {"channel": r.spec.channel, "log_unit": r.log_unit, "plant_unit": r.plant_unit,
                                    "factor": r.factor, "delay_s": r.spec.delay, **rep.channels[r.spec.key]}
    y = np.column_stack([vals[f"sensors.{s}"] for s in plant.sensor_names])
    u = np.column_stack([vals[f"inputs.{s}"] for s in plant.input_names])
    obs, design_info = design_for_log(plant, tuple(monitored), dt=float(dt), observer_options=observer_options,
                                      y=y, u=u, noise_sd=smap.noise_sd(plant),
                                      loop_dt=None if scenario is None else scenario.dt)
    diag = diagnose(obs, y, u, theta=theta, t0=float(tg[0]), discretisation=discretisation, input_hold=input_hold)
    units = {r.spec.target: r.plant_unit for r in resolved}
    known = known_disturbance(plant, theta, tg, obs.theta_mode)
    return LogDiagnosis(diagnosis=diag, t=tg, y=y, u=u, events=typed_events(diag, y, plant.sensor_names, known),
                        report=rep, log=str(log), signals=smap.source, format=fmt, dt=float(dt),
                        sensor_names=tuple(plant.sensor_names), input_names=tuple(plant.input_names), units=units,
                        read_info=dict(raw.info), known=known, J=float(obs.J), T_d=float(obs.T_d),
                        design=design_info)
