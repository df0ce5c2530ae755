"""Signal maps: which log channel (or CAN signal) feeds which plant sensor ``y`` and input ``u``.

A signal map is a TOML file::

    [log]                      # optional: how to read the log (CLI options override)
    format = "asc"             # csv, parquet, mf4, asc, blf, candump, trc (default: the suffix)
    dbc = "forklift.dbc"       # CAN logs; relative to the map file
    # CSV / Parquet: sep = ";", time_column = "time_ms", time_unit = "ms", rate = 1000.0

    [resample]                 # optional (forklift_ftc.io.resample)
    dt = 0.001                 # grid step [s] (default: the median record interval of the log)
    timeout = 0.0025           # [s] a held sample older than this is a dropout (default 2.5 dt)
    strict_order = false       # true: timestamps going backwards are an error
    order_tolerance = 0.0      # [s] backward steps up to this are sorted even when strict
    max_rate_ratio = 100       # the grid-fit check (rule 3): grid samples per record, records per sample
    max_empty_fraction = 0.5   # ... and the share of the grid every channel may be without a record

    [sensors]                  # every sensor of the plant
    gamma = { channel = "IMU.yaw_rate", unit = "deg/s" }
    p = { channel = "IMU.roll_rate", unit = "deg/s", sign = -1, delay = 0.0002 }
    beta = "sideslip"          # shorthand: the channel alone (units as the file / the plant)

    [inputs]                   # every input of the plant
    u = { channel = "STEER.motor_cmd", scale = 0.001, offset = 0.0 }

Per entry: ``channel`` (required), ``unit`` (the channel's unit; default the unit the file
states), ``plant_unit`` (default the plant's, ``LinearPlant.units``), ``scale`` and ``offset``
(in the channel's unit), ``sign`` (+1 / -1), ``delay`` [s] (>= 0: a known measurement delay: the
value logged at time t was measured at t - delay) and, for a sensor, ``noise_sd`` (its noise standard
deviation in the plant's unit; without it the log's design estimates it, theory §4.13).  The value the observer sees is::

    y = sign * k * (scale * raw + offset),   k = the factor from ``unit`` to ``plant_unit``

Units: :data:`UNITS` (angle, angular rate, speed, acceleration, length, dimensionless, ...); a
unit outside the table, or two units of different kinds, is an error, as is a unit the map states
that contradicts the unit the file states.  So is a value ``y`` of magnitude
:data:`~forklift_ftc.io.logs.VALUE_LIMIT` (1e6, the engine's state limit) or more in the plant's
unit: no usable measurement (:meth:`SignalMap.resolve`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .logs import INPUT_LIMIT, VALUE_LIMIT, beyond_limit

__all__ = ["UNITS", "SignalSpec", "SignalMap", "load_signal_map", "signal_map_from_dict", "unit_factor",
           "normalise_unit"]

_D2R = math.pi / 180.0
#: unit -> (kind, factor to the SI unit of the kind)
UNITS = {
    "rad": ("angle", 1.0), "mrad": ("angle", 1e-3), "deg": ("angle", _D2R),
    "rad/s": ("angular rate", 1.0), "mrad/s": ("angular rate", 1e-3), "deg/s": ("angular rate", _D2R),
    "rpm": ("angular rate", 2.0 * math.pi / 60.0),
    "rad/s^2": ("angular acceleration", 1.0), "deg/s^2": ("angular acceleration", _D2R),
    "m/s": ("speed", 1.0), "km/h": ("speed", 1.0 / 3.6), "mph": ("speed", 0.44704),
    "m/s^2": ("acceleration", 1.0), "g": ("acceleration", 9.80665),
    "m": ("length", 1.0), "mm": ("length", 1e-3), "cm": ("length", 1e-2), "km": ("length", 1e3),
    "s": ("time", 1.0), "ms": ("time", 1e-3),
    "N": ("force", 1.0), "kN": ("force", 1e3), "Nm": ("torque", 1.0),
    "A": ("current", 1.0), "mA": ("current", 1e-3), "V": ("voltage", 1.0), "kg": ("mass", 1.0),
    "1": ("dimensionless", 1.0), "%": ("dimensionless", 0.01),
}
_ALIASES = {
    "°": "deg", "degree": "deg", "degrees": "deg", "radian": "rad", "radians": "rad",
    "deg/sec": "deg/s", "°/s": "deg/s", "dps": "deg/s", "deg s^-1": "deg/s", "rad/sec": "rad/s", "rad s^-1": "rad/s",
    "1/s": "rad/s", "rev/min": "rpm", "°/s^2": "deg/s^2", "deg/s2": "deg/s^2", "rad/s2": "rad/s^2",
    "deg/s²": "deg/s^2", "rad/s²": "rad/s^2",
    "kph": "km/h", "kmh": "km/h", "km/hr": "km/h", "kmph": "km/h", "m/sec": "m/s", "mps": "m/s",
    "m/s2": "m/s^2", "m/s²": "m/s^2", "n·m": "Nm", "n.m": "Nm", "n m": "Nm",
    "-": "1", "": "1", "none": "1", "unitless": "1", "percent": "%", "sec": "s",
}
_ENTRY_KEYS = {"channel", "unit", "plant_unit", "scale", "offset", "sign", "delay", "noise_sd"}
_LOG_KEYS = {"format", "dbc", "sep", "time_column", "time_unit", "rate"}
_RESAMPLE_KEYS = {"dt", "timeout", "strict_order", "order_tolerance", "max_rate_ratio", "max_empty_fraction"}
_TOP_KEYS = {"log", "resample", "sensors", "inputs"}


def normalise_unit(unit) -> str | None:
    """The table name of ``unit`` (aliases, '1 (what)' -> '1'); None when not in :data:`UNITS`."""
    if unit is None:
        return None
    u = str(unit).strip()
    if " (" in u and u.endswith(")"):
        u = u.split(" (", 1)[0].strip()
    if u in UNITS:
        return u
    low = u.lower()
    if low in _ALIASES:
        return _ALIASES[low]
    for k in UNITS:
        if k.lower() == low and k not in ("Nm", "mA", "kN"):      # mA vs MA: only exact case for these
            return k
    return None


def unit_factor(frm: str, to: str, *, where: str = "") -> float:
    """The factor k with ``value[to] = k * value[frm]``; ConfigError if either is unknown or the
    kinds differ (``where`` prefixes the message)."""
    pre = f"{where}: " if where else ""
    a, b = normalise_unit(frm), normalise_unit(to)
    for given, norm in ((frm, a), (to, b)):
        if norm is None:
            raise ConfigError(f"{pre}unknown unit {given!r}; known: {', '.join(UNITS)} (and aliases such as "
                              f"deg/sec, kph, °)")
    (ka, fa), (kb, fb) = UNITS[a], UNITS[b]
    if ka != kb:
        raise ConfigError(f"{pre}cannot convert {frm!r} ({ka}) to {to!r} ({kb})")
    return fa / fb


@dataclass(frozen=True)
class SignalSpec:
    """One entry of a signal map: plant signal ``target`` (a sensor or an input) from ``channel``."""

    role: str               # "sensors" or "inputs"
    target: str
    channel: str
    unit: str | None = None
    plant_unit: str | None = None
    scale: float = 1.0
    offset: float = 0.0
    sign: float = 1.0
    delay: float = 0.0
    noise_sd: float | None = None     # the sensor's noise standard deviation [plant unit]

    @property
    def key(self) -> str:
        return f"{self.role}.{self.target}"


@dataclass(frozen=True)
class Resolved:
    """A map entry bound to a plant and a log: the channel's data and the conversion to use."""

    spec: SignalSpec
    t: np.ndarray
    v: np.ndarray           # in the plant's unit, scale/offset/sign applied
    log_unit: str | None
    plant_unit: str | None
    factor: float


