"""Metrics of a run against its fault-free baseline (theory §6).

All times in seconds; fault quantities in the sensor's unit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ._validate import as_float
from .errors import ArgumentTypeError, ParameterError
from .sim.simulate import SimResult


@dataclass(frozen=True)
class WindowMetrics:
    """Reconstruction quality over one fault window of one monitored sensor."""

    sensor: str
    t0: float
    t1: float
    t_conv_s: float | None
    rms_error: float
    rms_fault: float


@dataclass(frozen=True)
class Metrics:
    """Metrics of one scenario run (schema of ``metrics.json``, theory §6).

    ``t_detect_s``: first latched flag on a faulty monitored sensor; ``windows``: per fault
    window; ``max_false_fhat``: max |f_hat| on channels without a fault (where every channel
    has one: before the first onset); ``t_recover_s`` / ``t_recover10_s``: T_rec and T_rec10
    after T_r (None: not recovered by the end of the window); ``chatter_u_pp``: peak-to-peak
    of u minus its 5 ms moving average over the chattering window.
    """

    t_detect_s: float | None
    windows: list
    max_false_fhat: float
    t_recover_s: float | None
    t_recover10_s: float | None
    chatter_u_pp: float
    false_flags: list = field(default_factory=list)
    peak_dev_4_8: list = field(default_factory=list)
    rms_dev_late: float | None = None
    peak_u: float = 0.0
    tolerances: list = field(default_factory=list)
    status: str = "ok"

    def to_dict(self) -> dict:
        d = asdict(self)
        return _clean(d)


def _clean(v):
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


def rms(a: np.ndarray) -> float:
    """Root mean square of the finite entries of ``a`` (NaN when there are none)."""
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a ** 2))) if a.size else math.nan


def output_deviation(x: np.ndarray, x_ff: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deviation of the outputs ``y = C x`` of a run from those of its fault-free run.

    Parameters
    ----------
    x, x_ff : (K, n) true states of the run and of the fault-free run, at the same times.
    C : (r, n) the output rows (e.g. ``plant.C[S, :]`` for the monitored sensors S).

    Returns
    -------
    dev : (K, r) ``y - y_ff``;  y_ff : (K, r) the fault-free outputs.
    """
    y_ff = x_ff @ C.T
    return x @ C.T - y_ff, y_ff


def output_scale(y_ff: np.ndarray) -> np.ndarray:
    """Peak ``|y_ff|`` per output, shape (r,): the scale of the recovery tolerances (theory §6)."""
    return np.max(np.abs(y_ff), axis=0)


def peak_deviation(t: np.ndarray, dev: np.ndarray, window: tuple = (-math.inf, math.inf), *,
                   eps: float = 0.0) -> np.ndarray | None:
    """Peak ``|dev|`` per output over the samples of :func:`window_mask` (``window``, ``eps``),
    shape (r,); None when the window holds no sample."""
    sel = window_mask(t, window[0], window[1], eps=eps)
    return np.max(np.abs(dev[sel]), axis=0) if sel.any() else None


def window_mask(t: np.ndarray, t0: float, t1: float, *, eps: float = 0.0) -> np.ndarray:
    """Samples of the window ``[t0, t1)``, both ends moved back by ``eps`` (a rounding guard)."""
    return (t >= t0 - eps) & (t < t1 - eps)


def settled_window(t: np.ndarray, t0: float, t1: float, settle_s: float, *, eps: float = 0.0) -> np.ndarray:
    """Samples of a fault window ``[t0, t1)`` from ``t0 + settle_s`` on, where the reconstruction
    error is measured (the whole window when it is shorter than ``settle_s``)."""
    sel = window_mask(t, t0, t1, eps=eps)
    rsel = sel & (t >= t0 + settle_s - eps)
    return rsel if rsel.any() else sel


def recovery_time(t: np.ndarray, dev: np.ndarray, tol: np.ndarray, t_from: float, t_to: float) -> float | None:
    """Time after ``t_from`` from which ``|dev[:, j]| <= tol[j]`` for all j up to ``t_to``.

    Parameters
    ----------
    t : (K,) times; dev : (K, r) deviations; tol : (r,) tolerances.

    Returns 0.0 if never violated, None if still violated at ``t_to``.
    """
    sel = (t >= t_from - 1e-12) & (t <= t_to + 1e-12)
    if not sel.any():
        return None
    ts, ds = t[sel], np.abs(dev[sel])
    bad = np.any(~(ds <= tol[None, :]), axis=1)
    if not bad.any():
        return 0.0
    last = int(np.nonzero(bad)[0][-1])
    if last == ts.size - 1:
        return None
    return float(ts[last + 1] - t_from)


