"""The ``check``, ``design --plant``, ``diagnose``, ``isolate`` and ``schedule`` commands, and
plant files on the command line."""

from __future__ import annotations

import json

import pytest

from forklift_ftc.cli import main
from forklift_ftc.errors import ConfigError


PLANT_FILE = """
name = "dc-motor"
A = [[-10.0, 1.0], [-0.02, -2.0]]
B = [[0.0], [2.0]]
C = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]
sensor_names = ["speed", "current", "sum"]
monitored = ["speed"]
"""


def test_cli_check_exit_codes(tmp_path, capsys):
    assert main(["check"]) == 0
    assert "PASS" in capsys.readouterr().out
    f = tmp_path / "motor.toml"
    f.write_text(PLANT_FILE)
    assert main(["check", "--plant", str(f), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc[0]["passed"] is True
    assert main(["check", "--plant", str(f), "--monitored", "speed,current,sum"]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_cli_design_plant_file(tmp_path, capsys):
    f = tmp_path / "motor.toml"
    f.write_text(PLANT_FILE)
    assert main(["design", "--plant", str(f), "--dt", "1e-3", "--json"]) == 0
    reports = json.loads(capsys.readouterr().out)
    assert reports[0]["passed"] and reports[0]["quantities"]["healthy_sensors"] == ["current", "sum"]
    # three sensors of two states (C not square): the default controller is reported too
    assert len(reports) == 2 and "SMC" in reports[1]["title"]


def test_cli_bad_plant_file(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(PLANT_FILE.replace("monitored = [\"speed\"]", "monitored = [\"torque\"]"))
    assert main(["check", "--plant", str(f)]) == 2
    err = capsys.readouterr().err
    assert "torque" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(ConfigError, match="unknown key"):
        from forklift_ftc.io.config import load_plant_file

        g = tmp_path / "typo.toml"
        g.write_text(PLANT_FILE + "\nmonitorred = 1\n")
        load_plant_file(g)


def test_cli_diagnose_a_simulated_log(tmp_path, capsys):
    cfg = tmp_path / "s2.toml"
    cfg.write_text('plant = "paper"\ndt = 1e-3\nhorizon = 8.0\n[[faults]]\ntype = "stuck"\nsensor = "p"\n'
                   'value = 0.04\nstart = 4.0\n')
    out = tmp_path / "run"
    assert main(["simulate", "--config", str(cfg), "--out", str(out), "--csv", "--no-figures", "--log-every", "1"]) == 0
    capsys.readouterr()
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg), "--json",
                 "--out", str(tmp_path / "diag")]) == 0
    verdict = json.loads(capsys.readouterr().out)
    assert verdict["faulty"] == ["p"]
    assert abs(verdict["flags"]["p"] - 4.02) < 0.05
    assert (tmp_path / "diag" / "diagnosis.csv").exists()
    # the event timeline of a plain CSV log (theory §4.6.1): the stuck sensor, typed, to the end
    assert [{k: e[k] for k in ("sensor", "onset_s", "end_s", "cause", "type")} for e in verdict["events"]] == [
        {"sensor": "p", "onset_s": verdict["flags"]["p"], "end_s": None, "cause": "threshold", "type": "stuck"}]
    assert verdict["verdicts"] == {"gamma": "gamma: healthy", "p": f"p: stuck from {verdict['flags']['p']:g} s",
                                   "delta": "delta: healthy"}
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg)]) == 0
    text = capsys.readouterr().out
    assert f"           p: stuck from {verdict['flags']['p']:g} s  (flag latched at" in text
    assert "       gamma: healthy  (max |f_hat|" in text and "event: p from " in text
    assert main(["diagnose", "--log", str(tmp_path / "missing.csv")]) == 2
    # the Kalman baseline beside the observer (theory §4.10): the same verdict on this log
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg), "--json", "--kalman"]) == 0
    kv = json.loads(capsys.readouterr().out)["kalman"]
    assert kv["flags"]["p"] is not None and abs(kv["flags"]["p"] - 4.02) < 0.05
    assert kv["flags"]["gamma"] is None and kv["flags"]["delta"] is None
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg), "--kalman",
                 "--signals", str(cfg)]) == 2
    # the CUSUM on r = |f_hat| / J (theory §4.11) needs the uncertainty-aware threshold
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg), "--cusum"]) == 2
    assert "uncertainty" in capsys.readouterr().err
    cfg_u = tmp_path / "s2u.toml"
    cfg_u.write_text(cfg.read_text() + "[observer]\nuncertainty = {dA_radius = 0.05, dB_radius = 0.05}\n")
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg_u), "--json", "--cusum"]) == 0
    doc = json.loads(capsys.readouterr().out)
    cv = doc["cusum"]
    assert cv["isolated"] == "p" and doc["flags"]["p"] is not None
    assert 4.0 <= cv["alarm"] <= doc["flags"]["p"] + 1e-9           # no later than the persistence rule
    # the exact parity relations (theory §4.12): psi' = p and delta' = delta_dot, rows the set leaves exact
    cfg_r = tmp_path / "s2r.toml"
    cfg_r.write_text(cfg.read_text() + "[observer]\nuncertainty = {dA_radius = 0.05, dB_radius = 0.05, "
                     "dA_rows = [\"gamma\", \"beta\", \"p\", \"delta_dot\"], dB_rows = [\"delta_dot\"]}\n")
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg_r), "--json", "--parity"]) == 0
    pv = json.loads(capsys.readouterr().out)["parity"]
    assert set(pv["flags"]) == {"p", "delta"} and pv["without_relation"] == ["gamma"]
    assert pv["flags"]["delta"] is None and 4.0 < pv["flags"]["p"] < 4.1
    # every row uncertain: no exact relation is left
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg_u), "--parity"]) == 2
    assert "exact relation" in capsys.readouterr().err
    # [observer] parity = true: the observer's own flags come from the relations (in the kernel), and
    # `design` prints their report
    cfg_k = tmp_path / "s2k.toml"
    cfg_k.write_text(cfg_r.read_text() + "parity = true\n")
    assert main(["diagnose", "--log", str(out / "s2_noftc.csv"), "--config", str(cfg_k), "--json"]) == 0
    kd = json.loads(capsys.readouterr().out)
    kf = kd["flags"]
    assert kf["p"] == pytest.approx(pv["flags"]["p"], abs=2e-3) and kf["delta"] is None and kf["gamma"] is None
    # the timeline waits for the relation's warm-up as the kernel's flags do: its first event is the latch
    assert [(e["sensor"], e["onset_s"]) for e in kd["events"]][:1] == [("p", kf["p"])]
    assert main(["design", "--config", str(cfg_k), "--json"]) == 0
    titles = [r["title"] for r in json.loads(capsys.readouterr().out)]
    assert any(t.startswith("Exact parity relations") for t in titles)


