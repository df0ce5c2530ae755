"""Batch engine and real-time stepper: batch == single runs, stepper == kernel,
no allocation per real-time call, a diverging run flagged without stopping the others."""

import tracemalloc

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import ParameterError
from forklift_ftc.faults import Gain, Noise, Stuck
from forklift_ftc.realtime import RealtimeFTC
from forklift_ftc.sim.batch import simulate_batch

from tests.helpers import DT, assert_same_run, paper_case


def _batch_scenarios():
    base = paper_case("S1", horizon=6.0)
    return [base,
            base.replace(faults=(Stuck("p", value=0.04, start=4.0), Noise("delta", sd=0.002, start=1.0, seed=3))),
            base.replace(faults=(Gain("gamma", gain=0.5, start=3.0),), horizon=4.5),
            base.replace(faults=(), uncertainty=None, theta=None, controller="smc"),
            paper_case("S3", horizon=6.0, controller="noftc")]


def test_batch_equals_single_runs_to_the_bit():
    scns = _batch_scenarios()
    batch = simulate_batch(scns, log_every=7)
    for s, b in zip(scns, batch):
        a = ff.simulate(s, log_every=7)
        assert b.status == a.status == "ok"
        assert_same_run(b, a, atol=0)
        assert b.final_state.k == s.n_steps


def test_a_batch_packs_each_design_once_and_every_run_as_packed_alone():
    """pack_run's ``designs`` dict (one batch's): the design part of P is packed once per design,
    dt, discretisation and observe, and each run's P is bit-equal to its packing alone; a run's P
    is its own copy."""
    from forklift_ftc.runtime.layout import RUN_BLOCKS
    from forklift_ftc.sim.simulate import pack_run, resolve_designs

    base = paper_case("S1", horizon=1.0)
    obs, ctrl = resolve_designs(base, None, None)
    obs_smc, ctrl_smc = resolve_designs(base.replace(controller="smc"), None, None)
    runs = [(base, obs, ctrl, True),
            (base.replace(faults=(Gain("gamma", gain=0.5, start=0.3),), uncertainty=None, theta=ff.Theta(amplitude=2.0)),
             obs, ctrl, True),
            (base.replace(reference=(ff.Step(0.2, 1.0, 0.1),)), obs, ctrl, True),
            (base.replace(discretisation="euler"), obs, ctrl, True),
            (base, obs, ctrl, False),
            (base.replace(controller="smc"), obs_smc, ctrl_smc, True)]
    cache = {}
    packed = [pack_run(s, o, c, observe=ob, nf=2, ns=2, designs=cache) for s, o, c, ob in runs]
    for (s, o, c, ob), sp in zip(runs, packed):
        alone = pack_run(s, o, c, observe=ob, nf=2, ns=2)
        assert np.array_equal(sp.P, alone.P, equal_nan=True)
    assert len(cache) == 4                     # (obs, ctrl) exact and euler, observe off, the SMC pair
    assert not np.array_equal(packed[0].P, packed[1].P)          # the run blocks differ
    lay = packed[0].layout
    run_part = np.zeros(lay.nP, dtype=bool)
    for name in RUN_BLOCKS:
        run_part[lay.P_slices[name]] = True
    assert np.array_equal(packed[0].P[~run_part], packed[1].P[~run_part])   # the design part is shared
    packed[0].P[:] = 7.0                       # a run's P is a copy: the next run of that design is not
    again = pack_run(base, obs, ctrl, nf=2, ns=2, designs=cache)
    assert np.array_equal(again.P, pack_run(base, obs, ctrl, nf=2, ns=2).P, equal_nan=True)


def test_batch_is_independent_of_thread_count():
    scns = _batch_scenarios()
    one = simulate_batch(scns, log_every=50, threads=1)
    two = simulate_batch(scns, log_every=50)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a.x, b.x)


def test_diverging_run_is_flagged_and_the_others_finish():
    # an unstable open-loop plant driven by a constant input diverges; the stable ones do not
    unstable = ff.LinearPlant(A=[[2.0, 0.0], [0.0, 1.0]], B=[[1.0], [1.0]], C=np.eye(3, 2) + np.eye(3, 2, -1))
    stable = unstable.replace(A=[[-2.0, 0.0], [0.0, -1.0]])
    mk = lambda pl: ff.Scenario(plant=pl, monitored=["y1"], controller=None, theta=None, horizon=10.0, dt=DT,
                                reference=(ff.Step(0.0, 10.0, 1.0),))
    obs_u = ff.design_observer(unstable, ["y1"], dt=DT, poles=(-8.0, -9.0))
    obs_s = ff.design_observer(stable, ["y1"], dt=DT, poles=(-8.0, -9.0))
    res = simulate_batch([mk(stable), mk(unstable), mk(stable)], observers=[obs_s, obs_u, obs_s],
                         controllers=[None] * 3, log_every=10)
    assert [r.status for r in res] == ["ok", "diverged", "ok"]
    assert res[1].final_state.k < res[0].final_state.k == 10000
    assert res[1].t[-1] < 10.0


