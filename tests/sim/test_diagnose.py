"""Log replay (``sim.diagnose``): a full-resolution log replayed through the observer gives the
simulation's reconstruction and flags; shapes are checked."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import DimensionError
from forklift_ftc.sim.diagnose import diagnose

from tests.helpers import MON, paper_case


def test_replay_of_a_full_resolution_log_equals_the_simulation():
    scn = paper_case("S3")
    res = ff.simulate(scn)
    d = diagnose(res.observer, res.y, res.u, theta=scn.theta)
    np.testing.assert_allclose(d.f_hat, res.f_hat, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(d.flag_times, res.flag_times)
    assert d.faulty() == ["delta"]


def test_replay_validates_shapes():
    obs = ff.design_observer(ff.paper.paper_plant(), MON, dt=1e-3)
    with pytest.raises(DimensionError, match="y has shape"):
        diagnose(obs, np.zeros((10, 5)), np.zeros((10, 1)))
    with pytest.raises(DimensionError, match="u has shape"):
        diagnose(obs, np.zeros((10, 6)), np.zeros((9, 1)))