@dataclass(frozen=True)
class SignalMap:
    """A parsed signal map (:func:`load_signal_map`); ``log`` and ``resample`` hold the options of
    those tables, ``base`` the folder that relative paths (the DBC) start from."""

    sensors: dict
    inputs: dict
    log: dict = field(default_factory=dict)
    resample: dict = field(default_factory=dict)
    source: str = "signal map"
    base: Path | None = None

    def entries(self) -> list[SignalSpec]:
        return list(self.sensors.values()) + list(self.inputs.values())

    def channels(self) -> list[str]:
        return [e.channel for e in self.entries()]

    def dbc_path(self) -> Path | None:
        d = self.log.get("dbc")
        if d is None:
            return None
        p = Path(d)
        return p if p.is_absolute() or self.base is None else self.base / p

    def noise_sd(self, plant):
        """The sensors' noise standard deviations the map states, (p,) [plant unit] in the plant's
        sensor order, or None where the map states none (then the log's design estimates them,
        theory §4.13); a sensor the map leaves out of ``noise_sd`` while giving others gets 0."""
        given = {k: e.noise_sd for k, e in self.sensors.items() if e.noise_sd is not None}
        if not given:
            return None
        return np.array([given.get(s, 0.0) for s in plant.sensor_names], dtype=float)

    def check_plant(self, plant) -> None:
        """Every entry names a sensor / input of ``plant`` and every one of them is mapped."""
        for role, names, given in (("sensors", plant.sensor_names, self.sensors),
                                   ("inputs", plant.input_names, self.inputs)):
            unknown = [k for k in given if k not in names]
            if unknown:
                raise ConfigError(f"{self.source}: [{role}] {unknown[0]!r} is not a {role[:-1]} of the plant "
                                  f"{plant.name!r}; expected one of {list(names)}")
            missing = [k for k in names if k not in given]
            if missing:
                raise ConfigError(f"{self.source}: [{role}] no channel for the plant's {role[:-1]}(s) {missing}; "
                                  f"the observer needs every {role[:-1]} of {list(names)}")

    def resolve(self, plant, raw) -> list[Resolved]:
        """Bind the map to ``plant`` and the read log ``raw`` (a :class:`~forklift_ftc.io.logs.RawLog`):
        channels present, units convertible; the values converted to the plant's units, each below
        :data:`~forklift_ftc.io.logs.VALUE_LIMIT` in magnitude."""
        self.check_plant(plant)
        out = []
        for e in self.entries():
            where = f"{self.source}: [{e.role}] {e.target}"
            if e.channel not in raw:
                msgs = raw.info.get("messages", {})
                if e.channel in msgs:
                    mname, fid = msgs[e.channel]
                    why = f"the log holds no frame of message {mname} (0x{fid:X}) that carries it"
                else:
                    why = raw.describe_names(near=e.channel)
                raise ConfigError(f"{raw.path}: no channel {e.channel!r} (expected by {where}); {why}")
            ch = raw[e.channel]
            if ch.t.size == 0:
                raise ConfigError(f"{raw.path}: channel {e.channel!r} (expected by {where}) holds no sample")
            file_unit = ch.unit if (ch.unit is not None and str(ch.unit).strip() != "") else None
            log_unit = e.unit if e.unit is not None else file_unit
            if e.unit is not None and file_unit is not None and normalise_unit(file_unit) is not None:
                k = unit_factor(file_unit, e.unit, where=f"{where}: the map's unit {e.unit!r} against the unit "
                                                         f"{file_unit!r} of channel {e.channel!r} in {raw.path}")
                if abs(k - 1.0) > 1e-12:
                    raise ConfigError(f"{where}: the map says channel {e.channel!r} is in {e.unit!r}, {raw.path} "
                                      f"says {file_unit!r}; correct the map's unit (or use scale)")
            pu = e.plant_unit
            if pu is None:
                pu = (plant.units or {}).get(e.target)
            factor = 1.0
            if log_unit is not None:
                if pu is None:
                    if normalise_unit(log_unit) is None:
                        raise ConfigError(f"{where}: unknown unit {log_unit!r} of channel {e.channel!r}; known: "
                                          f"{', '.join(UNITS)}")
                    raise ConfigError(f"{where}: channel {e.channel!r} is in {log_unit!r} but the plant states no "
                                      f"unit for {e.target}; add plant_unit = \"...\" to the entry")
                if e.unit is None and normalise_unit(log_unit) is None:
                    raise ConfigError(f"{where}: {raw.path} gives channel {e.channel!r} the unit {log_unit!r}, which "
                                      f"is not in the unit table; state unit = \"...\" in the map "
                                      f"(known: {', '.join(UNITS)})")
                factor = unit_factor(log_unit, pu, where=f"{where}: channel {e.channel!r}")
            with np.errstate(over="ignore", invalid="ignore"):
                v = e.sign * factor * (e.scale * np.asarray(ch.v, dtype=float) + e.offset)
            lim = VALUE_LIMIT if e.role == "sensors" else INPUT_LIMIT
            i = beyond_limit(v, lim)
            if i >= 0:
                unit = f" {pu}" if pu else ""
                got = f"{ch.v[i]:g}" + (f" {log_unit}" if log_unit else "") + (
                    f" (= {v[i]:g}{unit} after the map's conversion)" if v[i] != ch.v[i] else "")
                raise ConfigError(f"{raw.path}: channel {e.channel!r} (expected by {where}), t = {ch.t[i]:g} s: "
                                  f"expected |value| < {lim:g}{unit} (" + ("the engine's state limit; a larger value "
                                  "is no usable measurement" if lim == VALUE_LIMIT else "beyond it the step's "
                                  "products overflow") + f"), got {got}")
            out.append(Resolved(spec=e, t=np.asarray(ch.t, dtype=float) - e.delay, v=v, log_unit=log_unit,
                                plant_unit=pu, factor=factor))
        return out


