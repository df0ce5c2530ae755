"""Campaign specification: distributions, dataclasses and the TOML loader.

A campaign file (``forklift-ftc campaign run SPEC --out DIR``) describes N Monte Carlo runs.
Every random quantity is a *distribution*, written in TOML either as a plain value (fixed) or as
an inline table with a ``dist`` key:

=============  ================================================  ===============================
``dist``       keys                                              draw
=============  ================================================  ===============================
``fixed``      ``value``                                         ``value`` (also: a bare value)
``uniform``    ``low``, ``high`` (``low <= high``)               ``U(low, high)``
``loguniform`` ``low > 0``, ``high``                             ``exp U(log low, log high)``
``normal``     ``mean``, ``sd >= 0``, optional ``low``/``high``  ``N(mean, sd^2)`` truncated to
                                                                 [low, high] by rejection
``choice``     ``values``, optional ``weights`` (>= 0)           one of ``values``
=============  ================================================  ===============================

Layout (every table and key optional except ``runs`` and ``seed``; units in brackets)::

    name = "paper-mc"
    runs = 1000                  # N >= 1
    seed = 20240611              # master seed (integer >= 0); run i uses SeedSequence(seed).spawn(N)[i]
    fault_free_share = 0.2       # share of fault-free runs (false-alarm statistics), in [0, 1]
    dt = 1e-4                    # Euler step [s]
    horizon = 20.0               # [s]
    T_r = 8.0                    # FTC switch-on [s]
    log_dt = 1e-3                # log step used for the per-run metrics [s] (a multiple of dt)
    engine = "auto"              # batch engine: "simd", "scalar" or "auto" (simd unless the runs carry
                                 # noise, whose lane packing is slower today); part of the results
    controllers = ["ismc", "smc", "noftc"]   # compared on the same draws; the first is the primary
    monitored = ["gamma", "p", "delta"]

    [plant]
    model = "paper"              # "paper", "paper-phys" or "family" (speed and load below)
    speed = 2.7778               # family: [m/s], a distribution
    load = {dist = "uniform", low = 0.0, high = 3500.0}   # family: cargo [kg]
    aligning_sign = 1            # family: +1 printed, -1 physical (theory §1.3)
    design = "nominal"           # family: "nominal" (design at design_speed/design_load) or
                                 #         "operating-point" (design at each drawn point)
    design_speed = 2.7778        # [m/s]
    design_load = 0.0            # [kg]

    [uncertainty]                # model error of the truth (the design uses the nominal plant)
    model = "ball"               # "none", "paper" (theory §1.4 times scale) or "ball"
    scale = 0.1                  # paper: a distribution
    dA_radius = 0.1              # ball: bound on ||dA||
    dB_radius = 0.1              # ball: bound on ||dB||
    norm = "spectral"            # "spectral" (2-norm) or "frobenius"
    fill = "volume"              # "volume": radius = bound U^(1/k); "surface": radius = bound
    dA_rows = ["gamma", "beta", "p", "delta_dot"]   # perturbed rows (default: all but psi, delta)
    dB_rows = ["delta_dot"]

    [theta]
    enabled = {dist = "choice", values = [true, false], weights = [0.8, 0.2]}
    amplitude = 1.0
    omega = 2.0                  # [rad/s]
    phase = 0.0                  # [rad]

    [noise]                      # white sensor noise N(0, sd^2) per sample, added after the fault
    sd = {dist = "uniform", low = 0.0, high = 0.002}
    sensors = "all"              # or a list of sensor names

    [reference]                  # commanded wheel angle r = value on [start, end)
    value = 0.1                  # [rad], a distribution
    start = 2.0
    end = 16.0

    [detection]
    J = 0.02                     # threshold on |f_hat| (a distribution; ROC covers a sweep anyway)
    T_d = 0.02                   # persistence [s]
    roc = {min = 1e-3, max = 1.0, count = 37}      # log-spaced thresholds stored for the ROC

    [faults]                     # one fault per faulty run, on a monitored sensor
    type = {dist = "choice", values = ["gain", "stuck", "bias", "drift", "noise", "dropout"]}
    sensor = {dist = "choice", values = ["gamma", "p", "delta"]}
    onset = {dist = "uniform", low = 3.0, high = 6.0}     # [s]
    duration = inf               # [s] (inf: to the horizon)
    sign = "random"              # sign of stuck value / bias / drift rate: random|positive|negative

    [faults.magnitude]           # one entry per fault type (defaults below), always >= 0
    gain = {dist = "uniform", low = 0.2, high = 1.0}      # loss 1 - Delta: reading (1 - m) c
    stuck = ...                  # |stuck value| [sensor unit]
    bias = ...                   # |bias| [sensor unit]
    drift = ...                  # |rate| [sensor unit / s]
    noise = ...                  # sd [sensor unit]
    dropout = 0.0                # unused (the duration matters)
    saturation = ...             # limit [sensor unit] (> 0; smaller is more severe)

    [observer]                   # design_observer options / preset (J, T_d: in [detection])
    [controller_design]          # design_controller options
    [execution]                  # no effect on the results: chunk_size (runs per chunk file),
    chunk_size = 50              # max_log_mb (memory of one batch's logs)
    [report]
    magnitude_bins = 4

Every error is a :class:`~forklift_ftc.errors.ConfigError` whose message names the file and the
key, e.g. ``spec.toml: [faults.magnitude.gain] low = -0.1 is below 0: a fault magnitude must be >= 0``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, ForkliftFTCError

#: Distribution names accepted in ``dist = ...``.
DIST_NAMES = ("choice", "fixed", "loguniform", "normal", "uniform")
#: Fault types a campaign can draw (theory §2; "combined" = several faults is not drawn).
CAMPAIGN_FAULT_TYPES = ("gain", "stuck", "bias", "drift", "noise", "dropout", "saturation")
#: Fault types whose parameter carries a sign (``faults.sign``).
SIGNED_TYPES = ("stuck", "bias", "drift")
PLANT_MODELS = ("paper", "paper-phys", "family")
UNCERTAINTY_MODELS = ("none", "paper", "ball")
#: Default magnitude per fault type (theory §2 values lie inside).
DEFAULT_MAGNITUDES = {
    "gain": {"dist": "uniform", "low": 0.2, "high": 1.0},
    "stuck": {"dist": "uniform", "low": 0.0, "high": 0.1},
    "bias": {"dist": "uniform", "low": 0.02, "high": 0.12},
    "drift": {"dist": "loguniform", "low": 0.005, "high": 0.05},
    "noise": {"dist": "loguniform", "low": 0.002, "high": 0.02},
    "dropout": {"dist": "fixed", "value": 0.0},
    "saturation": {"dist": "uniform", "low": 0.02, "high": 0.1},
}
MAGNITUDE_MEANING = {
    "gain": "loss fraction 1 - Delta (reading (1 - m) c)",
    "stuck": "|stuck value| [sensor unit]",
    "bias": "|bias| [sensor unit]",
    "drift": "|drift rate| [sensor unit/s]",
    "noise": "fault noise sd [sensor unit]",
    "dropout": "unused (the duration sets the fault)",
    "saturation": "saturation limit [sensor unit] (smaller is more severe)",
}
SBW_KINEMATIC_ROWS = ("psi", "delta")


# =============================================================================================
# distributions
# =============================================================================================

@dataclass(frozen=True)
class Fixed:
    """Always ``value``."""

    value: object

    def sample(self, rng: np.random.Generator):
        """The value (consumes no random numbers)."""
        return self.value

    def support(self) -> tuple:
        return (self.value, self.value)

    def outcomes(self) -> tuple:
        return (self.value,)

    def to_dict(self) -> dict:
        return {"dist": "fixed", "value": _jsonable(self.value)}


@dataclass(frozen=True)
class Uniform:
    """``U(low, high)``; ``low == high`` gives ``low``."""

    low: float
    high: float

    def sample(self, rng: np.random.Generator) -> float:
        """One draw, a float in ``[low, high)``."""
        return float(rng.uniform(self.low, self.high))

    def support(self) -> tuple:
        return (self.low, self.high)

    def to_dict(self) -> dict:
        return {"dist": "uniform", "low": self.low, "high": self.high}


@dataclass(frozen=True)
class LogUniform:
    """``exp U(log low, log high)`` with ``0 < low <= high``."""

    low: float
    high: float

    def sample(self, rng: np.random.Generator) -> float:
        """One draw, a float in ``[low, high]``."""
        return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))

    def support(self) -> tuple:
        return (self.low, self.high)

    def to_dict(self) -> dict:
        return {"dist": "loguniform", "low": self.low, "high": self.high}


@dataclass(frozen=True)
class Normal:
    """``N(mean, sd^2)`` truncated to ``[low, high]`` by rejection (at most 10,000 tries)."""

    mean: float
    sd: float
    low: float = -math.inf
    high: float = math.inf

    def sample(self, rng: np.random.Generator) -> float:
        """One draw in ``[low, high]`` (deterministic for a given generator state)."""
        for _ in range(10_000):
            v = float(rng.normal(self.mean, self.sd))
            if self.low <= v <= self.high:
                return v
        return float(min(max(self.mean, self.low), self.high))  # pragma: no cover - mass checked at load

    def support(self) -> tuple:
        return (self.low, self.high)

    def to_dict(self) -> dict:
        d = {"dist": "normal", "mean": self.mean, "sd": self.sd}
        if math.isfinite(self.low):
            d["low"] = self.low
        if math.isfinite(self.high):
            d["high"] = self.high
        return d


@dataclass(frozen=True)
class Choice:
    """One of ``values`` with probabilities ``weights`` (normalised; default equal)."""

    values: tuple
    weights: tuple

    def sample(self, rng: np.random.Generator):
        """One of the values (one uniform draw)."""
        u = float(rng.random())
        c = 0.0
        for v, w in zip(self.values, self.weights):
            c += w
            if u < c:
                return v
        return self.values[-1]

    def support(self) -> tuple:
        return (min(self.values), max(self.values))

    def outcomes(self) -> tuple:
        """Values with positive weight."""
        return tuple(v for v, w in zip(self.values, self.weights) if w > 0)

    def to_dict(self) -> dict:
        return {"dist": "choice", "values": [_jsonable(v) for v in self.values], "weights": list(self.weights)}


Distribution = Fixed | Uniform | LogUniform | Normal | Choice


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
    return v


def _num(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _fmt(x) -> str:
    return repr(x) if not isinstance(x, float) else f"{x:g}"


class _Ctx:
    """Error context: the source (file) of the spec."""

    def __init__(self, source: str):
        self.source = source

    def err(self, key: str, msg: str) -> ConfigError:
        return ConfigError(f"{self.source}: [{key}] {msg}")


def parse_distribution(value, *, ctx: _Ctx, key: str, kind: str = "float", low=None, high=None,
                       low_open: bool = False, high_open: bool = False, allow_inf: bool = False,
                       allowed: tuple | None = None, what: str = "") -> Distribution:
    """A distribution from its TOML form, with its support checked against a domain.

    Parameters
    ----------
    value : scalar or dict
        A bare value (fixed) or ``{dist = ..., ...}``.
    ctx, key : error context and dotted key (for messages).
    kind : {"float", "int", "bool", "str"}
        Type of the drawn values; bool/str take only ``fixed`` and ``choice``.
    low, high, low_open, high_open, allow_inf : domain of numeric draws.
    allowed : tuple, optional
        Allowed values (str kinds).
    what : str
        Short description of the domain for the message (e.g. "a fault magnitude must be >= 0").
    """
    if not isinstance(value, dict):
        value = {"dist": "fixed", "value": value}
    d = dict(value)
    name = d.pop("dist", None)
    if name is None:
        raise ctx.err(key, f"a distribution table needs a 'dist' key ({', '.join(DIST_NAMES)}), got keys "
                           f"{sorted(value)}")
    if name not in DIST_NAMES:
        raise ctx.err(key, f"unknown distribution {name!r}; known: {', '.join(DIST_NAMES)}")
    need = {"fixed": ("value",), "uniform": ("low", "high"), "loguniform": ("low", "high"),
            "normal": ("mean", "sd"), "choice": ("values",)}[name]
    opt = {"normal": ("low", "high"), "choice": ("weights",)}.get(name, ())
    missing = [k for k in need if k not in d]
    if missing:
        raise ctx.err(key, f"distribution {name!r} needs key(s) {missing}")
    extra = sorted(set(d) - set(need) - set(opt))
    if extra:
        raise ctx.err(key, f"unknown key(s) {extra} for distribution {name!r}; known: {list(need + opt)}")
    if kind in ("bool", "str") and name not in ("fixed", "choice"):
        raise ctx.err(key, f"takes only 'fixed' or 'choice' (values are {kind}s), got {name!r}")
    suffix = f": {what}" if what else ""

    def check_value(v, label: str):
        if kind == "bool":
            if not isinstance(v, bool):
                raise ctx.err(key, f"{label} must be true or false, got {v!r}")
            return v
        if kind == "str":
            if not isinstance(v, str):
                raise ctx.err(key, f"{label} must be a string, got {v!r}")
            if allowed is not None and v not in allowed:
                raise ctx.err(key, f"unknown value {v!r}; known: {', '.join(allowed)}")
            return v
        if isinstance(v, str) and v.strip().lower() in ("inf", "+inf"):
            v = math.inf
        if not _num(v):
            raise ctx.err(key, f"{label} must be a number, got {v!r}")
        v = float(v) if kind == "float" else v
        if kind == "int" and not isinstance(v, int):
            raise ctx.err(key, f"{label} must be an integer, got {v!r}")
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise ctx.err(key, f"{label} = {v} must be finite")
        if low is not None and (v < low or (low_open and v == low)):
            rel = "at or below" if low_open else "below"
            raise ctx.err(key, f"{label} = {_fmt(v)} is {rel} {_fmt(low)}{suffix}")
        if high is not None and (v > high or (high_open and v == high)):
            rel = "at or above" if high_open else "above"
            raise ctx.err(key, f"{label} = {_fmt(v)} is {rel} {_fmt(high)}{suffix}")
        return v

    if name == "fixed":
        return Fixed(check_value(d["value"], "value"))
    if name == "choice":
        vals = d["values"]
        if not isinstance(vals, list) or not vals:
            raise ctx.err(key, f"'values' must be a non-empty array, got {vals!r}")
        vals = tuple(check_value(v, "value") for v in vals)
        w = d.get("weights", [1.0] * len(vals))
        if not isinstance(w, list) or len(w) != len(vals) or not all(_num(x) and x >= 0 and math.isfinite(x)
                                                                     for x in w):
            raise ctx.err(key, f"'weights' must be {len(vals)} numbers >= 0 (one per value), got {w!r}")
        tot = float(sum(w))
        if not tot > 0:
            raise ctx.err(key, "'weights' must not all be zero")
        return Choice(vals, tuple(float(x) / tot for x in w))
    if name in ("uniform", "loguniform"):
        lo = check_value(d["low"], "low")
        hi = check_value(d["high"], "high")
        if not math.isfinite(lo) or not math.isfinite(hi):
            raise ctx.err(key, f"{name} bounds must be finite, got low = {lo}, high = {hi}")
        if hi < lo:
            raise ctx.err(key, f"high = {_fmt(hi)} must be >= low = {_fmt(lo)}")
        if name == "loguniform" and not lo > 0:
            raise ctx.err(key, f"loguniform needs low > 0, got low = {_fmt(lo)}")
        return Uniform(lo, hi) if name == "uniform" else LogUniform(lo, hi)
    # normal
    mean = d["mean"]
    sd = d["sd"]
    if not _num(mean) or not math.isfinite(mean):
        raise ctx.err(key, f"mean must be a finite number, got {mean!r}")
    if not _num(sd) or not math.isfinite(sd) or sd < 0:
        raise ctx.err(key, f"sd must be a finite number >= 0, got {sd!r}")
    nlo = d.get("low", -math.inf)
    nhi = d.get("high", math.inf)
    for lab, v in (("low", nlo), ("high", nhi)):
        if not _num(v) or math.isnan(v):
            raise ctx.err(key, f"{lab} must be a number, got {v!r}")
    nlo, nhi = float(nlo), float(nhi)
    if low is not None and nlo < low or low_open and nlo == low:
        raise ctx.err(key, f"normal distribution can draw {'down to' if math.isfinite(nlo) else 'below'} "
                           f"low = {_fmt(nlo)} {'<=' if low_open else '<'} {_fmt(low)}{suffix}; give low "
                           f"{'>' if low_open else '>='} {_fmt(low)}")
    if high is not None and nhi > high or high_open and nhi == high:
        raise ctx.err(key, f"normal distribution can draw up to high = {_fmt(nhi)} > {_fmt(high)}{suffix}; "
                           f"give high <= {_fmt(high)}")
    if nhi < nlo:
        raise ctx.err(key, f"high = {_fmt(nhi)} must be >= low = {_fmt(nlo)}")
    from scipy.stats import norm

    if sd > 0:
        mass = float(norm.cdf(nhi, mean, sd) - norm.cdf(nlo, mean, sd))
    else:
        mass = 1.0 if nlo <= mean <= nhi else 0.0
    if mass < 1e-3:
        raise ctx.err(key, f"the truncation [low, high] = [{_fmt(nlo)}, {_fmt(nhi)}] holds only {mass:.2g} of "
                           f"N({_fmt(float(mean))}, {_fmt(float(sd))}^2); expected at least 1e-3")
    return Normal(float(mean), float(sd), nlo, nhi)


# =============================================================================================
# spec dataclasses
# =============================================================================================

@dataclass(frozen=True)
class PlantSpec:
    """Which plant the runs use (see the module docstring, ``[plant]``)."""

    model: str = "paper"
    speed: Distribution | None = None
    load: Distribution | None = None
    aligning_sign: int = 1
    design: str = "nominal"
    design_speed: float = 10.0 / 3.6
    design_load: float = 0.0


@dataclass(frozen=True)
class UncertaintySpec:
    """Model error of the truth (``[uncertainty]``)."""

    model: str = "paper"
    scale: Distribution = Fixed(0.1)
    dA_radius: float = 0.1
    dB_radius: float = 0.1
    norm: str = "spectral"
    fill: str = "volume"
    dA_rows: tuple = ("gamma", "beta", "p", "delta_dot")
    dB_rows: tuple = ("delta_dot",)


@dataclass(frozen=True)
class ThetaSpec:
    """Output disturbance ``theta = amplitude sin(omega t + phase)`` (``[theta]``)."""

    enabled: Distribution = Fixed(True)
    amplitude: Distribution = Fixed(1.0)
    omega: Distribution = Fixed(2.0)
    phase: Distribution = Fixed(0.0)


@dataclass(frozen=True)
class NoiseSpec:
    """White sensor noise on ``sensors`` (``[noise]``)."""

    sd: Distribution = Fixed(0.0)
    sensors: tuple = ()


@dataclass(frozen=True)
class ReferenceSpec:
    """Commanded wheel angle ``value`` on ``[start, end)`` (``[reference]``)."""

    value: Distribution = Fixed(0.1)
    start: float = 2.0
    end: float = 16.0


@dataclass(frozen=True)
class DetectionSpec:
    """Threshold, persistence and the stored ROC thresholds (``[detection]``)."""

    J: Distribution = Fixed(0.02)
    T_d: float = 0.02
    roc_min: float = 1e-3
    roc_max: float = 1.0
    roc_count: int = 37

    @property
    def roc_thresholds(self) -> np.ndarray:
        """Thresholds ``J`` at which the per-run detection delay is stored, shape (roc_count,)."""
        return np.geomspace(self.roc_min, self.roc_max, self.roc_count)


@dataclass(frozen=True)
class FaultSpec:
    """What fault a faulty run gets (``[faults]``)."""

    type: Distribution = Choice(("gain", "stuck", "bias", "drift"), (0.25, 0.25, 0.25, 0.25))
    sensor: Distribution = Choice(("gamma", "p", "delta"), (1 / 3, 1 / 3, 1 / 3))
    onset: Distribution = Uniform(3.0, 6.0)
    duration: Distribution = Fixed(math.inf)
    sign: str = "random"
    magnitude: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ExecutionSpec:
    """How the campaign is executed; has no effect on the results (``[execution]``)."""

    chunk_size: int = 50
    max_log_mb: float = 512.0


@dataclass(frozen=True)
class ReportSpec:
    """Presentation only (``[report]``)."""

    magnitude_bins: int = 4
    size_bins: int = 6


@dataclass(frozen=True)
class CampaignSpec:
    """A validated Monte Carlo campaign (see the module docstring for every key).

    Build it with :func:`load_campaign_spec` (TOML file) or :func:`campaign_from_dict`.
    ``spec_hash`` identifies everything that affects the results (not ``execution``/``report``).
    """

    name: str
    runs: int
    seed: int
    description: str = ""
    fault_free_share: float = 0.2
    dt: float = 1e-4
    horizon: float = 20.0
    T_r: float = 8.0
    log_dt: float = 1e-3
    engine: str = "scalar"
    controllers: tuple = ("ismc", "smc", "noftc")
    monitored: tuple = ("gamma", "p", "delta")
    plant: PlantSpec = PlantSpec()
    uncertainty: UncertaintySpec = UncertaintySpec()
    theta: ThetaSpec = ThetaSpec()
    noise: NoiseSpec = NoiseSpec()
    reference: ReferenceSpec = ReferenceSpec()
    detection: DetectionSpec = DetectionSpec()
    faults: FaultSpec = FaultSpec()
    observer: dict = field(default_factory=dict)
    controller_design: dict = field(default_factory=dict)
    execution: ExecutionSpec = ExecutionSpec()
    report: ReportSpec = ReportSpec()
    source: str = "campaign"

    @property
    def primary(self) -> str:
        """The FTC variant whose runs give the detection statistics (the first of ``controllers``)."""
        return self.controllers[0]

    @property
    def log_every(self) -> int:
        """Log decimation ``round(log_dt / dt)`` (>= 1)."""
        return max(1, int(round(self.log_dt / self.dt)))

    @property
    def fault_types(self) -> tuple:
        """Fault types drawn with positive probability."""
        return tuple(self.faults.type.outcomes())

    def to_dict(self) -> dict:
        """A JSON-able dict of the whole spec (distributions as their TOML tables)."""
        def conv(v):
            if dataclasses.is_dataclass(v) and not isinstance(v, type):
                if hasattr(v, "to_dict") and not isinstance(v, (CampaignSpec,)):
                    return v.to_dict()
                return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
            if isinstance(v, dict):
                return {k: conv(x) for k, x in v.items()}
            if isinstance(v, (tuple, list)):
                return [conv(x) for x in v]
            return _jsonable(v)
        out = {f.name: conv(getattr(self, f.name)) for f in dataclasses.fields(self)}
        out.pop("source")
        return out

    def results_dict(self) -> dict:
        """The part of :meth:`to_dict` that determines the results (hashed into ``spec_hash``)."""
        d = self.to_dict()
        for k in ("execution", "report", "name", "description"):
            d.pop(k)
        return d

    @property
    def spec_hash(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`results_dict`."""
        blob = json.dumps(self.results_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    def replace(self, **changes) -> CampaignSpec:
        """A copy with some top-level fields changed (not re-validated; prefer editing the dict)."""
        return dataclasses.replace(self, **changes)


# =============================================================================================
# loader
# =============================================================================================

ENGINES = ("auto", "simd", "scalar")
TOP_KEYS = {"name", "description", "runs", "seed", "fault_free_share", "dt", "horizon", "T_r", "log_dt", "engine",
            "controllers", "monitored", "plant", "uncertainty", "theta", "noise", "reference", "detection",
            "faults", "observer", "controller_design", "execution", "report"}
SECTION_KEYS = {
    "plant": {"model", "speed", "load", "aligning_sign", "design", "design_speed", "design_load"},
    "uncertainty": {"model", "scale", "dA_radius", "dB_radius", "norm", "fill", "dA_rows", "dB_rows"},
    "theta": {"enabled", "amplitude", "omega", "phase"},
    "noise": {"sd", "sensors"},
    "reference": {"value", "start", "end"},
    "detection": {"J", "T_d", "roc"},
    "faults": {"type", "sensor", "onset", "duration", "sign", "magnitude"},
    "execution": {"chunk_size", "max_log_mb"},
    "report": {"magnitude_bins", "size_bins"},
}


def load_campaign_spec(path) -> CampaignSpec:
    """Read and validate a campaign TOML file.

    Raises
    ------
    ConfigError
        File unreadable or not TOML, unknown key, invalid value or distribution (the message
        names the file and the key).
    """
    from ..io.config import read_text

    path = Path(path)
    return campaign_from_toml(read_text(path, "campaign spec"), source=str(path))


def campaign_from_toml(text: str, *, source: str = "campaign") -> CampaignSpec:
    """Parse TOML text into a validated :class:`CampaignSpec` (errors name ``source``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    return campaign_from_dict(data, source=source)


def _table(d: dict, key: str, ctx: _Ctx) -> dict:
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ctx.err(key, f"must be a table, got {type(v).__name__}")
    bad = sorted(set(v) - SECTION_KEYS[key]) if key in SECTION_KEYS else []
    if bad:
        raise ctx.err(key, f"unknown key(s) {bad}; known: {sorted(SECTION_KEYS[key])}")
    return v


def _number(d: dict, key: str, default, ctx: _Ctx, full: str, *, low=None, high=None, low_open=False,
            integer=False, allow_inf=False):
    v = d.get(key, default)
    if isinstance(v, bool) or not _num(v) or (integer and not isinstance(v, int)):
        raise ctx.err(full, f"must be {'an integer' if integer else 'a number'}, got {v!r}")
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ctx.err(full, f"must be finite, got {v}")
    if low is not None and (v < low or (low_open and v == low)):
        raise ctx.err(full, f"must be {'>' if low_open else '>='} {_fmt(low)}, got {_fmt(v)}")
    if high is not None and v > high:
        raise ctx.err(full, f"must be <= {_fmt(high)}, got {_fmt(v)}")
    return int(v) if integer else float(v)


def _names(v, key: str, ctx: _Ctx, known: tuple, *, what: str = "sensor") -> tuple:
    if isinstance(v, str):
        v = list(known) if v == "all" else [v]
    if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
        raise ctx.err(key, f"must be a {what} name or a list of names, got {v!r}")
    for s in v:
        if s not in known:
            raise ctx.err(key, f"unknown {what} {s!r}; known: {', '.join(known)}")
    if len(set(v)) != len(v):
        raise ctx.err(key, f"duplicated {what}(s) in {v!r}")
    return tuple(v)


def campaign_from_dict(d: dict, *, source: str = "campaign") -> CampaignSpec:
    """Validate a parsed campaign dict (layout in the module docstring) into a :class:`CampaignSpec`."""
    from ..design.controller import VARIANTS
    from ..forklift.model import SBW_STATES

    ctx = _Ctx(source)
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: a campaign spec must be a table")
    unknown = sorted(set(d) - TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown}; known: {sorted(TOP_KEYS)}")
    for k in ("runs", "seed"):
        if k not in d:
            raise ctx.err(k, "is required")
    runs = d["runs"]
    if isinstance(runs, bool) or not isinstance(runs, int):
        raise ctx.err("runs", f"must be an integer number of runs, got {runs!r}")
    if runs < 1:
        raise ctx.err("runs", f"must be >= 1 (the number of Monte Carlo runs N), got {runs}")
    seed = _number(d, "seed", 0, ctx, "seed", low=0, integer=True)
    share = _number(d, "fault_free_share", 0.2, ctx, "fault_free_share", low=0.0, high=1.0)
    dt = _number(d, "dt", 1e-4, ctx, "dt", low=0.0, low_open=True)
    horizon = _number(d, "horizon", 20.0, ctx, "horizon", low=0.0, low_open=True)
    if dt > horizon:
        raise ctx.err("dt", f"dt = {dt:g} must not exceed the horizon = {horizon:g}")
    T_r = _number(d, "T_r", 8.0, ctx, "T_r", low=0.0, allow_inf=True)
    log_dt = _number(d, "log_dt", max(dt, 1e-3), ctx, "log_dt", low=0.0, low_open=True)
    ratio = log_dt / dt
    if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise ctx.err("log_dt", f"must be a whole multiple of dt = {dt:g}, got {log_dt:g}")
    name = d.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ctx.err("name", f"must be a string, got {name!r}")
    desc = d.get("description", "")
    if not isinstance(desc, str):
        raise ctx.err("description", f"must be a string, got {desc!r}")
    ctrls = d.get("controllers", ["ismc", "smc", "noftc"])
    if isinstance(ctrls, str):
        ctrls = [ctrls]
    if not isinstance(ctrls, list) or not ctrls:
        raise ctx.err("controllers", f"must be a non-empty list of {', '.join(VARIANTS)}, got {ctrls!r}")
    for c in ctrls:
        if not isinstance(c, str) or c not in VARIANTS:
            raise ctx.err("controllers", f"unknown controller {c!r}; known: {', '.join(VARIANTS)}")
    if len(set(ctrls)) != len(ctrls):
        raise ctx.err("controllers", f"duplicated controller(s) in {ctrls!r}")
    if "T_r" in d:             # as in scenario files: the default 8 s is left alone
        from ..sim.scenario import check_switch_time

        try:
            for c in ctrls:
                check_switch_time(T_r, horizon, c)
        except ForkliftFTCError as exc:
            raise ctx.err("T_r", str(exc)) from None
    sensors = tuple(SBW_STATES)
    monitored = _names(d.get("monitored", ["gamma", "p", "delta"]), "monitored", ctx, sensors)

    # plant ----------------------------------------------------------------------------------
    pt = _table(d, "plant", ctx)
    model = pt.get("model", "paper")
    if model not in PLANT_MODELS:
        raise ctx.err("plant.model", f"unknown plant model {model!r}; known: {', '.join(PLANT_MODELS)}")
    from ..forklift.family import BASE_SPEED, LOAD_MAX, V_MAX

    if model == "family":
        speed = parse_distribution(pt.get("speed", BASE_SPEED), ctx=ctx, key="plant.speed", low=0.0,
                                   low_open=True, high=V_MAX, what=f"a speed must lie in (0, {V_MAX:g}] m/s")
        load = parse_distribution(pt.get("load", 0.0), ctx=ctx, key="plant.load", low=0.0, high=LOAD_MAX,
                                  what=f"a cargo load must lie in [0, {LOAD_MAX:g}] kg")
        sign = pt.get("aligning_sign", 1)
        if sign not in (1, -1) or isinstance(sign, bool):
            raise ctx.err("plant.aligning_sign", f"must be 1 (printed) or -1 (physical), got {sign!r}")
        design = pt.get("design", "nominal")
        if design not in ("nominal", "operating-point"):
            raise ctx.err("plant.design", f"must be 'nominal' or 'operating-point', got {design!r}")
        dsp = _number(pt, "design_speed", BASE_SPEED, ctx, "plant.design_speed", low=0.0, low_open=True, high=V_MAX)
        dld = _number(pt, "design_load", 0.0, ctx, "plant.design_load", low=0.0, high=LOAD_MAX)
        plant = PlantSpec(model, speed, load, int(sign), design, dsp, dld)
    else:
        bad = sorted(set(pt) - {"model"})
        if bad:
            raise ctx.err(f"plant.{bad[0]}", f"applies only to model = 'family' (speed and load need the "
                                             f"forklift family), got model = {model!r}")
        plant = PlantSpec(model)

    # uncertainty ----------------------------------------------------------------------------
    ut = _table(d, "uncertainty", ctx)
    um = ut.get("model", "paper")
    if um not in UNCERTAINTY_MODELS:
        raise ctx.err("uncertainty.model", f"unknown uncertainty model {um!r}; known: {', '.join(UNCERTAINTY_MODELS)}")
    scale = parse_distribution(ut.get("scale", 0.1), ctx=ctx, key="uncertainty.scale", low=0.0,
                               what="a scale must be >= 0")
    rA = _number(ut, "dA_radius", 0.1, ctx, "uncertainty.dA_radius", low=0.0)
    rB = _number(ut, "dB_radius", 0.1, ctx, "uncertainty.dB_radius", low=0.0)
    norm = ut.get("norm", "spectral")
    if norm not in ("spectral", "frobenius"):
        raise ctx.err("uncertainty.norm", f"must be 'spectral' or 'frobenius', got {norm!r}")
    fill = ut.get("fill", "volume")
    if fill not in ("volume", "surface"):
        raise ctx.err("uncertainty.fill", f"must be 'volume' or 'surface', got {fill!r}")
    dA_rows = _names(ut.get("dA_rows", [s for s in sensors if s not in SBW_KINEMATIC_ROWS]),
                     "uncertainty.dA_rows", ctx, sensors, what="state")
    dB_rows = _names(ut.get("dB_rows", ["delta_dot"]), "uncertainty.dB_rows", ctx, sensors, what="state")
    if um != "ball":
        for k in ("dA_radius", "dB_radius", "norm", "fill", "dA_rows", "dB_rows"):
            if k in ut:
                raise ctx.err(f"uncertainty.{k}", f"applies only to model = 'ball', got model = {um!r}")
    if um != "paper" and "scale" in ut:
        raise ctx.err("uncertainty.scale", f"applies only to model = 'paper', got model = {um!r}")
    uncertainty = UncertaintySpec(um, scale, rA, rB, norm, fill, dA_rows, dB_rows)

    # theta, noise, reference -------------------------------------------------------------------
    tt = _table(d, "theta", ctx)
    theta = ThetaSpec(
        enabled=parse_distribution(tt.get("enabled", True), ctx=ctx, key="theta.enabled", kind="bool"),
        amplitude=parse_distribution(tt.get("amplitude", 1.0), ctx=ctx, key="theta.amplitude"),
        omega=parse_distribution(tt.get("omega", 2.0), ctx=ctx, key="theta.omega", low=0.0,
                                 what="a frequency must be >= 0"),
        phase=parse_distribution(tt.get("phase", 0.0), ctx=ctx, key="theta.phase"))
    nt = _table(d, "noise", ctx)
    noise = NoiseSpec(parse_distribution(nt.get("sd", 0.0), ctx=ctx, key="noise.sd", low=0.0,
                                         what="a noise level must be >= 0"),
                      _names(nt.get("sensors", "all"), "noise.sensors", ctx, sensors))
    rt = _table(d, "reference", ctx)
    r0 = _number(rt, "start", 2.0, ctx, "reference.start", low=0.0)
    r1 = _number(rt, "end", 16.0, ctx, "reference.end", allow_inf=True)
    if not r1 > r0:
        raise ctx.err("reference.end", f"must be > start = {r0:g}, got {r1:g}")
    reference = ReferenceSpec(parse_distribution(rt.get("value", 0.1), ctx=ctx, key="reference.value"), r0, r1)

    # detection ----------------------------------------------------------------------------
    dtab = _table(d, "detection", ctx)
    J = parse_distribution(dtab.get("J", 0.02), ctx=ctx, key="detection.J", low=0.0, low_open=True,
                           what="a detection threshold must be > 0")
    T_d = _number(dtab, "T_d", 0.02, ctx, "detection.T_d", low=0.0)
    roc = dtab.get("roc", {})
    if not isinstance(roc, dict) or set(roc) - {"min", "max", "count"}:
        raise ctx.err("detection.roc", f"must be a table with keys min, max, count, got {roc!r}")
    rmin = _number(roc, "min", 1e-3, ctx, "detection.roc.min", low=0.0, low_open=True)
    rmax = _number(roc, "max", 1.0, ctx, "detection.roc.max", low=rmin, low_open=True)
    rcount = _number(roc, "count", 37, ctx, "detection.roc.count", low=2, integer=True)
    if rcount > 1000:
        raise ctx.err("detection.roc.count", f"must be <= 1000, got {rcount}")
    detection = DetectionSpec(J, T_d, rmin, rmax, rcount)

    # faults -------------------------------------------------------------------------------
    ft = _table(d, "faults", ctx)
    ftype = parse_distribution(ft.get("type", {"dist": "choice", "values": ["gain", "stuck", "bias", "drift"]}),
                               ctx=ctx, key="faults.type", kind="str", allowed=CAMPAIGN_FAULT_TYPES)
    fsensor = ft.get("sensor", {"dist": "choice", "values": list(monitored)})
    named = fsensor.get("values", [fsensor.get("value")]) if isinstance(fsensor, dict) else [fsensor]
    for v in (named if isinstance(named, list) else []):      # a non-array: parse_distribution says so
        if isinstance(v, str) and v not in sensors:
            raise ctx.err("faults.sensor", f"unknown sensor {v!r}; known: {', '.join(sensors)}")
        if isinstance(v, str) and v not in monitored:
            raise ctx.err("faults.sensor", f"sensor {v!r} is not monitored; campaign faults act on the "
                                           f"monitored sensors {', '.join(monitored)}")
    fsensor = parse_distribution(fsensor, ctx=ctx, key="faults.sensor", kind="str", allowed=monitored)
    onset = parse_distribution(ft.get("onset", {"dist": "uniform", "low": 3.0, "high": 6.0}), ctx=ctx,
                               key="faults.onset", low=0.0, high=horizon, high_open=True,
                               what=f"an onset must lie in [0, horizon = {horizon:g}) s")
    duration = parse_distribution(ft.get("duration", math.inf), ctx=ctx, key="faults.duration", low=0.0,
                                  low_open=True, allow_inf=True, what="a duration must be > 0")
    fsign = ft.get("sign", "random")
    if fsign not in ("random", "positive", "negative"):
        raise ctx.err("faults.sign", f"must be 'random', 'positive' or 'negative', got {fsign!r}")
    mt = ft.get("magnitude", {})
    if not isinstance(mt, dict):
        raise ctx.err("faults.magnitude", f"must be a table keyed by fault type, got {type(mt).__name__}")
    bad = sorted(set(mt) - set(CAMPAIGN_FAULT_TYPES))
    if bad:
        raise ctx.err("faults.magnitude", f"unknown fault type(s) {bad}; known: {', '.join(CAMPAIGN_FAULT_TYPES)}")
    mags = {}
    for t in ftype.outcomes():
        spec_m = mt.get(t, DEFAULT_MAGNITUDES[t])
        hi = 1.0 if t == "gain" else None
        mags[t] = parse_distribution(spec_m, ctx=ctx, key=f"faults.magnitude.{t}", low=0.0, high=hi,
                                     low_open=(t == "saturation"),
                                     what=("a saturation limit must be > 0" if t == "saturation" else
                                           "a gain-fault magnitude (loss fraction) must lie in [0, 1]"
                                           if t == "gain" else "a fault magnitude must be >= 0"))
    faults = FaultSpec(ftype, fsensor, onset, duration, fsign, mags)

    # designs ------------------------------------------------------------------------------
    obs = d.get("observer", {})
    cdes = d.get("controller_design", {})
    for key, tab in (("observer", obs), ("controller_design", cdes)):
        if not isinstance(tab, dict):
            raise ctx.err(key, f"must be a table, got {type(tab).__name__}")
    obs = _observer_options(obs, ctx)
    cdes = _controller_options(cdes, ctx)

    et = _table(d, "execution", ctx)
    engine = d.get("engine", "auto")
    if engine not in ENGINES:
        raise ctx.err("engine", f"unknown engine {engine!r}; known: {', '.join(ENGINES)}")
    if engine == "auto":
        noisy = (bool(noise.sensors) and not (isinstance(noise.sd, Fixed) and not noise.sd.value > 0)) \
            or "noise" in ftype.outcomes()
        engine = "scalar" if noisy else "simd"
    execution = ExecutionSpec(_number(et, "chunk_size", 50, ctx, "execution.chunk_size", low=1, integer=True),
                              _number(et, "max_log_mb", 512.0, ctx, "execution.max_log_mb", low=1.0))
    rpt = _table(d, "report", ctx)
    report = ReportSpec(_number(rpt, "magnitude_bins", 4, ctx, "report.magnitude_bins", low=1, integer=True),
                        _number(rpt, "size_bins", 6, ctx, "report.size_bins", low=1, integer=True))
    return CampaignSpec(name=name, description=desc, runs=runs, seed=seed, fault_free_share=share, dt=dt,
                        horizon=horizon, T_r=T_r, log_dt=log_dt, engine=engine, controllers=tuple(ctrls),
                        monitored=monitored,
                        plant=plant, uncertainty=uncertainty, theta=theta, noise=noise, reference=reference,
                        detection=detection, faults=faults, observer=obs, controller_design=cdes,
                        execution=execution, report=report, source=source)


def _observer_options(obs: dict, ctx: _Ctx) -> dict:
    from ..design.observer import design_observer, observer_options

    obs = dict(obs)
    for k in ("J", "T_d"):
        if k in obs:
            raise ctx.err(f"observer.{k}", f"give {k} in [detection], not in [observer]")
    preset = obs.pop("preset", "default")
    if not isinstance(preset, str):
        raise ctx.err("observer.preset", f"must be a preset name (a string), got {preset!r}")
    try:
        opts = observer_options(preset, **obs)
    except ForkliftFTCError as exc:
        raise ctx.err("observer.preset", str(exc)) from None
    allowed = set(inspect.signature(design_observer).parameters) - {"plant", "monitored", "dt", "J", "T_d"}
    bad = sorted(set(opts) - allowed)
    if bad:
        raise ctx.err(f"observer.{bad[0]}", f"unknown observer option(s) {bad}; known: {sorted(allowed)}")
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in opts.items()}


def _controller_options(cd: dict, ctx: _Ctx) -> dict:
    from ..design.controller import design_controller

    allowed = set(inspect.signature(design_controller).parameters) - {"plant", "monitored", "T_r", "variant"}
    bad = sorted(set(cd) - allowed)
    if bad:
        raise ctx.err(f"controller_design.{bad[0]}", f"unknown controller option(s) {bad}; known: {sorted(allowed)}")
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in cd.items()}
