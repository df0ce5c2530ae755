"""Campaign execution and storage: identical results across chunk sizes, thread counts,
resume histories (SIGKILL included) and Dask vs local; crash debris is never read; per-run
metrics agree with :func:`forklift_ftc.metrics.evaluate`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.campaign import (
    CampaignStore,
    campaign_from_dict,
    load_results,
    run_campaign,
    run_chunk,
)
from forklift_ftc.errors import ParameterError

#: 12 runs x 6 s at dt = 1e-3 over every fault type, with noise, theta, a dA/dB ball, 3 controllers;
#: the default calibrated threshold (theory §4.14) from 30 healthy runs at alpha = 0.1
SMALL = textwrap.dedent("""
    name = "small"
    runs = 12
    seed = 5
    fault_free_share = 0.25
    dt = 1e-3
    horizon = 6.0
    T_r = 3.0
    controllers = ["ismc", "smc", "noftc"]
    [uncertainty]
    model = "ball"
    [theta]
    enabled = {dist = "choice", values = [true, false], weights = [0.8, 0.2]}
    amplitude = {dist = "uniform", low = 0.5, high = 1.5}
    [noise]
    sd = {dist = "uniform", low = 0.0, high = 0.001}
    [reference]
    start = 0.5
    end = 5.0
    [faults]
    type = {dist = "choice", values = ["gain", "stuck", "bias", "drift", "noise", "dropout", "saturation"]}
    onset = {dist = "uniform", low = 1.5, high = 2.5}
    duration = {dist = "choice", values = [inf, 1.0]}
    [calibration]
    runs = 30
    alpha = 0.1
    [execution]
    chunk_size = 4
""")


def small_spec():
    from forklift_ftc.campaign import campaign_from_toml

    return campaign_from_toml(SMALL, source="small.toml")


def assert_same(a, b):
    """Row-for-row identical results (NaN == NaN), the ROC grid included."""
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    grid = "det_delay_grid"
    assert a.drop(columns=[grid]).reset_index(drop=True).equals(b.drop(columns=[grid]).reset_index(drop=True))
    ga, gb = np.stack(a[grid].to_numpy()), np.stack(b[grid].to_numpy())
    assert np.array_equal(ga, gb, equal_nan=True)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted campaign, one chunk of 12 runs, all threads."""
    out = tmp_path_factory.mktemp("ref") / "camp"
    run_campaign(small_spec(), out, chunk_size=12, progress=False, spec_text=SMALL)
    return load_results(out)


def test_reference_shape(reference):
    spec = small_spec()
    assert len(reference) == spec.runs * 3
    assert list(reference["run_id"].unique()) == list(range(spec.runs))
    assert int(reference.groupby("run_id")["fault_free"].first().sum()) == 3
    assert set(reference["status"]) <= {"ok", "diverged", "invalid"}
    assert (reference["status"] == "ok").mean() > 0.9


def test_same_results_for_any_chunk_size_and_threads(tmp_path, reference):
    run_campaign(small_spec(), tmp_path / "c5", chunk_size=5, threads=1, progress=False)
    assert_same(load_results(tmp_path / "c5"), reference)
    m = json.loads((tmp_path / "c5" / "manifest.json").read_text())
    assert [(c["start"], c["stop"]) for c in m["chunks"]] == [(0, 5), (5, 10), (10, 12)]
    assert m["complete"] is True


def test_run_chunk_of_one_run_equals_its_rows(reference):
    t = run_chunk(small_spec(), 7, 8).to_pandas()
    assert_same(t, reference[reference["run_id"] == 7])


