"""The per-run reduction: a run and its fault-free baseline -> one row of metrics.

The quantities that :mod:`forklift_ftc.metrics` defines (RMS, output deviations, recovery time,
peak deviation, reconstruction window) come from there; this module adds the campaign's own:
the detection window, isolation, false alarms and the ROC re-thresholding.

Per-run metrics (:func:`reduce_run`; times in s, fault quantities in the sensor's unit)
--------------------------------------------------------------------------------------
``detected``: the faulty channel's latched flag (kernel, exact at dt) lies in
``[onset, fault_end + T_d]``; ``detection_delay = t_flag - onset``.  ``missed``: a run with an
active fault that is not detected.  ``isolated``: detected and no other channel flagged by ``fault_end + T_d``
(nor any channel before the onset).  ``false_alarm``: any flag in a fault-free run, or a flag on a
healthy channel (at any time), or on the faulty channel before its onset.
``recon_nrmse = RMS(f_hat - f) / RMS(f)`` on the faulty channel over ``[onset + 0.5, fault_end)``
(the whole window if shorter), with ``f`` the fault alone (the sensor noise removed exactly).
``fault_active``: the fault changes the reading (peak ``|f| > 1e-9``, or a dropout); an inactive
fault (e.g. a saturation limit above the signal) has nothing to detect and is left out of the
detection statistics.
``t_rec``: theory §6 recovery time, counted from ``max(T_r, onset)`` to the horizon with
``tol_j = 0.05 max |y_ff,j|`` (``inf``: not recovered); ``peak_dev_rel = max_j max_{t >= onset}
|y_j - y_ff,j| / max |y_ff,j|``, over the true monitored outputs ``y = C_S x`` of the run and of
its baseline (the run's plant gives the sensor indices S and the rows of C).

ROC statistics (re-thresholding from the log)
---------------------------------------------
The persistent level ``m(t) = min |f_hat| over [t - T_d, t]`` (``inf`` where the channel's sample
is NaN; with an adaptive threshold ``|f_hat| floor / J(t)`` in place of ``|f_hat|``, see
:func:`roc_residual`) is computed from the ``log_dt`` log: the detector of theory §4.6 with threshold J flags at
the first t with ``m(t) > J``.  Stored per run: ``hl_<sensor>`` = max of m over the channel's
healthy time (whole run; the faulty channel before its onset), ``fa_level`` = their maximum (a
false alarm at J iff ``fa_level > J``), and ``det_delay_grid`` = the detection delay at each
threshold of ``detection.roc`` (NaN: not detected at that J, or the channel already flagged
before the onset).  Approximations: the minimum is taken over the logged samples only (a dip
between two log samples is missed, so the re-thresholded detector can flag slightly earlier than
the kernel), and the trajectory is the one simulated with the run's own J (flags change the
corrections after T_r; before T_r the trajectory does not depend on J).  ``det_delay_rethr``
(re-thresholded at the run's own J) lets the report measure the agreement with the kernel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..metrics import (
           MetricWindows,
           output_deviation,
           output_scale,
           peak_deviation,
           recovery_time,
           rms,
           settled_window,
           window_mask,
)
from .draws import RunDraw
from .spec import CampaignSpec

#: A fault whose signal never exceeds this [sensor unit] changes nothing (e.g. a saturation limit
#: above the signal) and is "inactive": left out of the detection statistics.
ACTIVE_FAULT = 1e-9
#: Recovery tolerance fraction (0.05) and reconstruction settling time (0.5 s): the defaults of
#: :class:`~forklift_ftc.metrics.MetricWindows`, as in :func:`~forklift_ftc.metrics.evaluate`.
_WINDOWS = MetricWindows()
#: Rounding guard on the log times [s].
_EPS = 1e-9


def persistent_level(abs_fhat: np.ndarray, invalid: np.ndarray, w: int) -> np.ndarray:
    """``m[k] = min(|f_hat|[k-w .. k])`` per channel (``-inf`` for k < w, ``inf`` where invalid).

    Parameters
    ----------
    abs_fhat : (K, q) |f_hat| at the log samples; invalid : (K, q) bool, NaN sensor samples;
    w : int, persistence in log samples (``round(T_d / log_dt)``).
    """
    K = abs_fhat.shape[0]
    a = np.where(np.isfinite(abs_fhat), abs_fhat, np.inf)
    if w <= 0:
        m = a.copy()
    else:
        m = np.full_like(a, -np.inf)
        if K > w:
            mw = a[w:].copy()
            for s in range(1, w + 1):            # w vectorised passes: cheaper than a strided view
                np.minimum(mw, a[w - s:K - s], out=mw)
            m[w:] = mw
    m[invalid] = np.inf
    return m


def roc_residual(res, fh: np.ndarray) -> np.ndarray:
    """(K, q) the residual the ROC re-thresholds: ``|f_hat|`` for a fixed threshold; for an
    adaptive one (theory §4.8) ``|f_hat| floor / J(t)``, so that the ROC threshold J stands for the
    adaptive threshold scaled by ``J / floor`` (at J = floor: the kernel's own threshold)."""
    a = np.abs(fh)
    th = getattr(res.observer, "threshold", None)
    if th is None or res.J is None:
        return a
    scale = th.J_floor if th.J_floor > 0 else 1.0
    return a * (scale / res.J)


def detectability(t, f_fault, res, j: int, t0: float, t1: float, w: int, *, eps: float = _EPS,
                  dropout: bool = False) -> dict:
    """Whether the design's own bound guarantees the detection of a run's fault (theory §4.8).

    The minimum detectable fault of channel j is ``MDF_j(t) = 2 J_j(t) - floor`` (``J_j(t)``: the
    threshold the kernel tested, ``res.J``; floor: the threshold's constant floor, ``J`` itself for
    a fixed threshold).  The fault is *detectable* when ``|f(t)| >= MDF_j(t)`` holds on ``w + 3``
    consecutive log samples of ``[onset, fault_end]`` (the persistence ``w = T_d / log_dt`` plus two
    samples for the reconstruction to converge); a dropout always is (its NaN latches the flag).
    ``size_ratio`` is the smallest ``|f| / MDF_j`` over the first ``w + 3`` samples after the onset:
    the size of an abrupt fault in units of its minimum detectable size.
    """
    if dropout:
        return {"detectable": True, "size_ratio": math.inf}
    from ..design.calibration import decision_scale

    th = getattr(res.observer, "threshold", None)
    # the floor of the threshold the kernel tested: scaled with it by a calibration (theory §4.14)
    floor = (th.J_floor if th is not None else res.observer.J) * decision_scale(res.observer)
    J = res.J[:, j] if res.J is not None else np.full(t.size, res.observer.J)
    win = (t >= t0 - eps) & (t <= t1 + eps)
    if not win.any():
        return {"detectable": False, "size_ratio": math.nan}
    mdf = 2.0 * J[win] - floor
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.isfinite(f_fault[win]), np.abs(f_fault[win]) / mdf, 0.0)
    k = w + 3
    lvl = persistent_level(ratio[:, None], np.zeros((ratio.size, 1), bool), k - 1)[:, 0]
    head = ratio[:k]
    return {"detectable": bool(lvl.size and lvl.max() >= 1.0), "size_ratio": float(head.min()) if head.size else math.nan}


