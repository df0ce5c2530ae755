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
    # the event timeline (theory §4.6.1) goes on after the latch: S3's bias of 0.06 from 4 s, none from
    # 10 s, 0.09 from 12 s gives two events; the first starts at the latch, the first ends by the
    # release rule (|f_hat| < release J for hold) once the bias is gone
    ev = [e.to_dict() for e in d.events]
    assert [(e["sensor"], e["cause"]) for e in ev] == [("delta", "threshold")] * 2
    assert ev[0]["onset_s"] == d.flag_times[2]
    assert 10.0 + d.rule.hold <= ev[0]["end_s"] <= 10.0 + d.rule.hold + 0.1
    assert 12.0 < ev[1]["onset_s"] < 12.0 + 2 * d.rule.T_d + 0.01 and ev[1]["end_s"] is None


def test_replay_validates_shapes():
    obs = ff.design_observer(ff.paper.paper_plant(), MON, dt=1e-3)
    with pytest.raises(DimensionError, match="y has shape"):
        diagnose(obs, np.zeros((10, 5)), np.zeros((10, 1)))
    with pytest.raises(DimensionError, match="u has shape"):
        diagnose(obs, np.zeros((10, 6)), np.zeros((9, 1)))
