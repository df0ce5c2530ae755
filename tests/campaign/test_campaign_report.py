"""Campaign report and CLI: self-contained HTML, summary numbers equal to the rows,
``forklift-ftc campaign run|report`` exit codes and one-line errors, the progress bar."""

from __future__ import annotations

import io
import json
import re
import textwrap

import numpy as np
import pytest

from forklift_ftc.campaign import (
    load_results,
    wilson_interval,
    write_report,
)
from forklift_ftc.campaign.progress import Progress
from forklift_ftc.cli import main

SPEC = textwrap.dedent("""
    name = "report-test"
    runs = 16
    seed = 11
    fault_free_share = 0.25
    dt = 1e-3
    horizon = 6.0
    T_r = 3.0
    controllers = ["ismc", "smc", "noftc"]
    [uncertainty]
    model = "ball"
    [noise]
    sd = {dist = "uniform", low = 0.0, high = 0.001}
    [reference]
    start = 0.5
    end = 5.0
    [faults]
    type = {dist = "choice", values = ["gain", "stuck", "bias", "drift", "dropout"]}
    onset = {dist = "uniform", low = 1.5, high = 2.5}
    [execution]
    chunk_size = 8
""")


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("rep")
    spec_path = root / "spec.toml"
    spec_path.write_text(SPEC, encoding="utf-8")
    out = root / "camp"
    assert main(["campaign", "run", str(spec_path), "--out", str(out), "--no-progress"]) == 0
    return spec_path, out


@pytest.mark.compile
def test_report_is_self_contained(campaign, capsys):
    _, out = campaign
    assert main(["campaign", "report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "false-alarm rate" in text and "missed-detection rate" in text and "isolation accuracy" in text
    html = (out / "report.html").read_text(encoding="utf-8")
    assert html.startswith("<!doctype html>") and html.rstrip().endswith("</html>")
    assert len(re.findall(r"<img src='data:image/png;base64,", html)) >= 4
    assert not re.search(r"""(src|href)=["']?(https?:|file:|//)""", html)      # nothing external
    for title in ("By fault type", "By sensor", "By magnitude bin", "ROC over the threshold J",
                  "ISMC vs regular SMC vs no FTC", "Detection probability vs fault size"):
        assert title in html


@pytest.mark.compile
def test_summary_equals_the_rows(campaign):
    _, out = campaign
    path = write_report(out)
    assert path == out / "report.html"
    s = json.loads((out / "summary.json").read_text())
    df = load_results(out)
    ok = df[(df["variant"] == "ismc") & (df["status"] == "ok")]
    ff = ok[ok["fault_free"]]
    fy = ok[~ok["fault_free"]]
    far = s["detection"]["far"]
    assert (far["k"], far["n"]) == (int(ff["false_alarm"].sum()), len(ff)) and far["n"] == 4
    assert (far["lo"], far["hi"]) == pytest.approx(wilson_interval(far["k"], far["n"]))
    mdr = s["detection"]["mdr"]
    assert (mdr["k"], mdr["n"]) == (int(fy["missed"].sum()), len(fy))
    iso = s["detection"]["isolation_accuracy"]
    assert (iso["k"], iso["n"]) == (int(fy["isolated"].sum()), int(fy["detected"].sum()))
    med = s["detection"]["detection_delay"]["median"]
    assert med == pytest.approx(float(np.median(fy.loc[fy["detected"], "detection_delay"])))
    assert [r["variant"] for r in s["comparison"]] == ["ismc", "smc", "noftc"]
    assert len(s["roc"]) == 37 and s["runs_done"] == 16 and s["partial"] is False
    assert sum(r["n"] for r in s["by_fault_type"]) == len(fy)


@pytest.mark.compile
def test_cli_errors_are_one_line_exit_2(campaign, tmp_path, capsys):
    spec_path, out = campaign
    assert main(["campaign", "run", str(spec_path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "already holds a campaign" in err and "\n" not in err
    bad = tmp_path / "bad.toml"
    bad.write_text("runs = 0\nseed = 1\n", encoding="utf-8")
    assert main(["campaign", "run", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"forklift-ftc campaign: error: {bad}: [runs] must be >= 1 (the number of Monte Carlo runs N), got 0"
    assert main(["campaign", "report", str(tmp_path / "nothing")]) == 2
    assert "holds no campaign" in capsys.readouterr().err
    assert main(["campaign", "run", "--out", str(tmp_path / "y")]) == 2        # no SPEC and no --resume
    assert main(["campaign", "run", str(spec_path), "--out", str(tmp_path / "z"), "--chunk-size", "0"]) == 2
    assert main(["campaign"]) == 2


@pytest.mark.compile
def test_cli_resume_without_spec_and_partial_report(tmp_path, capsys):
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(SPEC, encoding="utf-8")
    out = tmp_path / "camp"
    assert main(["campaign", "run", str(spec_path), "--out", str(out), "--no-progress", "--max-chunks", "1"]) == 0
    assert "incomplete" in capsys.readouterr().out
    assert main(["campaign", "report", str(out)]) == 0
    assert "Partial campaign: 8 of 16" in (out / "report.html").read_text(encoding="utf-8")
    assert main(["campaign", "run", "--resume", "--out", str(out), "--no-progress", "--report"]) == 0
    assert "16/16 runs" in capsys.readouterr().out
    assert "Partial campaign" not in (out / "report.html").read_text(encoding="utf-8")


def test_progress_bar_shows_rate_and_eta():
    buf = io.StringIO()
    p = Progress(100, done=20, stream=buf, label="c", min_interval_pipe=0.0)
    p.advance(30)
    p.close()
    lines = buf.getvalue().strip().splitlines()
    assert lines[0].startswith("c: [") and "20/100 runs" in lines[0]
    assert "50/100 runs" in lines[-1] and "runs/s" in lines[-1] and "ETA" in lines[-1]
    quiet = io.StringIO()
    Progress(5, stream=quiet, enabled=False).advance(5)
    assert quiet.getvalue() == ""
