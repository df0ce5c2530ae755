"""Bad values in scenario, plant and campaign files and command-line options that the CLI used to
mishandle (a traceback, a contradictory or unrelated message, data silently ignored): each gives
exit code 2 and one line naming the file or option, the key, what was expected and what was given.

The cases fail while reading their input (no design, no simulation) except the diverging run,
which stops at its first steps.
"""

from __future__ import annotations

import json

import pytest

from forklift_ftc.errors import ArgumentTypeError, ForkliftFTCError, ParameterError

from tests.helpers import assert_one_line_error, run_cli, write_toml

#: a short valid scenario on the paper plant (closed loop, one gain fault) that the cases break
BASE = """\
plant = "paper"
dt = 1e-3
horizon = 0.5
T_r = 0.3
monitored = ["gamma", "p", "delta"]
"""
#: a 2-state plant file (sensors a, b; input u1)
PLANT = """\
A = [[-1.0, 1.0], [0.0, -2.0]]
B = [[0.0], [1.0]]
C = [[1.0, 0.0], [0.0, 1.0]]
sensor_names = ["a", "b"]
"""


def _simulate(tmp_path, text, capsys):
    cfg = write_toml(tmp_path, text, "bad.toml")
    return run_cli(["simulate", "--config", cfg, "--out", tmp_path / "out", "--no-figures"], capsys)


def _fault(body: str) -> str:
    return BASE + "[[faults]]\n" + body


# -- 1. poles that are not a list of numbers ---------------------------------------------------
@pytest.mark.parametrize("command", ["simulate", "codegen"])
def test_controller_poles_string_names_the_key(tmp_path, capsys, command):
    cfg = write_toml(tmp_path, BASE + '[controller_design]\nreference_poles = "x"\n', "bad.toml")
    argv = [command, "--config", cfg, "--out", tmp_path / "out"] + (["--no-figures"] if command == "simulate" else [])
    code, out, err = run_cli(argv, capsys)
    assert_one_line_error(code, out, err, r"bad\.toml: \[controller_design\] reference_poles must be a list of "
                                          r"numbers.*got str \('x'\)", command)
    assert not (tmp_path / "out").exists()


def test_observer_poles_string_names_the_key(tmp_path, capsys):
    code, out, err = _simulate(tmp_path, BASE + '[observer]\npoles = "x"\n', capsys)
    assert_one_line_error(code, out, err, r"\[observer\] poles must be a list of numbers.*got str \('x'\)",
                          "simulate")
    assert "got 1" not in err


def test_poles_form_checked_in_the_python_api(paper):
    import forklift_ftc as ff

    with pytest.raises(ArgumentTypeError, match=r"error_poles must be a list of numbers.*bool"):
        ff.design_controller(paper, monitored=["gamma"], error_poles=[-1.0, True, -2.0, -3.0, -4.0, -5.0])
    with pytest.raises(ArgumentTypeError, match=r"poles must be a list of numbers.*str"):
        ff.design_observer(paper, ["gamma"], dt=1e-3, poles="fast")


def test_campaign_poles_string_names_the_key(tmp_path, capsys):
    spec = write_toml(tmp_path, 'runs = 2\nseed = 1\n[controller_design]\nerror_poles = "x"\n', "spec.toml")
    code, out, err = run_cli(["campaign", "run", spec, "--out", tmp_path / "camp", "--no-progress"], capsys)
    assert_one_line_error(code, out, err, r"spec\.toml: \[controller_design\.error_poles\] error_poles must be a "
                                          r"list of numbers", "campaign")


# -- 2. a corrupt campaign.json ----------------------------------------------------------------
@pytest.mark.parametrize("content, pattern", [
    ("{bad", r"unreadable campaign spec"),
    ("[1, 2]", r"not a forklift-ftc campaign spec \(expected a JSON object, got a JSON list"),
])
def test_campaign_report_corrupt_campaign_json(tmp_path, capsys, content, pattern):
    from forklift_ftc.campaign.store import FORMAT

    root = tmp_path / "camp"
    root.mkdir()
    (root / "manifest.json").write_text(json.dumps({"format": FORMAT, "n_runs": 2, "chunks": [], "spec": {},
                                                    "variants": ["ismc"], "roc_thresholds": []}), encoding="utf-8")
    (root / "campaign.json").write_text(content, encoding="utf-8")
    code, out, err = run_cli(["campaign", "report", root], capsys)
    assert_one_line_error(code, out, err, r"campaign\.json: " + pattern, "campaign")


