"""Self-contained HTML report of a campaign (``forklift-ftc campaign report DIR``).

One HTML file with inline CSS and the figures embedded as base64 PNG (no external resources),
plus ``summary.json`` with every number of the report.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..plots.html import CSS, fmt, mpl, num, png_base64, table
from .stats import faulty_rows, summarise
from .store import CampaignStore, load_results

_CSS = CSS
_plt = mpl
_png = png_base64
_num = num
_f = fmt


def _rate(r: dict, pct: bool = True) -> str:
    if not r or not r.get("n"):
        return "– (n = 0)"
    k = 100.0 if pct else 1.0
    u = "%" if pct else ""
    return (f"{k * _num(r['p']):.2f}{u} [{k * _num(r['lo']):.2f}, {k * _num(r['hi']):.2f}] "
            f"<span class=note>({r['k']}/{r['n']})</span>")


def _med(d: dict, unit: str = "") -> str:
    if not d or not d.get("n"):
        return "–"
    return f"{_f(d['median'])}{unit} [{_f(d['lo'])}, {_f(d['hi'])}] <span class=note>(n={d['n']})</span>"


_table = table


def _legend(ax, **kw) -> None:
    """``ax.legend(**kw)`` where the axes hold a labelled artist (a small campaign can leave a
    figure without one: no empty legend, no matplotlib warning)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


# =============================================================================================
# figures
# =============================================================================================

def _fig_roc(summary: dict, J_spec: float | None):
    plt = _plt()
    roc = summary["roc"]
    J = np.array([r["J"] for r in roc])
    pd_ = np.array([_num(r["pd"]["p"]) for r in roc])
    pdl = np.array([_num(r["pd"]["lo"]) for r in roc])
    pdh = np.array([_num(r["pd"]["hi"]) for r in roc])
    pf = np.array([_num(r["pfa"]["p"]) for r in roc])
    pfl = np.array([_num(r["pfa"]["lo"]) for r in roc])
    pfh = np.array([_num(r["pfa"]["hi"]) for r in roc])
    pfc = np.array([_num(r["pfa_channel"]["p"]) for r in roc])
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    ax[0].plot(pf, pd_, "o-", ms=3, label="runs (any channel)")
    ax[0].plot(pfc, pd_, "s--", ms=3, alpha=0.7, label="per channel")
    if J_spec is not None and J.size:
        k = int(np.argmin(np.abs(np.log(J) - math.log(J_spec))))
        ax[0].plot(pf[k], pd_[k], "r*", ms=12, label=f"J = {J[k]:.3g} (nearest to spec)")
    ax[0].set_xlabel("false-alarm probability (fault-free runs)")
    ax[0].set_ylabel("detection probability (faulty runs)")
    ax[0].set_xlim(-0.02, 1.02)
    ax[0].set_ylim(-0.02, 1.02)
    ax[0].grid(alpha=0.3)
    _legend(ax[0], fontsize=8, loc="lower right")
    ax[0].set_title("ROC over the threshold J (T_d fixed)")
    ax[1].semilogx(J, pd_, "-", label="Pd(J)")
    ax[1].fill_between(J, pdl, pdh, alpha=0.25)
    ax[1].semilogx(J, pf, "-", label="Pfa(J)")
    ax[1].fill_between(J, pfl, pfh, alpha=0.25)
    if J_spec is not None:
        ax[1].axvline(J_spec, color="r", ls=":", label=f"spec J = {J_spec:g}")
    ax[1].set_xlabel("threshold J [sensor unit]")
    ax[1].set_ylabel("probability (95 % Wilson band)")
    ax[1].grid(alpha=0.3, which="both")
    _legend(ax[1], fontsize=8)
    ax[1].set_title("Pd and Pfa vs J")
    fig.tight_layout()
    return fig


def _fig_size(summary: dict):
    plt = _plt()
    rows = summary["pd_vs_size"]
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for ftype in sorted({r["fault_type"] for r in rows}):
        rr = [r for r in rows if r["fault_type"] == ftype]
        x = np.array([r["size_median"] for r in rr])
        p = np.array([_num(r["pd"]["p"]) for r in rr])
        lo = np.array([_num(r["pd"]["lo"]) for r in rr])
        hi = np.array([_num(r["pd"]["hi"]) for r in rr])
        ax.errorbar(x, p, yerr=[p - lo, hi - p], marker="o", ms=4, capsize=3, label=ftype)
    ax.set_xscale("log")
    ax.set_xlabel("fault size: RMS of the fault signal over its window [sensor unit]")
    ax.set_ylabel("detection probability (95 % Wilson)")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3, which="both")
    _legend(ax, fontsize=8)
    ax.set_title("Detection probability vs fault size")
    fig.tight_layout()
    return fig


