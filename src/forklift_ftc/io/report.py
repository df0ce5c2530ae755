"""Self-contained HTML page of a field-log diagnosis (:meth:`forklift_ftc.io.field.LogDiagnosis.write`),
in the style of the campaign report (:mod:`forklift_ftc.plots.html`): verdict, the event timeline
(theory §4.6.1) drawn and listed with each event's end and type guess, the resampling report and
the figures inlined as base64 PNG."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from ..plots.html import CSS, fmt, img, mpl, table

__all__ = ["write_field_report"]


def _params(g: dict) -> str:
    return ", ".join(f"{k} = {fmt(v)}" for k, v in g.get("parameters", {}).items()) or "–"


def write_field_report(d, out) -> dict:
    """Write ``timeline.png``, ``fhat.png``, ``signals.png`` and ``report.html`` for the diagnosis
    ``d`` into ``out``; returns ``{"timeline_png", "fhat_png", "signals_png", "html"}`` -> path."""
    from ..plots.figures import plot_log_fhat, plot_log_signals, plot_log_timeline

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plt = mpl()
    paths, b64 = {}, {}
    for key, fn in (("timeline", plot_log_timeline), ("fhat", plot_log_fhat), ("signals", plot_log_signals)):
        fig = fn(d)
        p = out / f"{key}.png"
        fig.savefig(p, format="png", dpi=100, bbox_inches="tight")
        plt.close(fig)
        paths[f"{key}_png"] = p
        b64[key] = base64.b64encode(p.read_bytes()).decode("ascii")
    v = d.to_dict()
    name = html.escape(Path(d.log).name)
    faults = [s for s in d.diagnosis.sensors if any(e["sensor"] == s and e["cause"] != "dropout" for e in d.events)]
    gaps = [s for s in d.diagnosis.sensors if any(e["sensor"] == s and e["cause"] == "dropout" for e in d.events)]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>Diagnosis {name}</title>"
             f"<style>{CSS}</style></head><body>",
             f"<h1>Field-log diagnosis: {name}</h1>",
             f"<p class=note>log {html.escape(d.log)} ({html.escape(d.format)}) · signal map "
             f"{html.escape(str(d.signals))} · dt = {fmt(d.dt)} s · {v['samples']} samples"
             + (f" · J = {fmt(d.J)}, T_d = {fmt(d.T_d)} s" if d.J is not None else "") + "</p>",
             "<h2>Verdict</h2><div>"]
    parts.append("<span class=kpi>verdict<br><b>" + (
        f"<span class=warn>FAULT: {html.escape(', '.join(faults))}</span>" if faults else "healthy")
        + "</b>" + (f"<br><span class=note>dropouts: {html.escape(', '.join(gaps))}</span>" if gaps else "")
        + "</span>")
    for s in d.diagnosis.sensors:
        ft = v["flags"][s]
        body = v["verdicts"][s].split(": ", 1)[1]
        parts.append(f"<span class=kpi>{html.escape(s)}<br><b>{html.escape(body)}</b><br><span class=note>"
                     + (f"flag latched {ft:.4f} s · " if ft is not None else "")
                     + f"max |f_hat| = {fmt(v['max_abs_fhat'][s])}</span></span>")
    parts.append("</div>")
    tl = v["timeline"]
    parts.append("<h2>Event timeline</h2>" + img(b64["timeline"])
                 + f"<p class=note>An event starts when |f_hat| > J has held for T_d = {fmt(tl['T_d_s'])} s "
                   f"(threshold) or at the first missing sample (dropout); a dropout ends when the records come "
                   f"back (the threshold test then waits {fmt(tl['settle_s'])} s, the observer's slowest time "
                   f"constant), a threshold event when |f_hat| < {fmt(tl['release'])} J has held for "
                   f"{fmt(tl['hold_s'])} s; a later onset is a new event. The flag latches at the first event and "
                   f"stays (the FTC's decision). Theory §4.6.1.</p>")
    rows = [[html.escape(e["sensor"]), f"{e['onset_s']:.4f}",
             "still active" if e["end_s"] is None else f"{e['end_s']:.4f}", html.escape(e["cause"]),
             f"<b>{html.escape(e['type'])}</b>", _params(e["type_guess"]), fmt(e["type_guess"].get("nrmse")),
             fmt(e["type_guess"].get("window_s")),
             html.escape(", ".join(e["type_guess"].get("alternatives", [])) or "–")] for e in d.events]
    parts.append("<h2>Detection events</h2>" + (table(
        ["sensor", "onset [s]", "end [s]", "cause", "type guess", "parameters", "fit nRMSE", "window [s]",
         "also fits"], rows, left=1) if rows else "<p>No events.</p>")
        + "<p class=note>Type guess: the model (bias, stuck, gain, saturation, drift) that best predicts f_hat "
          "over the event's span (from the onset, up to 2 s, cut where the release began); fit nRMSE = "
          "RMS(f_hat - model) / RMS(f_hat), accepted up to 0.2; dropout when the records are missing; noise "
          "when f_hat is zero-mean and changes sign often; unknown otherwise (docs/field_logs.md).</p>")
    rep = v["resampling"]
    ch = rep.get("channels", {})
    keys = ("held", "dropped", "stale", "reordered", "duplicates", "superseded", "outside_grid", "empty_cells")
    crow = [[html.escape(k), html.escape(str(c.get("channel", ""))), html.escape(str(c.get("log_unit", ""))),
             html.escape(str(c.get("plant_unit", "")))] + [c.get(x, "–") for x in keys] for k, c in ch.items()]
    parts.append("<h2>Resampling</h2><p class=note>" + html.escape(d.report.summary()) + "</p>"
                 + table(["signal", "channel", "log unit", "plant unit", *keys], crow, left=4))
    parts.append("<h2>Reconstruction f_hat</h2>" + img(b64["fhat"]))
    parts.append("<h2>Measured signals</h2>" + img(b64["signals"]))
    parts.append("<h2>Verdict (JSON)</h2><pre>" + html.escape(json.dumps(v, indent=1)) + "</pre></body></html>")
    paths["html"] = out / "report.html"
    paths["html"].write_text("".join(parts), encoding="utf-8")
    return paths