@pytest.mark.slow
def test_cli_isolate_study(capsys):
    assert main(["isolate", "--dt", "1e-3", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows and isinstance(rows, list)
    s8 = [r for r in rows if "S8" in json.dumps(r)]
    assert s8 and s8[0]["joint/channel:correct"] is True and s8[0]["truth"] == "gamma+p+delta"


@pytest.mark.slow
def test_cli_schedule_comparison(capsys):
    assert main(["schedule", "--scenario", "S1", "--speed", "4", "--dt", "1e-3", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc
    assert main(["schedule", "--load", "-5"]) == 2
    assert "load" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_envelope_scheduled_against_fixed(capsys):
    """`envelope`: across a speed/load ramp the scheduled designs flag only S1's faulty sensor and
    nothing in the healthy run; the fixed designs of the start point raise false alarms."""
    assert main(["envelope", "--speed", "0:2,4:3", "--load", "0:0,4:1000", "--period", "0.1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    sch, fix = doc["scheduled"], doc["fixed"]
    assert sch["status"] == "ok" and sch["healthy_flags"] == []
    assert [k for k, t in sch["flag_times"].items() if t is not None] == ["gamma"]
    assert fix["healthy_flags"]
    assert doc["max_rates"] == {"v": 0.25, "load_kg": 250.0}
    names = [c["name"] for c in doc["certificate"]["checks"]]
    assert "loop on the truth stable at every check point" in names
    assert doc["certificate"]["quantities"]["grid"]["v"] == [2.0, 2.25, 2.5, 2.75, 3.0]


@pytest.mark.parametrize("argv, match", [
    (["--speed", "0:2,x:3"], "profile 'v'"),
    (["--load", "1:0,2:500"], "start at 0"),
    (["--fixed-at", "2"], "--fixed-at must be 'V,KG'"),
])
def test_cli_envelope_bad_input_is_one_line(argv, match, capsys):
    assert main(["envelope", *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err and err.count("\n") == 1


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no C compiler on this machine")
def test_cli_codegen_plant_file_builds_observer_only_c(tmp_path, capsys):
    """`codegen --plant`: the default observer as a C project that compiles with -Werror, no heap;
    main.c reads the input from the log (observer only)."""
    f = tmp_path / "motor.toml"
    f.write_text(PLANT_FILE)
    out = tmp_path / "c"
    assert main(["codegen", "--plant", str(f), "--dt", "1e-3", "--out", str(out), "--build", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["observer_only"] and info["build"]["heap"] == [] and (out / "ftc_main").exists()
    assert "input  columns: t,speed,current,sum,u1 " in (out / "main.c").read_text()     # y, then the input
    assert main(["codegen", "--plant", str(f), "--out", str(out), "--float", "half"]) == 2
    assert "half" in capsys.readouterr().err