def _ecdf(ax, x, label, *, log=False):
    x = np.sort(np.asarray(x, dtype=float))
    x = x[~np.isnan(x)]
    n = x.size
    if n == 0:
        return
    fin = x[np.isfinite(x)]
    if fin.size == 0:
        return
    y = np.arange(1, fin.size + 1) / n
    ax.step(fin, y, where="post", label=f"{label} (n={n}" + (f", {n - fin.size} never)" if n > fin.size else ")"))


def _fig_delay(df, primary: str):
    plt = _plt()
    fy = faulty_rows(df[(df["variant"] == primary) & (df["status"] == "ok")])
    fy = fy[fy["detected"]]
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for ftype, g in fy.groupby("fault_type", sort=True):
        d = g["detection_delay"].to_numpy(dtype=float)
        _ecdf(ax, np.maximum(d, 1e-4), ftype)
    ax.set_xscale("log")
    ax.set_xlabel("detection delay t_flag - onset [s] (floored at 1e-4)")
    ax.set_ylabel("share of detected runs")
    ax.grid(alpha=0.3, which="both")
    _legend(ax, fontsize=8)
    ax.set_title(f"Detection delay by fault type ({primary})")
    fig.tight_layout()
    return fig


def _fig_comparison(df, variants, T_r):
    plt = _plt()
    ok = faulty_rows(df[df["status"] == "ok"])
    ok = ok[ok["fault_end"] > T_r]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    data = []
    for v in variants:
        g = ok[ok["variant"] == v]
        _ecdf(ax[0], g["t_rec"].to_numpy(dtype=float), v)
        pdv = g["peak_dev_rel"].to_numpy(dtype=float)
        data.append(np.maximum(pdv[np.isfinite(pdv)], 1e-6))
    ax[0].set_xlabel("recovery time T_rec after max(T_r, onset) [s]")
    ax[0].set_ylabel("share of runs recovered by then")
    ax[0].grid(alpha=0.3)
    _legend(ax[0], fontsize=8)
    ax[0].set_title("Recovery (faults present at T_r)")
    if any(d.size for d in data):
        ax[1].boxplot([d if d.size else [np.nan] for d in data], tick_labels=variants, showfliers=False)
    ax[1].set_yscale("log")
    ax[1].set_ylabel("peak |x - x_ff| / max |x_ff| (floored at 1e-6)")
    ax[1].grid(alpha=0.3, which="both")
    ax[1].set_title("Peak deviation after the onset")
    fig.tight_layout()
    return fig


def _fig_operating(df, primary):
    plt = _plt()
    g = df[(df["variant"] == primary) & ~df["fault_free"]]
    g = g[np.isfinite(g["speed"].to_numpy(dtype=float))]
    if g.empty:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for lab, sel, mk in (("detected", g["detected"] & (g["status"] == "ok"), "o"),
                         ("missed", g["missed"] & (g["status"] == "ok"), "x"),
                         ("diverged / invalid", g["status"] != "ok", "s")):
        s = g[sel]
        if len(s):
            ax.scatter(s["speed"], s["load_kg"], marker=mk, s=14, label=f"{lab} ({len(s)})")
    ax.set_xlabel("speed [m/s]")
    ax.set_ylabel("cargo load [kg]")
    ax.grid(alpha=0.3)
    _legend(ax, fontsize=8)
    ax.set_title("Operating points of the faulty runs")
    fig.tight_layout()
    return fig


# =============================================================================================
# report
# =============================================================================================

def _read_spec_json(path: Path) -> dict:
    """The normalised spec a campaign directory stores (``campaign.json``; {} where it has none),
    read as :meth:`CampaignStore.read` reads the manifest: a corrupt file is a one-line error."""
    if not path.exists():
        return {}
    try:
        rep = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:          # ValueError: not UTF-8 or not JSON
        raise ParameterError(f"{path}: unreadable campaign spec: {exc}") from None
    if not isinstance(rep, dict):
        raise ParameterError(f"{path}: not a forklift-ftc campaign spec (expected a JSON object, got a JSON "
                             f"{type(rep).__name__})")
    return rep


