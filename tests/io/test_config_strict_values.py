"""Values of scenario and plant files that used to be taken silently (a fuzz pass): a string or a
boolean read as a number, an element dropped, options and tables that do nothing, sensor indices
where a file names sensors, a duplicate without the file and the key.  Each is a ConfigError of one
line naming the file and the key; the CLI exits 2 without a traceback.
"""

from __future__ import annotations

import pytest

import forklift_ftc as ff
from forklift_ftc.errors import ArgumentTypeError, ConfigError
from forklift_ftc.faults import Bias
from forklift_ftc.io.config import load_config, load_plant_file, scenario_from_dict

from tests.helpers import EXAMPLES, assert_one_line_error, run_cli, write_toml

#: a short open-loop scenario on the DC motor of examples/dc_motor_plant.toml (no H) with a bias
DC_PLANT = """
[plant]
name = "dc-motor"
A = [[-10.0, 1.0], [-0.02, -2.0]]
B = [[0.0], [2.0]]
C = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]
state_names = ["speed", "current"]
input_names = ["voltage"]
sensor_names = ["speed", "current", "sum"]
"""
HEAD = 'dt = 1e-3\nhorizon = 0.5\ncontroller = "none"\nmonitored = ["speed"]\n'
BIAS = '[[faults]]\ntype = "bias"\nsensor = "speed"\n'
BASE = HEAD + BIAS + "value = 0.5\nstart = 0.1\n" + DC_PLANT
#: the example plant file
PLANT_FILE = (EXAMPLES / "dc_motor_plant.toml").read_text(encoding="utf-8")


def _load(tmp_path, text, name="case.toml"):
    return load_config(write_toml(tmp_path, text, name))


def _simulate_refuses(tmp_path, capsys, text, pattern):
    """``forklift-ftc simulate --config bad.toml`` with ``text``: one line naming bad.toml, exit 2."""
    cfg = write_toml(tmp_path, text, "bad.toml")
    code, out, err = run_cli(["simulate", "--config", cfg, "--out", tmp_path / "out", "--no-figures"], capsys)
    assert_one_line_error(code, out, err, r"bad\.toml: " + pattern, "simulate")


def test_the_base_file_is_valid(tmp_path):
    scn = _load(tmp_path, BASE)
    assert scn.monitored == ("speed",) and scn.plant.n_disturbances == 0


# -- strings and booleans are no numbers ---------------------------------------------------------
@pytest.mark.parametrize("old, new, pattern", [
    ("A = [[-10.0, 1.0]", 'A = [["-10", 1.0]', r"\[plant\] A must be a numeric matrix, got a string \('-10'\) at "
                                                r"index \(0, 0\)"),
    ("C = [[1.0, 0.0]", 'C = [["1", "0"]', r"\[plant\] C must be a numeric matrix, got a string \('1'\)"),
])
def test_matrix_strings_refused_in_a_scenario(tmp_path, capsys, old, new, pattern):
    _simulate_refuses(tmp_path, capsys, BASE.replace(old, new), pattern)
    assert not (tmp_path / "out").exists()


def test_matrix_strings_refused_in_a_plant_file_and_the_api(tmp_path, capsys):
    p = write_toml(tmp_path, PLANT_FILE.replace("A = [[-10.0", 'A = [["-10"'), "plant.toml")
    code, out, err = run_cli(["design", "--plant", p], capsys)
    assert_one_line_error(code, out, err, r"plant\.toml: \[plant\] A must be a numeric matrix, got a string "
                                          r"\('-10'\)", "design")
    with pytest.raises(ArgumentTypeError, match=r"B must be a numeric matrix, got a string \('2'\) at index \(1, 0\)"):
        ff.LinearPlant(A=[[-1.0, 0.0], [0.0, -2.0]], B=[[0.0], ["2"]], C=[[1.0, 0.0]])


@pytest.mark.parametrize("body, pattern", [
    ('value = "0.5"\n', r"value must be a number, got str \('0.5'\)"),
    ("value = true\n", r"value must be a number, got bool \(True\)"),
    ('windows = [[0.1, 0.2, "0.5"]]\n', r"bias value must be a number, got str \('0.5'\)"),
    ("windows = [[0.1, 0.2, true]]\n", r"bias value must be a number, got bool \(True\)"),
    ("windows = [[0.1, 0.2, 0.5, 9]]\n", r"window 1 has 4 element\(s\), expected 3, got \[0.1, 0.2, 0.5, 9\]"),
])
def test_bias_values_are_numbers_and_windows_triples(tmp_path, capsys, body, pattern):
    _simulate_refuses(tmp_path, capsys, HEAD + BIAS + body + DC_PLANT, r"\[faults\] .*" + pattern)


def test_bias_class_checks_values_and_window_length():
    with pytest.raises(ArgumentTypeError, match="value must be a number"):
        Bias("speed", "0.5")
    with pytest.raises(ArgumentTypeError, match=r"window 2 has 4 element\(s\), expected 3"):
        Bias("speed", windows=((0.1, 0.2, 0.5), (0.3, 0.4, 0.5, 9.0)))
    b = Bias("speed", windows=[(0.3, 0.4, -0.1), (0.1, 0.2, 0.5)])
    assert list(b.windows_) == [(0.1, 0.2, 0.5), (0.3, 0.4, -0.1)]


