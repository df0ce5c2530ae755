"""The ``forklift-ftc`` command line: reproduce, simulate, design.

Most tests call ``forklift_ftc.cli.main`` in-process; one runs the installed console script.
Bad input must give exit code 2 and exactly one line on stderr, never a traceback.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.helpers import EXAMPLES, assert_one_line_error, run_cli

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: the step given on the command line (``helpers.DT`` as text)
DT_ARG = "1e-3"


def fast_copy(src: Path, dst_dir: Path, dt: str = DT_ARG) -> Path:
    """``src`` with ``dt = <dt>`` (keeps the simulations short)."""
    text = src.read_text(encoding="utf-8")
    text, n = re.subn(r"(?m)^dt\s*=.*$", f"dt = {dt}", text)
    assert n == 1
    path = dst_dir / src.name
    path.write_text(text, encoding="utf-8")
    return path


def is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_metrics_schema(doc: dict, names, dt: float):
    assert set(doc) >= {"dt", "scenarios"}
    assert isinstance(doc["dt"], float) and doc["dt"] == dt
    assert set(doc["scenarios"]) == set(names)
    for m in doc["scenarios"].values():
        assert m["t_detect_s"] is None or is_num(m["t_detect_s"])
        assert isinstance(m["windows"], list) and m["windows"]
        for w in m["windows"]:
            assert {"t0", "t1", "t_conv_s", "rms_error", "rms_fault"} <= set(w)
            assert is_num(w["t0"]) and is_num(w["t1"]) and w["t1"] > w["t0"]
            assert w["t_conv_s"] is None or is_num(w["t_conv_s"])
            assert is_num(w["rms_error"]) and w["rms_error"] >= 0
            assert is_num(w["rms_fault"]) and w["rms_fault"] >= 0
        assert is_num(m["max_false_fhat"]) and m["max_false_fhat"] >= 0
        for k in ("t_recover_s", "t_recover10_s"):
            assert m[k] is None or (is_num(m[k]) and m[k] >= 0)
        assert is_num(m["chatter_u_pp"]) and m["chatter_u_pp"] >= 0
        assert set(m["variants"]) == {"ismc", "smc", "noftc"}


# --------------------------------------------------------------------------------------------
# reproduce
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """``reproduce --scenario S1 --dt 1e-3 --json`` run once: (out dir, code, stdout, stderr)."""
    out = tmp_path_factory.mktemp("reproduce")
    code, stdout, stderr = run_cli(["reproduce", "--scenario", "S1", "--dt", DT_ARG, "--out", out, "--json"])
    return out, code, stdout, stderr


def test_reproduce_exit_code(reproduced):
    _, code, _, stderr = reproduced
    assert code == 0, stderr


def test_reproduce_writes_metrics_json(reproduced):
    out = reproduced[0]
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    check_metrics_schema(doc, ["S1"], 1e-3)
    s1 = doc["scenarios"]["S1"]
    assert s1["controller"] == "ismc"
    assert s1["t_detect_s"] is not None and 4.0 <= s1["t_detect_s"] < 4.5  # gain fault from 4 s
    assert s1["windows"][0]["t0"] == 4.0


def test_reproduce_writes_png_figures(reproduced):
    out = reproduced[0]
    for name in ("S1_reconstruction.png", "S1_ftc.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 1000


def test_reproduce_json_stdout_is_the_metrics_document(reproduced):
    out, _, stdout, _ = reproduced
    doc = json.loads(stdout)  # stdout holds nothing but the JSON
    check_metrics_schema(doc, ["S1"], 1e-3)
    assert doc == json.loads((out / "metrics.json").read_text(encoding="utf-8"))


def test_reproduce_table_and_no_figures(tmp_path, capsys):
    code, out, err = run_cli(["reproduce", "--scenario", "s1", "--dt", DT_ARG, "--out", tmp_path, "--no-figures",
                              "--no-uncertainty", "--observer-preset", "fhat-nu"], capsys)
    assert code == 0, err
    assert "Traceback" not in err
    assert re.search(r"(?m)^S1\s", out)  # a table row
    assert "metrics:" in out
    assert (tmp_path / "metrics.json").is_file()
    assert not list(tmp_path.glob("*.png"))


# --------------------------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """``simulate --config s1_gain_fault.toml (dt = 1e-3) --csv``: (out dir, code, stdout, stderr)."""
    d = tmp_path_factory.mktemp("simulate")
    cfg = fast_copy(EXAMPLES / "s1_gain_fault.toml", d)
    out = d / "out"
    code, stdout, stderr = run_cli(["simulate", "--config", cfg, "--out", out, "--csv"])
    return out, code, stdout, stderr


def test_simulate_example(simulated):
    out, code, stdout, stderr = simulated
    assert code == 0, stderr
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    check_metrics_schema(doc, ["s1-gain"], 1e-3)
    assert "s1-gain" in stdout and "metrics:" in stdout
    for name in ("s1-gain_reconstruction.png", "s1-gain_ftc.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC


def test_simulate_csv(simulated):
    out = simulated[0]
    csvs = sorted(p.name for p in out.glob("*.csv"))
    assert csvs == ["s1-gain_ismc.csv", "s1-gain_noftc.csv", "s1-gain_smc.csv"]
    lines = (out / "s1-gain_ismc.csv").read_text(encoding="utf-8").splitlines()
    header = lines[0].split(",")
    assert header[0] == "t" and any(h.startswith("fhat_") for h in header)
    assert len(lines) - 1 == pytest.approx(20.0 / 1e-3, rel=0.01)  # the 1 ms log over 20 s
    assert all(len(row.split(",")) == len(header) for row in lines[1:50])


def test_simulate_without_csv_and_figures(tmp_path, capsys):
    cfg = fast_copy(EXAMPLES / "physical_multi_fault.toml", tmp_path)
    out = tmp_path / "out"
    code, stdout, err = run_cli(["simulate", "--config", cfg, "--out", out, "--no-figures"], capsys)
    assert code == 0, err
    assert (out / "metrics.json").is_file()
    assert not list(out.glob("*.csv")) and not list(out.glob("*.png"))
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert set(doc["scenarios"]) == {"phys-multi"}
    assert len(doc["scenarios"]["phys-multi"]["windows"]) >= 3  # drift, dropout, noise


# --------------------------------------------------------------------------------------------
# design
# --------------------------------------------------------------------------------------------

def test_design_text(capsys):
    code, out, err = run_cli(["design"], capsys)
    assert code == 0, err
    assert "Observer design" in out and "SMC design" in out
    assert len(re.findall(r"(?m)^\[PASS\]", out)) >= 10
    assert "[FAIL]" not in out


def test_design_json(capsys):
    code, out, err = run_cli(["design", "--json"], capsys)
    assert code == 0, err
    reports = json.loads(out)
    assert isinstance(reports, list) and len(reports) == 2
    for r in reports:
        assert isinstance(r["checks"], list) and r["checks"]
        assert r["passed"] is True
        assert all({"name", "passed", "value", "requirement"} <= set(c) for c in r["checks"])


@pytest.mark.parametrize("example", ["physical_multi_fault.toml", "s1_gain_fault.toml"])
def test_design_with_config(example, capsys):
    code, out, err = run_cli(["design", "--config", EXAMPLES / example], capsys)
    assert code == 0, err
    assert "[PASS]" in out and "[FAIL]" not in out


def test_design_open_loop_small_plant(tmp_path, capsys):
    """A user [plant] table, open loop: only the observer report."""
    cfg = tmp_path / "small.toml"
    cfg.write_text(textwrap.dedent("""
        dt = 1e-3
        horizon = 2.0
        controller = "none"
        monitored = ["b"]
        [observer]
        poles = [-3.0, -4.0]
        [plant]
        A = [[-1.0, 1.0], [0.0, -2.0]]
        B = [[0.0], [1.0]]
        C = [[1.0, 0.0], [0.0, 1.0]]
        sensor_names = ["a", "b"]
        """), encoding="utf-8")
    code, out, err = run_cli(["design", "--config", cfg, "--json"], capsys)
    assert code == 0, err
    reports = json.loads(out)
    assert len(reports) == 1 and reports[0]["passed"] is True


# --------------------------------------------------------------------------------------------
# malformed input: exit 2, one line on stderr, no traceback
# --------------------------------------------------------------------------------------------

BASE = 'plant = "paper"\ndt = 1e-3\nhorizon = 2.0\n'
SMALL_PLANT = """
[plant]
A = [[-1.0, 1.0], [0.0, -2.0]]
B = [[0.0], [1.0]]
C = [[1.0, 0.0], [0.0, 1.0]]
sensor_names = ["a", "b"]
"""

#: (id, argv without the config, pattern the message must match (case-insensitive))
ARGV_CASES = [
    ("dt-negative", ["reproduce", "--dt", "-1"], r"--dt"),
    ("dt-zero", ["reproduce", "--dt", "0"], r"--dt.*positive"),
    ("dt-not-a-number", ["reproduce", "--dt", "fast"], r"--dt.*number"),
    ("dt-nan", ["reproduce", "--dt", "nan"], r"--dt"),
    ("dt-inf", ["reproduce", "--dt", "inf"], r"--dt"),
    ("unknown-scenario", ["reproduce", "--scenario", "S9", "--dt", DT_ARG], r"S9"),
    ("unknown-observer-preset", ["reproduce", "--scenario", "S1", "--dt", DT_ARG, "--observer-preset", "nope"],
     r"preset.*nope|nope.*preset"),
    ("unknown-command", ["fly"], r"fly"),
    ("no-command", [], r"command"),
    ("unknown-option", ["design", "--colour"], r"colour"),
    ("simulate-without-config", ["simulate"], r"--config"),
]

#: (id, config text, pattern the message must match (case-insensitive))
CONFIG_CASES = [
    ("bad-toml-syntax", "dt = = 3\n", r"TOML"),
    ("unknown-top-level-key", BASE + "colour = 3\n", r"colour"),
    ("unknown-fault-type", BASE + '[[faults]]\ntype = "explode"\nsensor = "gamma"\n', r"fault type.*explode"),
    ("unknown-fault-sensor", BASE + '[[faults]]\ntype = "gain"\nsensor = "zeta"\ngain = 0.3\n', r"sensor.*zeta"),
    ("fault-end-before-start", BASE + '[[faults]]\ntype = "gain"\nsensor = "gamma"\nstart = 5.0\nend = 4.0\n',
     r"end"),
    ("fault-missing-sensor", BASE + '[[faults]]\ntype = "stuck"\nvalue = 0.1\n', r"sensor"),
    ("nan-in-plant-matrix", 'dt = 1e-3\nmonitored = ["b"]\ncontroller = "none"\n'
     + SMALL_PLANT.replace("[-1.0, 1.0]", "[-1.0, nan]"), r"non-finite|nan"),
    ("B-wrong-rows", 'dt = 1e-3\nmonitored = ["b"]\ncontroller = "none"\n'
     + SMALL_PLANT.replace("B = [[0.0], [1.0]]", "B = [[0.0], [1.0], [2.0]]"), r"\bB\b.*shape"),
    ("C-rows-vs-sensor-names", 'dt = 1e-3\nmonitored = ["b"]\ncontroller = "none"\n'
     + SMALL_PLANT.replace('["a", "b"]', '["a", "b", "c"]'), r"sensor_names"),
    ("plant-missing-matrix", "dt = 1e-3\n[plant]\nA = [[-1.0]]\nB = [[1.0]]\n", r"missing.*C"),
    ("unknown-plant-preset", 'plant = "moon"\n', r"moon"),
    ("negative-horizon", "dt = 1e-3\nhorizon = -1.0\n", r"horizon"),
    ("dt-larger-than-horizon", "dt = 1.0\nhorizon = 0.5\n", r"dt.*horizon"),
    ("dt-zero-in-file", "dt = 0.0\n", r"dt"),
    ("unknown-controller", BASE + 'controller = "pid"\n', r"controller.*pid"),
    ("unknown-observer-option", BASE + "[observer]\nkapa = 3\n", r"kapa"),
    ("unknown-controller-option", BASE + "[controller_design]\ntaux = 3\n", r"taux"),
    ("unknown-preset-in-file", BASE + '[observer]\npreset = "nope"\n', r"preset.*nope|nope.*preset"),
    ("theta-unknown-key", BASE + "[theta]\nfreq = 3\n", r"theta.*freq"),
    ("reference-missing-value", BASE + "[[reference]]\nstart = 1.0\n", r"reference.*value"),
    ("monitored-all-six-sensors", BASE + 'monitored = ["gamma", "beta", "psi", "p", "delta", "delta_dot"]\n',
     r"monitored|healthy"),
    ("observer-unobservable", 'dt = 1e-3\nmonitored = ["a"]\ncontroller = "none"\n[observer]\n'
     'poles = [-3.0, -4.0]\n' + SMALL_PLANT, r"observ"),
    ("loop-gain-above-2", BASE + "[observer]\nrho_max = 10\n", r"loop gain"),
    ("wrong-number-of-observer-poles", BASE + "[observer]\npoles = [-1.0, -2.0]\n", r"poles"),
    ("paper-printed-K", BASE + "[controller_design]\nK = [-6, 20, 5, 7, -24, 9]\n", r"unstable|hurwitz"),
    ("unstable-error-poles", BASE + "[controller_design]\nerror_poles = [1, 2, 3, 4, 5, 6]\n", r"error_poles"),
]


@pytest.mark.parametrize("argv, pattern", [c[1:] for c in ARGV_CASES], ids=[c[0] for c in ARGV_CASES])
def test_bad_arguments(argv, pattern, tmp_path, capsys):
    code, out, err = run_cli(argv + (["--out", tmp_path / "out"] if argv[:1] == ["reproduce"] else []), capsys)
    assert_one_line_error(code, out, err, pattern)
    assert not (tmp_path / "out").exists()  # nothing written


@pytest.mark.parametrize("command", ["simulate", "design"])
@pytest.mark.parametrize("text, pattern", [c[1:] for c in CONFIG_CASES], ids=[c[0] for c in CONFIG_CASES])
def test_bad_config(command, text, pattern, tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text, encoding="utf-8")
    argv = [command, "--config", cfg]
    if command == "simulate":
        argv += ["--out", tmp_path / "out", "--no-figures"]
    code, out, err = run_cli(argv, capsys)
    assert_one_line_error(code, out, err, pattern, command)
    assert not (tmp_path / "out").exists()  # nothing written on failure


@pytest.mark.parametrize("command", ["simulate", "design"])
def test_missing_config_file(command, tmp_path, capsys):
    cfg = tmp_path / "nowhere.toml"
    code, out, err = run_cli([command, "--config", cfg], capsys)
    assert_one_line_error(code, out, err, r"cannot read|no such file", command)
    assert "nowhere.toml" in err


def test_config_error_names_the_file(tmp_path, capsys):
    cfg = tmp_path / "named.toml"
    cfg.write_text(BASE + "[[faults]]\ntype = \"gain\"\nsensor = \"gamma\"\nstart = 5.0\nend = 4.0\n",
                   encoding="utf-8")
    code, out, err = run_cli(["simulate", "--config", cfg, "--no-figures", "--out", tmp_path], capsys)
    assert_one_line_error(code, out, err, r"\[faults\]", "simulate")
    assert "named.toml" in err


def test_unknown_design_option_names_the_file(tmp_path, capsys):
    """An unknown [observer] option: the message names the file, the table and the option."""
    cfg = tmp_path / "typo.toml"
    cfg.write_text(BASE + "[observer]\nkapa = 3\n", encoding="utf-8")
    code, out, err = run_cli(["design", "--config", cfg], capsys)
    assert_one_line_error(code, out, err, r"observer.*kapa", "design")
    assert "typo.toml" in err, err


def test_simulate_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x", encoding="utf-8")
    cfg = fast_copy(EXAMPLES / "s1_gain_fault.toml", tmp_path)
    text = cfg.read_text(encoding="utf-8").replace("horizon = 20.0", "horizon = 1.0").replace("T_r = 8.0", "T_r = 0.5")
    cfg.write_text(text, encoding="utf-8")      # (a T_r written beyond the horizon is an error of its own)
    code, out, err = run_cli(["simulate", "--config", cfg, "--out", blocker / "sub", "--no-figures"], capsys)
    assert_one_line_error(code, out, err, r"file|directory", "simulate")


def test_simulate_huge_horizon_is_a_clean_error(tmp_path, capsys):
    """horizon / dt = 1e12 steps cannot be logged: a one-line error, not a MemoryError traceback."""
    cfg = tmp_path / "huge.toml"
    cfg.write_text(BASE.replace("horizon = 2.0", "horizon = 1e9"), encoding="utf-8")

    def too_long(signum, frame):  # guard: a run of 1e12 steps must not be attempted
        raise TimeoutError("simulate --config huge.toml was still running after 60 s")

    previous = signal.signal(signal.SIGALRM, too_long)
    signal.alarm(60)
    try:
        code, out, err = run_cli(["simulate", "--config", cfg, "--no-figures", "--out", tmp_path / "out"], capsys)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert_one_line_error(code, out, err, r"horizon|steps|memory", "simulate")


# --------------------------------------------------------------------------------------------
# the installed console script
# --------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_console_script_entry_point(tmp_path):
    exe = shutil.which("forklift-ftc", path=str(Path(sys.executable).parent))
    assert exe is not None, f"forklift-ftc is not installed next to {sys.executable}"
    ok = subprocess.run([exe, "design", "--json"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert all(r["checks"] for r in json.loads(ok.stdout))
    bad = subprocess.run([exe, "reproduce", "--dt", "-1"], capture_output=True, text=True, timeout=120,
                         cwd=tmp_path)
    assert bad.returncode == 2
    assert len(bad.stderr.splitlines()) == 1 and "--dt" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "out").exists()
