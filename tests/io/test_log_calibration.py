"""Thresholds calibrated on healthy logs (theory §4.14): ``forklift-ftc calibrate --logs``
(:func:`forklift_ftc.io.field.calibrate_logs`) and a calibration applied where a log is diagnosed
(``diagnose --calibration``, ``[detection] calibration``), with the command line's error paths."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.calibration import ThresholdCalibration
from forklift_ftc.faults import Bias, Noise
from forklift_ftc.io.config import load_config
from forklift_ftc.runtime.events import EventTracker, TimelineRule, untested_mask

from tests.helpers import assert_one_line_error, run_cli, write_toml

SENSORS = ("gamma", "beta", "psi", "p", "delta", "delta_dot")
#: the paper's truck at 1 kHz without FTC, 8 s with a steering step; the logs add sensor noise
CASE = """
name = "calcheck"
plant = "paper"
dt = 1e-3
horizon = 8.0
controller = "noftc"
[[reference]]
start = 1.0
end = 4.0
value = 0.1
"""


@functools.cache
def _designs(scn):
    return (ff.design_observer(scn.plant, scn.monitored, dt=scn.dt),
            ff.design_controller(scn.plant, monitored=scn.monitored, T_r=scn.T_r, variant="noftc", dt=scn.dt))


def _log(tmp_path, scn, name, seed, extra=()):
    """A CSV log (t, y_*, u_*) of ``scn`` with noise of sd 1e-3 on every sensor and ``extra`` faults."""
    import pandas as pd

    faults = tuple(Noise(s, sd=1e-3, seed=seed + j) for j, s in enumerate(SENSORS)) + tuple(extra)
    obs, ctrl = _designs(scn)                    # the loop has no FTC: the run needs no observer
    r = ff.simulate(scn.replace(faults=faults), observer=obs, controller=ctrl, observe=False)
    cols = {"t": r.t, **{f"y_{s}": r.y[:, j] for j, s in enumerate(scn.plant.sensor_names)},
            **{f"u_{s}": r.u[:, j] for j, s in enumerate(scn.plant.input_names)}}
    path = tmp_path / f"{name}.csv"
    pd.DataFrame(cols).to_csv(path, index=False)
    return path


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("logcal")
    case = write_toml(tmp, CASE)
    scn = load_config(case)
    logs = [_log(tmp, scn, "healthy0", 100)]
    out = tmp / "cal.json"
    # a log of 8 s in segments of 0.5 s: n = 16, and alpha = 0.06 (marginal) takes the largest score
    code, text, err = run_cli(["calibrate", "--logs", *logs, "--config", case, "--segment", 0.5, "--alpha", 0.06,
                               "--mode", "marginal", "--out", out])
    assert code == 0, err
    return tmp, case, scn, logs, out, text


def test_calibrate_logs_then_diagnose_with_it(calibrated):
    tmp, case, scn, logs, out, text = calibrated
    cal = ThresholdCalibration.load(out)
    assert text.splitlines()[0] == cal.statement()
    assert (cal.unit, cal.unit_s, cal.n, cal.k, cal.shape) == ("segment", 0.5, 16, 16, "fixed")
    assert cal.sensors == ("gamma", "p", "delta") and "healthy0.csv: 16 segments" in cal.source
    assert 0 < cal.scale < 1                         # the healthy residual sits below the design's bound
    assert set(cal.ranges) >= {"dt", "noise_sd.gamma", "abs_u.u", "abs_y.delta"}

    # a calibration log diagnosed with it: its scores are <= q, so no flag; every threshold q times J
    d0, d1 = tmp / "d0", tmp / "d1"
    code, plain, err = run_cli(["diagnose", "--log", logs[0], "--config", case, "--json", "--out", d0])
    assert code == 0, err
    code, calj, err = run_cli(["diagnose", "--log", logs[0], "--config", case, "--json", "--out", d1,
                               "--calibration", out])
    assert code == 0, err
    v0, v1 = json.loads(plain), json.loads(calj)
    assert v0["calibration"] is None and v1["calibration"]["scale"] == cal.scale
    assert v1["calibration"]["warnings"] == [] and v1["faulty"] == [] and v1["events"] == []
    import pandas as pd

    j0, j1 = (pd.read_csv(p / "diagnosis.csv") for p in (d0, d1))
    for s in cal.sensors:
        np.testing.assert_allclose(j1[f"J_{s}"], cal.scale * j0[f"J_{s}"], rtol=1e-12)
        np.testing.assert_array_equal(j1[f"fhat_{s}"], j0[f"fhat_{s}"])

    # a bias three times the calibrated threshold is flagged, on its sensor only, after its onset;
    # the scenario file's [detection] calibration applies it without --calibration
    bias = _log(tmp, scn, "bias", 900, (Bias("gamma", 3 * cal.scale * 0.02, start=3.0),))
    with_cal = write_toml(tmp, CASE + '[detection]\ncalibration = "cal.json"\n', "with_cal.toml")
    code, text, err = run_cli(["diagnose", "--log", bias, "--config", with_cal])
    assert code == 0, err
    lines = text.splitlines()
    flagged = [ln for ln in lines if "flag latched at" in ln]
    assert len(flagged) == 1 and flagged[0].strip().startswith("gamma:"), text
    assert 3.0 < float(flagged[0].split("flag latched at ")[1].split(" s")[0]) < 3.2
    assert lines[-1].startswith(f"calibrated threshold: {cal.statement()}")


def test_calibration_error_paths(calibrated, tmp_path):
    tmp, case, scn, logs, out, _ = calibrated
    # too few segments for the stated alpha: how many are needed
    r = run_cli(["calibrate", "--logs", logs[0], "--config", case, "--segment", 3, "--out", tmp_path / "c.json"])
    assert_one_line_error(*r, r"2 segments of 3 s .* too few for alpha = 0.01 .*need n >= 299 segments", "calibrate")
    r = run_cli(["calibrate", "--logs", logs[0], "--campaign", case, "--out", tmp_path / "c.json"])
    assert_one_line_error(*r, "not allowed with argument", "calibrate")
    # a bad calibration file, given or named by the scenario file
    r = run_cli(["diagnose", "--log", logs[0], "--config", case, "--calibration", tmp_path / "none.json"])
    assert_one_line_error(*r, "none.json: calibration file not found", "diagnose")
    (tmp_path / "other.json").write_text('{"format": "x"}')
    r = run_cli(["diagnose", "--log", logs[0], "--config", case, "--calibration", tmp_path / "other.json"])
    assert_one_line_error(*r, "not a threshold calibration", "diagnose")
    bad = write_toml(tmp_path, CASE + '[detection]\ncalibration = "missing.json"\n', "bad.toml")
    r = run_cli(["simulate", "--config", bad, "--no-figures", "--out", tmp_path])
    assert_one_line_error(*r, r"bad.toml: \[detection\] calibration: .*missing.json: calibration file not found")
    (tmp_path / "cal.json").write_text(out.read_text())
    adaptive = write_toml(tmp_path, CASE + '[detection]\ncalibration = "cal.json"\n'
                          '[observer]\nuncertainty = { dA_radius = 0.1 }\n', "adaptive.toml")
    r = run_cli(["diagnose", "--log", logs[0], "--config", adaptive])
    assert_one_line_error(*r, r"\[detection\] calibration: .* scales a fixed threshold, the \[observer\] options "
                              "design an adaptive one")


def test_calibrate_campaign_path(tmp_path):
    pytest.importorskip("forklift_ftc.campaign.calibrate")
    r = run_cli(["calibrate", "--campaign", tmp_path / "none.toml", "--out", tmp_path / "c.json"])
    assert r[0] == 2 and "Traceback" not in r[2]


def test_untested_samples_are_the_trackers():
    """untested_mask leaves out exactly the samples the timeline does not test: with the statistic
    always above J and no persistence, the tracker opens a threshold event at each first tested sample."""
    rule = TimelineRule(sensors=("a", "b"), columns=(0, 1), dt=1.0, T_d=0.0, settle=2.5, warm=(0, 2),
                        uses=((), (0, 1)), hold=1e9)
    miss = np.zeros((14, 2), dtype=bool)
    miss[3:5, 0] = True
    mask = untested_mask(rule, miss)
    np.testing.assert_array_equal(np.flatnonzero(mask[:, 0]), [3, 4, 5, 6, 7])          # dropout, then 3 settling
    np.testing.assert_array_equal(np.flatnonzero(mask[:, 1]), [0, 1, 3, 4, 5, 6])       # warm-up after each gap
    tr = EventTracker(rule)
    for k in range(14):
        tr.update(float(k), [1.0, 1.0], [0.5, 0.5], miss[k].tolist())
    onsets = {(e.sensor, e.onset_s) for e in tr.events if e.cause == "threshold"}
    assert onsets == {("a", 0.0), ("a", 8.0), ("b", 2.0)}