def test_batch_validation():
    with pytest.raises(ParameterError, match="at least one"):
        simulate_batch([])
    s1 = paper_case("S1", horizon=1.0)
    with pytest.raises(ParameterError, match="share dt"):
        simulate_batch([s1, s1.replace(dt=5e-4)])
    with pytest.raises(ParameterError, match="monitored"):
        simulate_batch([s1, s1.replace(monitored=("gamma", "p"))])


@pytest.mark.compile
def test_realtime_stepper_equals_the_kernel_at_every_step():
    scn = paper_case("S8")
    res = ff.simulate(scn)
    rt = RealtimeFTC.from_scenario(scn, res.observer, res.controller)
    Y = np.ascontiguousarray(res.y)
    U, F, FL = np.zeros_like(res.u), np.zeros_like(res.f_hat), np.zeros_like(res.flags)
    for k in range(len(res.t)):
        U[k] = rt.step(Y[k], k * DT)
        F[k], FL[k] = rt.f_hat, rt.flags
    np.testing.assert_array_equal(U, res.u)
    np.testing.assert_array_equal(F, res.f_hat)
    np.testing.assert_array_equal(FL, res.flags)
    np.testing.assert_array_equal(rt.flag_times, res.flag_times)


@pytest.mark.compile
def test_realtime_step_allocates_nothing():
    scn = paper_case("S1")
    obs = ff.design_observer(scn.plant, scn.monitored, dt=DT)
    ctrl = ff.design_controller(scn.plant, monitored=scn.monitored)
    rt = RealtimeFTC.from_scenario(scn, obs, ctrl)
    y = rt.check_sample(np.full(6, 0.01))
    warm, traced, timed = ([k * DT for k in range(a, b)] for a, b in ((0, 2000), (2000, 2100), (2100, 20000)))
    for t in warm:                           # warm-up
        rt.step(y, t)
    tracemalloc.start()
    for t in traced:                         # the first traced calls set up tracing itself
        rt.step(y, t)
    tracemalloc.reset_peak()
    before = tracemalloc.get_traced_memory()[0]
    for t in timed:
        rt.step(y, t)
    after, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # 17900 calls: any per-call allocation of even one small object would show as > 100 kB
    assert after - before < 1000, (before, after)
    assert peak - before < 1000, (before, peak)


@pytest.mark.compile
def test_realtime_reset_and_latches():
    scn = paper_case("S2", horizon=6.0)
    res = ff.simulate(scn)
    rt = RealtimeFTC.from_scenario(scn, res.observer, res.controller)
    Y = np.ascontiguousarray(res.y)
    for k in range(len(res.t)):
        rt.step(Y[k], k * DT)
    assert rt.flags.tolist() == [0.0, 1.0, 0.0]
    rt.reset_latches()
    assert rt.flags.tolist() == [0.0, 0.0, 0.0] and np.all(np.isnan(rt.flag_times))
    rt.reset()
    for k in range(len(res.t)):
        rt.step(Y[k], k * DT)
    np.testing.assert_array_equal(rt.flag_times, res.flag_times)
    with pytest.raises(ff.DimensionError, match="shape"):
        rt.check_sample(np.zeros(5))


def test_batch_engine_auto_takes_the_lanes_from_the_threshold_on(monkeypatch):
    """engine="auto" (the default): the scalar engine below AUTO_SIMD_STEPS simulated steps (bit-equal
    to single runs), the lane engine from it on (here stopped at its kernel's compile)."""
    import forklift_ftc as ff
    from forklift_ftc.runtime import batch_kernel as BK
    from forklift_ftc.sim import batch as B
    from tests.helpers import paper_case

    scn = paper_case("S1").replace(horizon=0.05)
    a = B.simulate_batch([scn, scn], log_every=5)[0]
    b = ff.simulate(scn, log_every=5)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.f_hat, b.f_hat)

    class Compiled(Exception):
        pass

    def stop(*args, **kw):
        raise Compiled

    monkeypatch.setattr(BK, "kernel_for", stop)
    monkeypatch.setattr(B, "AUTO_SIMD_STEPS", 2 * scn.n_steps)
    with pytest.raises(Compiled):
        B.simulate_batch([scn, scn], log_every=5)
    B.simulate_batch([scn], log_every=5)              # one run: below the threshold, scalar
