"""The compiled kernel against the plain-NumPy reference loop, at every step (STYLE habit 3)."""

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.reference import NumpyLoop

from tests.helpers import paper_case


def _kernel_against_numpy(scn, obs, ctrl, *, tol=1e-9):
    """Simulate ``scn`` with the kernel and with the NumPy loop; assert x, u and f_hat equal to
    ``tol`` at every step; return the kernel's result, the loop and its time grid."""
    res = ff.simulate(scn, observer=obs, controller=ctrl)
    ref = NumpyLoop(scn, obs, ctrl)
    t, x, u, fh = ref.run(scn.n_steps)
    for a, b in ((x, res.x), (u, res.u), (fh, res.f_hat)):
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol)
    return res, ref, t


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


@pytest.mark.parametrize("variant", ["ismc", "smc"])
def test_kernel_equals_numpy_reference_from_the_estimate(variant):
    """x_c = x_hat (state_source 'estimate', theory §5.8) on the pendulum with C 3 x 4: the kernel
    equals the NumPy loop to 1e-9 relative at every step, through the flag and T_r."""
    import math

    from forklift_ftc.faults import Bias
    from forklift_ftc.models.literature import ctms_pendulum as pendulum

    pl = pendulum()
    obs = ff.design_observer(pl, ["phi"], dt=1e-3)
    ctrl = ff.design_controller(pl, monitored=["phi"], T_r=2.0, observer=obs, variant=variant)
    assert ctrl.state_source == "estimate"
    scn = ff.Scenario(plant=pl, faults=(Bias("phi", 0.05, start=0.5),), monitored=("phi",), dt=1e-3, horizon=4.0,
                      theta=None, T_r=2.0, reference=(ff.Step(0.0, math.inf, 0.2),), controller=variant)
    res, ref, _ = _kernel_against_numpy(scn, obs, ctrl)
    assert 0.5 < res.flag_times[0] < 2.0
    np.testing.assert_allclose(ref.flag_time, res.flag_times)


@pytest.mark.parametrize("corrected", ["output_estimate", "reconstruction"])
def test_kernel_equals_numpy_reference_with_either_corrected_reading(corrected):
    """The corrected-measurement path on the DC motor (no design preset, C = I): after the flag and
    T_r the corrected sensor reads ``c_i x_hat`` (the default there) or ``y_m - f_hat`` (the
    paper's); the kernel equals the NumPy loop to 1e-9 at every step in both, and they differ."""
    import dataclasses
    import math

    from forklift_ftc.faults import Gain
    from forklift_ftc.models.literature import ctms_dc_motor

    pl = ctms_dc_motor()
    obs = ff.design_observer(pl, ["omega"], dt=1e-3)
    ctrl = ff.design_controller(pl, monitored=["omega"], T_r=1.0, dt=1e-3, corrected_sensor=corrected)
    assert ctrl.state_source == "measurement" and ctrl.corrected_sensor == corrected
    scn = ff.Scenario(plant=pl, faults=(Gain("omega", gain=0.5, start=0.3),), monitored=("omega",), dt=1e-3,
                      horizon=3.0, theta=None, T_r=1.0, reference=(ff.Step(0.0, math.inf, 1.0),))
    res, _, t = _kernel_against_numpy(scn, obs, ctrl)
    assert 0.3 < res.flag_times[0] < 1.0
    swapped = dataclasses.replace(ctrl, corrected_sensor="reconstruction" if corrected == "output_estimate"
                                  else "output_estimate")
    other = ff.simulate(scn, observer=obs, controller=swapped)
    assert np.abs(other.u[t > 1.0] - res.u[t > 1.0]).max() > 1e-9