def convergence_time(t: np.ndarray, err: np.ndarray, thr: float, t0: float) -> float | None:
    """Time after ``t0`` from which ``|err| <= thr`` for the rest of the samples (None: never)."""
    ok = np.abs(err) <= thr
    if ok.all():
        return 0.0 if t.size else None
    last_bad = int(np.nonzero(~ok)[0][-1])
    if last_bad == t.size - 1:
        return None
    return float(t[last_bad + 1] - t0)


def chattering_pp(t: np.ndarray, sig: np.ndarray, window: tuple[float, float], *, avg_s: float = 5e-3) -> float:
    """Peak-to-peak of ``sig - moving_average(sig, avg_s)`` over ``window`` (theory §6)."""
    if t.size < 2:
        return math.nan
    dtl = float(t[1] - t[0])
    nwin = max(1, int(round(avg_s / dtl)))
    sel = (t >= window[0]) & (t <= window[1])
    if sel.sum() <= nwin:
        return math.nan
    s = sig[sel]
    kern = np.ones(nwin) / nwin
    ma = np.convolve(s, kern, mode="valid")          # trailing average ending at each sample
    resid = s[nwin - 1:] - ma
    return float(resid.max() - resid.min())


@dataclass(frozen=True)
class MetricWindows:
    """Where :func:`evaluate` measures its window-bound quantities (times in s).

    Attributes
    ----------
    chatter : (float, float) or None
        Window of the chattering measure ``chatter_u_pp``; None: from ``T_r`` (0 when the FTC
        never engages) to the horizon.
    peak : (float, float) or None
        Window of the peak deviation of the monitored outputs from the fault-free run
        (``peak_dev_4_8``, named after the paper's 4-8 s window); None: the whole run.
    late_from : float or None
        Start of the late RMS deviation of the first monitored output (``rms_dev_late``);
        None: not measured.
    settle_s : float
        Reconstruction RMS is taken from onset + ``settle_s`` to the end of each fault window.
    tol_fraction : float
        Recovery tolerance as a fraction of the baseline's peak |output| (T_rec10 uses twice it).
    avg_s : float
        Moving-average length of the chattering measure.

    The paper's values are :data:`forklift_ftc.paper.PAPER_WINDOWS` (theory §6).
    """

    chatter: tuple | None = None
    peak: tuple | None = None
    late_from: float | None = None
    settle_s: float = 0.5
    tol_fraction: float = 0.05
    avg_s: float = 5e-3

    def __post_init__(self):
        for name in ("chatter", "peak"):
            w = getattr(self, name)
            if w is None:
                continue
            if not isinstance(w, (tuple, list)) or len(w) != 2:
                raise ParameterError(f"MetricWindows.{name} must be a (t0, t1) pair [s] or None, got {w!r}")
            t0, t1 = as_float(f"{name}[0]", w[0], low=0.0), as_float(f"{name}[1]", w[1], allow_inf=True)
            if not t1 > t0:
                raise ParameterError(f"MetricWindows.{name} must have t1 > t0, got ({t0}, {t1})")
            object.__setattr__(self, name, (t0, t1))
        if self.late_from is not None:
            object.__setattr__(self, "late_from", as_float("late_from", self.late_from, low=0.0))
        object.__setattr__(self, "settle_s", as_float("settle_s", self.settle_s, low=0.0))
        object.__setattr__(self, "tol_fraction", as_float("tol_fraction", self.tol_fraction, low=0.0, low_open=True))
        object.__setattr__(self, "avg_s", as_float("avg_s", self.avg_s, low=0.0, low_open=True))


def _diverged_message(what: str, run: SimResult) -> str:
    """Why a run that stopped early ("diverged") cannot be compared with a run that did not:
    where it stopped and what drove it there (the faults with their values, else the rest)."""
    from .runtime.schema import DIVERGENCE_LIMIT

    scn = run.scenario
    variant = run.controller.variant if run.controller is not None else "open loop"
    t_end = float(run.t[-1]) if run.t.size else 0.0
    faults = []
    for f in scn.faults:
        d = f.to_dict()
        vals = ", ".join(f"{k} = {v:g}" for k, v in d.items()
                         if k not in ("type", "sensor", "start", "end", "seed") and isinstance(v, (int, float)))
        faults.append(f"{d['type']} on {d['sensor']}" + (f" ({vals})" if vals else ""))
    cause = (f"a fault value too large for the loop? faults: {'; '.join(faults)}" if faults
             else "the reference, the uncertainty or the design drive it out")
    return (f"{what} of scenario {scn.name!r} ({variant}) diverged after t = {t_end:.4g} s of {scn.horizon:g} s: "
            f"a plant or observer state left +-{DIVERGENCE_LIMIT:g} or is not finite ({cause}); "
            "the metrics need both runs logged at the same times")