@pytest.mark.parametrize("value", ['"yes"', '"false"', "0"])
def test_check_rate_must_be_a_boolean(tmp_path, value):
    with pytest.raises(ConfigError, match=r"^.*case\.toml: \[observer\] check_rate must be true or false, got a "):
        _load(tmp_path, BASE + f"[observer]\ncheck_rate = {value}\n")
    assert _load(tmp_path, BASE + "[observer]\ncheck_rate = false\n").observer_options == {"check_rate": False}


# -- theta on a plant without H --------------------------------------------------------------------
@pytest.mark.parametrize("table, pattern", [
    ("enabled = true\namplitude = 2.0\n", r"\[theta\] has no effect: .* the plant has no H"),
    ("amplitude = 2.0\n", r"\[theta\] has no effect: .* the plant has no H"),
    ("enabled = false\namplitude = 5.0\n", r"\[theta\] amplitude = 5.0 does nothing: theta is off"),
])
def test_theta_without_h_is_refused(tmp_path, capsys, table, pattern):
    _simulate_refuses(tmp_path, capsys, BASE + "[theta]\n" + table, pattern)


def test_theta_switched_off_without_h_and_on_with_h_are_accepted(tmp_path):
    assert _load(tmp_path, BASE + "[theta]\nenabled = false\n").theta is None
    with_h = BASE.replace('sensor_names = ["speed", "current", "sum"]',
                          'sensor_names = ["speed", "current", "sum"]\nH = [[0.1], [0.0], [0.0]]')
    assert _load(tmp_path, with_h + "[theta]\namplitude = 2.0\n").theta == ff.Theta(amplitude=2.0)


# -- sensors by name in files; each once, with the file and the key ----------------------------------
def test_monitored_index_refused_in_files_with_the_names(tmp_path, capsys):
    cfg = write_toml(tmp_path, BASE.replace('monitored = ["speed"]', "monitored = [1]"), "bad.toml")
    code, out, err = run_cli(["simulate", "--config", cfg, "--out", tmp_path / "out", "--no-figures"], capsys)
    assert_one_line_error(code, out, err, r"bad\.toml: \[monitored\] expected sensor names \(strings: 'speed', "
                                          r"'current', 'sum'\), got a number \(1\)", "simulate")
    p = write_toml(tmp_path, PLANT_FILE.replace('monitored = ["speed"]', "monitored = [1]"), "plant.toml")
    code, out, err = run_cli(["design", "--plant", p], capsys)
    assert_one_line_error(code, out, err, r"plant\.toml: \[monitored\] expected sensor names.*got a number \(1\)",
                          "design")
    # the Python API keeps its 0-based indices
    scn = _load(tmp_path, BASE)
    assert ff.Scenario(plant=scn.plant, monitored=[1], controller=None).monitored == (1,)


@pytest.mark.parametrize("which", ["scenario", "plant"])
def test_duplicate_monitored_names_the_file_and_the_key(tmp_path, capsys, which):
    if which == "scenario":
        f = write_toml(tmp_path, BASE.replace('monitored = ["speed"]', 'monitored = ["speed", "speed"]'), "dup.toml")
        argv = ["simulate", "--config", f, "--out", tmp_path / "out", "--no-figures"]
    else:
        f = write_toml(tmp_path, PLANT_FILE.replace('monitored = ["speed"]', 'monitored = ["speed", "speed"]'),
                       "dup.toml")
        argv = ["design", "--plant", f]
    code, out, err = run_cli(argv, capsys)
    assert_one_line_error(code, out, err, r"dup\.toml: \[monitored\] names a sensor twice: \['speed', 'speed'\]",
                          argv[0])


def test_plant_file_monitored_is_a_tuple_of_names(tmp_path):
    plant, mon = load_plant_file(write_toml(tmp_path, PLANT_FILE, "plant.toml"))
    assert mon == ("speed",)


# -- [observer] options that do nothing, and n_sigma's range -------------------------------------------
@pytest.mark.parametrize("table, pattern", [
    ("alpha = 2.0\n", r"\[observer\] alpha \(the decay rate of Algorithm B's LMI\) does nothing with method 'A': "
                      r"give method = \"B\""),
    ('method = "B"\nkappa = 30.0\n', r"\[observer\] kappa .* does nothing with method 'B'"),
    ('preset = "lmi"\npoles = [-3.0, -4.0]\n', r"\[observer\] poles .* does nothing with method 'B'"),
    ("n_sigma = -3\n", r"\[observer\] n_sigma must be >= 0.0, got -3.0"),
    ("n_sigma = -3\nuncertainty = {dA_radius = 0.1}\n", r"\[observer\] n_sigma must be >= 0.0, got -3.0"),
    ("n_sigma = 3\n", r"\[observer\] n_sigma .* does nothing without uncertainty"),
])
def test_observer_options_that_do_nothing_or_are_out_of_range(tmp_path, capsys, table, pattern):
    _simulate_refuses(tmp_path, capsys, BASE + "[observer]\n" + table, pattern)


def test_observer_options_that_act_are_accepted():
    assert scenario_from_dict({"observer": {"method": "B", "alpha": 3.0}})
    assert scenario_from_dict({"observer": {"preset": "lmi", "alpha": 3.0}})
    assert scenario_from_dict({"observer": {"n_sigma": 3.0, "uncertainty": {"dA_radius": 0.1}}})
    assert scenario_from_dict({"observer": {"preset": "low-gain", "kappa": 10.0}})
