"""Sensor fault models (theory §2).

A fault is frozen data: the sensor it acts on (name or index), its active window and its
parameters.  The simulation kernel evaluates them from a compiled table (:func:`compile_faults`).

A fault acts on the true reading ``c = (C x)_i``; the output disturbance ``H_i theta`` is added
afterwards, and the additive-equivalent fault is ``f_i = phi_i(c, t) - c``.  Several faults may
act at once, on one or several sensors; on one sensor they compose in the order given.

============  =============================================  ==================================
type          reading ``phi(c, t)`` for ``start <= t < end``  parameters
============  =============================================  ==================================
Gain          ``gain * c``                                   ``gain`` [-]
Stuck         ``value``                                      ``value`` [sensor unit]
Bias          ``c + value_k`` on window k (intermittent)     ``windows`` = ((t0, t1, value), ...)
Drift         ``c + rate (t - start)``                       ``rate`` [unit/s]
Noise         ``c + N(0, sd^2)`` white, seeded               ``sd`` [unit], ``seed``
Dropout       NaN (conditioning holds the last valid sample)  --
Saturation    ``clip(c + H_i theta, +-limit) - H_i theta``   ``limit`` [unit]
============  =============================================  ==================================
"""

from __future__ import annotations

import math
from dataclasses import KW_ONLY, dataclass
from typing import ClassVar

import numpy as np

from ._validate import as_float, as_int
from .errors import ArgumentTypeError, ParameterError

from .runtime.schema import FAULT_COLUMNS, FaultKind  # noqa: F401  (FAULT_COLUMNS: re-exported)

# the kernel codes of the fault kinds (runtime/schema.py)
GAIN, STUCK, BIAS, DRIFT, NOISE, DROPOUT, SATURATION = FaultKind


def _window(start, end) -> tuple[float, float]:
    t0 = as_float("start", start, low=0.0)
    t1 = as_float("end", end, allow_inf=True)
    if not t1 > t0:
        raise ParameterError(f"end must be > start, got start = {t0}, end = {t1}")
    return t0, t1


def _bias_windows(windows) -> tuple:
    """``windows`` as ``(t0, t1, value)`` float triples, each checked (t0, t1 as a fault's start, end;
    no string or boolean taken for a number, no element dropped)."""
    if isinstance(windows, (str, bytes, dict)):
        rows = None
    else:
        try:
            rows = list(windows)
        except TypeError:
            rows = None
    if rows is None:
        raise ArgumentTypeError(f"Bias windows must be a sequence of (t0, t1, value), got "
                                f"{type(windows).__name__} ({windows!r})")
    out = []
    for i, w in enumerate(rows, start=1):
        seq = isinstance(w, (list, tuple)) or (isinstance(w, np.ndarray) and w.ndim == 1)
        if not seq:
            raise ArgumentTypeError(f"Bias windows must be a sequence of (t0, t1, value): window {i} is "
                                    f"{type(w).__name__} ({w!r})")
        if len(w) != 3:
            raise ArgumentTypeError(f"Bias windows must be a sequence of (t0, t1, value): window {i} has {len(w)} "
                                    f"element(s), expected 3, got {list(w)!r}")
        t0, t1 = _window(w[0], w[1])
        out.append((t0, t1, as_float("bias value", w[2])))
    return tuple(out)


def _check_sensor(sensor):
    if isinstance(sensor, bool) or not isinstance(sensor, (str, int, np.integer)):
        raise ArgumentTypeError(f"sensor must be a sensor name or index, got {type(sensor).__name__} ({sensor!r})")


@dataclass(frozen=True)
class _Fault:
    sensor: str | int
    _: KW_ONLY
    start: float = 0.0
    end: float = math.inf

    def __post_init__(self):
        _check_sensor(self.sensor)
        t0, t1 = _window(self.start, self.end)
        object.__setattr__(self, "start", t0)
        object.__setattr__(self, "end", t1)

    kind: ClassVar[int] = -1

    def rows(self, sensor_index: int, noise_column: int = -1) -> list[list[float]]:
        """Rows of the compiled table for this fault."""
        p1, p2 = self._params()
        return [[self.kind, sensor_index, self.start, self.end, p1, p2]]

    def _params(self) -> tuple[float, float]:
        return 0.0, 0.0

    def windows(self) -> list[tuple[float, float]]:
        """Active windows ``(t0, t1)`` [s] in which the fault alters the reading."""
        return [(self.start, self.end)]

    def to_dict(self) -> dict:
        """A plain dict (for TOML/JSON) with the fault ``type``."""
        d = {"type": type(self).__name__.lower(), "sensor": self.sensor}
        for k, v in self.__dict__.items():
            d[k] = v
        return d


