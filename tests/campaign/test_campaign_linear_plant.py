"""Campaigns on the user's own plant (``[plant] file = ...`` or the matrices inline): the runs are
the scenarios ``simulate`` runs on that plant, the plant is kept in the spec (hash, resume), the
defaults follow the plant (no paper error, no theta without H, the file's monitored sensors), and
every bad key gives a one-line ConfigError naming it."""

from __future__ import annotations

import math
import os
import re
import shutil
import textwrap
from pathlib import Path

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.campaign import campaign_from_dict, load_campaign_spec, run_campaign, run_chunk
from forklift_ftc.campaign.designs import designs_for, linear_table, plant_keys, spec_plant
from forklift_ftc.campaign.draws import draw_run
from forklift_ftc.errors import ConfigError, ParameterError
from forklift_ftc.io.config import load_plant_file
from forklift_ftc.models.literature import quadruple_tank

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
MOTOR = EXAMPLES / "dc_motor_plant.toml"

#: one draw with every quantity fixed: a 0.1 bias on the motor's speed sensor at 1.5 s
FIXED = {"runs": 1, "seed": 1, "fault_free_share": 0.0, "dt": 1e-3, "horizon": 6.0, "T_r": 4.0,
         "controllers": ["ismc"], "plant": {"file": str(MOTOR)},
         "reference": {"value": 0.1, "start": 0.5, "end": 5.5, "input": "voltage"},
         "detection": {"threshold": "fixed", "J": 0.02, "T_d": 0.02},
         "faults": {"type": "bias", "sensor": "speed", "onset": 1.5, "sign": "positive", "magnitude": {"bias": 0.1}}}


def test_a_fixed_draw_is_the_scenario_simulate_runs_on_that_plant():
    spec = campaign_from_dict(FIXED)
    row = run_chunk(spec, 0, 1).to_pandas().iloc[0]
    plant, mon = load_plant_file(MOTOR)
    scn = ff.Scenario(plant=plant, monitored=mon, faults=(ff.faults.Bias("speed", 0.1, start=1.5),), dt=1e-3,
                      horizon=6.0, T_r=4.0, reference=(ff.Step(0.5, 5.5, 0.1, 0),), controller="ismc",
                      observer_options={"J": 0.02, "T_d": 0.02})
    res = ff.simulate(scn, log_every=1)
    base = ff.simulate(scn.fault_free().replace(controller="noftc"), log_every=1)
    m = ff.evaluate(res, base)
    assert row["status"] == "ok" and row["detected"] and row["isolated"] and not row["false_alarm"]
    assert row["t_detect"] == pytest.approx(m.t_detect_s, abs=1e-12)
    assert 1.5 < row["t_detect"] < 1.6
    assert row["recon_rmse"] == pytest.approx(m.windows[0]["rms_error"], rel=1e-9)
    assert row["fault_rms"] == pytest.approx(0.1, abs=1e-12)
    assert row["recon_nrmse"] < 0.05                 # the bias is reconstructed


def test_the_plant_is_kept_in_the_spec_and_read_from_the_campaign_files_folder(tmp_path):
    plant, mon = load_plant_file(MOTOR)
    shutil.copy(MOTOR, tmp_path / "motor.toml")
    (tmp_path / "c.toml").write_text('runs = 2\nseed = 0\n[plant]\nfile = "motor.toml"\n')
    spec = load_campaign_spec(tmp_path / "c.toml")
    assert spec.plant.model == "linear" and spec.monitored == mon == ("speed",)
    got = spec_plant(spec)
    for k in ("A", "B", "C"):
        assert np.array_equal(getattr(got, k), getattr(plant, k))
    assert got.sensor_names == plant.sensor_names and got.input_names == plant.input_names
    # the matrices inline give the same spec; another plant gives another hash
    inline = campaign_from_dict({"runs": 2, "seed": 0, "monitored": "speed", "plant": linear_table(plant)})
    assert inline.spec_hash == spec.spec_hash
    (tmp_path / "motor.toml").write_text(MOTOR.read_text().replace("-10.0, 1.0", "-11.0, 1.0"))
    assert load_campaign_spec(tmp_path / "c.toml").spec_hash != spec.spec_hash


