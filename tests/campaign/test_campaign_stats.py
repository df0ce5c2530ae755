"""Campaign statistics against hand-computable cases: Wilson intervals, order-statistic median
intervals, rates and ROC on synthetic tables."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from forklift_ftc.campaign.runner import first_passage, persistent_level
from forklift_ftc.campaign.stats import (
    assign_bins,
    bin_edges,
    comparison_table,
    detection_stats,
    group_table,
    magnitude_table,
    median_ci,
    rate,
    roc_table,
    summarise,
    wilson_interval,
)

# ---------------------------------------------------------------------------------------------
# Wilson score interval (Newcombe 1998, Table I, method 3)
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("k,n,lo,hi", [
    (0, 10, 0.0, 0.2775),
    (5, 10, 0.2366, 0.7634),
    (10, 10, 0.7225, 1.0),
    (81, 263, 0.2553, 0.3662),
    (15, 148, 0.0624, 0.1605),
    (0, 20, 0.0, 0.1611),
    (1, 29, 0.0061, 0.1718),
])
def test_wilson_published_values(k, n, lo, hi):
    a, b = wilson_interval(k, n)
    assert a == pytest.approx(lo, abs=6e-5) and b == pytest.approx(hi, abs=6e-5)


def test_wilson_closed_forms():
    z2 = 1.959963984540054 ** 2
    for n in (1, 7, 50, 1000):
        assert wilson_interval(0, n)[1] == pytest.approx(z2 / (n + z2), rel=1e-12)   # k = 0: z^2/(n+z^2)
        assert wilson_interval(n, n)[0] == pytest.approx(n / (n + z2), rel=1e-12)
    lo, hi = wilson_interval(3, 10, confidence=0.9)
    z = 1.6448536269514722
    c = (0.3 + z * z / 20) / (1 + z * z / 10)
    h = z * math.sqrt(0.3 * 0.7 / 10 + z * z / 400) / (1 + z * z / 10)
    assert (lo, hi) == pytest.approx((c - h, c + h), rel=1e-12)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(4, 3)


def test_rate_from_mask_and_counts():
    r = rate(np.array([True, False, False, True, False, False, False, False, False, False]))
    assert (r.k, r.n, r.p) == (2, 10, 0.2)
    assert (r.lo, r.hi) == pytest.approx(wilson_interval(2, 10))
    assert rate(0, 0).to_dict()["p"] is None


def test_median_ci_order_statistics():
    m = median_ci(np.arange(1.0, 11.0))                 # n = 10: [x_(2), x_(9)], coverage 1 - 2*11/1024
    assert (m["median"], m["lo"], m["hi"]) == (5.5, 2.0, 9.0)
    assert m["coverage"] == pytest.approx(1 - 22 / 1024)
    m5 = median_ci([5.0, 1.0, 4.0, 2.0, 3.0])            # n = 5: no l, [min, max], coverage 1 - 2/32
    assert (m5["median"], m5["lo"], m5["hi"], m5["coverage"]) == (3.0, 1.0, 5.0, pytest.approx(0.9375))
    m100 = median_ci(np.arange(100.0))                   # n = 100: l = 40 (P(B <= 39) = 0.0176 <= 0.025)
    assert (m100["lo"], m100["hi"]) == (39.0, 60.0)
    mi = median_ci([1.0, 2.0, math.inf, math.inf, math.inf, np.nan])   # inf = never, NaN dropped
    assert mi["n"] == 5 and mi["median"] == math.inf and mi["lo"] == 1.0


def test_bins():
    e = bin_edges([0.0, 1.0, 2.0, 4.0], 2)
    np.testing.assert_allclose(e, [0, 2, 4])
    np.testing.assert_array_equal(assign_bins([0.0, 1.9, 2.0, 4.0, np.nan, 5.0], e), [0, 0, 1, 1, -1, -1])
    np.testing.assert_allclose(bin_edges([1e-3, 1e-1], 2, log=True), [1e-3, 1e-2, 1e-1])


# ---------------------------------------------------------------------------------------------
# rates on a synthetic table
# ---------------------------------------------------------------------------------------------

def synthetic(variant="ismc"):
    """10 fault-free runs (2 false alarms, one flagged channel each) and 20 faulty runs (15 detected,
    12 of them isolated; delays 0.01 .. 0.15 s)."""
    rows = []
    nan = math.nan
    for i in range(10):
        fa = i in (3, 7)
        rows.append(dict(run_id=i, variant=variant, status="ok", fault_free=True, fault_type="none", fault_sensor="",
                         magnitude=nan, fault_rms=nan, false_alarm=fa, n_false_flags=int(fa), missed=False,
                         detected=False, isolated=False, detection_delay=nan, det_delay_rethr=nan, J=0.02,
                         flag_t_gamma=5.0 if fa else nan, flag_t_p=nan, flag_t_delta=nan, recon_nrmse=nan,
                         fa_level=0.05 if fa else 0.005 * (i + 1) / 10, hl_gamma=0.05 if fa else 0.001, hl_p=0.001,
                         hl_delta=0.001, det_delay_grid=np.array([nan, nan]), t_rec=nan, t_rec10=nan,
                         peak_dev_rel=0.0, fault_end=nan))
    for j in range(20):
        det = j < 15
        iso = j < 12
        ftype = "bias" if j % 2 == 0 else "gain"
        rows.append(dict(run_id=10 + j, variant=variant, status="ok", fault_free=False, fault_type=ftype,
                         fault_sensor="gamma" if j < 10 else "p", magnitude=0.01 * (j + 1), fault_rms=0.01 * (j + 1),
                         false_alarm=det and not iso, n_false_flags=int(det and not iso), missed=not det,
                         detected=det, isolated=iso, detection_delay=0.01 * (j + 1) if det else nan,
                         det_delay_rethr=0.01 * (j + 1) if det else nan, J=0.02, flag_t_gamma=nan, flag_t_p=nan,
                         flag_t_delta=nan, recon_nrmse=0.1, fa_level=0.001, hl_gamma=0.001, hl_p=0.001,
                         hl_delta=0.001, det_delay_grid=np.array([0.01 * (j + 1), 0.5 if j < 5 else nan]) if det
                         else np.array([nan, nan]), t_rec=1.0 + 0.1 * j if j < 16 else math.inf,
                         t_rec10=0.5, peak_dev_rel=0.2, fault_end=math.inf))
    return pd.DataFrame(rows)


def test_detection_stats_counts():
    d = detection_stats(synthetic())
    assert (d["far"]["k"], d["far"]["n"], d["far"]["p"]) == (2, 10, 0.2)
    assert (d["far"]["lo"], d["far"]["hi"]) == pytest.approx(wilson_interval(2, 10))
    assert (d["far_channel"]["k"], d["far_channel"]["n"]) == (2, 30)
    assert (d["mdr"]["k"], d["mdr"]["n"], d["mdr"]["p"]) == (5, 20, 0.25)
    assert (d["pd"]["k"], d["pd"]["n"]) == (15, 20)
    assert (d["isolation_accuracy"]["k"], d["isolation_accuracy"]["n"], d["isolation_accuracy"]["p"]) == (12, 15, 0.8)
    assert (d["correct_diagnosis"]["k"], d["correct_diagnosis"]["n"]) == (12, 20)
    assert (d["false_flag_faulty"]["k"], d["false_flag_faulty"]["n"]) == (3, 20)
    dd = d["detection_delay"]                      # delays 0.01 .. 0.15: median 0.08, n = 15: [x_(4), x_(12)]
    assert dd["n"] == 15 and dd["median"] == pytest.approx(0.08)
    assert (dd["lo"], dd["hi"]) == (pytest.approx(0.04), pytest.approx(0.12))


def test_group_and_magnitude_tables():
    df = synthetic()
    g = {r["fault_type"]: r for r in group_table(df, ["fault_type"])}
    assert g["bias"]["n"] == 10 and g["bias"]["pd"]["k"] == 8          # even j < 15: 0, 2, ..., 14
    assert g["gain"]["pd"]["k"] == 7
    s = {r["fault_sensor"]: r for r in group_table(df, ["fault_sensor"])}
    assert s["gamma"]["pd"]["k"] == 10 and s["p"]["pd"]["k"] == 5
    m = magnitude_table(df, 2)
    bias = [r for r in m if r["fault_type"] == "bias"]
    assert [r["n"] for r in bias] == [5, 5] and sum(r["pd"]["k"] for r in bias) == 8


def test_roc_table():
    roc = roc_table(synthetic(), [0.01, 0.1])
    assert roc[0]["pd"]["k"] == 15 and roc[0]["pd"]["n"] == 20         # every detected run at the low J
    assert roc[1]["pd"]["k"] == 5                                       # only j < 5 still at J = 0.1
    # fa_level of the fault-free runs: 0.05 (x2) and 0.0005 .. 0.005 -> Pfa(0.01) = 2/10, Pfa(0.1) = 0
    assert (roc[0]["pfa"]["k"], roc[0]["pfa"]["n"]) == (2, 10)
    assert roc[1]["pfa"]["k"] == 0
    assert (roc[0]["pfa_channel"]["k"], roc[0]["pfa_channel"]["n"]) == (2, 30)
    assert roc[1]["median_delay"] == pytest.approx(0.5)


def test_comparison_is_paired():
    a = synthetic("ismc")
    b = synthetic("noftc")
    b.loc[b["run_id"] == 12, "status"] = "diverged"                    # dropped for both controllers
    b["t_rec"] = np.where(b["fault_free"], np.nan, np.inf)
    c = comparison_table(pd.concat([a, b]), ["ismc", "noftc"], T_r=8.0)
    assert [r["n"] for r in c] == [19, 19]
    assert c[0]["recovered"]["k"] == 15 and c[1]["recovered"]["k"] == 0
    assert c[1]["t_rec"]["median"] == "inf"


def test_summarise_structure():
    s = summarise(synthetic(), variants=["ismc"], thresholds=[0.01, 0.1], n_runs=40)
    assert s["partial"] is True and s["runs_done"] == 30
    assert s["detection"]["far"]["k"] == 2 and len(s["roc"]) == 2
    assert s["rethreshold_check"]["detection_agree"]["p"] == 1.0


# ---------------------------------------------------------------------------------------------
# re-thresholding primitives
# ---------------------------------------------------------------------------------------------

def test_persistent_level_and_first_passage():
    a = np.array([[0.0], [0.3], [0.5], [0.4], [0.1], [0.6], [0.7], [0.8]])
    inv = np.zeros_like(a, dtype=bool)
    inv[4, 0] = True                                                     # a NaN sample flags at once
    m = persistent_level(a, inv, 2)
    np.testing.assert_allclose(m[:, 0], [-np.inf, -np.inf, 0.0, 0.3, np.inf, 0.1, 0.1, 0.6])
    t = np.arange(8) * 0.1
    d = first_passage(t[2:], m[2:, 0], np.array([0.2, 0.5, 1e9]), t0=0.2)
    np.testing.assert_allclose(d[:2], [0.1, 0.2])                        # 0.3 at t = 0.3, inf at t = 0.4
    assert np.isnan(first_passage(t[:4], np.full(4, 0.1), np.array([0.2]), 0.0)[0])