# -- 3. a scheduler address that is none -------------------------------------------------------
@pytest.mark.parametrize("address, why", [("notaurl", "no port"), ("http://host:8786", "unknown scheme 'http'"),
                                          ("tcp://:8786", "no host"), ("tcp://host:99999", "not a number in 1-65535"),
                                          ("host:port", "not a number")])
def test_campaign_scheduler_address_is_checked(tmp_path, capsys, address, why):
    spec = write_toml(tmp_path, "runs = 2\nseed = 1\n", "spec.toml")
    code, out, err = run_cli(["campaign", "run", spec, "--out", tmp_path / "camp", "--no-progress",
                              "--scheduler", address], capsys)
    assert_one_line_error(code, out, err, r"scheduler must be a Dask scheduler address host:port or "
                                          r"scheme://host:port.*" + repr(address) + r".*" + why, "campaign")
    assert not (tmp_path / "camp").exists()                    # refused before the directory is made


def test_scheduler_address_check_accepts_addresses():
    from forklift_ftc.campaign.runner import check_scheduler_address

    for a in ("tcp://10.0.0.5:8786", "localhost:8786", "tls://sched.example.org:8786", "tcp://[::1]:8786",
              "inproc://192.0.2.2/13928/1"):
        assert check_scheduler_address(a) == a
    with pytest.raises(ArgumentTypeError):
        check_scheduler_address(8786)


# -- 4, 5. a fault table without its magnitude -------------------------------------------------
@pytest.mark.parametrize("kind, key", [("gain", "gain"), ("drift", "rate"), ("noise", "sd"), ("stuck", "value"),
                                       ("saturation", "limit")])
def test_fault_magnitude_key_is_required(tmp_path, capsys, kind, key):
    code, out, err = _simulate(tmp_path, _fault(f'type = "{kind}"\nsensor = "gamma"\nstart = 0.1\n'), capsys)
    assert_one_line_error(code, out, err, rf"\[faults\] fault of type '{kind}' on sensor 'gamma' needs the key "
                                          rf"'{key}'", "simulate")
    assert "inf" not in err                                    # saturation: not "limit must be finite, got inf"


def test_fault_classes_keep_their_defaults():
    from forklift_ftc.faults import Drift, Gain, Noise

    assert Gain("gamma").gain == 1.0 and Drift("gamma").rate == 0.0 and Noise("gamma").sd == 0.0


def test_bias_windows_with_start_is_refused(tmp_path, capsys):
    code, out, err = _simulate(tmp_path, _fault('type = "bias"\nsensor = "gamma"\nstart = 0.2\n'
                                                'windows = [[0.1, 0.2, 0.05]]\n'), capsys)
    assert_one_line_error(code, out, err, r"windows .* replaces 'start'", "simulate")


# -- 6. unknown keys in a fault table ----------------------------------------------------------
@pytest.mark.parametrize("body, unknown, known", [
    ('type = "gain"\nsensor = "gamma"\ngain = 0.3\nbias = 2\n', "['bias']",
     "['end', 'gain', 'sensor', 'start', 'type']"),
    ('type = "saturation"\nsensor = "gamma"\nlow = 1\nhigh = -1\n', "['high', 'low']",
     "['end', 'limit', 'sensor', 'start', 'type']"),
])
def test_fault_unknown_keys_list_the_known(tmp_path, capsys, body, unknown, known):
    code, out, err = _simulate(tmp_path, _fault(body), capsys)
    assert_one_line_error(code, out, err, r"\[faults\] fault of type '\w+': unknown key\(s\)", "simulate")
    assert f"unknown key(s) {unknown}; known: {known}" in err
    assert "__init__" not in err


# -- 7. a fault value that makes the run diverge -----------------------------------------------
def test_diverging_run_names_the_cause(tmp_path, capsys):
    code, out, err = _simulate(tmp_path, _fault('type = "stuck"\nsensor = "gamma"\nvalue = 1e308\nstart = 0.1\n'),
                               capsys)
    assert_one_line_error(code, out, err, r"the run of scenario 'bad' \(ismc\) diverged after t = .* "
                                          r"stuck on gamma \(value = 1e\+308\)", "simulate")
    assert "logged at the same times (same dt" not in err


# -- 8, 9, 10. plant files ---------------------------------------------------------------------
def test_plant_file_monitored_may_be_one_name(tmp_path):
    from forklift_ftc.io.config import load_plant_file

    plant, mon = load_plant_file(write_toml(tmp_path, PLANT + 'monitored = "b"\n', "plant.toml"))
    assert mon == ("b",)