def _spec_beside_its_plant(folder: Path, runs: int) -> Path:
    """``folder/c.toml``: a small campaign on ``folder/motor.toml`` (a copy of the motor), one run
    per chunk; returns the spec's path."""
    folder.mkdir(exist_ok=True)
    shutil.copy(MOTOR, folder / "motor.toml")
    (folder / "c.toml").write_text(textwrap.dedent(f"""
        runs = {runs}
        seed = 3
        dt = 1e-3
        horizon = 2.0
        T_r = 1.5
        controllers = ["ismc"]
        [plant]
        file = "motor.toml"
        [faults]
        onset = 0.5
        [execution]
        chunk_size = 1
    """))
    return folder / "c.toml"


def test_resume_refuses_the_campaign_of_a_changed_plant_file(tmp_path):
    spec_file = _spec_beside_its_plant(tmp_path, 2)
    run_campaign(load_campaign_spec(spec_file), tmp_path / "out")
    (tmp_path / "motor.toml").write_text(MOTOR.read_text().replace("-10.0, 1.0", "-11.0, 1.0"))
    with pytest.raises(ParameterError, match="another spec.*plant"):
        run_campaign(load_campaign_spec(spec_file), tmp_path / "out", resume=True)


def test_defaults_follow_the_plant():
    spec = campaign_from_dict({"runs": 2, "seed": 0, "plant": {"file": str(MOTOR)}})
    assert spec.uncertainty.model == "none"                 # no model error is invented
    assert spec.detection.threshold == "adaptive"
    assert spec.theta.enabled.value is False                # the motor has no H
    assert spec.faults.sensor.outcomes() == ("speed",)
    assert spec.noise.sensors == ("speed", "current", "sum")
    assert spec.reference.channel == 0
    ball = campaign_from_dict({"runs": 2, "seed": 0, "plant": {"file": str(MOTOR)}, "uncertainty": {"model": "ball"}})
    assert ball.uncertainty.dA_rows == ball.uncertainty.dB_rows == ("speed", "current")
    assert ball.detection.threshold == "calibrated"
    d = draw_run(ball, 1)
    assert d.dA.shape == (2, 2) and d.dB.shape == (2, 1)
    assert np.linalg.norm(d.dA, 2) <= 0.1 + 1e-12 and np.linalg.norm(d.dA, 2) > 0


def test_a_two_input_plant_with_the_reference_on_its_second_input():
    """The quadruple tank (two pumps): the reference drives the pump it names; the default
    controller, fed by the observer's estimate on this plant, has its observer-controller loop
    (theory §5.8) checked with the campaign's observer, as the scenario recipe does."""
    qt = quadruple_tank()
    d = {"runs": 1, "seed": 0, "fault_free_share": 0.0, "dt": 0.01, "horizon": 60.0, "T_r": 40.0,
         "controllers": ["ismc"], "monitored": ["y3", "y4"], "plant": linear_table(qt),
         "reference": {"value": 0.5, "start": 1.0, "end": math.inf, "input": "v2"},
         "detection": {"threshold": "fixed", "J": 0.02},
         "faults": {"type": "bias", "sensor": "y4", "onset": 20.0, "sign": "negative", "magnitude": {"bias": 0.1}}}
    spec = campaign_from_dict(d)
    assert spec.reference.channel == 1
    draw = draw_run(spec, 0)
    obs, ctrl = designs_for(spec, plant_keys(spec, draw)[0], draw.J, "ismc")
    assert ctrl.state_source == "estimate" and ctrl.loop_check is not None and ctrl.loop_check.passed
    row = run_chunk(spec, 0, 1).to_pandas().iloc[0]
    assert row["status"] == "ok" and row["detected"] and row["isolated"]
    assert 20.0 < row["t_detect"] < 21.0
    assert row["fault_rms"] == pytest.approx(0.1, abs=1e-12) and row["recon_nrmse"] < 0.1


