"""Detection thresholds calibrated on healthy data (theory §4.14).

The uncertainty-aware threshold ``J_i(t)`` of theory §4.8 is a bound: it holds for every model
error of the stated set at once, so on the trucks that actually occur it sits far above the
fault-free residual.  Calibration keeps its *shape* (it follows the operating point) and scales
it by one number ``q`` learnt from healthy runs: the calibrated decision flags channel ``i`` when
``|f_hat_i| > q J_i(t)`` for the persistence ``T_d``.

Score of a healthy run (or log segment) ``r``::

    s_r = max_i max_t  min_{tau in window(t)}  |f_hat_i(tau)| / J_i(tau)

with the window the kernel's persistence: the ``N + 1`` samples ``t - N dt .. t``,
``N = ceil(T_d / dt - 1e-9)`` (the kernel flags when every sample from the onset on exceeds for
``T_d``).  A run alarms at scale ``q`` iff ``s_r > q``: before its first alarm the run's
trajectory does not depend on ``q`` (the flags change the loop only after they latch), so the
score is exactly the deployed decision.  From a record decimated by ``e`` (every e-th sample),
any N + 1 consecutive samples contain ``floor((N + 1) / e)`` consecutive recorded ones; the score
over windows of that many recorded samples is an upper bound of the exact one, so the guarantee
below still holds (conservatively).

Threshold: ``q = s_(k)``, the k-th smallest of the n calibration scores.  If the n calibration
runs and a new run are exchangeable (independent draws from one scenario distribution), the
new run's false-alarm probability is ``FAR = 1 - F(q) ~ Beta(n + 1 - k, k)`` over the draw of
the calibration set (continuous scores; Vovk et al. 2005; Angelopoulos & Bates 2021):

* ``mode = "marginal"``: ``k = ceil((n + 1)(1 - alpha))``, so ``E[FAR] = (n + 1 - k)/(n + 1) <= alpha``;
* ``mode = "pac"`` (default): the smallest k with ``P(Beta(n + 1 - k, k) > alpha) <= delta``, so
  that this calibration's own FAR exceeds ``alpha`` with probability at most ``delta``.

What breaks the guarantee: a new run that is not drawn like the calibration runs (a truck, load,
speed, noise level or model error outside the calibration data, another horizon, another
design).  :meth:`ThresholdCalibration.check_range` compares a new run's descriptors with the
ranges the calibration covered.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

import numpy as np

from .._validate import as_float, as_int
from ..errors import ArgumentTypeError, ConfigError, DesignError, ParameterError
from .report import Check, DesignReport

#: calibration file format tag
FORMAT = "forklift-ftc threshold calibration v1"
#: calibration modes (see the module docstring)
MODES = ("pac", "marginal")


def persistence_samples(T_d: float, dt: float) -> int:
    """N: the kernel flags after ``N + 1`` consecutive exceeding samples, ``N = ceil(T_d/dt - 1e-9)``."""
    return max(0, int(math.ceil(float(T_d) / float(dt) - 1e-9)))


def run_score(f_hat, J, *, dt: float, T_d: float, record_every: int = 1, invalid=None) -> np.ndarray:
    """Per-channel calibration score of one healthy record (see the module docstring).

    Parameters
    ----------
    f_hat : (K, q) the decision statistic at the recorded samples (``SimResult.f_hat``) [sensor unit]
    J : (K, q) or (q,) the threshold it was tested against (``SimResult.J``) [sensor unit]
    dt : float, the kernel's sample time [s]; T_d : float, the persistence [s]
    record_every : int, the record keeps every ``record_every``-th kernel sample (1: exact score;
        more: an upper bound of it)
    invalid : (K, q) bool, optional, samples the decision does not test (a missing reading):
        no window containing one counts

    Returns
    -------
    (q,) ``max_t min_window |f_hat| / J`` per channel (0 where no full window exists).
    """
    F = np.asarray(f_hat, dtype=float)
    if F.ndim != 2:
        raise ParameterError(f"f_hat must be (K, q), got shape {F.shape}")
    Jt = np.broadcast_to(np.asarray(J, dtype=float), F.shape)
    if not np.all(Jt[np.isfinite(Jt)] > 0):
        raise ParameterError("J must be positive (the threshold the decision tested)")
    e = as_int("record_every", record_every, low=1)
    L = max(1, (persistence_samples(T_d, dt) + 1) // e)
    with np.errstate(invalid="ignore"):
        r = np.abs(F) / Jt
    bad = ~np.isfinite(r)
    if invalid is not None:
        bad |= np.asarray(invalid, dtype=bool)
    r = np.where(bad, -np.inf, r)
    K = r.shape[0]
    if K < L:
        return np.zeros(F.shape[1])
    m = r[L - 1:].copy()
    for s in range(1, L):                      # sliding minimum over L samples (L small: passes)
        np.minimum(m, r[L - 1 - s:K - s], out=m)
    out = m.max(axis=0)
    return np.where(np.isfinite(out), out, 0.0)


def conformal_rank(n: int, alpha: float, *, mode: str = "pac", delta: float = 0.05) -> int:
    """Rank k (1-based) of the calibration score that is the threshold.

    ``"marginal"``: ``ceil((n + 1)(1 - alpha))``; ``"pac"``: the smallest k with
    ``P(Beta(n + 1 - k, k) > alpha) <= delta``.

    Raises
    ------
    DesignError
        ``n`` too small for ``alpha`` (and ``delta``): the message says how many runs are needed.
    """
    from scipy.stats import beta

    n = as_int("n", n, low=1)
    alpha = as_float("alpha", alpha, low=0.0, high=1.0, low_open=True, high_open=True)
    if mode not in MODES:
        raise ParameterError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "marginal":
        k = int(math.ceil((n + 1) * (1.0 - alpha) - 1e-12))
        if k > n:
            raise DesignError(f"{n} calibration runs are too few for alpha = {alpha:g}: need n >= "
                              f"{int(math.ceil(1.0 / alpha)) - 1}")
        return k
    delta = as_float("delta", delta, low=0.0, high=1.0, low_open=True, high_open=True)
    ks = np.arange(1, n + 1)
    ok = beta.sf(alpha, n + 1 - ks, ks) <= delta
    if not ok.any():
        need = int(math.ceil(math.log(delta) / math.log1p(-alpha)))
        raise DesignError(f"{n} calibration runs are too few for alpha = {alpha:g} with delta = {delta:g}: "
                          f"need n >= {need}")
    return int(ks[np.argmax(ok)])


def far_law(n: int, k: int) -> dict:
    """The law of the false-alarm probability of a calibration at rank k of n: mean, 95th
    percentile and sd of ``Beta(n + 1 - k, k)``."""
    from scipy.stats import beta

    a, b = n + 1 - k, k
    return {"mean": a / (n + 1), "q95": float(beta.ppf(0.95, a, b)), "sd": float(beta.std(a, b))}


@dataclass(frozen=True)
class ThresholdCalibration:
    """A calibrated detection threshold: the decision flags when ``|f_hat_i| > scale J_i(t)``.

    Attributes
    ----------
    scale : float              q, the multiplier of the design's own threshold ``J_i(t)`` (theory §4.8)
                               or of its fixed ``J`` (``shape = "fixed"``) [-]
    alpha : float              stated false-alarm probability per unit (run or segment)
    mode : str                 "pac" or "marginal" (see the module docstring)
    delta : float              the PAC level (``mode = "pac"``)
    n, k : int                 calibration units and the rank of the chosen score
    unit : str                 "run" (a simulated run) or "segment" (a piece of a healthy log)
    unit_s : float             the length of one unit [s] (for the rate per hour)
    scores : tuple of float    the n calibration scores, sorted
    sensors : tuple of str     the monitored sensors
    shape : str                "adaptive" (J_i(t) of §4.8) or "fixed" (the constant J)
    ranges : dict              descriptor -> [min, max] over the calibration units (what it covered)
    source : str               where the healthy data came from
    """

    scale: float
    alpha: float
    mode: str
    delta: float
    n: int
    k: int
    unit: str
    unit_s: float
    scores: tuple
    sensors: tuple
    shape: str = "adaptive"
    ranges: dict = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        object.__setattr__(self, "scale", as_float("scale", self.scale, low=0.0, low_open=True))
        if self.shape not in ("adaptive", "fixed"):
            raise ParameterError(f"shape must be 'adaptive' or 'fixed', got {self.shape!r}")
        for name in ("alpha", "delta"):               # probabilities, as conformal_rank takes them
            v = as_float(name, getattr(self, name))
            if not 0.0 < v < 1.0:
                raise ParameterError(f"{name} must lie in (0, 1), got {v:g}")
            object.__setattr__(self, name, v)
        if self.mode not in MODES:
            raise ParameterError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.unit not in ("run", "segment"):
            raise ParameterError(f"unit must be 'run' or 'segment', got {self.unit!r}")
        object.__setattr__(self, "unit_s", as_float("unit_s", self.unit_s, low=0.0, low_open=True))
        n = as_int("n", self.n, low=1)
        k = as_int("k", self.k, low=1)
        if k > n:
            raise ParameterError(f"k must be a rank 1 <= k <= n = {n}, got {k}")
        if len(self.scores) != n:
            raise ParameterError(f"scores must hold the n = {n} calibration scores, got {len(self.scores)}")

    @property
    def far(self) -> dict:
        """The false-alarm probability per unit: its law over calibration sets and the stated bounds."""
        law = far_law(self.n, self.k)
        out = {"alpha": self.alpha, "mode": self.mode, "mean": law["mean"], "q95": law["q95"], "sd": law["sd"]}
        if self.mode == "pac":
            out["delta"] = self.delta
        # expected false alarms per hour of operation, back-to-back units each alarming w.p. <= alpha
        out["alarms_per_hour"] = self.alpha * 3600.0 / self.unit_s
        return out

    def statement(self) -> str:
        """One sentence: what the calibration guarantees and under which assumption."""
        f = self.far
        if self.mode == "pac":
            g = (f"P(false alarm per {self.unit} > {self.alpha:g}) <= {self.delta:g} over calibration sets "
                 f"(mean {f['mean']:.4f})")
        else:
            g = f"E[false alarms per {self.unit}] = {f['mean']:.4f} <= {self.alpha:g}"
        return (f"q = {self.scale:.4g} (rank {self.k} of {self.n} healthy {self.unit}s of {self.unit_s:g} s): {g}, "
                f"if a new {self.unit} is drawn like the calibration {self.unit}s")

    def check_range(self, **values) -> list[str]:
        """Descriptors of new data outside the calibrated ranges, one line each (empty: inside).

        ``values``: descriptor -> one value or the values of m new units.  A new unit drawn like
        the n calibration units falls outside their [min, max] with probability ``2 / (n + 1)``
        (over both draws; given the calibration the share outside is ``Beta(2, n - 1)``, so the
        count among m new units is beta-binomial); with fewer than 20 values any one beyond the
        range by more than 5 % of its span is reported (one new unit exceeds the maximum of n with
        probability 1 / (n + 1) even when drawn alike), with more the count outside when that law
        makes it improbable (p < 1e-3): the
        new data are then not drawn like the calibration data, and the guarantee does not cover them.
        """
        from scipy.stats import betabinom

        out = []
        for k, v in values.items():
            if k not in self.ranges or v is None:
                continue
            lo, hi = self.ranges[k]
            v = np.asarray(v, dtype=float).ravel()
            v = v[np.isfinite(v)]
            if not v.size:
                continue
            tol = 1e-9 * max(abs(lo), abs(hi), 1e-300)
            if v.size < 20:              # a few new units: beyond the extremes by 5 % of the span
                tol = max(tol, 0.05 * (hi - lo))
            outside = int(((v < lo - tol) | (v > hi + tol)).sum())
            if not outside:
                continue
            if v.size >= 20 and self.n >= 2 and betabinom.sf(outside - 1, v.size, 2, self.n - 1) >= 1e-3:
                continue
            out.append(f"{k}: {outside} of {v.size} values in [{v.min():.4g}, {v.max():.4g}] lie outside the "
                       f"calibrated [{lo:.4g}, {hi:.4g}]: the false-alarm guarantee does not cover them")
        return out

    def report(self) -> DesignReport:
        """The calibration as a design report (checks and quantities)."""
        s = np.asarray(self.scores, dtype=float)
        # the chosen rank is the k-th score: the in-sample rate above it is (n - k) / n by construction
        checks = (Check("scale is the rank-k calibration score", bool(np.sort(s)[self.k - 1] == self.scale)
                        if s.size >= self.k else False, self.scale, f"s_({self.k}) of the {self.n} scores", "§4.14"),)
        q = {"scale q": self.scale, "alpha": self.alpha, "mode": self.mode, "n": self.n, "k": self.k,
             "unit": f"{self.unit} of {self.unit_s:g} s", "false-alarm probability": self.far,
             "score quantiles (50, 90, 99 %)": [float(np.quantile(s, x)) for x in (0.5, 0.9, 0.99)] if s.size else [],
             "ranges": self.ranges, "source": self.source, "statement": self.statement()}
        return DesignReport("calibrated threshold (theory §4.14)", checks, q)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["scores"] = [float(x) for x in self.scores]
        d["sensors"] = list(self.sensors)
        d["ranges"] = {k: [float(a), float(b)] for k, (a, b) in self.ranges.items()}
        return {"format": FORMAT, **d, "far": self.far, "statement": self.statement()}

    def to_json(self, path=None) -> str:
        """JSON text of the calibration (written to ``path`` when given)."""
        text = json.dumps(self.to_dict(), indent=1, allow_nan=True)
        if path is not None:
            from pathlib import Path

            Path(path).write_text(text + "\n")
        return text

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "calibration") -> "ThresholdCalibration":
        """The calibration :meth:`to_dict` wrote, checked: every key known (``far`` and
        ``statement`` are derived from the others and not read back), each value valid, the scores
        sorted, ``k`` the rank the rule (``n``, ``alpha``, ``mode``, ``delta``) gives and ``scale``
        the k-th score (to rounding).  A file that fails is a :class:`ConfigError` naming
        ``source`` and the key."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ConfigError(f"{source}: not a threshold calibration (format {FORMAT!r} expected, got {got!r})")
        keys = {f.name for f in dataclasses.fields(cls)}
        missing = {"scale", "alpha", "mode", "delta", "n", "k", "unit", "unit_s", "scores", "sensors"} - set(d)
        if missing:
            raise ConfigError(f"{source}: missing keys {sorted(missing)}")
        unknown = set(d) - keys - {"format", "far", "statement"}
        if unknown:
            raise ConfigError(f"{source}: unknown keys {sorted(unknown)} (a calibration file holds "
                              f"{sorted(keys | {'format', 'far', 'statement'})})")
        kw = {k: v for k, v in d.items() if k in keys}
        try:
            kw["scores"] = _numbers(source, "scores", kw["scores"])
            if not isinstance(kw["sensors"], list) or not all(isinstance(x, str) for x in kw["sensors"]):
                raise ConfigError(f"{source}: sensors must be a list of sensor names, got {kw['sensors']!r}")
            kw["sensors"] = tuple(kw["sensors"])
            rg = kw.get("ranges", {})
            if not isinstance(rg, dict):
                raise ConfigError(f"{source}: ranges must be an object descriptor -> [min, max], got {rg!r}")
            kw["ranges"] = {k: _numbers(source, f"ranges.{k}", v, size=2) for k, v in rg.items()}
            if not isinstance(kw.get("source", ""), str):
                raise ConfigError(f"{source}: source must be a string, got {kw['source']!r}")
            cal = cls(**kw)
        except (ParameterError, TypeError) as exc:
            raise ConfigError(f"{source}: {exc}") from None
        s = np.asarray(cal.scores)
        bad = np.flatnonzero(np.isnan(s) | (s < 0))
        if bad.size:
            raise ConfigError(f"{source}: scores must be >= 0 (inf allowed), scores[{bad[0]}] is {s[bad[0]]:g}")
        down = np.flatnonzero(np.diff(s) < 0)
        if down.size:
            i = int(down[0])
            raise ConfigError(f"{source}: scores must be sorted ascending (as calibrate writes them), scores[{i + 1}] "
                              f"= {s[i + 1]:.6g} < scores[{i}] = {s[i]:.6g}")
        try:
            rank = conformal_rank(cal.n, cal.alpha, mode=cal.mode, delta=cal.delta)
        except DesignError as exc:
            raise ConfigError(f"{source}: n = {cal.n} does not fit alpha = {cal.alpha:g}: {exc}") from None
        if cal.k != rank:
            raise ConfigError(f"{source}: k must be the rank the {cal.mode} rule gives for n = {cal.n}, alpha = "
                              f"{cal.alpha:g}" + (f", delta = {cal.delta:g}" if cal.mode == "pac" else "")
                              + f" (k = {rank}), got {cal.k}")
        if not math.isclose(cal.scale, s[cal.k - 1], rel_tol=1e-9):
            raise ConfigError(f"{source}: scale must be the rank-k score scores[{cal.k - 1}] = {float(s[cal.k - 1])!r} "
                              f"(k = {cal.k}), got {cal.scale!r}")
        return cal

    @classmethod
    def load(cls, path) -> "ThresholdCalibration":
        """Read a calibration file written by :meth:`to_json` (``forklift-ftc calibrate``)."""
        from pathlib import Path

        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{p}: calibration file not found") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{p}: cannot read the calibration ({exc})") from None
        return cls.from_dict(d, source=str(p))