def test_resume_after_stop_and_crash_debris(tmp_path, reference):
    out = tmp_path / "camp"
    spec = small_spec()
    store = run_campaign(spec, out, chunk_size=4, max_chunks=1, progress=False, spec_text=SMALL)
    assert store.runs_done() == 4 and not store.complete
    part = load_results(out)
    assert sorted(part["run_id"].unique()) == [0, 1, 2, 3]
    # debris of a killed writer: a temp file and a renamed chunk that never reached the manifest
    (out / "chunks" / ".runs-0000004-0000008.parquet.999.tmp").write_bytes(b"half a parquet file")
    (out / "chunks" / "runs-0000004-0000008.parquet").write_bytes(b"PAR1 garbage")
    (out / ".manifest.json.999.tmp").write_text("{")
    assert load_results(out)["run_id"].nunique() == 4          # readers trust the manifest only
    with pytest.raises(ParameterError, match="already holds a campaign"):
        run_campaign(spec, out, progress=False)
    store = run_campaign(spec, out, resume=True, chunk_size=3, progress=False)  # another chunk size on resume
    assert store.complete
    assert not list(out.glob("**/*.tmp"))
    assert_same(load_results(out), reference)
    ranges = store.completed_ranges()
    assert ranges == [(0, 4), (4, 7), (7, 10), (10, 12)]


def test_altered_chunk_is_refused_then_recomputed(tmp_path, reference):
    out = tmp_path / "camp"
    spec = small_spec()
    run_campaign(spec, out, chunk_size=6, progress=False)
    victim = out / "chunks" / "runs-0000006-0000012.parquet"
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    with pytest.raises(ParameterError, match="missing or altered"):
        load_results(out)
    store = run_campaign(spec, out, resume=True, progress=False)
    assert store.complete
    assert_same(load_results(out), reference)


def test_resume_refuses_another_spec(tmp_path):
    out = tmp_path / "camp"
    spec = small_spec()
    run_campaign(spec, out, max_chunks=1, progress=False)
    other = campaign_from_dict({**_toml(SMALL), "seed": 6}, source="other.toml")
    with pytest.raises(ParameterError, match="another spec .*seed"):
        run_campaign(other, out, resume=True, progress=False)


def _toml(text):
    import tomllib

    return tomllib.loads(text)


def _wait_for_chunks(out: Path, proc, n: int, timeout: float = 60.0) -> dict:
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            m = json.loads((out / "manifest.json").read_text())
            if len(m["chunks"]) >= n:
                return m
        except (OSError, json.JSONDecodeError):
            pass
        if proc.poll() is not None:
            raise AssertionError(f"campaign process ended early ({proc.returncode}): {proc.stderr.read()!r}")
        time.sleep(0.005)
    raise AssertionError("no chunk written in time")