@pytest.mark.parametrize("mon, given", [("3", r"a number \(3\)"), ("[]", "an empty array")])
def test_plant_file_bad_monitored_message(tmp_path, capsys, mon, given):
    p = write_toml(tmp_path, PLANT + f"monitored = {mon}\n", "plant.toml")
    code, out, err = run_cli(["check", "--plant", p], capsys)
    assert_one_line_error(code, out, err, r"plant\.toml: \[monitored\] must be a sensor name or a non-empty list "
                                          r"of sensor names, got " + given, "check")


def test_plant_file_named_plant_says_where_names_go(tmp_path, capsys):
    p = write_toml(tmp_path, PLANT + 'plant = "paper"\n', "plant.toml")
    code, out, err = run_cli(["check", "--plant", p], capsys)
    assert_one_line_error(code, out, err, r"plant\.toml: \[plant\] in a plant file must be a table of matrices.*"
                                          r"got a string \('paper'\); a named plant \('paper', .*scenario file", "check")


def test_plant_file_top_level_and_table_is_refused(tmp_path, capsys):
    p = write_toml(tmp_path, 'A = [[-1.0]]\n[plant]\nA = [[-2.0]]\nB = [[1.0]]\nC = [[1.0]]\n', "plant.toml")
    code, out, err = run_cli(["check", "--plant", p], capsys)
    assert_one_line_error(code, out, err, r"either at top level or in a \[plant\] table, not both.*\['A'\]", "check")


def test_plant_matrix_booleans_refused(tmp_path, capsys):
    p = write_toml(tmp_path, PLANT.replace("[[-1.0, 1.0], [0.0, -2.0]]", "[[true, false], [false, true]]"),
                   "plant.toml")
    code, out, err = run_cli(["check", "--plant", p], capsys)
    assert_one_line_error(code, out, err, r"\[plant\] A must be a numeric matrix, got a boolean", "check")
    import forklift_ftc as ff

    with pytest.raises(ArgumentTypeError, match=r"C must be a numeric matrix, got a boolean .* index \(1, 0\)"):
        ff.LinearPlant(A=[[-1.0]], B=[[1.0]], C=[[1.0], [True]])


def test_plant_file_flat_B_refused_with_the_shape(tmp_path, capsys):
    p = write_toml(tmp_path, PLANT.replace("[[0.0], [1.0]]", "[0.0, 1.0]"), "plant.toml")
    code, out, err = run_cli(["check", "--plant", p], capsys)
    assert_one_line_error(code, out, err, r"\[plant\] B must be a nested list of n rows.*flat list of 2 numbers.*"
                                          r"\[\[b1\], \[b2\]", "check")


# -- 11. a negative uncertainty scale ----------------------------------------------------------
def test_negative_uncertainty_refused(tmp_path, capsys):
    code, out, err = _simulate(tmp_path, BASE + "uncertainty = -0.1\n", capsys)
    assert_one_line_error(code, out, err, r"bad\.toml: \[uncertainty\] scale must be >= 0.0, got -0.1", "simulate")


# -- 12. options that did nothing --------------------------------------------------------------
def _argv_cases(tmp):
    cfg, plant, log = tmp / "case.toml", tmp / "plant.toml", tmp / "log.csv"
    return [
        (["design", "--config", cfg, "--dt", "5e-3"], r"--dt applies to --plant and --literature"),
        (["design", "--dt", "5e-3"], r"--dt applies to --plant and --literature"),
        (["codegen", "--config", cfg, "--dt", "1", "--out", tmp / "c"], r"--dt applies to --plant"),
        (["codegen", "--plant", plant, "--reference", "table", "--out", tmp / "c"],
         r"--reference table .* needs --config"),
        (["design", "--plant", plant, "--alpha", "5"], r"--alpha .* needs --compare"),
        (["design", "--plant", plant, "--dB-radius", "1"], r"--dB-radius bounds .* it needs --dA-radius"),
        (["design", "--plant", plant, "--noise-sd", "0.1"], r"--noise-sd bounds .* it needs --dA-radius"),
        (["diagnose", "--plant", plant, "--log", log, "--kalman-ref", "5"], r"--kalman-ref .* needs --kalman"),
        (["calibrate", "--campaign", tmp / "spec.toml", "--out", tmp / "cal.json", "--segment", "5"],
         r"--segment applies to --logs"),
        (["calibrate", "--campaign", tmp / "spec.toml", "--out", tmp / "cal.json", "--mode", "marginal",
          "--alpha", "0.1"], r"--alpha, --mode apply to --logs"),
        (["calibrate", "--logs", log, "--plant", plant, "--out", tmp / "cal.json", "--mode", "marginal",
          "--delta", "0.1"], r"--delta is the PAC level of --mode pac"),
        (["design", "--plant", plant, "--monitored", ""], r"no monitored sensors: --monitored '' names none"),
        (["design", "--plant", plant, "--monitored", "a,,b"], r"--monitored must be comma-separated sensor names, "
                                                              r"got 'a,,b' \(an empty name\)"),
    ]