@pytest.mark.parametrize("plant, extra, key, pattern", [
    ({"file": "no/such/plant.toml"}, {}, r"\[plant.file\]", "no/such/plant.toml"),
    ({"file": str(MOTOR), "A": [[1.0]]}, {}, r"\[plant.A\]", "either as a file or as matrices"),
    ({"model": "family", "file": str(MOTOR)}, {}, r"\[plant.file\]", "linear plant"),
    ({"file": str(MOTOR), "speed": 2.0}, {}, r"\[plant.speed\]", "forklift family"),
    ({"model": "linear"}, {}, r"\[plant\]", "needs the plant"),
    ({"A": [[-1.0]], "B": [1.0], "C": [[1.0]]}, {"monitored": "y0"}, r"\[plant\]", "nested list"),
    ({"file": str(MOTOR)}, {"uncertainty": {"model": "paper"}}, r"\[uncertainty.model\]", "forklift"),
    ({"file": str(MOTOR)}, {"theta": {"amplitude": 2.0}}, r"\[theta.amplitude\]", "no H"),
    ({"file": str(MOTOR)}, {"reference": {"input": "torque"}}, r"\[reference.input\]", "voltage"),
    ({"file": str(MOTOR)}, {"reference": {"input": 1}}, r"\[reference.input\]", "0..0"),
    ({"file": str(MOTOR)}, {"monitored": ["gamma"]}, r"\[monitored\]", "unknown sensor 'gamma'"),
    ({"A": [[-1.0, 0.0], [0.0, -2.0]], "B": [[1.0], [1.0]], "C": [[1.0, 0.0], [0.0, 1.0]]}, {},
     r"\[monitored\]", "is required"),
])
def test_bad_plant_keys_name_the_key(plant, extra, key, pattern):
    with pytest.raises(ConfigError, match=key) as exc:
        campaign_from_dict({"runs": 2, "seed": 0, "plant": plant, **extra}, source="spec.toml")
    assert pattern in str(exc.value) and "\n" not in str(exc.value)
    assert str(exc.value).startswith("spec.toml: [") and "[plant] [plant]" not in str(exc.value)


def test_cli_exits_2_with_one_line_on_a_missing_plant_file(tmp_path, capsys):
    from forklift_ftc.cli import main

    (tmp_path / "c.toml").write_text('runs = 2\nseed = 0\n[plant]\nfile = "gone.toml"\n')
    assert main(["campaign", "run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "[plant.file]" in err and "gone.toml" in err
    assert len(err.strip().splitlines()) == 1


def test_resume_from_the_directory_reads_the_plant_file_beside_the_spec(tmp_path, monkeypatch, capsys):
    """``campaign run --resume --out DIR`` (no SPEC) reads the stored campaign.toml with the folder
    of the spec it was run from, so a relative ``[plant] file`` is found from any working directory."""
    from forklift_ftc.cli import main

    spec_file = _spec_beside_its_plant(tmp_path / "specs", 3)
    out = tmp_path / "out"
    assert main(["campaign", "run", str(spec_file), "--out", str(out), "--max-chunks", "1",
                 "--no-progress"]) == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["campaign", "run", "--resume", "--out", str(out), "--no-progress"]) == 0
    assert "3/3 runs" in capsys.readouterr().out


def test_a_calibration_refused_for_diverged_healthy_runs_says_how_many_and_why(tmp_path):
    """A loop with slow (weak) gains that a model error on the unactuated row destabilises: the
    healthy calibration runs diverge and the refusal counts them and names the cause."""
    d = {"runs": 4, "seed": 1, "dt": 1e-2, "horizon": 60.0, "T_r": 40.0, "controllers": ["ismc"],
         "plant": {"A": [[-1.0, 1.0], [0.0, -1.0]], "B": [[0.0], [1.0]], "C": [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]],
                   "state_names": ["x1", "x2"], "sensor_names": ["y1", "y2", "y3"]},
         "monitored": ["y1"], "faults": {"onset": 5.0}, "calibration": {"runs": 30, "alpha": 0.1},
         "uncertainty": {"model": "ball", "dA_radius": 0.5, "dB_radius": 0.0, "fill": "surface", "dA_rows": ["x1"]},
         "controller_design": {"reference_poles": [-0.05, -0.06], "error_poles": [-0.1, -0.12]}}
    with pytest.raises(ConfigError, match=r"\[calibration\].* infinite") as exc:
        run_campaign(campaign_from_dict(d, source="div.toml"), tmp_path / "out", progress=False)
    msg = str(exc.value)
    assert re.search(r"\b([1-9]\d*) of 30 healthy runs diverged \(e\.g\. run \d+ near t = ", msg)
    assert "[uncertainty]" in msg and "[controller_design]" in msg and "\n" not in msg


