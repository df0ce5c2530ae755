"""Distributions of campaign quantities: ``Fixed``, ``Uniform``, ``LogUniform``, ``Normal``,
``Choice``, and :func:`parse_distribution`, which builds one from its TOML form and checks its
support against a domain.

The TOML forms (a bare value, or an inline table with a ``dist`` key) are tabulated in
:mod:`forklift_ftc.campaign.spec`.  Errors are :class:`~forklift_ftc.errors.ConfigError` naming
the file and the key (:class:`_Ctx`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

#: Distribution names accepted in ``dist = ...``.
DIST_NAMES = ("choice", "fixed", "loguniform", "normal", "uniform")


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

    def __init__(self, source: str, base_dir=None):
        self.source = source
        self.base_dir = base_dir   # where the spec's relative paths are read from (None: its folder)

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
