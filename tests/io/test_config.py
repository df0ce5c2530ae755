"""TOML scenario files: ``forklift_ftc.io.config`` (load_config, scenario_from_dict).

Round trips (every Scenario field equals what the file said), the ``[plant]`` table path, preset
expansion of ``[observer]``, and ConfigError messages that name the file and the key.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forklift_ftc.design.observer import OBSERVER_PRESETS, observer_options
from forklift_ftc.errors import ConfigError, ForkliftFTCError
from forklift_ftc.faults import Bias, Drift, Dropout, Gain, Noise, Saturation, Stuck
from forklift_ftc.io.config import load_config, scenario_from_dict
from forklift_ftc.forklift import ForkliftParams, forklift_plant
from forklift_ftc.paper import paper_plant, paper_uncertainty
from forklift_ftc.sim.scenario import Step, Theta

from tests.helpers import EXAMPLES, write_toml

#: a small 2-state plant with named signals; sensor "pos" alone observes it, "vel" is monitored
SMALL_PLANT = """
[plant]
name = "cart"
A = [[0.0, 1.0], [-2.0, -3.0]]
B = [[0.0], [1.0]]
C = [[1.0, 0.0], [0.0, 1.0]]
H = [[0.5], [0.0]]
state_names = ["x", "v"]
input_names = ["force"]
sensor_names = ["pos", "vel"]
"""


# --------------------------------------------------------------------------------------------
# round trips of the shipped examples
# --------------------------------------------------------------------------------------------

def test_example_s1_round_trip():
    scn = load_config(EXAMPLES / "s1_gain_fault.toml")
    assert scn.name == "s1-gain"
    assert scn.description == "Table 1 row 1: yaw-rate sensor gain fault"
    np.testing.assert_array_equal(scn.plant.A, paper_plant().A)
    np.testing.assert_array_equal(scn.plant.B, paper_plant().B)
    assert scn.dt == 1e-4
    assert scn.horizon == 20.0
    assert scn.T_r == 8.0
    assert scn.controller == "ismc"
    assert scn.monitored == ("gamma", "p", "delta")
    np.testing.assert_allclose(scn.uncertainty.dA, paper_uncertainty(0.1).dA)
    np.testing.assert_allclose(scn.uncertainty.dB, paper_uncertainty(0.1).dB)
    assert scn.theta == Theta(amplitude=1.0, omega=2.0)
    assert scn.reference == (Step(start=2.0, end=16.0, value=0.1),)
    assert len(scn.faults) == 1
    f = scn.faults[0]
    assert type(f) is Gain
    assert (f.sensor, f.gain, f.start, f.end) == ("gamma", 0.3, 4.0, math.inf)
    assert scn.observer_options == {}
    assert scn.controller_options == {}
    assert scn.recovery_end is None


def test_example_physical_multi_fault_round_trip():
    scn = load_config(EXAMPLES / "physical_multi_fault.toml")
    assert scn.name == "phys-multi"
    np.testing.assert_array_equal(scn.plant.A, paper_plant(physical=True).A)
    assert not np.array_equal(scn.plant.A, paper_plant().A)
    assert (scn.dt, scn.horizon, scn.T_r, scn.controller) == (1e-4, 15.0, 6.0, "ismc")
    assert scn.monitored == ("gamma", "p", "delta")
    np.testing.assert_allclose(scn.uncertainty.dA, paper_uncertainty(0.1).dA)
    assert scn.theta == Theta(amplitude=0.5, omega=2.0)
    assert scn.reference == (Step(start=1.0, end=12.0, value=0.08),)
    drift, dropout, noise = scn.faults
    assert type(drift) is Drift and (drift.sensor, drift.rate, drift.start) == ("gamma", 0.01, 3.0)
    assert type(dropout) is Dropout and (dropout.sensor, dropout.start, dropout.end) == ("p", 7.0, 7.3)
    assert type(noise) is Noise and (noise.sensor, noise.sd, noise.start, noise.seed) == ("delta", 0.001, 0.0, 7)
    # preset "low-gain" expanded, then the file's own J on top
    assert scn.observer_options == {**OBSERVER_PRESETS["low-gain"], "J": 0.02}
    assert "preset" not in scn.observer_options
    assert scn.controller_options == {"tau": 0.5, "sigma0": 0.01}


# --------------------------------------------------------------------------------------------
# field-by-field round trip of a hand-written file
# --------------------------------------------------------------------------------------------

FULL = """
name = "every-field"
description = "all the keys"
plant = "paper"
dt = 5e-4
horizon = 12.5
T_r = 3.5
controller = "smc"
monitored = ["p", "delta"]
uncertainty = 0.2
recovery_end = 11.0

