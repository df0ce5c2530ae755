"""Campaign statistics: Wilson intervals, rates, distributions, bins, ROC and the FTC comparison.

Definitions (primary controller's runs with status "ok" unless said otherwise):

* **FAR** (false-alarm rate): share of fault-free runs with any latched flag.  Also given: the
  per-channel rate over fault-free channel-runs, and the share of faulty runs with a flag on a
  healthy channel (or on the faulty channel before the onset).
* Faulty runs are those with an *active* fault (``fault_active``: the fault changes the reading);
  runs with an inactive fault are counted (``n_inactive``) but left out of the rates.
* **MDR** (missed-detection rate): share of faulty runs whose faulty channel is not flagged in
  ``[onset, fault_end + T_d]``; detection probability ``Pd = 1 - MDR``.
* **Isolation accuracy**: share of *detected* faulty runs in which no other channel is flagged
  (by ``fault_end + T_d``, nor any channel before the onset).
* **Detection delay**: ``t_flag - onset`` over detected runs; median with the distribution-free
  (binomial order-statistic) confidence interval.
* Rates carry Wilson score intervals (:func:`wilson_interval`).
* **ROC**: for each stored threshold J, ``Pd(J)`` = share of faulty runs with a finite
  ``det_delay_grid`` entry, ``Pfa(J)`` = share of fault-free runs with ``fa_level > J`` (see
  :mod:`.runner` for the re-thresholding and its approximations).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

#: two-sided 95 % normal quantile
Z95 = 1.959963984540054


def _z(confidence: float) -> float:
    from scipy.stats import norm

    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    return Z95 if confidence == 0.95 else float(norm.ppf(0.5 + confidence / 2))


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``.

    ``centre = (p + z^2/2n) / (1 + z^2/n)``, ``half = z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n)``.
    Returns ``(nan, nan)`` for ``n = 0``.  Examples: ``(0, 10) -> (0, 0.2775)``,
    ``(5, 10) -> (0.2366, 0.7634)``.
    """
    k, n = int(k), int(n)
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"need 0 <= k <= n, got k = {k}, n = {n}")
    if n == 0:
        return (math.nan, math.nan)
    z = _z(confidence)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    if k == 0:
        lo = 0.0
    if k == n:
        hi = 1.0
    return (lo, hi)


@dataclass(frozen=True)
class Rate:
    """A proportion ``p = k / n`` with its Wilson interval ``[lo, hi]`` (NaN when n = 0)."""

    k: int
    n: int
    p: float
    lo: float
    hi: float

    def to_dict(self) -> dict:
        return _clean(asdict(self))

    def __str__(self) -> str:
        if self.n == 0:
            return "n/a (n = 0)"
        return f"{self.p:.4f} [{self.lo:.4f}, {self.hi:.4f}] ({self.k}/{self.n})"


def rate(k, n: int | None = None, confidence: float = 0.95) -> Rate:
    """A :class:`Rate` from counts ``(k, n)`` or from a boolean array ``k`` (n = its length)."""
    if n is None:
        a = np.asarray(k, dtype=bool)
        k, n = int(a.sum()), int(a.size)
    lo, hi = wilson_interval(k, n, confidence)
    return Rate(int(k), int(n), (k / n) if n else math.nan, lo, hi)


def median_ci(x, confidence: float = 0.95) -> dict:
    """Median with the distribution-free confidence interval from order statistics.

    With ``B ~ Binomial(n, 1/2)`` and ``l = 1 + max{j : P(B <= j) <= alpha/2}``, the interval is
    ``[x_(l), x_(n+1-l)]`` (1-based order statistics), coverage ``1 - 2 P(B <= l - 1)`` >= the
    nominal level.  ``inf`` values (e.g. "not recovered") count as the largest; NaN are dropped.
    For n <= 5 no such l exists: the interval is ``[min, max]`` and ``coverage`` says what it is.
    Example: n = 10 gives ``[x_(2), x_(9)]`` with coverage 0.9785.

    Returns
    -------
    dict with n, median, lo, hi, coverage.
    """
    from scipy.stats import binom

    a = np.asarray(x, dtype=float)
    a = np.sort(a[~np.isnan(a)])
    n = int(a.size)
    if n == 0:
        return {"n": 0, "median": math.nan, "lo": math.nan, "hi": math.nan, "coverage": math.nan}
    alpha = 1 - confidence
    cdf = binom.cdf(np.arange(n + 1), n, 0.5)
    ok = np.nonzero(cdf <= alpha / 2 + 1e-15)[0]
    if ok.size == 0:
        lo_i, hi_i, cov = 1, n, 1 - 2 * 0.5 ** n
    else:
        lo_i = int(ok[-1]) + 1
        hi_i = n + 1 - lo_i
        cov = float(1 - 2 * cdf[lo_i - 1])
    med = float(np.median(a))
    return {"n": n, "median": med, "lo": float(a[lo_i - 1]), "hi": float(a[hi_i - 1]), "coverage": float(cov)}


