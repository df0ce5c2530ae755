"""Plant models (theory §1): LinearPlant validates its input with specific errors, and
python-control interop round-trips.  The forklift's builders: tests/forklift/test_forklift_models.py."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import (ArgumentTypeError, DimensionError, ForkliftFTCError, NonFiniteError,
                                 ParameterError, UnknownNameError)


# ----------------------------------------------------------------------------------------------
# LinearPlant validation
# ----------------------------------------------------------------------------------------------

def _ok():
    return dict(A=np.eye(2), B=np.ones((2, 1)), C=np.eye(2))


@pytest.mark.parametrize("changes, exc, word", [
    (dict(A=np.ones((2, 3))), DimensionError, "A"),
    (dict(B=np.ones((3, 1))), DimensionError, "B"),
    (dict(C=np.ones((2, 3))), DimensionError, "C"),
    (dict(H=np.ones((3, 1))), DimensionError, "H"),
    (dict(A=[[1.0, np.nan], [0.0, 1.0]]), NonFiniteError, "A"),
    (dict(A=[[1.0, np.inf], [0.0, 1.0]]), NonFiniteError, "A"),
    (dict(B=[[np.nan], [0.0]]), NonFiniteError, "B"),
    (dict(sensor_names=("a",)), DimensionError, "sensor_names"),
    (dict(sensor_names=("a", "a")), ParameterError, "sensor_names"),
    (dict(state_names=("x", "y", "z")), DimensionError, "state_names"),
    (dict(input_names=("u", "v")), DimensionError, "input_names"),
    (dict(A="not a matrix"), ArgumentTypeError, "A"),
    (dict(A=np.zeros((0, 0)), B=np.zeros((0, 1)), C=np.zeros((1, 0))), DimensionError, "A"),
])
def test_linear_plant_validation(changes, exc, word):
    kw = _ok()
    kw.update(changes)
    with pytest.raises(exc) as info:
        ff.LinearPlant(**kw)
    assert isinstance(info.value, ForkliftFTCError)
    assert word in str(info.value)


def test_non_finite_error_names_the_entry():
    with pytest.raises(NonFiniteError, match=r"A.*\(0, 1\)"):
        ff.LinearPlant(A=[[1.0, np.nan], [0.0, 1.0]], B=[[0.0], [1.0]], C=np.eye(2))


def test_unknown_sensor_name(paper):
    with pytest.raises(UnknownNameError) as info:
        paper.sensor_index("gyro")
    msg = str(info.value)
    assert "gyro" in msg and "gamma" in msg          # names the bad and the known sensors
    assert not msg.startswith("'")                   # not KeyError-quoted
    with pytest.raises(UnknownNameError, match="out of range"):
        paper.sensor_index(6)
    assert paper.sensor_index("delta") == 4 and paper.sensor_index(3) == 3


def test_linear_plant_copies_and_freezes_input():
    A = np.array([[0.0, 1.0], [-2.0, -3.0]])
    pl = ff.LinearPlant(A=A, B=[0.0, 1.0], C=np.eye(2))
    A[0, 0] = 99.0
    assert pl.A[0, 0] == 0.0                          # a copy, not a view
    assert pl.B.shape == (2, 1)                       # 1-D B taken as a column
    with pytest.raises(ValueError):
        pl.A[0, 0] = 1.0                              # read-only
    assert pl.sensor_names == ("y1", "y2") and pl.state_names == ("x1", "x2")
    assert pl.replace(name="other").name == "other"
    with pytest.raises(DimensionError):
        pl.replace(C=np.eye(3))


# ----------------------------------------------------------------------------------------------
# python-control interop
# ----------------------------------------------------------------------------------------------

def test_statespace_round_trip(paper):
    control = pytest.importorskip("control")
    sys = paper.to_statespace()
    assert isinstance(sys, control.StateSpace)
    np.testing.assert_array_equal(sys.A, paper.A)
    np.testing.assert_array_equal(sys.B, paper.B)
    np.testing.assert_array_equal(sys.C, paper.C)
    assert np.all(np.asarray(sys.D) == 0)
    assert list(sys.output_labels) == list(paper.sensor_names)
    back = ff.LinearPlant.from_statespace(sys, H=paper.H)
    np.testing.assert_array_equal(back.A, paper.A)
    np.testing.assert_array_equal(back.B, paper.B)
    np.testing.assert_array_equal(back.C, paper.C)
    np.testing.assert_array_equal(back.H, paper.H)
    assert back.state_names == paper.state_names
    assert back.input_names == paper.input_names
    assert back.sensor_names == paper.sensor_names
    assert back.name == paper.name


def test_from_statespace_plain_system():
    control = pytest.importorskip("control")
    sys = control.ss([[0.0, 1.0], [-2.0, -3.0]], [[0.0], [1.0]], np.eye(2), np.zeros((2, 1)))
    pl = ff.LinearPlant.from_statespace(sys, sensor_names=("pos", "vel"))
    assert pl.n_states == 2 and pl.n_inputs == 1 and pl.n_sensors == 2
    assert pl.sensor_names == ("pos", "vel")
    np.testing.assert_array_equal(pl.A, sys.A)


def test_from_statespace_rejects_feedthrough_and_discrete_time():
    control = pytest.importorskip("control")
    with pytest.raises(DimensionError, match="D"):
        ff.LinearPlant.from_statespace(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.5]]))
    with pytest.raises(ArgumentTypeError, match="continuous"):
        ff.LinearPlant.from_statespace(control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], dt=0.1))
    with pytest.raises(ArgumentTypeError, match="StateSpace"):
        ff.LinearPlant.from_statespace("not a system")