@dataclass(frozen=True, kw_only=True)
class Gain(_Fault):
    """Gain fault: the reading is ``gain * c`` (``gain = 0``: signal lost)."""

    gain: float = 1.0
    kind: ClassVar[int] = GAIN

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "gain", as_float("gain", self.gain))

    def _params(self):
        return self.gain, 0.0


@dataclass(frozen=True, kw_only=True)
class Stuck(_Fault):
    """Stuck sensor: the reading is the constant ``value``."""

    value: float = 0.0
    kind: ClassVar[int] = STUCK

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "value", as_float("value", self.value))

    def _params(self):
        return self.value, 0.0


@dataclass(frozen=True)
class Bias(_Fault):
    """(Intermittent) bias: ``c + value_k`` on each window ``(t0_k, t1_k, value_k)``.

    Give either ``value`` with ``start``/``end`` or ``windows``.
    """

    value: float = 0.0
    windows_: tuple = ()
    kind: ClassVar[int] = BIAS

    def __init__(self, sensor, value: float | None = None, *, start: float = 0.0, end: float = math.inf,
                 windows=None):
        if windows is None:
            if value is None:
                raise ParameterError("Bias needs a value (with start/end) or windows=((t0, t1, value), ...)")
            windows = ((start, end, as_float("value", value)),)
        elif value is not None:
            raise ParameterError("Bias takes either value or windows, not both")
        wins = _bias_windows(windows)
        if not wins:
            raise ParameterError("Bias windows must not be empty")
        order = sorted(wins)
        for (a0, a1, _), (b0, _, _) in zip(order, order[1:]):
            if b0 < a1:
                raise ParameterError(f"Bias windows overlap: [{a0}, {a1}) and [{b0}, ...)")
        object.__setattr__(self, "sensor", sensor)
        _check_sensor(sensor)
        object.__setattr__(self, "windows_", order)
        object.__setattr__(self, "start", order[0][0])
        object.__setattr__(self, "end", order[-1][1])
        object.__setattr__(self, "value", order[0][2])

    def rows(self, sensor_index, noise_column=-1):
        return [[BIAS, sensor_index, t0, t1, v, 0.0] for t0, t1, v in self.windows_]

    def windows(self):
        return [(t0, t1) for t0, t1, v in self.windows_ if v != 0.0]

    def to_dict(self):
        return {"type": "bias", "sensor": self.sensor, "windows": [list(w) for w in self.windows_]}


@dataclass(frozen=True, kw_only=True)
class Drift(_Fault):
    """Drift: ``c + rate (t - start)`` (a ramp from the onset)."""

    rate: float = 0.0
    kind: ClassVar[int] = DRIFT

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "rate", as_float("rate", self.rate))

    def _params(self):
        return self.rate, 0.0


@dataclass(frozen=True, kw_only=True)
class Noise(_Fault):
    """White Gaussian noise ``c + N(0, sd^2)`` per sample, reproducible from ``seed``.

    Sample k (simulation step k) is the counter-based stream of :mod:`forklift_ftc.runtime.rng`:
    a pure function of ``(seed, k)``, the same for any chunking, engine, thread count or machine.
    """

    sd: float = 0.0
    seed: int = 0
    kind: ClassVar[int] = NOISE

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "sd", as_float("sd", self.sd, low=0.0))
        object.__setattr__(self, "seed", as_int("seed", self.seed, low=0))

    def rows(self, sensor_index, noise_column=-1):
        return [[NOISE, sensor_index, self.start, self.end, self.sd, float(noise_column)]]

    def samples(self, n_steps: int, k0: int = 0) -> np.ndarray:
        """Standard-normal samples of simulation steps k = k0 .. k0 + n_steps - 1 (shape (n_steps,))."""
        from .runtime.rng import samples

        return samples(self.seed, k0, n_steps)


@dataclass(frozen=True, kw_only=True)
class Dropout(_Fault):
    """Dropout: the reading is NaN; the conditioning holds the last valid sample and flags the
    channel at once."""

    kind: ClassVar[int] = DROPOUT


@dataclass(frozen=True, kw_only=True)
class Saturation(_Fault):
    """Saturation of the raw signal: ``clip(c + H_i theta, -limit, limit) - H_i theta``."""

    limit: float = math.inf
    kind: ClassVar[int] = SATURATION

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "limit", as_float("limit", self.limit, low=0.0, low_open=True))

    def _params(self):
        return self.limit, 0.0


