"""Plant models (theory §1): the physical builders reproduce the printed matrices, LinearPlant
validates its input with specific errors, and python-control interop round-trips."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import (ArgumentTypeError, DimensionError, ForkliftFTCError, NonFiniteError,
                                 ParameterError, UnknownNameError)
from forklift_ftc.forklift import lateral_matrices


def _match_eigs(got, want):
    """Largest distance in the best one-to-one matching of two eigenvalue sets."""
    from scipy.optimize import linear_sum_assignment

    got, want = np.asarray(got, dtype=complex), np.asarray(want, dtype=complex)
    assert got.shape == want.shape
    cost = np.abs(got[:, None] - want[None, :])
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].max())


# ----------------------------------------------------------------------------------------------
# physical model vs printed matrices
# ----------------------------------------------------------------------------------------------

def test_forklift_plant_reproduces_printed_A_and_B(paper):
    fp = ff.forklift.forklift_plant(ff.forklift.ForkliftParams())
    # theory §1.1: the printed A is reproduced to 5e-5 (the rounding of its printed digits)
    assert np.max(np.abs(fp.A - paper.A)) <= 1e-4
    assert np.array_equal(fp.B, paper.B)          # B = 98.8506 e6 exactly (theory §1.3)
    assert np.array_equal(fp.C, np.eye(6))
    assert fp.state_names == paper.state_names == ("gamma", "beta", "psi", "p", "delta", "delta_dot")


def test_physical_aligning_sign_gives_hurwitz_A_phys(paper_phys):
    fp = ff.forklift.forklift_plant(aligning_sign=-1)
    assert np.max(np.abs(fp.A - paper_phys.A)) <= 1e-4
    assert np.linalg.eigvals(fp.A).real.max() < 0
    assert np.linalg.eigvals(paper_phys.A).real.max() < 0
    # theory §1.3: eig(A_phys) = -21.52, -3.25, -1.14 +/- 5.07j, -0.83 +/- 0.74j (2 decimals)
    want = [-21.52, -3.25, -1.14 + 5.07j, -1.14 - 5.07j, -0.83 + 0.74j, -0.83 - 0.74j]
    assert _match_eigs(np.linalg.eigvals(paper_phys.A), want) < 0.01


def test_physical_variant_only_flips_row6_aligning_terms(paper, paper_phys):
    diff = paper.A - paper_phys.A
    mask = np.zeros((6, 6), bool)
    mask[5, [0, 1, 4]] = True
    assert np.all(diff[~mask] == 0)
    np.testing.assert_array_equal(paper_phys.A[5, [0, 1, 4]], -paper.A[5, [0, 1, 4]])


def test_printed_A_has_unstable_eigenvalue_0625(paper):
    eig = np.linalg.eigvals(paper.A)
    # theory §1.3: the printed sign s = +1 gives the open-loop eigenvalue +0.625
    assert np.min(np.abs(eig - 0.625)) < 5e-4
    assert np.sum(eig.real > 0) == 1


def test_lateral_model_solves_M1_A4_equals_M2():
    params = ff.forklift.ForkliftParams()
    M1, M2, M3 = lateral_matrices(params)
    lat = ff.forklift.lateral_model(params)
    assert lat.A.shape == (4, 4) and lat.B.shape == (4, 1)
    np.testing.assert_allclose(M1 @ lat.A, M2, rtol=0, atol=1e-9 * np.abs(M2).max())
    np.testing.assert_allclose(M1 @ lat.B, M3, rtol=0, atol=1e-9 * np.abs(M3).max())
    # kinematic row psi' = p
    np.testing.assert_allclose(lat.A[2], [0, 0, 0, 1], atol=1e-12)


def test_lateral_model_checks_of_spec_1_2():
    lat = ff.forklift.lateral_model()
    # theory §1.2: eig(A4) = {-21.89, -2.70, -1.17 +/- 5.10j}
    assert _match_eigs(np.linalg.eigvals(lat.A), [-21.89, -2.70, -1.17 + 5.10j, -1.17 - 5.10j]) < 0.01
    # theory §1.2: DC gains per rad of delta: gamma 2.238, beta -0.157, psi 0.321
    dc = -np.linalg.solve(lat.A, lat.B).ravel()
    np.testing.assert_allclose(dc[:3], [2.238, -0.157, 0.321], atol=1.5e-3)


def test_forklift_plant_rows_1_to_4_are_the_lateral_model():
    params = ff.forklift.ForkliftParams()
    lat = ff.forklift.lateral_model(params)
    fp = ff.forklift.forklift_plant(params)
    np.testing.assert_allclose(fp.A[:4, :4], lat.A, atol=1e-12)
    np.testing.assert_allclose(fp.A[:4, 4], lat.B[:, 0], atol=1e-12)
    assert fp.A[4, 5] == 1.0 and np.count_nonzero(fp.A[4]) == 1


def test_forklift_plant_rejects_bad_aligning_sign():
    with pytest.raises(ParameterError, match="aligning_sign"):
        ff.forklift.forklift_plant(aligning_sign=0.5)


def test_forklift_params_validation():
    with pytest.raises(ParameterError, match="M"):
        ff.forklift.ForkliftParams(M=-1.0)
    with pytest.raises(ParameterError, match="Ms"):
        ff.forklift.ForkliftParams(Ms=6000.0)         # Ms > M
    with pytest.raises(ParameterError, match="wheelbase"):
        ff.forklift.ForkliftParams().replace(wheelbase=2.0)
    with pytest.raises(NonFiniteError, match="v"):
        ff.forklift.ForkliftParams(v=float("nan"))
    assert ff.forklift.ForkliftParams().replace(v=3.0).v == 3.0


def test_paper_uncertainty_realisation():
    unc = ff.paper.paper_uncertainty()
    # theory §1.4: ||dA|| = ||dB|| = 0.1, kinematic rows 3 and 5 unperturbed
    assert np.linalg.norm(unc.dA, 2) == pytest.approx(0.1)
    assert np.linalg.norm(unc.dB, 2) == pytest.approx(0.1)
    assert np.all(unc.dA[[2, 4]] == 0) and np.all(unc.dB[[2, 4]] == 0)
    np.testing.assert_array_equal(np.diag(unc.dA), 0.1 * np.array([1, -1, 0, 1, 0, 0]))


def test_paper_H_is_the_output_disturbance(paper):
    np.testing.assert_array_equal(paper.H.ravel(), [0.2, 0.02, 0, 0.04, 0.3, 0])   # theory §1.4
    assert paper.n_disturbances == 1
    assert ff.paper.paper_plant(H=None).n_disturbances == 0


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