def first_passage(t: np.ndarray, level: np.ndarray, thresholds: np.ndarray, t0: float) -> np.ndarray:
    """Delay from ``t0`` to the first sample with ``level > J`` for each J (NaN: never).

    ``t`` (K,) and ``level`` (K,) cover the detection window only; ``thresholds`` (nJ,).
    """
    out = np.full(thresholds.shape, np.nan)
    if t.size == 0:
        return out
    run_max = np.maximum.accumulate(level)
    idx = np.searchsorted(run_max, thresholds, side="right")
    ok = idx < t.size
    out[ok] = t[idx[ok]] - t0
    return out


@dataclass(frozen=True)
class ReduceContext:
    """What the reduction of every run of a spec shares (the sensor indices and output rows come
    from each run's own plant, ``res.scenario.plant``)."""

    names: tuple          # monitored sensor names
    grid: np.ndarray      # ROC thresholds (nJ,)
    T_d: float
    horizon: float
    T_r: float
    log_every: int
    dt: float

    @classmethod
    def of(cls, spec: CampaignSpec) -> ReduceContext:
        return cls(tuple(spec.monitored), spec.detection.roc_thresholds, spec.detection.T_d, spec.horizon,
                   spec.T_r, spec.log_every, spec.dt)


def draw_columns(draw: RunDraw) -> dict:
    """The drawn quantities of a row."""
    def nrm(M):
        return float(np.linalg.norm(M, 2))
    return {"run_id": draw.run_id, "fault_free": draw.fault_free, "fault_type": draw.fault_type,
            "fault_sensor": draw.fault_sensor, "magnitude": draw.magnitude, "fault_param": draw.fault_param(),
            "onset": draw.onset, "duration": draw.duration, "fault_end": draw.fault_end,
            "speed": draw.speed, "load_kg": draw.load_kg, "dA_norm": nrm(draw.dA), "dB_norm": nrm(draw.dB),
            "theta_on": draw.theta_on, "theta_amp": draw.theta_amp, "noise_sd": draw.noise_sd,
            "ref_value": draw.ref_value, "J": draw.J}