@pytest.mark.slow
def test_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path, reference):
    """A CLI run killed with SIGKILL mid-campaign, then --resume: every run exactly once, and the
    same rows as the uninterrupted campaign."""
    spec_path = tmp_path / "small.toml"
    spec_path.write_text(SMALL.replace("chunk_size = 4", "chunk_size = 1"), encoding="utf-8")
    out = tmp_path / "camp"
    cmd = [sys.executable, "-m", "forklift_ftc.cli", "campaign", "run", str(spec_path), "--out", str(out),
           "--no-progress"]
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        _wait_for_chunks(out, proc, 2)
        time.sleep(0.013)                      # somewhere inside a later chunk (or its write)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    m = json.loads((out / "manifest.json").read_text())
    assert 2 <= len(m["chunks"]) < 12 and not m["complete"], "the kill must land mid-campaign"
    res = subprocess.run([sys.executable, "-m", "forklift_ftc.cli", "campaign", "run", "--resume", "--out", str(out),
                          "--no-progress"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "12/12 runs" in res.stdout
    df = load_results(out, allow_partial=False)
    assert sorted(df["run_id"].unique()) == list(range(12))
    assert len(df) == 36 and not df.duplicated(["run_id", "variant"]).any()
    assert_same(df, reference)
    ranges = CampaignStore.read(out).completed_ranges()
    assert sum(b - a for a, b in ranges) == 12 and all(b == c for (_, b), (c, _) in zip(ranges, ranges[1:]))


def test_dask_cluster_gives_the_local_results(tmp_path, reference):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cl:
        store = run_campaign(small_spec(), tmp_path / "dask", scheduler=cl.scheduler_address, chunk_size=3,
                             progress=False)
    assert store.complete and len(store.completed_ranges()) == 4
    assert_same(load_results(tmp_path / "dask"), reference)


def test_campaign_structure_is_fixed_by_the_spec():
    from forklift_ftc.campaign.runner import campaign_structure
    from forklift_ftc.runtime.schema import N_CP

    spec = small_spec()
    base, runs = campaign_structure(spec, "baseline"), campaign_structure(spec, "runs")
    assert base["ftab"][:12] == list(range(12))         # the neutral bias and noise rows, whole
    assert 5 in runs["ftab"] and 1 not in runs["ftab"]    # the fault's sensor varies, its noise column not
    assert len(runs["L"]) == 12 * 6                       # one design: the observer gain is shared
    assert len(runs.get("cp", [])) < N_CP                 # ismc, smc and noftc differ in their flags
    with pytest.raises(ParameterError, match="role"):
        campaign_structure(spec, "all")


# ---------------------------------------------------------------------------------------------
# per-run metrics
# ---------------------------------------------------------------------------------------------

S1_CAMPAIGN = {"runs": 1, "seed": 0, "fault_free_share": 0.0, "dt": 1e-3, "horizon": 20.0, "T_r": 8.0, "engine": "scalar",
               "controllers": ["ismc", "noftc"], "uncertainty": {"model": "paper", "scale": 0.1},
               "faults": {"type": "gain", "sensor": "gamma", "onset": 4.0, "magnitude": {"gain": 0.7}},
               "detection": {"threshold": "fixed"}}


def test_adaptive_threshold_campaign_rows():
    """The adaptive threshold (theory §4.8): designed from the [uncertainty] bound, no
    fault-free run inside the ball flags, a fault well above its minimum detectable size is
    detectable, detected and isolated, and the rows carry detectable/size_ratio."""
    d = {"runs": 6, "seed": 3, "fault_free_share": 0.5, "dt": 1e-3, "horizon": 8.0, "T_r": 6.0, "engine": "scalar",
         "controllers": ["ismc"],
         "uncertainty": {"model": "ball", "dA_radius": 0.1, "dB_radius": 0.1},
         "faults": {"type": "bias", "sensor": {"dist": "choice", "values": ["gamma", "p", "delta"]},
                    "onset": 3.0, "magnitude": {"bias": 0.6}}}
    assert campaign_from_dict(d).detection.threshold == "calibrated"      # the default with a set (§4.14)
    assert campaign_from_dict({**d, "uncertainty": {"model": "none"}}).detection.threshold == "adaptive"
    spec = campaign_from_dict({**d, "detection": {"threshold": "adaptive"}})
    df = run_chunk(spec, 0, spec.runs).to_pandas()
    ff_rows, fy = df[df["fault_free"]], df[~df["fault_free"]]
    assert len(ff_rows) and len(fy)
    assert not ff_rows["false_alarm"].any()
    assert fy["detectable"].all() and fy["detected"].all() and fy["isolated"].all()
    assert (fy["size_ratio"] > 1.0).all()
    fixed = run_chunk(campaign_from_dict({**d, "detection": {"threshold": "fixed"}}), 0, spec.runs).to_pandas()
    assert fixed["size_ratio"].notna().sum() == len(fy)


def test_diagnosers_side_by_side_on_the_same_draws(tmp_path):
    """[detection] diagnosers: one row per (run, controller, diagnoser) on the same
    draws; the primary's rows equal a single-diagnoser campaign's to the bit; the Kalman rows come
    from the primary's logged trajectory with the loop columns NaN; the summary and the report have
    one table and one ROC per diagnoser."""
    from forklift_ftc.campaign.report import write_report
    from forklift_ftc.campaign.runner import run_campaign
    from forklift_ftc.campaign.store import load_results

    d = {"runs": 6, "seed": 5, "fault_free_share": 0.34, "dt": 1e-3, "horizon": 6.0, "T_r": 4.0, "engine": "scalar",
         "controllers": ["ismc"], "uncertainty": {"model": "ball", "dA_radius": 0.1, "dB_radius": 0.1},
         "faults": {"type": "bias", "onset": 2.0, "magnitude": {"bias": 0.3}},
         "detection": {"diagnosers": ["adaptive", "robust", "kalman", "cusum", "parity"],
                       "kalman": {"x_ref": 0.1, "u_ref": 0.1}}}
    spec = campaign_from_dict(d)
    assert spec.detection.diagnoser_list == ("adaptive", "robust", "kalman", "cusum", "parity")
    assert spec.detection.observer_diagnosers == ("adaptive", "robust")
    df = run_chunk(spec, 0, spec.runs).to_pandas()
    assert len(df) == 5 * spec.runs and list(df["diagnoser"][:5]) == ["adaptive", "robust", "kalman", "cusum", "parity"]
    draw_cols = ["run_id", "fault_type", "fault_sensor", "magnitude", "onset", "dA_norm", "theta_amp", "ref_value"]
    for _, g in df.groupby("run_id"):
        assert (g[draw_cols].nunique(dropna=False) == 1).all()
    single = run_chunk(campaign_from_dict({**d, "detection": {"threshold": "adaptive"}}), 0, spec.runs).to_pandas()
    prim = df[df["diagnoser"] == "adaptive"].reset_index(drop=True)
    cols = [c for c in single.columns if c != "diagnoser"]
    import pandas as pd

    pd.testing.assert_frame_equal(prim[cols], single[cols])
    kal = df[df["diagnoser"] == "kalman"].reset_index(drop=True)
    assert kal["t_rec"].isna().all() and (kal["status"] == "ok").all()
    np.testing.assert_array_equal(kal["detectable"], prim["detectable"])
    fy = kal[~kal["fault_free"]]
    assert fy["detected"].all()                       # a 0.3 bias is far above the filter's threshold
    cus = df[df["diagnoser"] == "cusum"].reset_index(drop=True)
    assert cus["t_rec"].isna().all() and (cus["status"] == "ok").all()
    np.testing.assert_array_equal(cus["detected"], prim["detected"])      # the same faults, far above J
    np.testing.assert_array_equal(cus["isolated"], prim["isolated"])
    det = prim["detected"]
    assert (cus["detection_delay"][det] <= prim["detection_delay"][det] + 1e-9).all()   # a large excess: at once
    # the parity relations: p and delta from the exact rows psi and delta, gamma the primary's own
    par = df[df["diagnoser"] == "parity"].reset_index(drop=True)
    assert par["t_rec"].isna().all() and (par["status"] == "ok").all()
    assert not par["false_alarm"].any()
    fp = par[~par["fault_free"]]
    assert fp["detected"].all() and fp["isolated"].all()           # a 0.3 bias: far above every threshold
    g = (~prim["fault_free"]) & (prim["fault_sensor"] == "gamma")
    np.testing.assert_array_equal(par["flag_t_gamma"][g], prim["flag_t_gamma"][g])
    # a campaign directory: the summary's per-diagnoser tables and the report
    out = tmp_path / "c"
    run_campaign(spec, out, progress=False)
    html = write_report(out).read_text(encoding="utf-8")
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["diagnosers"] == ["adaptive", "robust", "kalman", "cusum", "parity"]
    assert set(summary["by_diagnoser"]) == {"adaptive", "robust", "kalman", "cusum", "parity"}
    assert summary["detection"] == summary["by_diagnoser"]["adaptive"]["detection"]
    assert "Diagnosers on the same draws" in html and html.count("<h3>ROC:") == 5
    assert len(load_results(out)) == 5 * spec.runs


@pytest.mark.parametrize("det, pattern", [
    ({"diagnosers": ["adaptive", "magic"]}, "unknown diagnoser"),
    ({"diagnosers": ["kalman", "adaptive"]}, "primary"),
    ({"diagnosers": ["cusum", "adaptive"]}, "primary"),
    ({"diagnosers": ["parity", "adaptive"]}, "primary"),
    ({"diagnosers": ["fixed", "cusum"]}, "uncertainty-aware threshold"),
    ({"diagnosers": ["adaptive", "adaptive"]}, "twice"),
    ({"diagnosers": [], }, "non-empty list"),
    ({"diagnosers": ["adaptive"], "threshold": "fixed"}, "either threshold"),
    ({"kalman": {"x_ref": 0.1}}, "list \"kalman\""),
    ({"diagnosers": ["adaptive", "kalman"], "kalman": {"q": 1}}, "unknown key"),
])
def test_diagnosers_spec_errors(det, pattern):
    with pytest.raises(ff.ConfigError, match=pattern):
        campaign_from_dict({"runs": 2, "seed": 1, "dt": 1e-3, "horizon": 2.0, "detection": det})


def test_fixed_draw_reproduces_paper_s1_metrics():
    """A campaign whose every quantity is fixed at S1 gives the metrics of evaluate() on S1."""
    spec = campaign_from_dict(S1_CAMPAIGN)
    row = run_chunk(spec, 0, 1).to_pandas().iloc[0]
    scn = ff.paper.paper_scenario("S1", dt=1e-3)
    res = ff.simulate(scn, log_every=1)
    base = ff.simulate(scn.fault_free(), log_every=1)
    m = ff.evaluate(res, base)
    assert row["status"] == "ok" and row["detected"] and row["isolated"] and not row["false_alarm"]
    assert row["t_detect"] == pytest.approx(m.t_detect_s, abs=1e-12)
    assert row["t_rec"] == pytest.approx(m.t_recover_s, abs=1e-12)
    assert row["t_rec10"] == pytest.approx(m.t_recover10_s, abs=1e-12)
    assert row["recon_rmse"] == pytest.approx(m.windows[0]["rms_error"], rel=1e-9)
    assert row["max_false_fhat"] == pytest.approx(m.max_false_fhat, rel=1e-12)
    assert row["t_rec"] == pytest.approx(1.24, abs=0.03)              # theory §8
    assert row["detection_delay"] == pytest.approx(0.02, abs=0.005)   # flagged at 4.02 s
    assert row["det_delay_rethr"] == pytest.approx(row["detection_delay"], abs=1.5e-3)


def test_noise_is_removed_from_the_reconstruction_target():
    d = {**S1_CAMPAIGN, "controllers": ["ismc"], "noise": {"sd": 0.002},
         "faults": {"type": "bias", "sensor": "delta", "onset": 4.0, "sign": "positive",
                    "magnitude": {"bias": 0.06}}}
    row = run_chunk(campaign_from_dict(d), 0, 1).to_pandas().iloc[0]
    assert row["fault_rms"] == pytest.approx(0.06, abs=1e-12)
    assert row["fault_peak"] == pytest.approx(0.06, abs=1e-12)
    assert row["recon_nrmse"] < 0.1


@pytest.mark.compile
def test_impossible_operating_point_is_invalid_not_fatal():
    d = {"runs": 3, "seed": 2, "fault_free_share": 0.0, "dt": 1e-3, "horizon": 5.0, "T_r": 3.0, "engine": "scalar",
         "controllers": ["ismc"], "plant": {"model": "family", "speed": {"dist": "choice", "values": [2.0, 5.5]},
                                            "load": 0.0},
         "faults": {"onset": {"dist": "uniform", "low": 1.0, "high": 2.0}},
         "detection": {"threshold": "fixed"}}
    df = run_chunk(campaign_from_dict(d), 0, 3).to_pandas()
    bad = df[df["speed"] == 5.5]
    good = df[df["speed"] == 2.0]
    assert len(bad) and (bad["status"] == "invalid").all()
    assert bad["reason"].str.contains("critical speed").all()
    assert (good["status"] == "ok").all()


def test_reduction_measures_the_outputs_of_the_runs_plant():
    """The monitored outputs are ``y = C_S x`` of the run's own plant, not the states ``x_S``."""
    import dataclasses
    from types import SimpleNamespace

    from forklift_ftc.campaign.designs import prepare_run
    from forklift_ftc.campaign.draws import draw_run
    from forklift_ftc.campaign.reduce import ReduceContext, reduce_run

    spec = campaign_from_dict({**S1_CAMPAIGN, "controllers": ["ismc"]})
    prep = prepare_run(spec, draw_run(spec, 0))
    scn, obs, ctrl = prep.sims[("ismc", spec.detection.diagnoser_list[0])]
    res = ff.simulate(scn, observer=obs, controller=ctrl, log_every=spec.log_every)
    bscn, bobs, bctrl = prep.sims["baseline"]
    base = ff.simulate(bscn, observer=bobs, controller=bctrl, log_every=spec.log_every, observe=False)
    ctx = ReduceContext.of(spec)
    row = reduce_run(res, base, prep.draw, "ismc", ctx)
    plant = scn.plant
    C = plant.C.copy()
    g, p = plant.sensor_index("gamma"), plant.sensor_index("p")
    C[[g, p]] = C[[p, g]]                       # the gamma sensor reads the roll rate, and back
    swapped = dataclasses.replace(res, scenario=SimpleNamespace(plant=plant.replace(C=C)))
    row2 = reduce_run(swapped, base, prep.draw, "ismc", ctx)
    assert row["status"] == row2["status"] == "ok"
    assert row2["peak_dev_gamma"] == row["peak_dev_p"] and row2["peak_dev_p"] == row["peak_dev_gamma"]
    assert row2["peak_dev_delta"] == row["peak_dev_delta"]


def test_adaptive_threshold_refused_for_too_large_a_set_is_invalid_with_the_reason():
    """A family designed at one point over a wide speed range with the pole-placed gain: its sliding
    error dynamics are unstable on a sampled plant, so the threshold (theory §4.8) refuses it; the
    draws are stored invalid with that reason, none is lost.  The default gain (the min-max gain
    over the sampled plants, §4.9) runs them."""
    d = {"runs": 2, "seed": 2, "fault_free_share": 0.0, "dt": 1e-3, "horizon": 3.0, "T_r": 2.0, "engine": "scalar",
         "controllers": ["ismc"], "plant": {"model": "family", "speed": {"dist": "uniform", "low": 1.0, "high": 4.5},
                                            "load": 0.0},
         "faults": {"onset": 1.0}, "detection": {"threshold": "adaptive"}}
    df = run_chunk(campaign_from_dict({**d, "observer": {"gain_synthesis": "place"}}), 0, 2).to_pandas()
    assert len(df) == 2 and (df["status"] == "invalid").all()
    assert df["reason"].str.contains("adaptive threshold").all()
    assert (run_chunk(campaign_from_dict(d), 0, 2).to_pandas()["status"] == "ok").all()


def test_nominal_family_pole_placed_observer_is_refused_with_the_plant_named():
    """The pole-placed observer's error dynamics are unstable on the slow, heavy plants of the
    forklift family: asked for, it is refused at once, naming that plant's speed and load and the
    option that designs over the family; the default (min-max gain and exact relations, theory
    §4.9, §4.12) is accepted."""
    from forklift_ftc.campaign import designs as D
    from forklift_ftc.campaign.draws import draw_run
    from forklift_ftc.campaign.runner import preflight

    d = {"runs": 2, "seed": 1, "dt": 1e-3, "horizon": 2.0, "controllers": ["noftc"], "faults": {"onset": 1.0},
         "plant": {"model": "family", "speed": {"dist": "uniform", "low": 1.0, "high": 4.0},
                   "load": {"dist": "uniform", "low": 0.0, "high": 3500.0}, "design": "nominal"},
         "uncertainty": {"model": "ball", "dA_radius": 0.05, "dB_radius": 0.05}}
    with pytest.raises(ff.ConfigError, match=r"1 m/s, 3500 kg.*gain_synthesis = \"auto\""):
        preflight(campaign_from_dict({**d, "observer": {"gain_synthesis": "place"}}))
    spec = campaign_from_dict(d)
    preflight(spec)
    obs, _ = D.designs_for(spec, D.plant_keys(spec, draw_run(spec, 0))[0], 0.02, "noftc", "adaptive")
    assert obs.parity is not None and obs.report.quantities["gain_synthesis"]["method"]


def test_calibrated_default_learns_once_stores_and_reuses_its_scale(tmp_path):
    """The default diagnoser with an uncertainty set is the calibrated threshold (theory §4.14): the
    scale comes from healthy draws of their own seed (no test draw), is written to the manifest
    before any chunk, decides in the kernels (every tested threshold is the scale times the
    adaptive one), and a calibration file gives the same rows without simulating again."""
    from forklift_ftc.campaign import designs as D
    from forklift_ftc.campaign.calibrate import calibration_draw_spec, calibration_seed, ensure_calibrated
    from forklift_ftc.campaign.draws import draw_run
    from forklift_ftc.campaign.report import campaign_summary
    from forklift_ftc.design.calibration import ThresholdCalibration

    spec = small_spec()
    assert spec.detection.threshold == "calibrated" and spec.needs_calibration
    cs = calibration_draw_spec(spec)
    assert calibration_seed(spec) != spec.seed and cs.runs == 30
    assert all(draw_run(cs, i).fault_free for i in range(cs.runs))
    assert draw_run(cs, 0).dA.tolist() != draw_run(spec, 0).dA.tolist()            # other draws
    cal_spec = ensure_calibrated(spec)
    cal = cal_spec.calibrated
    assert cal.n == 30 and cal.alpha == 0.1 and 0 < cal.scale and cal.k <= cal.n
    assert cal.scale == sorted(cal.scores)[cal.k - 1]
    key = D.plant_keys(cal_spec, draw_run(cal_spec, 0))[0]
    o_cal, _ = D.designs_for(cal_spec, key, 0.02, "ismc")
    o_ad, _ = D.designs_for(cal_spec, key, 0.02, "ismc", "adaptive")
    assert o_cal.calibration == cal and o_ad.calibration is None and o_cal.threshold is o_ad.threshold
    # the campaign directory: the calibration in the manifest, the summary's section
    out = tmp_path / "camp"
    run_campaign(spec, out, chunk_size=12, progress=False)
    m = json.loads((out / "manifest.json").read_text())
    assert ThresholdCalibration.from_dict(m["calibration"]) == cal
    summary, _, _ = campaign_summary(out)
    sec = summary["calibration"]
    assert sec["scale"] == cal.scale and sec["n"] == 30 and "test_far" in sec and "calibration_far" in sec
    assert sec["calibration_far"]["k"] == sum(s > cal.scale for s in cal.scores)
    # a calibration file: no healthy run simulated, the same rows
    f = tmp_path / "cal.json"
    cal.to_json(f)
    text = SMALL.replace("[calibration]\nruns = 30\nalpha = 0.1\n", f'[calibration]\nfile = "{f}"\n')
    assert text != SMALL
    from forklift_ftc.campaign import campaign_from_toml

    fspec = campaign_from_toml(text, source=str(tmp_path / "f.toml"))
    assert fspec.calibration.file == str(f)
    assert_same(run_chunk(fspec, 0, 4).to_pandas(), load_results(out).query("run_id < 4"))


def test_calibration_errors_name_the_key():
    with pytest.raises(ff.ConfigError, match=r"\[calibration.runs\] 10 calibration runs are too few.*need n >= 299"):
        campaign_from_dict({"runs": 2, "seed": 1, "calibration": {"runs": 10}})
    with pytest.raises(ff.ConfigError, match=r"\[calibration\] applies to the calibrated threshold"):
        campaign_from_dict({"runs": 2, "seed": 1, "detection": {"threshold": "adaptive"}, "calibration": {"runs": 500}})
    with pytest.raises(ff.ConfigError, match=r"\[calibration.alpha\] must lie in \(0, 1\)"):
        campaign_from_dict({"runs": 2, "seed": 1, "calibration": {"alpha": 1.5}})
    with pytest.raises(ff.ConfigError, match=r"\[calibration.mode\] must be one of pac, marginal"):
        campaign_from_dict({"runs": 2, "seed": 1, "calibration": {"mode": "x"}})
