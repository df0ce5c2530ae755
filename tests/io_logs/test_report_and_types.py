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
    """``{scenario: diagnosis}`` of the MF4 log of each paper scenario (horizon 12 s; S3's 14 s, so
    that its bias comes back after the 2 s without)."""
    mod = load_script()
    out = tmp_path_factory.mktemp("type_logs")
    res = {}
    for name in (*EXPECTED, "S7"):
        scn = ff.paper.paper_scenario(name, dt=DT, horizon=14.0 if name == "S3" else 12.0)
        r = ff.simulate(scn)
        path = mod.write_mf4(out / f"{name.lower()}.mf4", r)
        res[name] = diagnose_log(path, LOGS / "mf4.toml", scenario=scn)
    return res


@pytest.mark.parametrize("name", list(EXPECTED))
def test_type_guess_on_the_paper_scenarios(logs, name):
    sensor, typ, par, value, tol = EXPECTED[name]
    d = logs[name]
    assert {e["sensor"] for e in d.events} == {sensor}
    assert len(d.events) == (2 if name == "S3" else 1)
    e = d.events[0]
    assert e["onset_s"] == d.flag_times[sensor]          # the first event is the latch
    assert e["type"] == typ, e["type_guess"]
    assert e["type_guess"]["parameters"][par] == pytest.approx(value, abs=tol)
    if typ != "dropout":
        assert e["type_guess"]["nrmse"] < 0.05
        assert e["type_guess"]["window_s"] == pytest.approx(2.0, abs=2 * DT)


def test_an_intermittent_fault_gives_two_events_each_typed_over_its_span(logs):
    """S3: bias 0.06 on delta from 4 s, none from 10 s, 0.09 from 12 s: the first event ends by the
    release rule (|f_hat| < J / 2 for its hold) and is typed over its own span; the bias coming
    back is a new event, typed with its own value (theory §4.6.1)."""
    d = logs["S3"]
    first, second = d.events
    hold = d.to_dict()["timeline"]["hold_s"]
    assert 10.0 + hold <= first["end_s"] <= 10.0 + hold + 0.1 and second["end_s"] is None
    assert 12.0 < second["onset_s"] <= 12.0 + 2 * d.T_d + DT
    assert first["type"] == "bias" and first["type_guess"]["parameters"]["bias"] == pytest.approx(0.06, abs=0.006)
    # the state is constant in the steady turn from 12 s: bias and stuck fit alike (the type guess' limit)
    assert "bias" in [second["type"], *second["type_guess"]["alternatives"]]
    assert second["type_guess"]["fits"]["bias"] < 0.05
    assert d.verdicts()["delta"] == (f"delta: bias 4.021-{first['end_s']:g} s, {second['type']} from "
                                     f"{second['onset_s']:g} s")
    act = d.to_dataframe()["active_delta"]
    assert act.loc[5.0] and not act.loc[11.0] and act.loc[13.0] and not act.loc[3.0]