def _num(source, key, v, *, positive=False, nonneg=False, nonzero=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{source}: [{key}] expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise ConfigError(f"{source}: [{key}] expected a number > 0, got {v!r}")
    if nonneg and v < 0:
        raise ConfigError(f"{source}: [{key}] expected a number >= 0, got {v!r}")
    if nonzero and v == 0:
        raise ConfigError(f"{source}: [{key}] expected a nonzero number, got {v!r}")
    return float(v)


def _str(source, key, v) -> str:
    if not isinstance(v, str) or not v.strip():
        raise ConfigError(f"{source}: [{key}] expected a non-empty string, got {v!r}")
    return v


def signal_map_from_dict(d: dict, *, source: str = "signal map", base=None) -> SignalMap:
    """A :class:`SignalMap` from parsed TOML (layout in the module docstring)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: a signal map is a TOML table")
    unknown = set(d) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"{source}: unknown table(s) {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
    tables = {}
    for name in _TOP_KEYS:
        t = d.get(name, {})
        if not isinstance(t, dict):
            raise ConfigError(f"{source}: [{name}] must be a table")
        tables[name] = t
    for name, keys in (("log", _LOG_KEYS), ("resample", _RESAMPLE_KEYS)):
        bad = set(tables[name]) - keys
        if bad:
            raise ConfigError(f"{source}: [{name}] unknown key(s) {sorted(bad)}; known: {sorted(keys)}")
    log = dict(tables["log"])
    for k in ("format", "dbc", "sep", "time_column", "time_unit"):
        if k in log and not isinstance(log[k], str):
            raise ConfigError(f"{source}: [log.{k}] expected a string, got {log[k]!r}")
    if "rate" in log:
        log["rate"] = _num(source, "log.rate", log["rate"], positive=True)
    res = dict(tables["resample"])
    if "dt" in res:
        res["dt"] = _num(source, "resample.dt", res["dt"], positive=True)
    if "timeout" in res:
        res["timeout"] = _num(source, "resample.timeout", res["timeout"], positive=True)
    if "order_tolerance" in res:
        res["order_tolerance"] = _num(source, "resample.order_tolerance", res["order_tolerance"], nonneg=True)
    if "max_rate_ratio" in res:
        res["max_rate_ratio"] = _num(source, "resample.max_rate_ratio", res["max_rate_ratio"], positive=True)
        if res["max_rate_ratio"] < 1:
            raise ConfigError(f"{source}: [resample.max_rate_ratio] expected a number >= 1, got "
                              f"{tables['resample']['max_rate_ratio']!r}")
    if "max_empty_fraction" in res:
        res["max_empty_fraction"] = _num(source, "resample.max_empty_fraction", res["max_empty_fraction"], nonneg=True)
        if res["max_empty_fraction"] > 1:
            raise ConfigError(f"{source}: [resample.max_empty_fraction] expected a fraction in [0, 1], got "
                              f"{tables['resample']['max_empty_fraction']!r}")
    if "strict_order" in res and not isinstance(res["strict_order"], bool):
        raise ConfigError(f"{source}: [resample.strict_order] expected true or false, got {res['strict_order']!r}")
    roles = {}
    for role in ("sensors", "inputs"):
        specs = {}
        for target, entry in tables[role].items():
            key = f"{role}.{target}"
            if isinstance(entry, str):
                entry = {"channel": entry}
            if not isinstance(entry, dict):
                raise ConfigError(f"{source}: [{key}] expected a channel name or a table "
                                  f"{{ channel = ..., unit = ... }}, got {entry!r}")
            bad = set(entry) - _ENTRY_KEYS
            if bad:
                raise ConfigError(f"{source}: [{key}] unknown key(s) {sorted(bad)}; known: {sorted(_ENTRY_KEYS)}")
            if "channel" not in entry:
                raise ConfigError(f"{source}: [{key}] missing 'channel' (the log channel or CAN signal to read)")
            kw = {"channel": _str(source, f"{key}.channel", entry["channel"])}
            for k in ("unit", "plant_unit"):
                if k in entry:
                    u = entry[k]
                    if not isinstance(u, str):
                        raise ConfigError(f"{source}: [{key}.{k}] expected a unit string, got {u!r}")
                    if normalise_unit(u) is None:
                        raise ConfigError(f"{source}: [{key}.{k}] unknown unit {u!r}; known: {', '.join(UNITS)} "
                                          f"(and aliases such as deg/sec, kph, °)")
                    kw[k] = u
            if "scale" in entry:
                kw["scale"] = _num(source, f"{key}.scale", entry["scale"], nonzero=True)
            if "offset" in entry:
                kw["offset"] = _num(source, f"{key}.offset", entry["offset"])
            if "sign" in entry:
                s = entry["sign"]
                if isinstance(s, bool) or s not in (1, -1):
                    raise ConfigError(f"{source}: [{key}.sign] expected 1 or -1, got {s!r}")
                kw["sign"] = float(s)
            if "delay" in entry:
                kw["delay"] = _num(source, f"{key}.delay", entry["delay"], nonneg=True)
            if "noise_sd" in entry:
                if role != "sensors":
                    raise ConfigError(f"{source}: [{key}.noise_sd] is for sensors, not {role}")
                v = _num(source, f"{key}.noise_sd", entry["noise_sd"])
                if not v >= 0:
                    raise ConfigError(f"{source}: [{key}.noise_sd] expected a standard deviation >= 0, got {v!r}")
                kw["noise_sd"] = v
            specs[target] = SignalSpec(role=role, target=target, **kw)
        roles[role] = specs
    if not roles["sensors"]:
        raise ConfigError(f"{source}: [sensors] is empty or missing: map every sensor of the plant to a channel")
    return SignalMap(sensors=roles["sensors"], inputs=roles["inputs"], log=log, resample=res, source=source,
                     base=None if base is None else Path(base))


def load_signal_map(path) -> SignalMap:
    """Read and check a signal-map TOML file (UTF-8); ConfigError naming the file and the key."""
    from .config import read_toml

    path = Path(path)
    return signal_map_from_dict(read_toml(path, "signal map"), source=str(path), base=path.parent)
