"""Type guess of a detected sensor fault from the shape of its reconstruction (:func:`guess_fault_type`).

The rule (docs/field_logs.md, *Type guess*), over the window ``[onset, onset + window]`` after the
detection event (default 2 s, cut at the end of the log and at the first missing sample):

1. **dropout** -- the sensor's sample at the onset is missing (NaN).  Parameter: ``duration_s``,
   the length of the run of missing samples from the onset.
2. Otherwise each model below predicts ``f_hat`` over the window and is fitted by least squares;
   ``m = y - H theta`` is the measurement less the known output disturbance and
   ``c = m - f_hat`` the observer's clean estimate of the sensor (``C_i x_hat``):

   ============  ===============================  ==========================================
   model         f_hat over the window            parameter
   ============  ===============================  ==========================================
   bias          b                                ``bias`` = b
   stuck         v - c   (m constant)             ``value`` = v (the stuck reading, less H theta)
   gain          (g - 1) c                        ``gain`` = g
   saturation    clip(c, -L, L) - c  (see below)  ``limit`` = L = max |y| over the window
   drift         b + r (t - onset)                ``rate`` = r [unit/s], ``at_onset`` = b
   ============  ===============================  ==========================================

   The fit quality is ``nrmse = RMS(f_hat - model) / RMS(f_hat)`` (0: exact; 1: no better than no
   fault).  The best one-parameter model (bias, stuck, gain, saturation) wins if its ``nrmse <=
   good_nrmse`` (0.05), else drift, with two parameters, wins if it halves that ``nrmse``.
   Saturation clips the whole reading (``L = max |y|``, model ``clip(c + H theta, -L, L) - H theta
   - c``) and takes part only when 5 .. 99 % of the window's samples lie at the limit (else it is a
   stuck sensor, or no clipping).
3. The winner is kept if its ``nrmse <= max_nrmse`` (default 0.2, i.e. the model explains 96 % of
   the reconstruction's energy); else **noise** when f_hat is zero-mean (|mean| <= 0.25 RMS) with
   at least 10 sign changes per second (parameter ``sd``); else **unknown**.

``alternatives`` lists the other models with ``nrmse <= max_nrmse`` and within a factor 2 of the
winner: the shapes the window cannot tell apart (bias and stuck while the state stays constant,
bias and gain while the clean signal does).  Limits: one window after the onset only (a fault that
changes shape later, as S3's intermittent bias, is typed by its first window); the clean estimate
is only as good as the observer's model; in theta mode 2 ``H theta`` is not removed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["guess_fault_type", "TYPE_GUESSES"]

#: every value ``guess_fault_type(...)["type"]`` can take
TYPE_GUESSES = ("dropout", "bias", "stuck", "gain", "saturation", "drift", "noise", "unknown")


def _lsq1(f, basis):
    den = float(basis @ basis)
    return float(basis @ f) / den if den > 0 else 0.0


def guess_fault_type(t, f_hat, y, onset: float, *, known=None, window: float = 2.0,
                     max_nrmse: float = 0.2, good_nrmse: float = 0.05) -> dict:
    """Guess the type of a detected fault from its reconstruction after the onset.

    Parameters
    ----------
    t : (K,) grid [s]
    f_hat : (K,) reconstruction of the sensor's fault
    y : (K,) the sensor's measurement as the observer saw it (NaN = dropout)
    onset : detection time [s] (the event's ``onset_s``)
    known : (K,) or None, the known output disturbance ``H_i theta(t)`` in this sensor
    window : length of the fitted window after the onset [s]
    max_nrmse : largest normalised residual RMS a model may leave to be accepted
    good_nrmse : a one-parameter model this good is kept even where drift fits better

    Returns
    -------
    dict ``{"type", "parameters", "nrmse", "window_s", "samples", "alternatives", "fits"}``; ``fits``
    maps each fitted model to its nrmse, ``nrmse`` is the winner's (None for dropout / too short).
    """
    t = np.asarray(t, dtype=float)
    f_hat = np.asarray(f_hat, dtype=float)
    y = np.asarray(y, dtype=float)
    known = np.zeros_like(y) if known is None else np.asarray(known, dtype=float)
    out = {"type": "unknown", "parameters": {}, "nrmse": None, "window_s": 0.0, "samples": 0,
           "alternatives": [], "fits": {}}
    if t.size == 0:
        return out
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    k0 = int(np.searchsorted(t, onset - 0.5 * dt))
    if k0 >= t.size:
        return out
    if np.isnan(y[k0]):
        k1 = k0
        while k1 < t.size and np.isnan(y[k1]):
            k1 += 1
        out.update(type="dropout", parameters={"duration_s": float((k1 - k0) * dt)}, samples=int(k1 - k0),
                   window_s=float((k1 - k0) * dt))
        return out
    k1 = int(np.searchsorted(t, onset + window + 0.5 * dt))
    seg = slice(k0, k1)
    bad = np.flatnonzero(~np.isfinite(y[seg]) | ~np.isfinite(f_hat[seg]))
    if bad.size:
        k1 = k0 + int(bad[0])
        seg = slice(k0, k1)
    n = k1 - k0
    out["samples"] = int(n)
    out["window_s"] = float(n * dt)
    if n < 10:
        return out
    f, tt = f_hat[seg], t[seg] - t[k0]
    m = y[seg] - known[seg]
    c = m - f
    rms = float(np.sqrt(np.mean(f * f)))
    if rms == 0.0:
        return out

    def nrmse(model):
        return float(np.sqrt(np.mean((f - model) ** 2)) / rms)

    fits, params = {}, {}
    b = float(np.mean(f))
    fits["bias"], params["bias"] = nrmse(np.full(n, b)), {"bias": b}
    v = float(np.mean(m))
    fits["stuck"], params["stuck"] = nrmse(v - c), {"value": v}
    a = _lsq1(f, c)
    fits["gain"], params["gain"] = nrmse(a * c), {"gain": 1.0 + a}
    ys, ks = y[seg], known[seg]
    L = float(np.max(np.abs(ys)))
    at_limit = float(np.mean(np.abs(np.abs(ys) - L) <= 1e-6 * max(L, 1e-12) + 1e-12))
    if 0.05 <= at_limit <= 0.99:
        fits["saturation"] = nrmse(np.clip(c + ks, -L, L) - ks - c)
        params["saturation"] = {"limit": L, "share_at_limit": at_limit}
    A = np.column_stack([np.ones(n), tt])
    (b0, r), *_ = np.linalg.lstsq(A, f, rcond=None)
    fits["drift"], params["drift"] = nrmse(A @ np.array([b0, r])), {"rate": float(r), "at_onset": float(b0)}
    one = min((k for k in fits if k != "drift"), key=fits.get)
    best = "drift" if fits[one] > good_nrmse and fits["drift"] <= 0.5 * fits[one] else one
    out["fits"] = fits
    if fits[best] <= max_nrmse:
        out.update(type=best, parameters=params[best], nrmse=fits[best],
                   alternatives=sorted((k for k, e in fits.items() if k != best and e <= max_nrmse
                                        and e <= 2.0 * fits[best] and not (k == "drift" and best != "drift")),
                                       key=fits.get))
        return out
    crossings = int(np.sum(np.signbit(f[1:] - b) != np.signbit(f[:-1] - b)))
    if abs(b) <= 0.25 * rms and crossings >= 10.0 * n * dt:
        out.update(type="noise", parameters={"sd": float(np.std(f)), "mean": b,
                                             "crossings_per_s": crossings / (n * dt)},
                   nrmse=float(abs(b) / rms))
        return out
    out["nrmse"] = fits[best]
    return out
