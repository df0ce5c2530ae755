"""The printed plant of the paper (theory §1.3-§1.4): its unstable eigenvalue, the physical
variant A_phys, the output disturbance H and the uncertainty realisation."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff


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
