"""One evaluation of theta(t) and H theta(t) (``sim.scenario.theta_values``, ``Theta.values``,
``known_disturbance``): the record, the NumPy loop and the log diagnoses call it; the compiled
kernels keep their own copy (numba cannot call it), which must equal it."""

from __future__ import annotations

import math

import numpy as np

import forklift_ftc as ff
from forklift_ftc.reference import NumpyLoop
from forklift_ftc.sim.scenario import known_disturbance, theta_values

from tests.helpers import TOL


def test_theta_values_is_the_formula():
    tab = np.array([[0.1, 2.0, 3.0, 0.5], [-1.0, 0.5, 7.0, 0.0]])
    t = np.array([0.0, 0.25, 1.0])
    want = np.array([[b + a * math.sin(w * tt + ph) for b, a, w, ph in tab] for tt in t])
    np.testing.assert_allclose(theta_values(tab, t), want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(theta_values(tab, 0.25), want[1], rtol=0, atol=1e-15)      # a scalar t: (d,)
    th = ff.Theta(amplitude=2.0, omega=3.0, phase=0.5, bias=0.1)
    np.testing.assert_array_equal(th.values(t, 2), theta_values(th.table(2), t))


def test_known_disturbance_is_zero_without_theta_or_in_mode_2(paper):
    t = np.linspace(0.0, 1.0, 5)
    assert known_disturbance(paper, None, t).shape == (5, paper.n_sensors)
    assert not known_disturbance(paper, None, t).any() and not known_disturbance(paper, ff.Theta(), t, 2).any()
    np.testing.assert_array_equal(known_disturbance(paper, ff.Theta(), t),
                                  ff.Theta().values(t, paper.n_disturbances) @ paper.H.T)


def test_the_kernel_record_and_the_numpy_loop_see_the_same_theta(s1_runs):
    """The scalar kernel's measurement ``y = C x + f + H theta`` holds with this ``H theta`` at
    every logged step (the lanes equal the scalar kernel: tests/runtime/test_engine_structure.py
    checks the same on runs with a shared theta), and the record's and the NumPy loop's theta
    are this one."""
    res, _ = s1_runs
    scn = res.scenario
    pl = scn.plant
    Hth = known_disturbance(pl, scn.theta, res.t)
    assert np.abs(Hth).max() > 0.1                                          # theta is on in S1
    np.testing.assert_allclose(res.y - res.x @ pl.C.T - res.f, Hth, rtol=0, atol=TOL)
    np.testing.assert_array_equal(res.theta() @ pl.H.T, Hth)
    ref = NumpyLoop(scn, res.observer, res.controller)
    for k in (0, 1234, res.t.size - 1):
        np.testing.assert_allclose(ref.theta(res.t[k]), res.theta()[k], rtol=0, atol=1e-15)
