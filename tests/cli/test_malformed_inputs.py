"""A fuzz of malformed input through the real command line (``forklift_ftc.cli.main``).

Every case feeds one malformed file or argument to one CLI entry (simulate, design, check,
diagnose, campaign run, campaign report, reproduce, isolate, schedule) and expects exit code 2,
exactly one line on stderr that names the file and/or the key, and no traceback.  Every case
must fail while reading its input, before any design of note or any simulation (the module runs
in a few seconds).  The shared assertion and the in-process runner come from ``test_cli.py``;
the cases here do not repeat its ``CONFIG_CASES`` / ``ARGV_CASES`` nor ``test_config.BAD``.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from forklift_ftc.errors import ParameterError
from forklift_ftc.sim.scenario import check_switch_time

from tests.helpers import assert_one_line_error, run_cli

#: a 2-state plant file (sensors a, b; input u1) that the diagnose / check / design cases reuse
PLANT = ('A = [[-1.0, 1.0], [0.0, -2.0]]\nB = [[0.0], [1.0]]\nC = [[1.0, 0.0], [0.0, 1.0]]\n'
         'sensor_names = ["a", "b"]\nmonitored = ["b"]\n')
#: a valid log of that plant (3 samples at 1 ms)
LOG = "t,y_a,y_b,u_u1\n0.0,0.0,0.0,0.0\n0.001,0.0,0.0,0.0\n0.002,0.0,0.0,0.0\n"
#: a valid short scenario (paper plant) that the cases break one key at a time
BASE = 'dt = 1e-3\nhorizon = 2.0\n'
#: the smallest valid campaign spec
CAMP = "runs = 2\nseed = 1\n"

#: bytes that are not UTF-8: arbitrary binary, Latin-1 text with a non-ASCII letter, UTF-16 with BOM
NOT_UTF8 = {
    "random": bytes(range(256)) * 2,
    "latin1": "name = 'Gabelstapler café'\n".encode("latin-1"),
    "utf16": 'name = "case"\ndt = 1e-3\n'.encode("utf-16"),
}
NOT_UTF8_LOG = {
    "random": bytes(range(256)) * 2,
    "latin1": "t,y_a,y_b,u_u1\n0.0,0.0,0.0,0.0\n0.001,é,0.0,0.0\n".encode("latin-1"),
    "utf16": LOG.encode("utf-16"),
}

CASES: list[tuple[str, list, dict, list]] = []
"""(id, argv, files, patterns): ``@name`` in argv is ``tmp_path / name``; ``files`` maps a name to
its content (str: UTF-8, bytes: as is); every pattern (case-insensitive regex) must match the
error line."""


def case(id_, argv, files, *patterns):
    CASES.append((id_, list(argv), dict(files), list(patterns)))


def config_case(id_, text, *patterns, command="simulate"):
    """``command --config bad.toml`` (simulate writes into @out, which must stay absent)."""
    argv = [command, "--config", "@bad.toml"] + (["--out", "@out", "--no-figures"] if command == "simulate" else [])
    case(id_, argv, {"bad.toml": text}, r"bad\.toml", *patterns)


def plant_case(id_, content, *patterns, command="check"):
    case(id_, [command, "--plant", "@plant.toml"], {"plant.toml": content}, r"plant\.toml", *patterns)


def log_case(id_, content, *patterns):
    case(id_, ["diagnose", "--plant", "@plant.toml", "--log", "@log.csv", "--out", "@out"],
         {"plant.toml": PLANT, "log.csv": content}, r"log\.csv", *patterns)


def campaign_case(id_, text, *patterns):
    case(id_, ["campaign", "run", "@spec.toml", "--out", "@camp", "--no-progress"], {"spec.toml": text},
         r"spec\.toml", *patterns)


# -- files that are not UTF-8 text, at every reader --------------------------------------------
for kind, payload in NOT_UTF8.items():
    for cmd in ("simulate", "design", "check"):
        config_case(f"config-{kind}-{cmd}", payload, r"UTF-8", command=cmd)
    config_case(f"config-{kind}-diagnose", payload, r"UTF-8", command="diagnose")
    CASES[-1][1][3:3] = ["--log", "@log.csv"]          # diagnose needs a log; the config fails first
    CASES[-1][2]["log.csv"] = LOG
    for cmd in ("design", "check"):
        plant_case(f"plant-{kind}-{cmd}", payload, r"UTF-8", command=cmd)
    campaign_case(f"campaign-{kind}", payload, r"UTF-8")
for kind, payload in NOT_UTF8_LOG.items():
    log_case(f"log-{kind}", payload, r"UTF-8")

# -- empty and truncated files ------------------------------------------------------------------
config_case("config-truncated-table", BASE + "[[faults]\ntype = ", r"not valid TOML")
config_case("config-truncated-string", BASE + 'name = "half', r"not valid TOML", command="check")
config_case("config-nul-byte", BASE + "\x00", r"not valid TOML", command="design")
plant_case("plant-empty", "", r"missing matrix A")
plant_case("plant-truncated", PLANT[:40], r"not valid TOML", command="design")
log_case("log-empty", "", r"not a CSV log")
log_case("log-header-only", "t,y_a,y_b,u_u1\n", r"at least 2 samples")
campaign_case("campaign-empty", "", r"\[runs\].*required")
campaign_case("campaign-truncated", CAMP + "[faults]\nonset = {dist = ", r"not valid TOML")

# -- scenario files: every table-valued key with the wrong TOML type ----------------------------
for key in ("theta", "observer", "controller_design", "forklift"):
    for label, text in (("number", f"{key} = 3\n"), ("string", f'{key} = "x"\n'), ("array", f"{key} = [1]\n")):
        config_case(f"config-{key}-is-{label}", BASE + text, rf"\[{key}\].*must be a table")
for key in ("reference", "faults"):
    for label, text in (("number", f"{key} = 3\n"), ("string", f'{key} = "x"\n'),
                        ("table", f"[{key}]\nvalue = 0.1\n")):
        config_case(f"config-{key}-is-{label}", BASE + text, rf"\[{key}\].*array of tables")
    config_case(f"config-{key}-entry-not-a-table", BASE + f"{key} = [{{value = 0.1}}, 3]\n",
                rf"\[{key}\] entry 2 must be a table")
config_case("config-plant-is-array", BASE + "plant = [1, 2]\n", r"\[plant\].*array")
config_case("config-plant-is-array-of-tables", BASE + "[[plant]]\nA = [[1.0]]\n", r"\[plant\].*array")
config_case("config-uncertainty-is-array", BASE + "uncertainty = [0.1]\n", r"\[uncertainty\]")
config_case("config-monitored-is-table", BASE + "[monitored]\ngamma = true\n", r"\[monitored\]")
config_case("config-controller-is-number", BASE + "controller = 3\n", r"\[controller\].*ismc")
config_case("config-controller-is-bool", BASE + "controller = false\n", r"\[controller\].*boolean")
config_case("config-name-is-table", BASE + "[name]\nx = 1\n", r"\[name\].*string")
config_case("config-description-is-number", BASE + "description = 3\n", r"\[description\].*string")
config_case("config-theta-enabled-is-string", BASE + '[theta]\nenabled = "no"\n', r"\[theta\].*enabled.*true or false")
config_case("config-reference-unknown-key", BASE + "[[reference]]\nvalue = 0.1\nstrat = 1.0\n",
            r"\[reference\].*strat")
config_case("config-forklift-without-forklift-plant", BASE + "[forklift]\nmass = 3000.0\n",
            r"\[forklift\].*plant = 'forklift'")
config_case("config-observer-preset-is-array", BASE + "[observer]\npreset = [\"default\"]\n",
            r"\[observer\].*preset.*string")
config_case("config-fault-sensor-is-table", BASE + '[[faults]]\ntype = "gain"\ngain = 0.3\n[faults.sensor]\nx = 1\n',
            r"\[faults\].*sensor")

# -- scenario files: numbers, names and times ----------------------------------------------------
config_case("config-dt-nan", "dt = nan\n", r"\[dt\].*finite")
config_case("config-horizon-nan", "horizon = nan\n", r"\[horizon\].*finite", command="check")
config_case("config-T_r-nan", BASE + "T_r = nan\n", r"\[T_r\].*finite")
config_case("config-T_r-string", BASE + 'T_r = "soon"\n', r"\[T_r\].*number")
config_case("config-recovery_end-nan", BASE + "recovery_end = nan\n", r"\[recovery_end\].*finite")
config_case("config-recovery_end-negative", BASE + "recovery_end = -1.0\n", r"\[recovery_end\]")
config_case("config-fault-start-nan", BASE + '[[faults]]\ntype = "gain"\nsensor = "gamma"\nstart = nan\n',
            r"\[faults\].*start.*finite")
config_case("config-fault-gain-negative-inf", BASE + '[[faults]]\ntype = "gain"\nsensor = "gamma"\ngain = -inf\n',
            r"\[faults\].*gain")
config_case("config-reference-value-nan", BASE + "[[reference]]\nvalue = nan\n", r"\[reference\].*value.*finite")
config_case("config-theta-omega-nan", BASE + "[theta]\nomega = nan\n", r"\[theta\].*omega.*finite")
config_case("config-uncertainty-nan", BASE + "uncertainty = nan\n", r"\[uncertainty\].*finite")
config_case("config-unknown-fault-sensor-check", BASE + '[[faults]]\ntype = "bias"\nsensor = "yaw"\nvalue = 0.1\n',
            r"yaw", command="check")
config_case("config-unknown-monitored-check", BASE + 'monitored = ["gamma", "roll"]\n', r"\[monitored\].*roll",
            command="check")
config_case("config-T_r-beyond-horizon", "dt = 1e-3\nhorizon = 20.0\nT_r = 80.0\n",
            r"\[T_r\] T_r = 80 s is beyond the horizon 20 s: the FTC would never engage")
config_case("config-T_r-at-horizon", BASE + "T_r = 2.0\n", r"\[T_r\].*at the horizon", command="design")
config_case("config-T_r-beyond-horizon-smc", BASE + 'T_r = 5.0\ncontroller = "smc"\n', r"\[T_r\].*never engage",
            command="check")

# -- plant files --------------------------------------------------------------------------------
plant_case("plant-is-number", "plant = 3\n", r"\[plant\].*table")
plant_case("plant-matrix-is-string", PLANT.replace("B = [[0.0], [1.0]]", 'B = "ones"'), r"\[plant\].*\bB\b")
plant_case("plant-matrix-nan", PLANT.replace("[-1.0, 1.0]", "[-1.0, nan]"), r"\[plant\].*A.*non-finite")
plant_case("plant-monitored-unknown", PLANT.replace('monitored = ["b"]', 'monitored = ["c"]'), r"\[monitored\].*'c'")
plant_case("plant-monitored-is-number", PLANT.replace('monitored = ["b"]', "monitored = 3"), r"\[monitored\]")
plant_case("plant-unknown-key", PLANT + "D = [[0.0]]\n", r"unknown key.*'D'", command="design")
case("argv-monitored-unknown", ["check", "--plant", "@plant.toml", "--monitored", "b,zz"], {"plant.toml": PLANT},
     r"unknown sensor 'zz'")
case("argv-monitored-empty", ["design", "--plant", "@plant.toml", "--monitored", " , "],
     {"plant.toml": PLANT.replace('monitored = ["b"]\n', "")}, r"no monitored sensors")

# -- recorded logs --------------------------------------------------------------------------------
log_case("log-non-numeric-cell", LOG.replace("0.001,0.0,0.0", "0.001,abc,0.0"), r"column y_a, line 3.*number.*'abc'")
log_case("log-boolean-cell", LOG.replace("0.001,0.0,0.0", "0.001,True,0.0"), r"column y_a.*number")
log_case("log-missing-column", LOG.replace(",u_u1", "").replace(",0.0\n", "\n"), r"missing column.*u_u1")
log_case("log-non-monotonic-time", LOG.replace("0.001,", "0.003,"), r"column t, line 4.*increasing")
log_case("log-repeated-time", LOG.replace("0.002,", "0.001,"), r"column t.*increasing")
log_case("log-uneven-time", LOG + "0.005,0.0,0.0,0.0\n", r"column t, line 5.*uniformly")
log_case("log-time-nan", LOG.replace("0.001,", "nan,"), r"column t, line 3.*finite")
log_case("log-time-negative", "t,y_a,y_b,u_u1\n-0.002,0,0,0\n-0.001,0,0,0\n0.0,0,0,0\n", r"column t, line 2.*>= 0")
log_case("log-sensor-inf", LOG.replace("0.001,0.0", "0.001,inf"), r"column y_a, line 3.*Inf")
log_case("log-input-missing", LOG.replace("0.001,0.0,0.0,0.0", "0.001,0.0,0.0,"), r"column u_u1, line 3.*finite")
log_case("log-row-longer-than-header", LOG.replace("0.001,0.0,0.0,0.0", "0.001,0.0,0.0,0.0,9.0"), r"not a CSV log")
log_case("log-one-sample", LOG.splitlines()[0] + "\n" + LOG.splitlines()[1] + "\n", r"at least 2 samples")
case("log-is-a-directory", ["diagnose", "--plant", "@plant.toml", "--log", "@"], {"plant.toml": PLANT},
     r"cannot read log")
case("log-with-bad-config", ["diagnose", "--config", "@bad.toml", "--log", "@log.csv"],
     {"bad.toml": BASE + "T_r = 9.0\n", "log.csv": LOG}, r"bad\.toml.*\[T_r\].*beyond")

# -- campaign specs: every table-valued key with the wrong TOML type ------------------------------
for key in ("plant", "uncertainty", "theta", "noise", "reference", "detection", "faults", "observer",
            "controller_design", "execution", "report"):
    campaign_case(f"campaign-{key}-is-number", CAMP + f"{key} = 3\n", rf"\[{key}\].*must be a table")
    campaign_case(f"campaign-{key}-is-array-of-tables", CAMP + f"[[{key}]]\nx = 1\n", rf"\[{key}\].*must be a table")
campaign_case("campaign-magnitude-is-number", CAMP + "[faults]\nmagnitude = 3\n", r"\[faults\.magnitude\].*table")
campaign_case("campaign-roc-is-array", CAMP + "[detection]\nroc = [1, 2]\n", r"\[detection\.roc\].*table")
campaign_case("campaign-choice-values-not-array", CAMP + "[faults]\nsensor = {dist = \"choice\", values = 3}\n",
              r"\[faults\.sensor\].*values.*array")
campaign_case("campaign-observer-preset-array", CAMP + "[observer]\npreset = [\"default\"]\n",
              r"\[observer\.preset\].*string")
campaign_case("campaign-controllers-table-entry", CAMP + "controllers = [{a = 1}]\n", r"\[controllers\]")
campaign_case("campaign-monitored-number", CAMP + "monitored = 3\n", r"\[monitored\]")
# -- campaign specs: numbers, names and times
campaign_case("campaign-dt-nan", CAMP + "dt = nan\n", r"\[dt\].*finite")
campaign_case("campaign-horizon-negative", CAMP + "horizon = -1.0\n", r"\[horizon\]")
campaign_case("campaign-runs-negative", "runs = -1\nseed = 1\n", r"\[runs\].*>= 1")
campaign_case("campaign-share-above-1", CAMP + "fault_free_share = 2.0\n", r"\[fault_free_share\]")
campaign_case("campaign-threshold-negative", CAMP + "[detection]\nJ = -1.0\n", r"\[detection\.J\]")
campaign_case("campaign-noise-sd-nan", CAMP + "[noise]\nsd = nan\n", r"\[noise\.sd\].*finite")
campaign_case("campaign-unknown-fault-sensor", CAMP + "[faults]\nsensor = \"yaw\"\n", r"\[faults\.sensor\].*yaw")
campaign_case("campaign-unknown-noise-sensor", CAMP + "[noise]\nsensors = [\"yaw\"]\n", r"\[noise\.sensors\].*yaw")
campaign_case("campaign-T_r-beyond-horizon", CAMP + "horizon = 20.0\nT_r = 80.0\n",
              r"\[T_r\] T_r = 80 s is beyond the horizon 20 s: the FTC would never engage")
campaign_case("campaign-T_r-at-horizon", CAMP + "horizon = 10.0\nT_r = 10.0\n", r"\[T_r\].*at the horizon")

# -- campaign run arguments and campaign report on what is not a campaign ---------------------------
case("campaign-threads-zero", ["campaign", "run", "@spec.toml", "--out", "@camp", "--threads", "0"],
     {"spec.toml": CAMP}, r"--threads.*>= 1")
case("campaign-max-chunks-negative", ["campaign", "run", "@spec.toml", "--out", "@camp", "--max-chunks", "-1"],
     {"spec.toml": CAMP}, r"--max-chunks")
case("campaign-resume-empty-dir", ["campaign", "run", "--resume", "--out", "@camp"], {}, r"camp.*campaign\.toml")
case("campaign-spec-missing", ["campaign", "run", "@nowhere.toml", "--out", "@camp"], {}, r"nowhere\.toml.*cannot read")
case("report-missing-dir", ["campaign", "report", "@nodir"], {}, r"nodir.*no campaign")
case("report-plain-dir", ["campaign", "report", "@plain"], {"plain/notes.txt": "hello"}, r"plain.*no campaign")
case("report-on-a-file", ["campaign", "report", "@plant.toml"], {"plant.toml": PLANT}, r"plant\.toml")
case("report-manifest-not-json", ["campaign", "report", "@c"], {"c/manifest.json": "{runs: 3"},
     r"manifest\.json.*unreadable")
case("report-manifest-not-utf8", ["campaign", "report", "@c"], {"c/manifest.json": b"\xff\xfe{\x00}\x00"},
     r"manifest\.json.*unreadable")
case("report-manifest-a-list", ["campaign", "report", "@c"], {"c/manifest.json": "[1, 2]"},
     r"manifest\.json.*not a forklift-ftc campaign")
case("report-manifest-other-format", ["campaign", "report", "@c"], {"c/manifest.json": '{"format": "other/9"}'},
     r"manifest\.json.*not a forklift-ftc campaign.*other/9")

# -- other commands: arguments ---------------------------------------------------------------------
case("reproduce-unknown-scenario", ["reproduce", "--scenario", "S1", "--scenario", "S0", "--out", "@out"], {},
     r"S0")
case("reproduce-unknown-engine", ["reproduce", "--engine", "gpu", "--out", "@out"], {}, r"--engine.*gpu")
case("reproduce-dt-text", ["reproduce", "--dt", "1e-3s", "--out", "@out"], {}, r"--dt.*number")
case("simulate-log-every-zero", ["simulate", "--config", "@ok.toml", "--log-every", "0", "--out", "@out"],
     {"ok.toml": BASE}, r"--log-every.*>= 1")
case("design-alpha-zero", ["design", "--compare", "--alpha", "0"], {}, r"--alpha.*positive")
case("design-dt-nan", ["design", "--plant", "@plant.toml", "--dt", "nan"], {"plant.toml": PLANT}, r"--dt")
case("design-config-and-plant", ["design", "--config", "@ok.toml", "--plant", "@plant.toml"],
     {"ok.toml": BASE, "plant.toml": PLANT}, r"--plant.*--config|--config.*--plant")
case("isolate-dt-zero", ["isolate", "--dt", "0"], {}, r"--dt.*positive")
case("isolate-dt-too-large", ["isolate", "--dt", "5"], {}, r"dt = 5.*too large")
case("schedule-unknown-scenario", ["schedule", "--scenario", "S9"], {}, r"S9")
case("schedule-speed-zero", ["schedule", "--speed", "0"], {}, r"--speed.*positive")
case("schedule-speed-off-grid", ["schedule", "--scenario", "S1", "--speed", "40"], {}, r"\bv\b.*grid.*40")
case("schedule-load-negative", ["schedule", "--scenario", "S1", "--load", "-5"], {}, r"load.*>= 0")
case("schedule-load-nan", ["schedule", "--scenario", "S1", "--load", "nan"], {}, r"load.*finite")
case("schedule-load-off-grid", ["schedule", "--scenario", "S1", "--load", "5000"], {}, r"load_kg.*grid.*5000")


def _materialise(tmp_path: Path, argv, files):
    for name, content in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")
    return [str(tmp_path / a[1:]) if a.startswith("@") else a for a in argv]


@pytest.mark.parametrize("argv, files, patterns", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_malformed_input_is_a_one_line_error(argv, files, patterns, tmp_path, capsys):
    argv = _materialise(tmp_path, argv, files)
    code, out, err = run_cli(argv, capsys)
    command = argv[0]
    assert_one_line_error(code, out, err, patterns[0], command)
    for pattern in patterns[1:]:
        assert re.search(pattern, err, re.IGNORECASE), f"{pattern!r} not in {err!r}"
    assert "Traceback" not in out + err
    assert not (tmp_path / "out").exists() and not (tmp_path / "camp").exists()  # nothing written


def test_the_fuzz_covers_every_command():
    ids = [c[0] for c in CASES]
    assert len(ids) == len(set(ids)) and len(ids) >= 150
    entries = {" ".join(c[1][:2]) if c[1][0] == "campaign" else c[1][0] for c in CASES}
    assert entries >= {"simulate", "design", "check", "diagnose", "campaign run", "campaign report", "reproduce",
                       "isolate", "schedule"}


# --------------------------------------------------------------------------------------------
# the installed console script (a separate process: nothing caught by the test harness)
# --------------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("argv, files, pattern", [
    (["simulate", "--config", "@latin1.toml", "--out", "@out"], {"latin1.toml": NOT_UTF8["latin1"]},
     r"latin1\.toml.*UTF-8"),
    (["diagnose", "--plant", "@plant.toml", "--log", "@log.csv"],
     {"plant.toml": PLANT, "log.csv": NOT_UTF8_LOG["utf16"]}, r"log\.csv.*UTF-16"),
], ids=["simulate-latin1-config", "diagnose-utf16-log"])
def test_console_script_malformed_input(argv, files, pattern, tmp_path):
    exe = shutil.which("forklift-ftc", path=str(Path(sys.executable).parent))
    assert exe is not None, f"forklift-ftc is not installed next to {sys.executable}"
    argv = _materialise(tmp_path, argv, files)
    proc = subprocess.run([exe, *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert re.search(pattern, proc.stderr), proc.stderr
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------------
# T_r against the horizon (the rule the file readers apply)
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("T_r, horizon, controller, bad", [
    (80.0, 20.0, "ismc", True), (20.0, 20.0, "smc", True), (19.9, 20.0, "ismc", False),
    (math.inf, 20.0, "ismc", False), (80.0, 20.0, "noftc", False), (80.0, 20.0, None, False),
])
def test_check_switch_time(T_r, horizon, controller, bad):
    if bad:
        with pytest.raises(ParameterError, match=r"T_r = \d+ s is (beyond|at) the horizon 20 s"):
            check_switch_time(T_r, horizon, controller)
    else:
        check_switch_time(T_r, horizon, controller)
