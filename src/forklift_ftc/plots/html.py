"""Helpers of the self-contained HTML pages (the campaign report, the field-log diagnosis report):
inline CSS, figures as base64 PNG, tables, number formatting.  No external resources."""

from __future__ import annotations

import base64
import html
import io
import math

__all__ = ["CSS", "fmt", "img", "mpl", "num", "png_base64", "table"]

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px auto;max-width:1180px;color:#222}
h1{font-size:1.6em;margin-bottom:0.2em} h2{font-size:1.25em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:8px 0 16px 0;font-size:0.86em}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right} th{background:#f0f0f0}
td.l,th.l{text-align:left} .note{color:#555;font-size:0.88em} .warn{color:#a40;font-weight:bold}
img{max-width:100%;border:1px solid #ddd;margin:6px 0} .grid{display:flex;flex-wrap:wrap;gap:10px}
.kpi{display:inline-block;border:1px solid #ccc;border-radius:6px;padding:8px 14px;margin:4px;background:#fafafa}
.kpi b{font-size:1.3em} pre{background:#f6f6f6;padding:8px;font-size:0.8em;overflow-x:auto}
"""


def mpl():
    """matplotlib.pyplot on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_base64(fig, *, close: bool = True) -> str:
    """The figure as a base64 PNG (dpi 100); closes it unless ``close=False``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    if close:
        mpl().close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def img(b64: str) -> str:
    """An inline ``<img>`` of a base64 PNG."""
    return f"<img src='data:image/png;base64,{b64}'>"


def num(v) -> float:
    if v is None:
        return math.nan
    if v == "inf":
        return math.inf
    return float(v)


def fmt(v, digits: int = 4) -> str:
    """A number with ``digits`` significant digits; – for None/NaN, ∞ for inf."""
    x = num(v) if not isinstance(v, (int, float)) or isinstance(v, bool) else float(v)
    if math.isnan(x):
        return "–"
    if math.isinf(x):
        return "∞"
    return f"{x:.{digits}g}"


def table(headers, rows, left: int = 1) -> str:
    """An HTML table; the first ``left`` columns left-aligned.  Cells are inserted as given (escape them)."""
    h = "".join(f"<th class={'l' if i < left else 'r'}>{html.escape(str(c))}</th>" for i, c in enumerate(headers))
    body = "".join("<tr>" + "".join(f"<td class={'l' if i < left else 'r'}>{c}</td>" for i, c in enumerate(r))
                   + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"