def campaign_summary(root) -> tuple[dict, object, dict]:
    """(summary, rows DataFrame, manifest) of the campaign in ``root``."""
    store = CampaignStore.read(root)
    df = load_results(root)
    spec = store.manifest["spec"]
    rep = _read_spec_json(Path(root) / "campaign.json")
    rpt = rep.get("report", {})
    if not isinstance(rpt, dict):
        raise ParameterError(f"{Path(root) / 'campaign.json'}: [report] must be a table (a JSON object), "
                             f"got a JSON {type(rpt).__name__}")
    if df.empty:
        summary = {"runs_done": 0, "runs_planned": store.n_runs, "partial": True}
    else:
        T_r = spec.get("T_r", 8.0)
        T_r = math.inf if T_r == "inf" else float(T_r)
        summary = summarise(df, variants=store.manifest["variants"], thresholds=store.manifest["roc_thresholds"],
                            T_r=T_r, n_runs=store.n_runs, magnitude_bins=int(rpt.get("magnitude_bins", 4)),
                            size_bins=int(rpt.get("size_bins", 6)), diagnosers=store.manifest.get("diagnosers"),
                            calibration=store.manifest.get("calibration"))
        if store.manifest.get("calibration_elapsed_s") is not None:
            summary.setdefault("calibration", {})["elapsed_s"] = store.manifest["calibration_elapsed_s"]
    diags = store.manifest.get("diagnosers")
    if diags and "diagnoser" in df.columns:
        df = df[df["diagnoser"] == diags[0]]          # figures and tables below: the primary diagnoser
    elapsed = [c.get("elapsed_s") for c in store.manifest["chunks"] if c.get("elapsed_s") is not None]
    summary["compute_s"] = float(np.nansum(elapsed)) if elapsed else None
    summary["name"] = store.manifest.get("name")
    summary["spec_hash"] = store.manifest.get("spec_hash")
    if store.manifest.get("designs"):               # what the nominal designs were made with (absent: from before)
        summary["designs"] = store.manifest["designs"]
    return summary, df, store.manifest