[theta]
enabled = true
amplitude = 0.25
omega = 3.0
phase = 0.5
bias = 0.01

[[reference]]
start = 1.0
end = 5.0
value = 0.05

[[reference]]
start = 6.0
value = -0.02
channel = 0

[[faults]]
type = "gain"
sensor = "gamma"
gain = 0.5
start = 2.0
end = 9.0

[[faults]]
type = "stuck"
sensor = "p"
value = 0.04
start = 4.0

[[faults]]
type = "bias"
sensor = "delta"
value = 0.06
start = 1.0
end = 3.0

[[faults]]
type = "bias"
sensor = "delta"
windows = [[4.0, 5.0, 0.1], [6.0, 7.0, -0.1]]

[[faults]]
type = "drift"
sensor = "gamma"
rate = 0.02
start = 4.0

[[faults]]
type = "noise"
sensor = "p"
sd = 0.005
seed = 5
start = 4.0

[[faults]]
type = "dropout"
sensor = "delta"
start = 9.0
end = 9.5

[[faults]]
type = "saturation"
sensor = "delta"
limit = 0.05

[observer]
preset = "paper-literal"
J = 0.05
rho0 = 5.0

[controller_design]
tau = 0.3
error_poles = [-2.0, -3.0, -4.0, -5.0, -6.0, -7.0]
"""


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    return load_config(write_toml(tmp_path_factory.mktemp("cfg"), FULL, "full.toml"))


def test_full_scalars(full):
    assert full.name == "every-field"
    assert full.description == "all the keys"
    assert (full.dt, full.horizon, full.T_r, full.recovery_end) == (5e-4, 12.5, 3.5, 11.0)
    assert full.controller == "smc"
    assert full.monitored == ("p", "delta")
    assert full.n_steps == 25000


def test_full_uncertainty_scale(full):
    np.testing.assert_allclose(full.uncertainty.dA, paper_uncertainty(0.2).dA)
    np.testing.assert_allclose(full.uncertainty.dB, paper_uncertainty(0.2).dB)


def test_full_theta(full):
    assert full.theta == Theta(amplitude=0.25, omega=3.0, phase=0.5, bias=0.01)


def test_full_reference_steps(full):
    assert full.reference == (Step(1.0, 5.0, 0.05, 0), Step(6.0, math.inf, -0.02, 0))


def test_full_faults_types_and_params(full):
    f = full.faults
    assert [type(x) for x in f] == [Gain, Stuck, Bias, Bias, Drift, Noise, Dropout, Saturation]
    assert (f[0].sensor, f[0].gain, f[0].start, f[0].end) == ("gamma", 0.5, 2.0, 9.0)
    assert (f[1].sensor, f[1].value, f[1].start, f[1].end) == ("p", 0.04, 4.0, math.inf)
    assert f[2].sensor == "delta" and f[2].windows() == [(1.0, 3.0)]
    assert f[3].sensor == "delta" and f[3].windows() == [(4.0, 5.0), (6.0, 7.0)]
    assert (f[4].sensor, f[4].rate, f[4].start) == ("gamma", 0.02, 4.0)
    assert (f[5].sensor, f[5].sd, f[5].seed, f[5].start) == ("p", 0.005, 5, 4.0)
    assert (f[6].sensor, f[6].start, f[6].end) == ("delta", 9.0, 9.5)
    assert (f[7].sensor, f[7].limit, f[7].start, f[7].end) == ("delta", 0.05, 0.0, math.inf)
    # the windows reach the scenario (sensor indices resolved by the plant)
    wins = full.fault_windows()
    assert (0, 2.0, 9.0) in wins and (4, 4.0, 5.0) in wins and (4, 9.0, 9.5) in wins


def test_full_observer_preset_expansion_with_overrides(full):
    expected = dict(OBSERVER_PRESETS["paper-literal"])
    expected.update(J=0.05, rho0=5.0)
    assert full.observer_options == expected
    assert full.observer_options == observer_options("paper-literal", J=0.05, rho0=5.0)
    assert full.observer_options["theta_mode"] == 1 and full.observer_options["fhat_mode"] == "nu"
    assert full.observer_options["rho0"] == 5.0  # the file's value wins over the preset's 10


def test_full_controller_options(full):
    assert full.controller_options == {"tau": 0.3, "error_poles": [-2.0, -3.0, -4.0, -5.0, -6.0, -7.0]}


@pytest.mark.parametrize("preset", sorted(OBSERVER_PRESETS))
def test_every_observer_preset_expands(preset):
    scn = scenario_from_dict({"dt": 1e-3, "observer": {"preset": preset}})
    assert scn.observer_options == OBSERVER_PRESETS[preset]


# --------------------------------------------------------------------------------------------
# defaults and switches
# --------------------------------------------------------------------------------------------

def test_defaults_of_an_empty_file(tmp_path):
    scn = load_config(write_toml(tmp_path, "", "my_case.toml"))
    assert scn.name == "my_case"  # the file's stem
    np.testing.assert_array_equal(scn.plant.A, paper_plant().A)
    assert (scn.dt, scn.horizon, scn.T_r, scn.controller) == (1e-4, 20.0, 8.0, "ismc")
    assert scn.monitored == ("gamma", "p", "delta")
    np.testing.assert_allclose(scn.uncertainty.dA, paper_uncertainty(0.1).dA)
    assert scn.theta == Theta()
    assert scn.reference == (Step(2.0, 16.0, 0.1),)
    assert scn.faults == ()
    assert scn.observer_options == {} and scn.controller_options == {}


def test_theta_disabled_is_none():
    scn = scenario_from_dict({"theta": {"enabled": False, "amplitude": 3.0}})
    assert scn.theta is None


def test_empty_reference_array_is_no_reference():
    assert scenario_from_dict({"reference": []}).reference == ()


@pytest.mark.parametrize("value", ["none", "off", "open-loop"])
def test_open_loop_controller_names(value):
    assert scenario_from_dict({"controller": value}).controller is None


@pytest.mark.parametrize("value, scale", [(False, None), (0, None), (True, 0.1), (0.3, 0.3)])
def test_uncertainty_switch_and_scale(value, scale):
    scn = scenario_from_dict({"uncertainty": value})
    if scale is None:
        assert scn.uncertainty is None
    else:
        np.testing.assert_allclose(scn.uncertainty.dA, paper_uncertainty(scale).dA)


def test_paper_phys_preset():
    scn = scenario_from_dict({"plant": "paper-phys"})
    np.testing.assert_array_equal(scn.plant.A, paper_plant(physical=True).A)


def test_forklift_preset_with_parameter_overrides():
    scn = scenario_from_dict({"plant": "forklift", "forklift": {"v": 2.0, "aligning_sign": -1}})
    ref = forklift_plant(ForkliftParams().replace(v=2.0), aligning_sign=-1)
    np.testing.assert_allclose(scn.plant.A, ref.A)
    np.testing.assert_allclose(scn.plant.B, ref.B)
    assert not np.allclose(scn.plant.A, forklift_plant().A)


def test_single_monitored_sensor_as_string():
    """``monitored = "gamma"`` (a bare string) means the one sensor "gamma", as Scenario itself accepts."""
    try:
        scn = scenario_from_dict({"monitored": "gamma"}, source="case.toml")
    except ConfigError as exc:  # a clear rejection would be acceptable too, but not per character
        assert "monitored" in str(exc), f"misleading message: {exc}"
    else:
        assert scn.monitored == ("gamma",)


# --------------------------------------------------------------------------------------------
# the [plant] table path
# --------------------------------------------------------------------------------------------

def test_plant_table_small_named_plant(tmp_path):
    path = write_toml(tmp_path, """
        dt = 1e-3
        horizon = 3.0
        controller = "none"
        monitored = ["vel"]

        [theta]
        enabled = false

        [[reference]]
        value = 1.0

        [[faults]]
        type = "bias"
        sensor = "vel"
        value = 0.5
        start = 1.0

        [observer]
        poles = [-3.0, -4.0]
        """ + SMALL_PLANT)
    scn = load_config(path)
    p = scn.plant
    assert p.name == "cart"
    assert (p.n_states, p.n_inputs, p.n_sensors) == (2, 1, 2)
    np.testing.assert_array_equal(p.A, [[0.0, 1.0], [-2.0, -3.0]])
    np.testing.assert_array_equal(p.B, [[0.0], [1.0]])
    np.testing.assert_array_equal(p.C, np.eye(2))
    np.testing.assert_array_equal(p.H, [[0.5], [0.0]])
    assert p.state_names == ("x", "v")
    assert p.input_names == ("force",)
    assert p.sensor_names == ("pos", "vel")
    assert scn.monitored == ("vel",)
    assert scn.controller is None
    assert scn.theta is None
    assert scn.uncertainty is None  # the dA/dB realisation is for the paper plants only
    assert scn.reference == (Step(0.0, math.inf, 1.0),)
    (f,) = scn.faults
    assert type(f) is Bias and f.sensor == "vel" and f.windows() == [(1.0, math.inf)]
    assert scn.fault_windows() == [(1, 1.0, 3.0)]
    assert scn.observer_options == {"poles": [-3.0, -4.0]}


def test_plant_table_default_names():
    scn = scenario_from_dict({"plant": {"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]]}, "monitored": ["y1"],
                              "controller": "none"})
    assert scn.plant.state_names == ("x1",)
    assert scn.plant.input_names == ("u1",)
    assert scn.plant.sensor_names == ("y1",)


def test_plant_table_rejects_uncertainty_scale(tmp_path):
    path = write_toml(tmp_path, 'uncertainty = 0.1\nmonitored = ["vel"]\n' + SMALL_PLANT)
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    assert str(path) in str(ei.value) and "[uncertainty]" in str(ei.value)


# --------------------------------------------------------------------------------------------
# ConfigError: the message names the file and the key
# --------------------------------------------------------------------------------------------

BAD = [
    ("unknown-top-key", "colour = 3\n", ["colour"]),
    ("plant-preset", 'plant = "moon"\n', ["[plant]", "moon"]),
    ("plant-type", "plant = 5\n", ["[plant]"]),
    ("plant-unknown-key", '[plant]\nA = [[1.0]]\nB = [[1.0]]\nC = [[1.0]]\nD = [[0.0]]\n', ["[plant]", "D"]),
    ("plant-missing-C", "[plant]\nA = [[1.0]]\nB = [[1.0]]\n", ["[plant]", "C"]),
    ("plant-nan", "[plant]\nA = [[nan]]\nB = [[1.0]]\nC = [[1.0]]\n", ["[plant]", "A"]),
    ("plant-B-rows", "[plant]\nA = [[-1.0, 0.0], [0.0, -2.0]]\nB = [[1.0]]\nC = [[1.0, 0.0]]\n", ["[plant]", "B"]),
    ("plant-sensor-count", "[plant]\nA = [[-1.0]]\nB = [[1.0]]\nC = [[1.0]]\nsensor_names = [\"a\", \"b\"]\n",
     ["[plant]", "sensor_names"]),
    ("forklift-param", 'plant = "forklift"\n[forklift]\nmass = 3\n', ["[plant]", "mass"]),
    ("uncertainty-type", 'uncertainty = "lots"\n', ["[uncertainty]"]),
    ("theta-type", "theta = 3\n", ["[theta]"]),
    ("theta-key", "[theta]\nfreq = 3\n", ["[theta]", "freq"]),
    ("theta-value", '[theta]\namplitude = "big"\n', ["[theta]", "amplitude"]),
    ("reference-type", "reference = 3\n", ["[reference]"]),
    ("reference-missing-value", "[[reference]]\nstart = 1.0\n", ["[reference]", "value"]),
    ("reference-window", "[[reference]]\nstart = 3.0\nend = 1.0\nvalue = 0.1\n", ["[reference]", "end"]),
    ("faults-type", "faults = 3\n", ["[faults]"]),
    ("fault-kind", '[[faults]]\ntype = "explode"\nsensor = "gamma"\n', ["[faults]", "explode"]),
    ("fault-no-sensor", '[[faults]]\ntype = "gain"\ngain = 0.3\n', ["[faults]", "sensor"]),
    ("fault-param", '[[faults]]\ntype = "gain"\nsensor = "gamma"\ngian = 0.3\n', ["[faults]", "gian"]),
    ("fault-window", '[[faults]]\ntype = "gain"\nsensor = "gamma"\nstart = 5.0\nend = 4.0\n', ["[faults]", "end"]),
    ("fault-sensor-name", '[[faults]]\ntype = "gain"\nsensor = "zeta"\n', ["zeta"]),
    ("observer-preset", '[observer]\npreset = "nope"\n', ["[observer]", "nope"]),
    ("observer-type", "observer = 3\n", ["[observer]"]),
    ("controller", 'controller = "pid"\n', ["controller", "pid"]),
    ("monitored-name", 'monitored = ["gamma", "nose"]\n', ["nose"]),
    ("dt-negative", "dt = -1e-3\n", ["dt"]),
    ("dt-string", 'dt = "fast"\n', ["dt"]),
    ("horizon-negative", "horizon = -1.0\n", ["horizon"]),
    ("horizon-inf", "horizon = inf\n", ["horizon"]),
    ("dt-over-horizon", "dt = 1.0\nhorizon = 0.5\n", ["dt", "horizon"]),
    ("T_r-negative", "T_r = -1.0\n", ["T_r"]),
    ("recovery_end", 'recovery_end = "later"\n', ["recovery_end"]),
]


@pytest.mark.parametrize("text, words", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_config_error_names_file_and_key(tmp_path, text, words):
    path = write_toml(tmp_path, text, "bad_case.toml")
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    msg = str(ei.value)
    assert isinstance(ei.value, ValueError) and isinstance(ei.value, ForkliftFTCError)
    assert msg.startswith(str(path)), msg
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


def test_scenario_from_dict_error_names_source():
    with pytest.raises(ConfigError, match=r"^my-source: \[theta\]"):
        scenario_from_dict({"theta": {"amplitude": "x"}}, source="my-source")


def test_scenario_from_dict_rejects_non_table():
    with pytest.raises(ConfigError, match="my-source"):
        scenario_from_dict([1, 2], source="my-source")


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ConfigError, match="cannot read") as ei:
        load_config(path)
    assert str(path) in str(ei.value)


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read") as ei:
        load_config(tmp_path)
    assert str(tmp_path) in str(ei.value)


def test_bad_toml_syntax(tmp_path):
    path = write_toml(tmp_path, "dt = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML") as ei:
        load_config(path)
    assert str(path) in str(ei.value) and "line 1" in str(ei.value)


@pytest.mark.parametrize("table, option", [("observer", "kapa"), ("controller_design", "taux")])
def test_unknown_design_option_is_rejected_at_load(tmp_path, table, option):
    """A misspelt design option fails when the file is read, before any design runs."""
    path = write_toml(tmp_path, f"[{table}]\n{option} = 3\n", "typo.toml")
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    msg = str(ei.value)
    assert msg.startswith(str(path)), msg
    assert option in msg
    assert table.split("_")[0] in msg, msg  # names the table ("observer"/"controller") the option sits in


# --------------------------------------------------------------------------------------------
# named plants: the registry is the only source of the names a file may give
# --------------------------------------------------------------------------------------------

@pytest.fixture
def cart_preset():
    """A named plant "test-cart" with a ``[cart]`` options table (removed after the test)."""
    from forklift_ftc.models.named import NAMED_PLANTS, register_named_plant
    from forklift_ftc.models.plant import LinearPlant

    def build(k=2.0):
        return LinearPlant(A=[[0.0, 1.0], [-k, -3.0]], B=[[0.0], [1.0]], C=np.eye(2), sensor_names=("pos", "vel"),
                           name="cart")

    entry = register_named_plant("test-cart", build, options_key="cart", monitored=("vel",))
    yield entry
    del NAMED_PLANTS["test-cart"]


def test_a_registered_plant_is_a_name_a_file_may_give(cart_preset):
    scn = scenario_from_dict({"plant": "test-cart", "cart": {"k": 5.0}, "controller": "none",
                              "theta": {"enabled": False}}, source="case.toml")
    np.testing.assert_array_equal(scn.plant.A, [[0.0, 1.0], [-5.0, -3.0]])
    assert scn.monitored == ("vel",) and scn.uncertainty is None        # its own set; no realisation, no scale
    with pytest.raises(ConfigError, match=r"case.toml: \[cart\] applies only to plant = 'test-cart', got plant = "
                                          r"'paper'"):
        scenario_from_dict({"plant": "paper", "cart": {}}, source="case.toml")
    with pytest.raises(ConfigError, match=r"\[uncertainty\] a scale applies only to the named plants with a dA/dB "
                                          r"realisation \('paper', 'paper-phys', 'forklift'; "):
        scenario_from_dict({"plant": "test-cart", "uncertainty": 0.1, "controller": "none"}, source="case.toml")
    with pytest.raises(ConfigError, match=r"\[plant\] must be 'paper', 'paper-phys', 'forklift', 'test-cart' or a "
                                          r"\[plant\] table, got 'moon'"):
        scenario_from_dict({"plant": "moon"}, source="case.toml")


def test_unregistered_names_and_tables_are_unknown():
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['cart'\]"):
        scenario_from_dict({"cart": {}}, source="case.toml")
