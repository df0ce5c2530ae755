"""Outputs of a field-log diagnosis (diagnosis.csv / .parquet, verdict.json, figures, the
self-contained report.html) and the type guess of each detection event
(forklift_ftc.io.fault_type) on logs of the paper's S1 (gain), S2 (stuck), S3 (bias), S4 (drift),
S6 (dropout) and S7 (saturation; its false flags of gamma and p are 'unknown') at dt = 1e-3."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest

import forklift_ftc as ff
from forklift_ftc.io.fault_type import TYPE_GUESSES, guess_fault_type
from forklift_ftc.io.field import diagnose_log

from tests.helpers import run_cli
from tests.io_logs.conftest import LOGS, load_script

DT = 1e-3
#: scenario -> (sensor, expected type, parameter, its value, tolerance)
EXPECTED = {"S1": ("gamma", "gain", "gain", 0.3, 0.03), "S2": ("p", "stuck", "value", 0.04, 1e-6),
            "S3": ("delta", "bias", "bias", 0.06, 0.006), "S4": ("gamma", "drift", "rate", 0.02, 0.002),
            "S6": ("delta", "dropout", "duration_s", 0.5, 3 * DT)}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """``{scenario: diagnosis}`` of the MF4 log of each paper scenario (horizon 12 s)."""
    mod = load_script()
    out = tmp_path_factory.mktemp("type_logs")
    res = {}
    for name in (*EXPECTED, "S7"):
        scn = ff.paper.paper_scenario(name, dt=DT, horizon=12.0)
        r = ff.simulate(scn)
        path = mod.write_mf4(out / f"{name.lower()}.mf4", r)
        res[name] = diagnose_log(path, LOGS / "mf4.toml", scenario=scn)
    return res


@pytest.mark.parametrize("name", list(EXPECTED))
def test_type_guess_on_the_paper_scenarios(logs, name):
    sensor, typ, par, value, tol = EXPECTED[name]
    d = logs[name]
    assert [e["sensor"] for e in d.events] == [sensor]
    e = d.events[0]
    assert e["type"] == typ, e["type_guess"]
    assert e["type_guess"]["parameters"][par] == pytest.approx(value, abs=tol)
    if typ != "dropout":
        assert e["type_guess"]["nrmse"] < 0.05
        assert e["type_guess"]["window_s"] == pytest.approx(2.0, abs=2 * DT)


def test_saturation_and_unknown_on_s7(logs):
    """S7 clips delta at 0.05 rad from the start: typed saturation; its coupling makes the observer
    flag other sensors too (gamma), with reconstructions no model fits: unknown."""
    ev = {e["sensor"]: e for e in logs["S7"].events}
    assert ev["delta"]["type"] == "saturation"
    assert ev["delta"]["type_guess"]["parameters"]["limit"] == pytest.approx(0.05, abs=1e-9)
    others = [e for s, e in ev.items() if s != "delta"]      # what the coupling flags besides (if anything)
    assert all(e["type"] == "unknown" for e in others)
    assert ev["gamma"]["type_guess"]["nrmse"] > 0.2


def test_rule_on_synthetic_reconstructions():
    t = np.arange(0.0, 6.0, DT)
    y = 0.1 * np.sin(1.3 * t) + 0.2
    on = t >= 1.0
    # a sine with an offset fits no model: unknown; white noise: noise; a constant: bias
    assert guess_fault_type(t, np.where(on, 0.03 + 0.03 * np.sin(3 * t), 0.0), y, 1.0)["type"] == "unknown"
    rng = np.random.default_rng(0)
    g = guess_fault_type(t, np.where(on, rng.normal(0, 0.05, t.size), 0.0), y, 1.0)
    assert g["type"] == "noise" and g["parameters"]["sd"] == pytest.approx(0.05, rel=0.1)
    assert guess_fault_type(t, np.where(on, 0.07, 0.0), y + 0.07 * on, 1.0)["type"] == "bias"
    assert set(TYPE_GUESSES) >= {"dropout", "bias", "stuck", "gain", "drift", "noise", "saturation", "unknown"}


def test_write_outputs_and_html(logs, tmp_path):
    d = logs["S1"]
    paths = d.write(tmp_path)
    assert {"csv", "parquet", "json", "fhat_png", "signals_png", "html"} <= set(paths)
    csv = pd.read_csv(paths["csv"], index_col="t")
    pq = pd.read_parquet(paths["parquet"])
    assert list(csv.columns) == list(pq.columns)
    pd.testing.assert_frame_equal(csv, pq, check_dtype=False, check_index_type=False, rtol=1e-12)
    verdict = json.loads(paths["json"].read_text())
    assert verdict["events"][0]["type"] == "gain"
    for k in ("fhat_png", "signals_png"):
        assert paths[k].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = paths["html"].read_text(encoding="utf-8")
    assert "<h2>Detection events</h2>" in page and "<td class=l>gamma</td>" in page and "<b>gain</b>" in page
    assert "Resampling" in page and "FAULT: gamma" in page
    assert len(re.findall(r"<img src='data:image/png;base64,", page)) == 2
    assert "http://" not in page and "https://" not in page
    srcs = re.findall(r"""(?:src|href)\s*=\s*['"]?([^'" >]+)""", page)
    assert srcs and all(s.startswith("data:") for s in srcs)


def test_cli_out_and_no_figures(logs, tmp_path):
    log = logs["S1"].log
    code, out, err = run_cli(["diagnose", "--log", log, "--signals", LOGS / "mf4.toml", "--out", tmp_path / "a"])
    assert code == 0, err
    assert "type guess gain" in out
    assert {p.name for p in (tmp_path / "a").iterdir()} == {"diagnosis.csv", "diagnosis.parquet", "verdict.json",
                                                            "fhat.png", "signals.png", "report.html"}
    code, out, err = run_cli(["diagnose", "--log", log, "--signals", LOGS / "mf4.toml", "--out", tmp_path / "b",
                              "--no-figures"])
    assert code == 0, err
    assert {p.name for p in (tmp_path / "b").iterdir()} == {"diagnosis.csv", "diagnosis.parquet", "verdict.json"}