def distribution(x, confidence: float = 0.95) -> dict:
    """Median (with CI), quartiles, 90 % quantile, mean of the finite values, and the count of inf."""
    a = np.asarray(x, dtype=float)
    a = a[~np.isnan(a)]
    out = median_ci(a, confidence)
    fin = a[np.isfinite(a)]
    if a.size:
        q = np.quantile(np.where(np.isinf(a), np.inf, a), [0.25, 0.75, 0.9], method="inverted_cdf")
        out.update(q25=float(q[0]), q75=float(q[1]), q90=float(q[2]))
    else:
        out.update(q25=math.nan, q75=math.nan, q90=math.nan)
    out.update(mean_finite=float(fin.mean()) if fin.size else math.nan, n_inf=int(np.isinf(a).sum()))
    return out


def bin_edges(values, n_bins: int, *, log: bool = False) -> np.ndarray:
    """``n_bins + 1`` equal-width (or log-width, positive values only) edges over the data range."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if log:
        v = v[v > 0]
    if v.size == 0:
        return np.array([])
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        return np.array([lo, hi])
    return np.geomspace(lo, hi, n_bins + 1) if log else np.linspace(lo, hi, n_bins + 1)


def assign_bins(values, edges: np.ndarray) -> np.ndarray:
    """Bin index of each value for ``edges`` (last bin closed; -1 outside / NaN)."""
    v = np.asarray(values, dtype=float)
    out = np.full(v.shape, -1, dtype=int)
    if edges.size < 2:
        out[np.isfinite(v)] = 0 if edges.size else -1
        return out
    idx = np.searchsorted(edges, v, side="right") - 1
    idx[v == edges[-1]] = edges.size - 2
    ok = np.isfinite(v) & (idx >= 0) & (idx < edges.size - 1)
    out[ok] = idx[ok]
    return out


def _clean(v):
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return None if math.isnan(f) else (f if math.isfinite(f) else ("inf" if f > 0 else "-inf"))
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


# =============================================================================================
# tables of rows
# =============================================================================================

def faulty_rows(df):
    """Rows of runs with an active fault (see ``fault_active`` in :mod:`.runner`)."""
    sel = ~df["fault_free"]
    if "fault_active" in df.columns:
        sel &= df["fault_active"]
    return df[sel]


def detection_stats(df, confidence: float = 0.95) -> dict:
    """Detection statistics of one controller's ok rows (see the module docstring).

    Parameters
    ----------
    df : DataFrame with columns fault_free, false_alarm, missed, detected, isolated,
        detection_delay and ``flag_t_<sensor>``.
    """
    ff = df[df["fault_free"]]
    fy = faulty_rows(df)
    det = fy[fy["detected"]]
    flag_cols = [c for c in df.columns if c.startswith("flag_t_")]
    ch = np.isfinite(ff[flag_cols].to_numpy(dtype=float)) if len(ff) else np.zeros((0, len(flag_cols)), bool)
    return {
        "far": rate(ff["false_alarm"].to_numpy(), confidence=confidence).to_dict(),
        "far_channel": rate(int(ch.sum()), int(ch.size), confidence).to_dict(),
        "false_flag_faulty": rate(fy["false_alarm"].to_numpy(), confidence=confidence).to_dict(),
        "mdr": rate(fy["missed"].to_numpy(), confidence=confidence).to_dict(),
        "pd": rate(fy["detected"].to_numpy(), confidence=confidence).to_dict(),
        "isolation_accuracy": rate(det["isolated"].to_numpy(), confidence=confidence).to_dict(),
        "correct_diagnosis": rate(fy["isolated"].to_numpy(), confidence=confidence).to_dict(),
        "detection_delay": _clean(distribution(det["detection_delay"].to_numpy(), confidence)),
        **_detectable_stats(fy, det, confidence),
        "n_fault_free": len(ff),
        "n_faulty": len(fy),
        "n_inactive": int((~df["fault_free"]).sum() - len(fy)),
    }


#: fault types that change the reading at once (the delay target's "abrupt faults")
ABRUPT = ("bias", "stuck", "gain")


def _detectable_stats(fy, det, confidence: float) -> dict:
    """Pd on the faults the design's bound calls detectable (``detectable``, theory §4.8), their
    count, and the delay of abrupt faults at least twice their minimum detectable size."""
    if "detectable" not in fy.columns:
        return {}
    dd = fy[fy["detectable"]]
    ab = det[det["fault_type"].isin(ABRUPT) & (det["size_ratio"] >= 2.0)]
    return {"pd_detectable": rate(dd["detected"].to_numpy(), confidence=confidence).to_dict(),
            "n_detectable": len(dd),
            "detection_delay_abrupt_2x": _clean(distribution(ab["detection_delay"].to_numpy(), confidence))}


def group_table(df, by: list, confidence: float = 0.95) -> list:
    """Per group of faulty ok rows: n, Pd, MDR, isolation accuracy, median delay (CI), median nRMSE."""
    fy = faulty_rows(df)
    out = []
    if fy.empty:
        return out
    for key, g in fy.groupby(by, sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        det = g[g["detected"]]
        d = dict(zip(by, [_clean(k) for k in key]))
        d.update(n=len(g), pd=rate(g["detected"].to_numpy(), confidence=confidence).to_dict(),
                 mdr=rate(g["missed"].to_numpy(), confidence=confidence).to_dict(),
                 isolation_accuracy=rate(det["isolated"].to_numpy(), confidence=confidence).to_dict(),
                 false_flag=rate(g["false_alarm"].to_numpy(), confidence=confidence).to_dict(),
                 detection_delay=_clean(median_ci(det["detection_delay"].to_numpy(), confidence)),
                 recon_nrmse=_clean(median_ci(g["recon_nrmse"].to_numpy(), confidence)))
        out.append(d)
    return out


def magnitude_table(df, n_bins: int, confidence: float = 0.95) -> list:
    """:func:`group_table` by fault type and equal-width bins of the drawn magnitude (per type)."""
    fy = faulty_rows(df).copy()
    out = []
    for ftype, g in fy.groupby("fault_type", sort=True):
        edges = bin_edges(g["magnitude"], n_bins)
        g = g.assign(_bin=assign_bins(g["magnitude"], edges))
        for row in group_table(g, ["_bin"], confidence):
            b = int(row.pop("_bin"))
            lo = float(edges[b]) if edges.size else math.nan
            hi = float(edges[min(b + 1, edges.size - 1)]) if edges.size else math.nan
            out.append({"fault_type": ftype, "magnitude_lo": lo, "magnitude_hi": hi, **row})
    return out


def size_table(df, n_bins: int, confidence: float = 0.95) -> list:
    """Detection probability vs fault size: per fault type, log-width bins of ``fault_rms``
    (the RMS of the fault signal over its window, the effective size)."""
    fy = faulty_rows(df)
    fy = fy[np.isfinite(fy["fault_rms"]) & (fy["fault_rms"] > 0)]
    out = []
    for ftype, g in fy.groupby("fault_type", sort=True):
        edges = bin_edges(g["fault_rms"], n_bins, log=True)
        bins = assign_bins(g["fault_rms"], edges)
        for b in sorted(set(bins) - {-1}):
            sel = g[bins == b]
            out.append({"fault_type": ftype, "size_lo": float(edges[b]), "size_hi": float(edges[b + 1]),
                        "size_median": float(np.median(sel["fault_rms"])), "n": len(sel),
                        "pd": rate(sel["detected"].to_numpy(), confidence=confidence).to_dict()})
    return out


def roc_table(df, thresholds, confidence: float = 0.95) -> list:
    """Pd(J) and Pfa(J) at each stored threshold from the stored f_hat statistics.

    Parameters
    ----------
    df : ok rows of one controller (columns det_delay_grid, fa_level, hl_<sensor>, fault_free)
    thresholds : (nJ,) the ``det_delay_grid`` thresholds
    """
    th = np.asarray(thresholds, dtype=float)
    fy = faulty_rows(df)
    ff = df[df["fault_free"]]
    grid = np.stack(fy["det_delay_grid"].to_numpy()) if len(fy) else np.zeros((0, th.size))
    hl_cols = [c for c in df.columns if c.startswith("hl_")]
    fa = ff["fa_level"].to_numpy(dtype=float)
    hl = ff[hl_cols].to_numpy(dtype=float) if len(ff) else np.zeros((0, len(hl_cols)))
    out = []
    for k, J in enumerate(th):
        detk = np.isfinite(grid[:, k]) if grid.size else np.zeros(0, bool)
        out.append({"J": float(J), "pd": rate(detk, confidence=confidence).to_dict(),
                    "pfa": rate(fa > J, confidence=confidence).to_dict(),
                    "pfa_channel": rate(int((hl > J).sum()), int(hl.size), confidence).to_dict(),
                    "median_delay": _clean(float(np.median(grid[detk, k])) if detk.any() else math.nan)})
    return out


def oracle_threshold(df, *, far_max: float = 0.01, confidence: float = 0.95) -> dict:
    """The best threshold of the ROC family on these very draws with a false-alarm rate <= ``far_max``
    (an oracle: it sees the test draws, a calibration must not).

    Exact over the stored levels (not the ROC grid): ``FAR(J) = share of fault-free rows with
    fa_level > J``; ``Pd(J) = share of faulty rows with det_level > J`` and no flag of the faulty
    channel before the onset at J (``hl_<faulty sensor> <= J``); the J with the largest Pd among
    those with ``FAR(J) <= far_max``.  J is in the units of the ROC (theory §4.8: the threshold
    scaled by ``J / floor``; the kernel's own decision at ``J = floor``)."""
    if not {"fa_level", "det_level", "fault_sensor"} <= set(df.columns):
        return {}
    ff = df[df["fault_free"]]
    fy = faulty_rows(df)
    fa = np.nan_to_num(ff["fa_level"].to_numpy(dtype=float), nan=-np.inf)
    if not len(ff) or not len(fy):
        return {}
    det = np.nan_to_num(fy["det_level"].to_numpy(dtype=float), nan=-np.inf)
    pre = np.full(len(fy), np.nan)                 # the faulty channel's level before its onset
    for s in fy["fault_sensor"].unique():
        if f"hl_{s}" in fy.columns:
            sel = (fy["fault_sensor"] == s).to_numpy()
            pre[sel] = fy.loc[sel, f"hl_{s}"].to_numpy(dtype=float)
    pre = np.nan_to_num(pre, nan=-np.inf)
    fs = np.sort(fa)
    n_ok = int(math.floor(far_max * fs.size + 1e-9))          # at most n_ok fault-free rows above J
    j_min = fs[fs.size - n_ok - 1] if n_ok < fs.size else -np.inf
    both = np.sort(np.minimum(det, pre))
    ds = np.sort(det)
    cand = np.unique(np.concatenate([[j_min], det[det >= j_min], pre[pre >= j_min]]))
    cand = cand[np.isfinite(cand)]
    if not cand.size:
        return {}
    n1 = ds.size - np.searchsorted(ds, cand, side="right")        # det > J
    n2 = both.size - np.searchsorted(both, cand, side="right")    # det > J and pre > J
    k = int(np.argmax(n1 - n2))
    J = float(cand[k])
    return _clean({"J": J, "far_max": far_max, "far": rate(int((fa > J).sum()), fa.size, confidence).to_dict(),
                   "pd": rate(int(n1[k] - n2[k]), det.size, confidence).to_dict(),
                   "mdr": rate(int(det.size - (n1[k] - n2[k])), det.size, confidence).to_dict()})


def calibration_table(df, calibration: dict, confidence: float = 0.95) -> dict:
    """The calibrated threshold (theory §4.14) against these test draws: the calibration's own
    statement and false-alarm rate beside the test rows' (kernel flags), the oracle of
    :func:`oracle_threshold` at 1 % and the missed-detection ratio to it, and every test
    descriptor outside the calibrated ranges.

    Parameters
    ----------
    df : ok rows of the calibrated diagnoser (primary controller)
    calibration : dict, :meth:`~forklift_ftc.design.calibration.ThresholdCalibration.to_dict`
    """
    from ..design.calibration import ThresholdCalibration

    cal = ThresholdCalibration.from_dict(calibration)
    sc = np.asarray(cal.scores, dtype=float)
    det = detection_stats(df, confidence)
    orc = oracle_threshold(df, far_max=0.01, confidence=confidence)
    mdr_k = det["mdr"]["p"] if det.get("mdr") else math.nan
    mdr_o = orc["mdr"]["p"] if orc else math.nan
    cols = {c: df[c].to_numpy(dtype=float) for c in cal.ranges if c in df.columns}
    return _clean({
        "statement": cal.statement(), "source": cal.source, "scale": cal.scale, "alpha": cal.alpha, "mode": cal.mode,
        "delta": cal.delta if cal.mode == "pac" else None, "n": cal.n, "k": cal.k, "far_law": cal.far,
        "calibration_far": rate(int((sc > cal.scale).sum()), sc.size, confidence).to_dict(),
        "test_far": det.get("far"), "oracle_1pct": orc, "mdr": det.get("mdr"),
        "mdr_vs_oracle": (mdr_k / mdr_o) if mdr_o and mdr_o > 0 else math.nan,
        "ranges": {k: list(v) for k, v in cal.ranges.items()},
        "out_of_range": cal.check_range(**cols)})


def rethreshold_agreement(df) -> dict:
    """How well the log re-thresholding at each run's own J reproduces the kernel's flags."""
    fy = faulty_rows(df)
    ff = df[df["fault_free"]]
    re_det = np.isfinite(fy["det_delay_rethr"].to_numpy(dtype=float))
    k_det = fy["detected"].to_numpy(bool)
    both = re_det & k_det
    diff = np.abs(fy["det_delay_rethr"].to_numpy(dtype=float)[both] - fy["detection_delay"].to_numpy(dtype=float)[both])
    fa_re = ff["fa_level"].to_numpy(dtype=float) > ff["J"].to_numpy(dtype=float)
    fa_k = ff["n_false_flags"].to_numpy() > 0
    return _clean({"detection_agree": rate(int((re_det == k_det).sum()), int(k_det.size)).to_dict(),
                   "false_alarm_agree": rate(int((fa_re == fa_k).sum()), int(fa_k.size)).to_dict(),
                   "delay_abs_diff_median": float(np.median(diff)) if diff.size else math.nan,
                   "delay_abs_diff_max": float(np.max(diff)) if diff.size else math.nan})


def comparison_table(df, variants, T_r: float, confidence: float = 0.95) -> list:
    """Per controller, over the faulty ok runs whose fault is still present at ``T_r`` (the runs
    FTC can act on): recovered share, T_rec / T_rec10 (medians with CI, inf = not recovered),
    peak deviation, reconstruction error and the false-flag share.  The same draws for every
    controller (paired)."""
    out = []
    ok = faulty_rows(df[df["status"] == "ok"])
    ok = ok[ok["fault_end"] > T_r]
    ids = None
    for v in variants:
        s = set(ok.loc[ok["variant"] == v, "run_id"])
        ids = s if ids is None else ids & s
    ids = ids or set()
    for v in variants:
        g = ok[(ok["variant"] == v) & ok["run_id"].isin(ids)]
        tr = g["t_rec"].to_numpy(dtype=float)
        out.append({"variant": v, "n": len(g),
                    "recovered": rate(np.isfinite(tr), confidence=confidence).to_dict(),
                    "t_rec": _clean(distribution(tr, confidence)),
                    "t_rec10": _clean(median_ci(g["t_rec10"].to_numpy(dtype=float), confidence)),
                    "peak_dev_rel": _clean(median_ci(g["peak_dev_rel"].to_numpy(dtype=float), confidence)),
                    "recon_nrmse": _clean(median_ci(g["recon_nrmse"].to_numpy(dtype=float), confidence)),
                    "false_flag": rate(g["false_alarm"].to_numpy(), confidence=confidence).to_dict()})
    return out


def status_counts(df) -> dict:
    """``{variant: {status: count}}``."""
    out = {}
    for (v, s), g in df.groupby(["variant", "status"], sort=True):
        out.setdefault(v, {})[s] = len(g)
    return out


def summarise(df, *, variants, thresholds, T_r: float = 8.0, n_runs: int | None = None, magnitude_bins: int = 4,
              size_bins: int = 6, confidence: float = 0.95, diagnosers=None, calibration: dict | None = None) -> dict:
    """The whole summary of a campaign's rows (JSON-able; NaN as null, inf as "inf").

    Parameters
    ----------
    df : DataFrame of result rows (:func:`~forklift_ftc.campaign.store.load_results`)
    variants : sequence of str, the compared controllers; the first gives the detection stats
    thresholds : (nJ,) ROC thresholds of ``det_delay_grid``
    T_r : float, FTC switch-on time [s] (selects the runs of the comparison)
    n_runs : int, planned N (to flag a partial campaign)
    diagnosers : sequence of str, optional
        The compared diagnosers (``[detection] diagnosers``); the first (primary) gives every
        statistic, and ``by_diagnoser`` holds each one's detection statistics and ROC (primary
        controller, same draws).
    calibration : dict, optional
        The campaign's calibration (the manifest's ``calibration``): adds ``calibration``
        (:func:`calibration_table` over the calibrated diagnoser's rows) and ``oracle_1pct`` per
        diagnoser.
    """
    variants = list(variants)
    primary = variants[0]
    full = df
    by_diag = {}
    if diagnosers and "diagnoser" in df.columns:
        diagnosers = list(diagnosers)
        for d in diagnosers:
            okd = df[(df["variant"] == primary) & (df["status"] == "ok") & (df["diagnoser"] == d)]
            by_diag[d] = {"detection": detection_stats(okd, confidence), "roc": roc_table(okd, thresholds, confidence),
                          "rethreshold_check": rethreshold_agreement(okd),
                          "oracle_1pct": oracle_threshold(okd, confidence=confidence)}
        df = df[df["diagnoser"] == diagnosers[0]]
    okp = df[(df["variant"] == primary) & (df["status"] == "ok")]
    cal_tab = None
    if calibration is not None:
        okc = okp
        if diagnosers and "calibrated" in diagnosers and "diagnoser" in full.columns:
            okc = full[(full["variant"] == primary) & (full["status"] == "ok") & (full["diagnoser"] == "calibrated")]
        cal_tab = calibration_table(okc, calibration, confidence)
    per_variant = {}
    for v in variants:
        okv = df[(df["variant"] == v) & (df["status"] == "ok")]
        per_variant[v] = detection_stats(okv, confidence)
    done = int(df["run_id"].nunique()) if len(df) else 0
    return _clean({
        "runs_done": done, "runs_planned": n_runs if n_runs is not None else done,
        "partial": bool(n_runs is not None and done < n_runs), "primary": primary, "variants": variants,
        "confidence": confidence, "status": status_counts(df) if len(df) else {},
        "detection": per_variant[primary], "detection_by_variant": per_variant,
        "by_fault_type": group_table(okp, ["fault_type"], confidence),
        "by_sensor": group_table(okp, ["fault_sensor"], confidence),
        "by_type_sensor": group_table(okp, ["fault_type", "fault_sensor"], confidence),
        "by_magnitude": magnitude_table(okp, magnitude_bins, confidence),
        "pd_vs_size": size_table(okp, size_bins, confidence),
        "roc": roc_table(okp, thresholds, confidence),
        "oracle_1pct": oracle_threshold(okp, confidence=confidence),
        **({"calibration": cal_tab} if cal_tab is not None else {}),
        "rethreshold_check": rethreshold_agreement(okp),
        "comparison": comparison_table(df, variants, T_r, confidence),
        **({"diagnosers": diagnosers, "by_diagnoser": by_diag} if by_diag else {}),
    })