def test_a_relative_calibration_file_reads_the_same_from_the_spec_and_from_a_resumed_directory(tmp_path, monkeypatch):
    """The calibration file of a spec run from its folder and of the campaign directory's stored
    copy read with that folder name the same file: the same spec hash, so the resume is taken."""
    from forklift_ftc.campaign.store import CampaignStore

    folder = tmp_path / "specs"
    spec_file = _spec_beside_its_plant(folder, 2)
    text = spec_file.read_text().replace('[plant]', '[uncertainty]\nmodel = "ball"\n[calibration]\nfile = "cal.json"\n'
                                                   '[plant]', 1)
    spec_file.write_text(text)
    monkeypatch.chdir(tmp_path)
    a = load_campaign_spec(Path("specs") / "c.toml")             # a relative spec path, as typed
    out = tmp_path / "out"
    CampaignStore.open(out, a, spec_text=text)
    base = CampaignStore.read(out).manifest["spec_dir"]
    b = load_campaign_spec(out / "campaign.toml", base_dir=base)
    assert a.calibration.file == b.calibration.file
    assert os.path.realpath(a.calibration.file) == os.path.realpath(folder / "cal.json")
    assert a.spec_hash == b.spec_hash


def test_the_manifest_and_the_report_say_what_the_designs_were_made_with(tmp_path):
    from forklift_ftc.campaign import write_report
    from forklift_ftc.campaign.store import CampaignStore

    d = {**FIXED, "uncertainty": {"model": "ball", "dA_radius": 0.05, "dB_radius": 0.01},
         "detection": {"threshold": "adaptive", "J": 0.02, "T_d": 0.02}}
    run_campaign(campaign_from_dict(d), tmp_path / "out", progress=False)
    notes = CampaignStore.read(tmp_path / "out").manifest["designs"]["ismc (adaptive)"]
    assert notes["observer gain"].startswith(("pole placement", "robust"))
    assert notes["controller gains"].startswith(("derived from the plant", "LQR"))
    assert re.match(r"small-gain bound gamma = [0-9.e+-]+: (tolerated|not guaranteed)",
                    notes["controller for the stated model error"])
    html = write_report(tmp_path / "out").read_text()
    assert "<h2>Designs</h2>" in html and "small-gain bound gamma" in html
    # the calibrated default: its notes under its own name (the design is the adaptive shape it scales)
    d = {**d, "detection": {"J": 0.02, "T_d": 0.02}, "calibration": {"runs": 30, "alpha": 0.1}}
    run_campaign(campaign_from_dict(d), tmp_path / "cal", progress=False)
    assert list(CampaignStore.read(tmp_path / "cal").manifest["designs"]) == \
        ["ismc (calibrated: the adaptive threshold it scales)"]


def test_the_cli_notes_a_controller_the_stated_model_error_is_not_guaranteed_for(tmp_path, capsys):
    """The B747 with heading, beta monitored, and a ball of 2 % of ||A||: no gain tried brings the
    small-gain bound below 1; the campaign runs and says so in one line."""
    import json

    from forklift_ftc.cli import main
    from forklift_ftc.models.literature import b747_lateral_heading

    t = linear_table(b747_lateral_heading())
    text = textwrap.dedent("""
        runs = 2
        seed = 1
        dt = 1e-2
        horizon = 12.0
        T_r = 10.0
        controllers = ["ismc"]
        monitored = ["beta"]
        [uncertainty]
        model = "ball"
        dA_radius = 0.0635
        dB_radius = 0.01
        [detection]
        threshold = "adaptive"
        [faults]
        onset = 5.0
        [plant]
    """) + "\n".join(f"{k} = {json.dumps(v)}" for k, v in t.items()) + "\n"
    (tmp_path / "c.toml").write_text(text)
    assert main(["campaign", "run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"note: ismc \(adaptive\): small-gain bound gamma = [0-9.]+: not guaranteed", out)
