"""The compiled kernel against the plain-NumPy reference loop, at every step (STYLE habit 3)."""

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.reference import NumpyLoop

from tests.helpers import paper_case


@pytest.mark.parametrize("name,variant", [("S1", "ismc"), ("S3", "smc"), ("S6", "ismc"), ("S5", "noftc")])
def test_kernel_equals_numpy_reference(name, variant):
    scn = paper_case(name, horizon=10.0, controller=variant)
    res = ff.simulate(scn)
    ref = NumpyLoop(scn, res.observer, res.controller)
    t, x, u, fh = ref.run(scn.n_steps)
    np.testing.assert_allclose(t, res.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x, res.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(u, res.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fh, res.f_hat, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(np.isnan(ref.flag_time), np.isnan(res.flag_times))
    np.testing.assert_allclose(ref.flag_time[~np.isnan(ref.flag_time)], res.flag_times[~np.isnan(res.flag_times)])


def test_open_loop_equals_numpy_reference():
    pl = ff.LinearPlant(A=[[-1.0, 2.0], [-3.0, -4.0]], B=[[0.0], [1.0]], C=[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    scn = ff.Scenario(plant=pl, monitored=["y1"], controller=None, theta=None, horizon=3.0, dt=1e-3,
                      reference=(ff.Step(0.0, 2.0, 1.0),), faults=(ff.faults.Bias("y1", value=0.2, start=1.0),))
    obs = ff.design_observer(pl, ["y1"], dt=1e-3, poles=(-8.0, -9.0))
    res = ff.simulate(scn, observer=obs)
    t, x, u, fh = NumpyLoop(scn, obs, None).run(scn.n_steps)
    np.testing.assert_allclose(x, res.x, atol=1e-10)
    np.testing.assert_allclose(fh, res.f_hat, atol=1e-10)
