"""Canonical pole placement: its contract, and the uniqueness that makes designs machine-independent.

A design that moves with the CPU's BLAS kernel is not a unique design.  These tests perturb the
inputs at rounding level (what another kernel does), reorder the poles and rotate the input
space, and require the same gain to 1e-9 relative; none of them pins a gain value.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import place_poles

from forklift_ftc.design.banks import design_bank
from forklift_ftc.design.placement import place
from forklift_ftc.errors import DesignError, ParameterError

from tests.helpers import MON


def _rel(a, b):
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(a), 1e-300))


def _random_plant(seed, n, m):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, n)), rng.standard_normal((n, m))


POLE_SETS = [
    (-1.0, -2.0, -3.0, -4.0, -5.0),
    (-1 + 2j, -1 - 2j, -3.0, -4 + 1j, -4 - 1j),
    (-2.0, -2.0, -3.0, -5.0, -5.0),                 # repeats <= rank(B) = 2
]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("poles", POLE_SETS)
def test_places_the_poles(seed, poles):
    A, B = _random_plant(seed, 5, 2)
    res = place(A, B, poles)
    got = np.sort_complex(np.linalg.eigvals(A - B @ res.K))
    np.testing.assert_allclose(got, np.sort_complex(np.asarray(poles, complex)), atol=1e-7)
    assert res.converged and res.K.shape == (2, 5) and np.isrealobj(res.K)
    # X holds eigenvectors: (A - B K) X = X diag(poles)
    np.testing.assert_allclose((A - B @ res.K) @ res.X, res.X * res.poles[None, :], atol=1e-8)


@pytest.mark.parametrize("seed", range(3))
def test_unique_under_rounding_order_and_input_rotation(seed):
    A, B = _random_plant(seed, 6, 3)
    poles = (-1.0, -1.5, -2.0, -2.5, -3 + 1j, -3 - 1j)
    K = place(A, B, poles).K
    rng = np.random.default_rng(100 + seed)
    A2 = A * (1 + 1e-14 * rng.standard_normal(A.shape))
    assert _rel(K, place(A2, B, poles[::-1]).K) < 1e-9
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))       # another basis of the same input space
    assert _rel(B @ K, (B @ Q) @ place(A, B @ Q, poles).K) < 1e-9


def test_single_input_equals_the_classical_gain():
    A, B = _random_plant(7, 4, 1)
    poles = (-1.0, -2.0, -3 + 1j, -3 - 1j)
    np.testing.assert_allclose(place(A, B, poles).K, place_poles(A, B, poles).gain_matrix, rtol=1e-8)


def test_redundant_inputs_give_the_minimum_norm_gain():
    A, B = _random_plant(3, 4, 2)
    Bd = np.hstack([B, B[:, :1]])                          # third input duplicates the first
    poles = (-1.0, -2.0, -3.0, -4.0)
    K = place(A, Bd, poles).K
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A - Bd @ K).real), sorted(poles), atol=1e-8)
    np.testing.assert_allclose(K, np.linalg.pinv(Bd) @ Bd @ K, atol=1e-10)   # K in the row space of Bd
    assert _rel(Bd @ K, B @ place(A, B, poles).K) < 1e-9


def test_full_input_keeps_modes_on_the_axes():
    """Where B reaches every state, the modes stay on the state axes: the decoupled gain."""
    A = np.diag([-1.0, 1.0])
    K = place(A, np.eye(2), (-9.0, -8.0)).K
    np.testing.assert_allclose(K, np.diag([8.0, 9.0]), atol=1e-12)


def test_placement_errors():
    A, B = _random_plant(1, 3, 1)
    with pytest.raises(ParameterError, match="repeats 2 times but rank"):
        place(A, B, (-1.0, -1.0, -2.0))
    with pytest.raises(ParameterError, match="conjugate pairs"):
        place(A, B, (-1 + 1j, -2.0, -3.0))
    with pytest.raises(ParameterError, match="need n = 3 poles"):
        place(A, B, (-1.0, -2.0))
    with pytest.raises(ParameterError, match="B must have 3 rows"):
        place(A, B.T, (-1.0, -2.0, -3.0))
    with pytest.raises(DesignError, match="cannot be placed"):            # x2 is not reachable
        place(np.diag([1.0, 2.0]), np.array([[1.0], [0.0]]), (-1.0, -2.0))


def test_dedicated_bank_gains_are_unique(paper):
    """The observers whose placement has the most freedom (one monitored sensor, five healthy)."""
    base = design_bank(paper, MON, scheme="dedicated", dt=1e-3)
    rng = np.random.default_rng(5)
    A2 = paper.A * (1 + 1e-14 * rng.standard_normal(paper.A.shape))
    pert = design_bank(paper.replace(A=A2), MON, scheme="dedicated", dt=1e-3,
                       poles=tuple(reversed((-8.0, -9.0, -10.0, -11.0, -12.0, -13.0))))
    for a, b in zip(base.members, pert.members):
        # DOS[gamma] has a flat optimum (a continuum of equally conditioned eigenvector sets): the
        # iteration stops on it within ~1e-9 of the same point (measured 1e-11 .. 7e-9)
        assert _rel(a.observer.L, b.observer.L) < 1e-7, a.name
        np.testing.assert_allclose(a.dc_gain, b.dc_gain, rtol=1e-8, atol=1e-9)