def evaluate(result: SimResult, baseline: SimResult, *, windows: MetricWindows | None = None) -> Metrics:
    """Metrics of ``result`` against the fault-free ``baseline`` (theory §6).

    Parameters
    ----------
    result : SimResult
        The faulty run.
    baseline : SimResult
        Same scenario, no faults, FTC off (``scenario.fault_free()``), logged at the same times.
    windows : MetricWindows, optional
        Where the window-bound quantities are measured (default ``MetricWindows()``; the paper's
        protocol: :func:`forklift_ftc.paper.paper_windows`).
    """
    if windows is None:
        windows = MetricWindows()
    elif not isinstance(windows, MetricWindows):
        raise ArgumentTypeError(f"windows must be a MetricWindows, got {type(windows).__name__}")
    settle_s, tol_fraction = windows.settle_s, windows.tol_fraction
    if result.t.shape != baseline.t.shape or not np.allclose(result.t, baseline.t):
        for what, run in (("the run", result), ("the fault-free baseline", baseline)):
            if run.status != "ok":       # stopped early: its log ends where its state left the finite range
                raise ParameterError(_diverged_message(what, run))
        raise ParameterError("result and baseline must be logged at the same times (same dt, horizon, log_every)")
    scn = result.scenario
    plant = scn.plant
    S = list(result.observer.monitored)
    names = [plant.sensor_names[i] for i in S]
    t = result.t
    dev, y_ff = output_deviation(result.x, baseline.x, plant.C[S, :])
    tol = tol_fraction * output_scale(y_ff)
    end = scn.recovery_end if scn.recovery_end is not None else scn.horizon
    t_rec = recovery_time(t, dev, tol, scn.T_r, end)
    t_rec10 = recovery_time(t, dev, 2 * tol, scn.T_r, end)
    # windows
    target = result.reconstruction_target()        # (K, q): f_S, or f_S + H_S theta in theta mode 2
    wins = []
    faulty = set()
    first_onset = math.inf
    for i, t0, t1 in scn.fault_windows():
        first_onset = min(first_onset, t0)
        if i not in S:
            continue
        j = S.index(i)
        faulty.add(j)
        sel = window_mask(t, t0, t1)
        if not sel.any():
            continue
        err = result.f_hat[sel, j] - target[sel, j]
        fmax = float(np.nanmax(np.abs(result.f[sel, i]))) if np.isfinite(result.f[sel, i]).any() else 0.0
        tc = convergence_time(t[sel], err, 0.1 * fmax, t0) if fmax > 0 else None
        rsel = settled_window(t, t0, t1, settle_s)
        wins.append(WindowMetrics(sensor=plant.sensor_names[i], t0=t0, t1=t1, t_conv_s=tc,
                                  rms_error=rms(result.f_hat[rsel, j] - target[rsel, j]),
                                  rms_fault=rms(result.f[rsel, i])))
    healthy = [j for j in range(len(S)) if j not in faulty]
    if healthy:
        mf = float(np.max(np.abs(result.f_hat[:, healthy]))) if t.size else 0.0
    else:
        pre = t < first_onset
        mf = float(np.max(np.abs(result.f_hat[pre]))) if pre.any() else math.nan
    # detection
    ft = result.flag_times
    det = [ft[j] for j in faulty if np.isfinite(ft[j]) and ft[j] >= first_onset - 1e-12]
    false_flags = [{"sensor": names[j], "t": float(ft[j])} for j in range(len(S))
                   if np.isfinite(ft[j]) and (j not in faulty or ft[j] < first_onset - 1e-12)]
    # deviations
    pk = peak_deviation(t, dev, windows.peak if windows.peak is not None else (-math.inf, math.inf))
    peak_dev = [float(v) for v in pk] if pk is not None else []
    rms_late = None
    if windows.late_from is not None:
        lt = t >= windows.late_from
        rms_late = rms(dev[lt, 0]) if lt.any() else None
    if windows.chatter is not None:
        chatter = windows.chatter
    else:
        chatter = (scn.T_r if math.isfinite(scn.T_r) and scn.controller not in (None, "noftc") else 0.0, scn.horizon)
    u = result.u[:, 0] if result.u.shape[1] else np.zeros_like(t)
    return Metrics(t_detect_s=min(det) if det else None, windows=[asdict(w) for w in wins], max_false_fhat=mf,
                   t_recover_s=t_rec, t_recover10_s=t_rec10, chatter_u_pp=chattering_pp(t, u, chatter, avg_s=windows.avg_s),
                   false_flags=false_flags, peak_dev_4_8=peak_dev, rms_dev_late=rms_late,
                   peak_u=float(np.max(np.abs(result.u))) if t.size else 0.0, tolerances=[float(x) for x in tol],
                   status=result.status)