@pytest.mark.parametrize("i", range(13))
def test_ignored_options_are_errors(tmp_path, capsys, i):
    write_toml(tmp_path, BASE, "case.toml")
    write_toml(tmp_path, PLANT + 'monitored = ["b"]\n', "plant.toml")
    write_toml(tmp_path, "runs = 2\nseed = 1\n", "spec.toml")
    (tmp_path / "log.csv").write_text("t,y_a,y_b,u_u1\n0.0,0,0,0\n0.001,0,0,0\n0.002,0,0,0\n", encoding="utf-8")
    argv, pattern = _argv_cases(tmp_path)[i]
    code, out, err = run_cli(argv, capsys)
    assert_one_line_error(code, out, err, pattern, argv[0])
    assert not (tmp_path / "c").exists() and not (tmp_path / "cal.json").exists()


def test_fault_from_dict_errors_are_package_errors():
    from forklift_ftc.faults import fault_from_dict

    with pytest.raises(ParameterError) as info:
        fault_from_dict({"type": "drift", "sensor": "gamma"})
    assert isinstance(info.value, ForkliftFTCError) and "'rate'" in str(info.value)


# -- 12. magnitudes whose products overflow double (session 10 of the fuzz's leftovers) ----------
def test_plant_entry_beyond_the_magnitude_limit_is_refused(tmp_path, capsys):
    """A plant entry of 1e300 leaked an overflow warning from the rank test and got an
    'unobservable' verdict; it is refused by name, in files and in the API."""
    p = write_toml(tmp_path, PLANT.replace("[[-1.0, 1.0], [0.0, -2.0]]", "[[-1e300, 1.0], [0.0, -2.0]]"),
                   "plant.toml")
    code, out, err = run_cli(["check", "--plant", p], capsys)
    assert_one_line_error(code, out, err, r"plant\.toml: \[plant\] A\[0, 0\] = -1e\+300: must be below 1e\+150 in "
                                          r"magnitude", "check")
    import forklift_ftc as ff

    with pytest.raises(ParameterError, match=r"H\[1, 0\] = 2e\+150"):
        ff.LinearPlant(A=[[-1.0, 0.0], [0.0, -2.0]], B=[[1.0], [1.0]], C=[[1.0, 0.0], [0.0, 1.0]], H=[[0.0], [2e150]])
    ff.LinearPlant(A=[[-1e149]], B=[[1.0]], C=[[1.0]])       # below the limit: a plant


def test_reference_value_beyond_the_magnitude_limit_is_refused(tmp_path, capsys):
    """A reference step of 1e300 exited 0 with a 300-digit peak input in the table."""
    code, out, err = _simulate(tmp_path, BASE + "[[reference]]\nstart = 0.1\nvalue = 1e300\n", capsys)
    assert_one_line_error(code, out, err, r"bad\.toml: \[reference\] step value = 1e\+300: must be below 1e\+150",
                          "simulate")


def test_a_diverged_run_is_named_in_the_table_with_its_peak_input_in_three_digits(tmp_path, capsys):
    """A reference of 1e9 (a valid number) drives the closed loop past the state limit: the run is
    a result (exit 0), and the table says it diverged and prints its peak input in a column."""
    code, out, err = _simulate(tmp_path, BASE + "[[reference]]\nstart = 0.1\nvalue = 1e9\n", capsys)
    assert code == 0, err
    row = next(ln for ln in out.splitlines() if ln.startswith("bad"))
    assert row.endswith("(run diverged)")
    peak = json.loads((tmp_path / "out" / "metrics.json").read_text())["scenarios"]["bad"]["peak_u"]
    assert peak > 1e6 and f"{peak:.3g}" in row and len(row) < 200