def _numbers(source: str, key: str, value, *, size: int | None = None) -> tuple:
    """A JSON list of numbers (``size`` of them where given) as a tuple of floats."""
    if not isinstance(value, list) or (size is not None and len(value) != size):
        want = f"a list of {size} numbers" if size is not None else "a list of numbers"
        raise ConfigError(f"{source}: {key} must be {want}, got {value!r}")
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ConfigError(f"{source}: {key}[{i}] must be a number, got {x!r}")
    return tuple(float(x) for x in value)


def calibrate_threshold(scores, *, alpha: float = 0.01, mode: str = "pac", delta: float = 0.05, sensors=(),
                        shape: str = "adaptive", unit: str = "run", unit_s: float, ranges=None,
                        source: str = "") -> ThresholdCalibration:
    """Calibrate the threshold scale from the scores of healthy units (theory §4.14).

    Parameters
    ----------
    scores : (n,) or (n, q) calibration scores (:func:`run_score` of each healthy unit); per
        channel scores are reduced by their maximum (one decision for all channels: the false-alarm
        probability of the whole diagnoser is bounded, each channel's too)
    alpha : float, stated false-alarm probability per unit, in (0, 1)
    mode : "pac" (default) or "marginal"; delta : PAC level in (0, 1)
    sensors : names of the monitored sensors; shape : "adaptive" or "fixed" (the observer's threshold)
    unit : "run" or "segment"; unit_s : length of a unit [s]
    ranges : dict descriptor -> values over the units (stored as [min, max])

    Returns
    -------
    ThresholdCalibration
    """
    s = np.asarray(scores, dtype=float)
    if s.ndim == 2:
        s = s.max(axis=1)
    if s.ndim != 1 or s.size == 0:
        raise ParameterError(f"scores must be (n,) or (n, q) with n >= 1, got shape {np.shape(scores)}")
    if np.any(np.isnan(s)) or np.any(s < 0):        # +inf: a unit that alarms at every scale (diverged)
        bad = int(np.flatnonzero(np.isnan(s) | (s < 0))[0])
        raise ParameterError(f"scores must be >= 0 (inf allowed), unit {bad} has {s[bad]!r}")
    if unit not in ("run", "segment"):
        raise ParameterError(f"unit must be 'run' or 'segment', got {unit!r}")
    unit_s = as_float("unit_s", unit_s, low=0.0, low_open=True)
    k = conformal_rank(s.size, alpha, mode=mode, delta=delta)
    srt = np.sort(s)
    q = float(srt[k - 1])
    if not math.isfinite(q):
        raise DesignError(f"the calibration score of rank {k} of {s.size} is infinite: too many healthy units "
                          "alarm at every scale (diverged runs)")
    if q <= 0:
        raise DesignError(f"the calibration score of rank {k} of {s.size} is {q:g}: the healthy residual is zero, "
                          "so no scale of the threshold is learnt (the data holds no noise or model error)")
    rg = {}
    for key, v in (ranges or {}).items():
        v = np.asarray(v, dtype=float)
        if np.isfinite(v).any():
            rg[str(key)] = (float(np.nanmin(v)), float(np.nanmax(v)))
    return ThresholdCalibration(scale=q, alpha=float(alpha), mode=mode, delta=float(delta), n=int(s.size), k=k,
                                unit=unit, unit_s=unit_s, scores=tuple(float(x) for x in srt),
                                sensors=tuple(sensors), shape=shape, ranges=rg, source=source)