def write_report(root, html_path=None) -> Path:
    """Write ``summary.json`` and a self-contained ``report.html`` for the campaign in ``root``.

    Parameters
    ----------
    root : path of the campaign directory
    html_path : path, optional (default ``root/report.html``)

    Returns
    -------
    Path of the HTML file.
    """
    root = Path(root)
    summary, df, manifest = campaign_summary(root)
    (root / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
    html_path = Path(html_path) if html_path is not None else root / "report.html"
    spec = manifest["spec"]
    name = html.escape(str(manifest.get("name")))
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>Campaign {name}</title>"
             f"<style>{_CSS}</style></head><body>",
             f"<h1>Robustness campaign: {name}</h1>",
             f"<p class=note>spec hash {manifest.get('spec_hash', '')[:16]} · created {manifest.get('created')} · "
             f"runs {summary.get('runs_done')}/{summary.get('runs_planned')} · dt = {spec.get('dt')} s · horizon "
             f"{spec.get('horizon')} s · T_r = {spec.get('T_r')} s · controllers {', '.join(manifest['variants'])}"
             + (f" · compute {summary['compute_s']:.0f} s" if summary.get("compute_s") else "") + "</p>"]
    if summary.get("partial"):
        parts.append(f"<p class=warn>Partial campaign: {summary.get('runs_done')} of {summary.get('runs_planned')} "
                     "runs; complete it with <code>forklift-ftc campaign run --resume</code>.</p>")
    if df.empty:
        parts.append("<p>No completed runs yet.</p></body></html>")
        html_path.write_text("".join(parts), encoding="utf-8")
        return html_path
    det = summary["detection"]
    primary = summary["primary"]
    Jd = spec.get("detection", {}).get("J", {})
    J_spec = float(Jd["value"]) if isinstance(Jd, dict) and Jd.get("dist") == "fixed" else None
    parts.append(f"<h2>Detection and isolation ({html.escape(primary)}, 95 % intervals)</h2><div>")
    for label, val in (("false-alarm rate (fault-free runs)", _rate(det["far"])),
                       ("missed-detection rate", _rate(det["mdr"])),
                       ("isolation accuracy (detected runs)", _rate(det["isolation_accuracy"])),
                       ("median detection delay", _med(det["detection_delay"], " s"))):
        parts.append(f"<span class=kpi>{label}<br><b>{val}</b></span>")
    parts.append("</div>")
    parts.append(_table(["quantity", "value"], [
        ["false-alarm rate, per channel (fault-free channel-runs)", _rate(det["far_channel"])],
        ["faulty runs with a false flag (healthy channel, or before the onset)", _rate(det["false_flag_faulty"])],
        ["detection probability", _rate(det["pd"])],
        ["detection probability, faults the design calls detectable (|f| >= 2 J(t) - floor)",
         _rate(det.get("pd_detectable"))],
        ["median delay, abrupt faults >= 2x their minimum detectable size [s]",
         _med(det.get("detection_delay_abrupt_2x", {}), " s")],
        ["correct diagnosis (detected and isolated, all faulty runs)", _rate(det["correct_diagnosis"])],
        ["detection delay quartiles / 90 % [s]", f"{_f(det['detection_delay'].get('q25'))} / "
                                                 f"{_f(det['detection_delay'].get('q75'))} / "
                                                 f"{_f(det['detection_delay'].get('q90'))}"],
        ["fault-free / faulty (active fault) / inactive-fault runs",
         f"{det['n_fault_free']} / {det['n_faulty']} / {det.get('n_inactive', 0)}"]]))
    cal = summary.get("calibration")
    if cal and cal.get("statement"):
        orc = cal.get("oracle_1pct") or {}
        rows = [["guarantee (theory §4.14)", html.escape(cal["statement"])],
                ["healthy data", html.escape(str(cal.get("source", "")))],
                ["false alarms: calibration runs (in-sample) / test fault-free runs (kernel flags)",
                 f"{_rate(cal.get('calibration_far'))} / {_rate(cal.get('test_far'))}"],
                ["false-alarm probability of this calibration: mean / 95th percentile over calibration sets",
                 f"{_f(cal['far_law'].get('mean'))} / {_f(cal['far_law'].get('q95'))}"],
                ["missed detections (all faulty runs, kernel flags)", _rate(cal.get("mdr"))],
                ["oracle: best ROC threshold on these test draws with <= 1 % false alarms",
                 (f"J = {_f(orc.get('J'))}: false alarms {_rate(orc.get('far'))}, missed {_rate(orc.get('mdr'))}"
                  if orc else "n/a")],
                ["missed detections / the oracle's", _f(cal.get("mdr_vs_oracle"))],
                ["minimum detectable fault", "2 q J_i(t) - q floor (the calibrated threshold plus its fault-free "
                                             "part); Pd of faults above it: see 'faults the design calls detectable'"]]
        if cal.get("elapsed_s") is not None:
            rows.append(["calibration compute", f"{cal['elapsed_s']:.1f} s"])
        parts.append("<h2>Calibrated threshold</h2>" + _table(["quantity", "value"], rows))
        if cal.get("out_of_range"):
            parts.append("<p class=warn>The test draws leave the calibration's range, so the guarantee does not "
                         "cover them: " + "; ".join(html.escape(x) for x in cal["out_of_range"]) + "</p>")
        else:
            parts.append("<p class=note>Every test draw lies inside the calibrated ranges ("
                         + ", ".join(f"{html.escape(k)} [{_f(a)}, {_f(b)}]" for k, (a, b) in cal.get("ranges", {}).items())
                         + ").</p>")
    if summary.get("designs"):
        rows = [[html.escape(role), html.escape(k), html.escape(str(v))]
                for role, notes in summary["designs"].items() for k, v in notes.items()]
        parts.append("<h2>Designs</h2><p class=note>The nominal observer and controllers, as designed for this "
                     "spec (theory §4.9, §5.7, §5.10).</p>" + _table(["controller (diagnoser)", "what", "how"], rows))
    by = summary.get("by_diagnoser") or {}
    if len(by) > 1:
        names = {"calibrated": "observer, adaptive J scaled by the calibration on healthy runs (§4.14)",
                 "adaptive": "observer, adaptive J (§4.8; over sampled plants: min-max gain + exact relations)",
                 "fixed": "observer, fixed J",
                 "robust": "observer, robust gain + adaptive J (§4.9), no relations", "kalman": "Kalman bias filter (§4.10)",
                 "cusum": "CUSUM on the primary's r = |f_hat| / J (§4.11)",
                 "parity": "exact parity relations + the primary (§4.12)"}
        drows = [[html.escape(names.get(d, d)), _rate(b["detection"]["far"]), _rate(b["detection"]["mdr"]),
                  _rate(b["detection"]["isolation_accuracy"]), _rate(b["detection"].get("pd_detectable")),
                  _med(b["detection"]["detection_delay"], " s"), _rate(b["detection"]["correct_diagnosis"])]
                 for d, b in by.items()]
        parts.append(f"<h2>Diagnosers on the same draws ({html.escape(primary)} runs)</h2><p class=note>Every "
                     "diagnoser sees the same draws (faults, model error, noise, disturbance). The observers are "
                     "simulated each in its own loop; the Kalman baseline runs over the first one's logged "
                     "trajectory (y, u at log_dt), which is the same data until a detection changes the loop "
                     "after T_r. 'Detectable' is each observer design's own verdict (its minimum detectable "
                     "fault, §4.8) and the primary's for the Kalman rows. Everything below this table is the "
                     "primary diagnoser's.</p>" +
                     _table(["diagnoser", "false alarms", "missed", "isolation", "Pd, detectable", "median delay",
                             "correct diagnosis"], drows))
        for d, b in by.items():
            parts.append(f"<h3>ROC: {html.escape(names.get(d, d))}</h3>"
                         f"<img src='data:image/png;base64,{_png(_fig_roc({'roc': b['roc']}, J_spec))}'>")
    st = summary["status"]
    parts.append("<p class=note>status per controller: " + "; ".join(
        f"{html.escape(v)}: " + ", ".join(f"{k} {n}" for k, n in sorted(c.items())) for v, c in st.items()) + "</p>")
    # tables by group
    def group_rows(rows, keys):
        return [[html.escape(str(r[k])) for k in keys] + [r["n"], _rate(r["pd"]), _rate(r["isolation_accuracy"]),
                 _rate(r["false_flag"]), _med(r["detection_delay"]), _med(r["recon_nrmse"])] for r in rows]
    hdr = ["n", "detection prob.", "isolation acc.", "false flag", "median delay [s]", "median nRMSE"]
    parts.append("<h2>By fault type</h2>" + _table(["fault type"] + hdr, group_rows(summary["by_fault_type"],
                                                                                     ["fault_type"])))
    parts.append("<h2>By sensor</h2>" + _table(["sensor"] + hdr, group_rows(summary["by_sensor"], ["fault_sensor"])))
    parts.append("<h2>By fault type and sensor</h2>" + _table(["fault type", "sensor"] + hdr, group_rows(
        summary["by_type_sensor"], ["fault_type", "fault_sensor"]), left=2))
    mrows = [[html.escape(r["fault_type"]), f"[{_f(r['magnitude_lo'])}, {_f(r['magnitude_hi'])}]", r["n"],
              _rate(r["pd"]), _rate(r["isolation_accuracy"]), _rate(r["false_flag"]), _med(r["detection_delay"]),
              _med(r["recon_nrmse"])] for r in summary["by_magnitude"]]
    parts.append("<h2>By magnitude bin</h2><p class=note>magnitude as drawn: gain = loss fraction 1 - Δ, stuck = "
                 "|value|, bias = |bias|, drift = |rate| per s, noise = sd, saturation = limit (smaller is worse), "
                 "dropout unused.</p>" + _table(["fault type", "magnitude"] + hdr, mrows, left=2))
    parts.append("<h2>Detection probability vs fault size</h2>"
                 f"<img src='data:image/png;base64,{_png(_fig_size(summary))}'>")
    parts.append("<h2>Detection delay</h2>" f"<img src='data:image/png;base64,{_png(_fig_delay(df, primary))}'>")
    # ROC
    chk = summary["rethreshold_check"]
    parts.append("<h2>ROC over the threshold J</h2>"
                 f"<img src='data:image/png;base64,{_png(_fig_roc(summary, J_spec))}'>"
                 "<p class=note>Re-thresholded from the stored f_hat statistics of the primary controller's runs: "
                 "a run is detected at J when the persistent level min |f_hat| over [t - T_d, t] (1 log step "
                 "resolution) exceeds J on the faulty channel in its window, and not before the onset; a fault-free "
                 "run raises a false alarm at J when it does on any channel. The trajectories are those simulated "
                 "at the run's own J (flags only change the loop after T_r). Agreement with the kernel's latched "
                 f"flags at the run's own J: detection {_rate(chk['detection_agree'])}, false alarm "
                 f"{_rate(chk['false_alarm_agree'])}, median |Δ delay| {_f(chk['delay_abs_diff_median'])} s "
                 f"(max {_f(chk['delay_abs_diff_max'])} s).</p>")
    if spec.get("detection", {}).get("threshold", "fixed") in ("adaptive", "calibrated"):   # absent: from before
        parts.append("<p class=note>Adaptive threshold (theory §4.8): the re-thresholded residual is "
                     "|f_hat| floor / J_i(t), so a ROC threshold J stands for the run's J_i(t) scaled by J / floor; "
                     "J = floor is the kernel's own decision.</p>")
    roc_rows = [[_f(r["J"]), _rate(r["pd"]), _rate(r["pfa"]), _rate(r["pfa_channel"]), _f(r["median_delay"])]
                for r in summary["roc"][::max(1, len(summary["roc"]) // 12)]]
    parts.append(_table(["J", "Pd", "Pfa (runs)", "Pfa (channels)", "median delay [s]"], roc_rows))
    # comparison
    T_r = spec.get("T_r")
    crow = [[html.escape(r["variant"]), r["n"], _rate(r["recovered"]), _med(r["t_rec"], " s"),
             _med(r["t_rec10"], " s"), _med(r["peak_dev_rel"]), _med(r["recon_nrmse"]), _rate(r["false_flag"])]
            for r in summary["comparison"]]
    parts.append(f"<h2>ISMC vs regular SMC vs no FTC</h2><p class=note>Faulty runs whose fault is still present at "
                 f"T_r = {T_r} s, the same draws for every controller. T_rec is counted from max(T_r, onset) with "
                 "tol = 5 % of the fault-free peak per monitored output (theory §6), ∞ = not recovered by the horizon "
                 "(medians may be ∞).</p>" +
                 _table(["controller", "n", "recovered", "T_rec", "T_rec10", "peak dev (rel)", "nRMSE",
                         "false flag"], crow))
    parts.append(f"<img src='data:image/png;base64,{_png(_fig_comparison(df, manifest['variants'], _num(T_r)))}'>")
    fig = _fig_operating(df, primary)
    if fig is not None:
        parts.append("<h2>Operating points</h2>" f"<img src='data:image/png;base64,{_png(fig)}'>")
    inv = df[df["status"] != "ok"]
    if len(inv):
        reasons = inv.groupby(["status", "reason"]).size().reset_index(name="count").sort_values("count",
                                                                                               ascending=False)
        parts.append("<h2>Runs that did not finish</h2>" + _table(
            ["status", "reason", "count"], [[html.escape(a), html.escape(b[:160]), c]
                                            for a, b, c in reasons.head(20).itertuples(index=False)], left=2))
    parts.append("<h2>Definitions</h2><p class=note>FAR: share of fault-free runs with any latched flag. MDR: share "
                 "of faulty runs whose faulty channel is not flagged within [onset, end of the fault + T_d]. Isolation "
                 "accuracy: share of detected runs with no other channel flagged (and none before the onset). "
                 "Detection delay: kernel flag time (exact at dt) minus onset. nRMSE: RMS(f_hat - f)/RMS(f) on the "
                 "faulty channel from onset + 0.5 s to the end of the fault, sensor noise removed from f. Rates: "
                 "Wilson score intervals; medians: binomial order-statistic intervals.</p>")
    sized = _read_spec_json(root / "campaign.json").get("sized") or {}
    if isinstance(sized, dict) and sized:
        from ..sizing import describe_sized

        parts.append("<h2>Defaults sized to the plant</h2><p class=note>Left out of the spec and derived from the "
                     "plant and its default designs (forklift_ftc.sizing): "
                     + html.escape(describe_sized(sized)) + "</p>")
    toml_path = root / "campaign.toml"
    spec_text = toml_path.read_text(encoding="utf-8") if toml_path.exists() else json.dumps(spec, indent=1)
    parts.append(f"<h2>Spec</h2><p class=note>{html.escape(toml_path.name if toml_path.exists() else 'campaign.json')}"
                 f" (results hash {html.escape(str(manifest.get('spec_hash', ''))[:16])})</p><pre>"
                 + html.escape(spec_text) + "</pre></body></html>")
    html_path.write_text("".join(parts), encoding="utf-8")
    return html_path