FAULT_TYPES = {"gain": Gain, "stuck": Stuck, "bias": Bias, "drift": Drift, "noise": Noise,
               "dropout": Dropout, "saturation": Saturation}


#: the keys of a fault table (TOML, dict) besides ``type``, ``sensor``, ``start`` and ``end``, by type
FAULT_KEYS = {"gain": ("gain",), "stuck": ("value",), "bias": ("value", "windows"), "drift": ("rate",),
              "noise": ("sd", "seed"), "dropout": (), "saturation": ("limit",)}
#: the magnitude key a fault table must give, by type (a bias gives ``value`` or ``windows``)
FAULT_MAGNITUDE = {"gain": "gain", "stuck": "value", "drift": "rate", "noise": "sd", "saturation": "limit"}
_MAGNITUDE_MEANING = {"gain": "the reading's factor, gain * c", "value": "the stuck reading",
                      "rate": "the drift rate per second", "sd": "the noise standard deviation",
                      "limit": "the saturation limit, > 0"}


def fault_from_dict(d: dict) -> _Fault:
    """Build a fault from a dict ``{"type": "gain", "sensor": "gamma", ...}`` (as in TOML).

    Unlike the classes, whose magnitudes have defaults, a dict must give the magnitude of its
    type (:data:`FAULT_MAGNITUDE`; a bias its ``value`` or ``windows``) and no key that the type
    does not take (:data:`FAULT_KEYS`).
    """
    if not isinstance(d, dict):
        raise ArgumentTypeError(f"a fault must be a table/dict, got {type(d).__name__}")
    d = dict(d)
    kind = d.pop("type", None)
    if kind not in FAULT_TYPES:
        raise ParameterError(f"fault type must be one of {sorted(FAULT_TYPES)}, got {kind!r}")
    known = ("type", "sensor", "start", "end") + FAULT_KEYS[kind]
    unknown = sorted(set(d) - set(known))
    if unknown:
        raise ParameterError(f"fault of type {kind!r}: unknown key(s) {unknown}; known: {sorted(known)}")
    if "sensor" not in d:
        raise ParameterError(f"fault of type {kind!r} needs a 'sensor'")
    _check_sensor(d["sensor"])
    if kind == "bias" and "windows" in d:
        both = [k for k in ("value", "start", "end") if k in d]
        if both:
            raise ParameterError(f"fault of type 'bias' on sensor {d['sensor']!r}: windows = [[t0, t1, value], ...] "
                                 f"replaces {', '.join(repr(k) for k in both)}: give one or the other")
    else:
        _window(d.get("start", 0.0), d.get("end", math.inf))
    need = FAULT_MAGNITUDE.get(kind)
    if need is not None and need not in d:
        raise ParameterError(f"fault of type {kind!r} on sensor {d['sensor']!r} needs the key {need!r} "
                             f"({_MAGNITUDE_MEANING[need]}); it gives {sorted(d)}")
    cls = FAULT_TYPES[kind]
    try:
        return cls(**d)
    except TypeError as exc:
        raise ParameterError(f"fault of type {kind!r}: {exc}") from None


def compile_faults(faults, plant, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Compile faults into the kernel's table and noise sample array.

    Parameters
    ----------
    faults : sequence of faults
    plant : LinearPlant
        Resolves sensor names.
    n_steps : int
        Number of simulation steps for which noise samples are drawn.

    Returns
    -------
    table : ndarray, shape (n_rows, 6)
        Rows ``[kind, sensor_index, t0, t1, p1, p2]``.
    noise : ndarray, shape (n_steps, n_noise)
        Standard-normal samples of each Noise fault (column p2 of its row).
    """
    rows, noise_cols = [], []
    for f in faults:
        if not isinstance(f, _Fault):
            raise ArgumentTypeError(f"faults must hold fault objects (Gain, Stuck, ...), got {type(f).__name__}")
        idx = plant.sensor_index(f.sensor)
        col = -1
        if isinstance(f, Noise):
            col = len(noise_cols)
            # (the packers ask for the table alone, n_steps = 0: no stream to open per fault and run)
            noise_cols.append(f.samples(n_steps) if n_steps > 0 else np.zeros(0))
        rows.extend(f.rows(idx, col))
    table = np.array(rows, dtype=float).reshape(-1, FAULT_COLUMNS)
    noise = np.stack(noise_cols, axis=1) if noise_cols else np.zeros((n_steps, 0))
    return np.ascontiguousarray(table), np.ascontiguousarray(noise)