def empty_outcome(ctx: ReduceContext) -> dict:
    """Outcome columns of a run that produced no valid result (NaN / False)."""
    nan = math.nan
    row = {"fault_active": False, "detected": False, "t_detect": nan, "detection_delay": nan,
           "det_delay_rethr": nan, "isolated": False, "false_alarm": False, "n_false_flags": 0, "missed": False,
           "first_flag": "", "recon_rmse": nan,
           "recon_nrmse": nan, "fault_rms": nan, "fault_peak": nan, "t_rec": nan, "t_rec10": nan,
           "peak_dev_rel": nan, "peak_u": nan, "max_false_fhat": nan, "fa_level": nan, "det_level": nan,
           "det_delay_grid": [nan] * len(ctx.grid), "detectable": False, "size_ratio": nan}
    for s in ctx.names:
        row[f"flag_t_{s}"] = nan
        row[f"peak_dev_{s}"] = nan
        row[f"hl_{s}"] = nan
    return row


def reduce_run(res, base, draw: RunDraw, variant: str, ctx: ReduceContext, noise_faults: tuple = ()) -> dict:
    """One result row: the draw, ``variant``, ``status`` and the metrics (module docstring).

    Parameters
    ----------
    res, base : SimResult
        The run and its fault-free baseline, logged at the same times.
    draw : RunDraw
    variant : str
    ctx : ReduceContext
    noise_faults : tuple of Noise
        The draw's measurement noise (removed from ``f`` for the reconstruction error).
    """
    row = draw_columns(draw)
    row["variant"] = variant
    out = empty_outcome(ctx)
    if res.status != "ok":
        t_end = float(res.t[-1]) if res.t.size else 0.0
        row.update(out, status="diverged", reason=f"run diverged near t = {t_end:.3f} s")
        return row
    if base.status != "ok":
        row.update(out, status="invalid", reason="the fault-free baseline diverged")
        return row
    names, eps = ctx.names, _EPS
    plant = res.scenario.plant
    S = [plant.sensor_index(s) for s in names]       # monitored sensors -> columns of y and f
    t = res.t
    q = len(S)
    ft = np.asarray(res.flag_times, dtype=float)
    faulty = None if draw.fault_free else names.index(draw.fault_sensor)
    t0 = draw.onset
    t1 = min(draw.fault_end, ctx.horizon)
    t1d = t1 + ctx.T_d
    # --- latched flags of the kernel ----------------------------------------------------------
    false_ch = []
    for j in range(q):
        if not np.isfinite(ft[j]):
            continue
        if faulty is None or j != faulty or ft[j] < t0 - eps:
            false_ch.append(j)
    out["n_false_flags"] = len(false_ch)
    out["false_alarm"] = bool(false_ch)
    for j, s in enumerate(names):
        out[f"flag_t_{s}"] = float(ft[j])
    if np.isfinite(ft).any():
        out["first_flag"] = names[int(np.nanargmin(ft))]
    # --- persistent level, healthy levels, re-thresholding ------------------------------------
    log_dt = float(t[1] - t[0]) if t.size > 1 else ctx.dt * ctx.log_every
    w = int(round(ctx.T_d / log_dt))
    fh = np.asarray(res.f_hat, dtype=float)
    invalid = np.isnan(res.y[:, S])
    m = persistent_level(roc_residual(res, fh), invalid, w)
    hl = []
    for j, s in enumerate(names):
        sel = np.ones(t.size, bool) if j != faulty else (t < t0 - eps)
        v = float(m[sel, j].max()) if sel.any() else math.nan
        v = math.nan if v == -math.inf else v
        out[f"hl_{s}"] = v
        hl.append(v)
    out["fa_level"] = float(np.nanmax(hl)) if np.isfinite(hl).any() or any(v == math.inf for v in hl) else math.nan
    healthy_cols = [j for j in range(q) if j != faulty]
    hsel = np.abs(fh[:, healthy_cols]) if healthy_cols else np.abs(fh[t < t0 - eps])
    out["max_false_fhat"] = float(np.nanmax(hsel)) if hsel.size else math.nan
    # --- deviations of the monitored outputs y = C x from the baseline's -------------------------
    n = min(res.x.shape[0], base.x.shape[0])
    dev, y_ff = output_deviation(res.x[:n], base.x[:n], plant.C[S, :])
    tt = t[:n]
    scale = output_scale(y_ff)
    tol = _WINDOWS.tol_fraction * scale
    from_t = 0.0 if faulty is None else t0
    pk = peak_deviation(tt, dev, (from_t, math.inf), eps=eps)
    if pk is not None:
        for j, s in enumerate(names):
            out[f"peak_dev_{s}"] = float(pk[j])
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(scale > 0, pk / scale, np.where(pk > 0, np.inf, 0.0))
        out["peak_dev_rel"] = float(np.max(rel))
    out["peak_u"] = float(np.nanmax(np.abs(res.u))) if res.u.size else math.nan
    if faulty is None:
        row.update(out, status="ok", reason="")
        return row
    # --- detection and isolation of the fault ----------------------------------------------------
    tf = ft[faulty]
    detected = bool(np.isfinite(tf) and t0 - eps <= tf <= t1d + eps)
    out["detected"] = detected
    out["missed"] = not detected
    out["t_detect"] = float(tf) if detected else math.nan
    out["detection_delay"] = float(tf - t0) if detected else math.nan
    others = [j for j in range(q) if j != faulty and np.isfinite(ft[j]) and ft[j] <= t1d + eps]
    out["isolated"] = bool(detected and not others)
    win = (t >= t0 - eps) & (t <= t1d + eps)
    pre_flag = bool(np.isfinite(ft[faulty]) and ft[faulty] < t0 - eps)
    lvl = m[win, faulty]
    out["det_level"] = float(lvl.max()) if lvl.size else math.nan
    grid = first_passage(t[win], lvl, ctx.grid, t0)
    pre = out[f"hl_{names[faulty]}"]
    if np.isfinite(pre) or pre == math.inf:
        grid[ctx.grid < pre] = np.nan       # already flagged before the onset at those thresholds
    out["det_delay_grid"] = [float(x) for x in grid]
    own = first_passage(t[win], lvl, np.array([draw.J]), t0)[0]
    out["det_delay_rethr"] = math.nan if (pre_flag or (np.isfinite(pre) and pre > draw.J)) else float(own)
    # --- reconstruction --------------------------------------------------------------------------
    i = S[faulty]
    f_tot = np.asarray(res.f[:, i], dtype=float)
    noise_i = noise_on_log(noise_faults, names[faulty], t.size, ctx.log_every)
    f_fault = f_tot - noise_i
    wsel = window_mask(t, t0, t1, eps=eps)
    rsel = settled_window(t, t0, t1, _WINDOWS.settle_s, eps=eps)
    if wsel.any():
        out["fault_rms"] = rms(f_fault[wsel])
        fin = f_fault[wsel][np.isfinite(f_fault[wsel])]
        out["fault_peak"] = float(np.max(np.abs(fin))) if fin.size else math.nan
        err = fh[rsel, faulty] - f_fault[rsel]
        out["recon_rmse"] = rms(err)
        rf = rms(f_fault[rsel])
        out["recon_nrmse"] = out["recon_rmse"] / rf if rf > ACTIVE_FAULT else math.nan
    out["fault_active"] = bool(draw.fault_type == "dropout" or out["fault_peak"] > ACTIVE_FAULT)
    out["missed"] = bool(out["fault_active"] and not detected)
    out.update(detectability(t, f_fault, res, faulty, t0, t1, w, eps=eps, dropout=draw.fault_type == "dropout"))
    par = getattr(res.observer, "parity", None)
    if par is not None and par.relations[faulty] is not None and draw.fault_type != "dropout":
        # a channel the relation decides: what its reconstruction makes of the fault (theory §4.12)
        resp = par.fault_response(faulty, f_fault, ctx.log_every)
        out["detectable"] = detectability(t, resp, res, faulty, t0, t1, w, eps=eps)["detectable"]
    # --- recovery ---------------------------------------------------------------------------
    t_from = max(ctx.T_r, t0)
    if t_from < ctx.horizon:
        for key, k in (("t_rec", 1.0), ("t_rec10", 2.0)):
            v = recovery_time(tt, dev, k * tol, t_from, ctx.horizon)
            out[key] = math.inf if v is None else float(v)
    row.update(out, status="ok", reason="")
    return row


def noise_on_log(noise_faults, sensor: str, K: int, log_every: int) -> np.ndarray:
    """Measurement noise of ``sensor`` at the logged steps (row r = step r * log_every), shape (K,).

    Regenerated from the Noise fault's seed at the logged steps only (:func:`forklift_ftc.runtime.rng.samples_at`).
    """
    from ..runtime.rng import samples_at

    for f in noise_faults:
        if f.sensor == sensor and f.sd > 0:
            return f.sd * samples_at(f.seed, np.arange(K, dtype=np.int64) * log_every)
    return np.zeros(K)