def with_calibration(observer, calibration: ThresholdCalibration | None):
    """``observer`` deciding with the calibrated threshold (None: back to its own threshold).

    The scale multiplies every threshold the kernel tests (``J_i(t)`` or the fixed ``J``, and the
    exact relations' ``h``, theory §4.12); the observer's own threshold stays the design's bound.
    The calibrated decision is the persistence rule the score was computed for: a log design's
    sequential decision (``decision_cusum``, theory §4.13) is off under a calibration (its false
    alarms are not what the score bounds).

    Raises
    ------
    ParameterError
        The calibration was made for another kind of threshold (adaptive vs fixed) or other sensors.
    """
    if calibration is not None and not isinstance(calibration, ThresholdCalibration):
        raise ArgumentTypeError(f"calibration must be a ThresholdCalibration or None, got {type(calibration).__name__}")
    if calibration is not None:
        shape = "adaptive" if getattr(observer, "threshold", None) is not None else "fixed"
        if calibration.shape != shape:
            raise ParameterError(f"the calibration scales the {calibration.shape} threshold, the observer has the {shape} one "
                                 "(calibrate with the design that will decide)")
        names = tuple(observer.monitored_names)
        if calibration.sensors and tuple(calibration.sensors) != names:
            raise ParameterError(f"the calibration is for sensors {list(calibration.sensors)}, the observer monitors "
                                 f"{list(names)}")
        # the score is the persistence rule's: a log design's sequential decision (§4.13) is not what it bounds
        return dataclasses.replace(observer, calibration=calibration, decision_cusum=None)
    return dataclasses.replace(observer, calibration=calibration)


def decision_scale(observer) -> float:
    """The factor on every threshold the observer's decision tests (1 without a calibration)."""
    cal = getattr(observer, "calibration", None)
    return 1.0 if cal is None else float(cal.scale)
