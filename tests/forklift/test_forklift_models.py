"""The forklift's physical builders (theory §1.1-§1.3): the lateral model, the 6-state plant from
``ForkliftParams``, and their agreement with the printed matrices."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import NonFiniteError, ParameterError
from forklift_ftc.forklift import lateral_matrices

from tests.helpers import eig_match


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
    assert eig_match(np.linalg.eigvals(paper_phys.A), want) < 0.01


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
    assert eig_match(np.linalg.eigvals(lat.A), [-21.89, -2.70, -1.17 + 5.10j, -1.17 - 5.10j]) < 0.01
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