def test_a_gap_then_a_fault_on_that_sensor_gives_the_dropout_with_its_end_and_the_fault(logs, tmp_path):
    """S2 (p stuck at 0.04 from 4 s) as a CSV log whose IMU records (gamma, beta, psi, p) stop for
    60 ms at 2.5 s: gamma and p drop out from the first grid time past the timeout to the first one
    with a record (then their channels are watched again), and p's stuck fault is a new event.  The
    flags latch at the dropout (the FTC's decision); the timeline, the verdict and the CLI say what
    happened."""
    src = logs["S2"]
    y, t = src.y, src.t
    deg = np.rad2deg
    df = pd.DataFrame({"time_ms": t * 1e3, "yaw_rate [deg/s]": deg(y[:, 0]), "roll_rate [deg/s]": deg(y[:, 3]),
                       "sideslip [deg]": deg(y[:, 1]), "roll_angle [deg]": deg(y[:, 2]),
                       "steer_angle [deg]": deg(y[:, 4]), "steer_rate [rad/s]": y[:, 5], "motor_cmd": src.u[:, 0]})
    gap = (t >= 2.5 - 1e-9) & (t < 2.56 - 1e-9)
    df.loc[gap, ["yaw_rate [deg/s]", "roll_rate [deg/s]", "sideslip [deg]", "roll_angle [deg]"]] = np.nan
    log = tmp_path / "gap.csv"
    df.to_csv(log, sep=";", index=False, float_format="%.17g")
    scn = ff.paper.paper_scenario("S2", dt=DT, horizon=12.0)
    d = diagnose_log(log, LOGS / "csv.toml", scenario=scn)
    # records at 2.499 s, then 2.560 s: the grid times 2.502 .. 2.559 s hold a record older than 2.5 ms
    on, back = 2.502, 2.56
    assert [{k: e[k] for k in ("sensor", "onset_s", "end_s", "cause", "type")} for e in d.events] == [
        {"sensor": "gamma", "onset_s": pytest.approx(on), "end_s": pytest.approx(back), "cause": "dropout",
         "type": "dropout"},
        {"sensor": "p", "onset_s": pytest.approx(on), "end_s": pytest.approx(back), "cause": "dropout",
         "type": "dropout"},
        {"sensor": "p", "onset_s": pytest.approx(logs["S2"].flag_times["p"]), "end_s": None, "cause": "threshold",
         "type": "stuck"}]
    assert d.events[2]["type_guess"]["parameters"]["value"] == pytest.approx(0.04, abs=1e-6)
    assert d.flag_times == {"gamma": pytest.approx(on), "p": pytest.approx(on), "delta": None}
    assert d.verdicts() == {"gamma": "gamma: healthy, dropout 2.502-2.56 s",
                            "p": "p: dropout 2.502-2.56 s, stuck from 4.021 s", "delta": "delta: healthy"}
    # verdict.json: the events keep sensor, onset_s, cause, type and add end_s (null: to the end)
    d.write(tmp_path / "out", figures=False)
    v = json.loads((tmp_path / "out" / "verdict.json").read_text())
    assert all(set(e) == {"sensor", "onset_s", "end_s", "cause", "type", "type_guess"} for e in v["events"])
    assert v["events"][2]["end_s"] is None and v["events"][0]["end_s"] == pytest.approx(back)
    assert v["faulty"] == ["gamma", "p"] and v["verdicts"] == d.verdicts()
    assert set(v["timeline"]) == {"release", "hold_s", "settle_s", "T_d_s", "dt_s"}
    code, out, err = run_cli(["diagnose", "--log", log, "--signals", LOGS / "csv.toml"])     # the default: S1's design
    assert code == 0, err
    assert "       gamma: healthy, dropout 2.502-2.56 s  (flag latched at 2.5020 s" in out
    assert "           p: dropout 2.502-2.56 s, stuck from 4.021 s  (flag latched at 2.5020 s" in out
    assert "event: p 2.5020-2.5600 s (dropout); type guess dropout" in out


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
    assert {"csv", "parquet", "json", "timeline_png", "fhat_png", "signals_png", "html"} <= set(paths)
    csv = pd.read_csv(paths["csv"], index_col="t")
    pq = pd.read_parquet(paths["parquet"])
    assert list(csv.columns) == list(pq.columns)
    pd.testing.assert_frame_equal(csv, pq, check_dtype=False, check_index_type=False, rtol=1e-12)
    verdict = json.loads(paths["json"].read_text())
    assert verdict["events"][0]["type"] == "gain"
    for k in ("timeline_png", "fhat_png", "signals_png"):
        assert paths[k].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = paths["html"].read_text(encoding="utf-8")
    assert "<h2>Detection events</h2>" in page and "<td class=l>gamma</td>" in page and "<b>gain</b>" in page
    assert "Resampling" in page and "FAULT: gamma" in page
    assert "<h2>Event timeline</h2>" in page and "<th class=r>end [s]</th>" in page
    assert len(re.findall(r"<img src='data:image/png;base64,", page)) == 3
    assert "http://" not in page and "https://" not in page
    srcs = re.findall(r"""(?:src|href)\s*=\s*['"]?([^'" >]+)""", page)
    assert srcs and all(s.startswith("data:") for s in srcs)


def test_cli_out_and_no_figures(logs, tmp_path):
    log = logs["S1"].log
    code, out, err = run_cli(["diagnose", "--log", log, "--signals", LOGS / "mf4.toml", "--out", tmp_path / "a"])
    assert code == 0, err
    assert "type guess gain" in out
    assert {p.name for p in (tmp_path / "a").iterdir()} == {"diagnosis.csv", "diagnosis.parquet", "verdict.json",
                                                            "timeline.png", "fhat.png", "signals.png",
                                                            "report.html"}
    code, out, err = run_cli(["diagnose", "--log", log, "--signals", LOGS / "mf4.toml", "--out", tmp_path / "b",
                              "--no-figures"])
    assert code == 0, err
    assert {p.name for p in (tmp_path / "b").iterdir()} == {"diagnosis.csv", "diagnosis.parquet", "verdict.json"}
