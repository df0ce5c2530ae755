"""The generated lane kernels on plants other than the paper's: a two-input plant with a shared
theta, and the estimate state source (theory §5.8) compiled in or selected per lane.

Contracts: a run equals the scalar kernel's run to rounding (flags and flag times exactly).  Split
from test_engine_structure.py so that the two files' kernel compiles run on separate workers.
"""

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.faults import Bias
from forklift_ftc.runtime import batch_kernel as BK
from forklift_ftc.runtime.schema import CP_XHAT
from forklift_ftc.sim.simulate import pack_run
from forklift_ftc.sim.batch import simulate_batch

from tests.helpers import RUN_FIELDS, assert_same_run, quadruple_tank


def _quadruple_tank():
    """Johansson's quadruple tank at P- (2 pumps, 4 levels), with an output disturbance on h1 and h3."""
    pl = quadruple_tank().replace(H=[[0.1], [0.0], [0.05], [0.0]])
    ctrl = ff.design_controller(pl, monitored=["h3"], reference_poles=(-0.1, -0.12, -0.14, -0.16),
                                error_poles=(-0.3, -0.35, -0.4, -0.45), tracked=("h1", "h2"), T_r=30.0,
                                tau=0.05, kappa_th=0.01)
    obs = ff.design_observer(pl, ["h3"], dt=1e-2, poles=(-1.0, -1.1, -1.2, -1.3), kappa=5.0)
    return pl, obs, ctrl


@pytest.mark.compile
def test_two_input_plant_batch_and_one_lane_equal_scalar():
    """A plant with two inputs (||sigma|| a square root, two surface integrals) and a shared
    theta through H: the simd batch and the one-lane engine equal the scalar kernel to rounding,
    relative to max(1, |v|).  This loop amplifies rounding more than the paper's (see
    ``simulate``'s ``engine``): measured 9e-12 in x and 1.2e-10 in u, whose switching term
    multiplies sigma's rounding (4e-15) by about ||(Ss B)^-1|| gain / sigma0, some 1e4 here; the
    NumPy reference differs from the scalar kernel by 1.5e-12 in x on the same run."""
    pl, obs, ctrl = _quadruple_tank()
    base = ff.Scenario(plant=pl, monitored=["h3"], controller="ismc", theta=ff.Theta(amplitude=0.2, omega=0.05),
                       horizon=60.0, dt=1e-2, T_r=30.0,
                       reference=(ff.Step(5.0, 60.0, 1.0, 0), ff.Step(5.0, 60.0, 0.5, 1)))
    scns = [base.replace(faults=(Bias("h3", v, start=20.0),)) for v in (0.5, -0.3, 0.2)]

    def close(a, b):
        """``b`` equals the scalar run ``a`` to 1e-10 (u: 1e-9) relative to max(1, |a|)."""
        assert_same_run(b, a, atol=1e-10, relative=True, fields=tuple(f for f in RUN_FIELDS if f != "u"))
        assert_same_run(b, a, atol=1e-9, relative=True, fields=("u",))

    for s, b in zip(scns, simulate_batch(scns, observers=[obs] * 3, controllers=[ctrl] * 3, log_every=3,
                                         engine="simd")):
        a = ff.simulate(s, observer=obs, controller=ctrl, log_every=3)
        close(a, b)
        assert a.flag_times[0] == pytest.approx(20.0, abs=0.5)         # the bias on h3 is flagged
    close(ff.simulate(scns[0], observer=obs, controller=ctrl, log_every=3),
          ff.simulate(scns[0], observer=obs, controller=ctrl, log_every=3, engine="simd"))


@pytest.mark.compile
def test_estimate_state_source_lane_kernel_equals_scalar():
    """x_c = x_hat (theory §5.8) in the generated lane kernel: compiled in where every run shares
    it (the pendulum, one lane), a per-lane select where a batch mixes it with the corrected
    measurement (the DC motor, C = I); both equal the scalar kernel to rounding, 1e-9 relative as
    the NumPy reference: these loops amplify rounding (the unstable pendulum: 7e-12 in u over 2000
    steps; the DC motor's u of 110 V through the surface gain: 1e-11 with the batch structure,
    1.4e-10 with none, where the NumPy loop and the scalar kernel differ by 1.2e-10 already with
    the corrected measurement); flags and flag times exactly."""
    from forklift_ftc.models.literature import ctms_dc_motor, ctms_pendulum as pendulum

    pl = pendulum()
    obs = ff.design_observer(pl, ["phi"], dt=1e-3)
    ctrl = ff.design_controller(pl, monitored=["phi"], T_r=1.0, observer=obs)
    scn = ff.Scenario(plant=pl, faults=(Bias("phi", 0.05, start=0.3),), monitored=("phi",), dt=1e-3, horizon=2.0,
                      theta=None, T_r=1.0, reference=(ff.Step(0.0, math.inf, 0.2),))
    assert_same_run(ff.simulate(scn, observer=obs, controller=ctrl, engine="simd"),
                    ff.simulate(scn, observer=obs, controller=ctrl), atol=1e-9, relative=True)
    dc = ctms_dc_motor()
    obs = ff.design_observer(dc, ["omega"], dt=1e-3)
    ctrls = [ff.design_controller(dc, monitored=["omega"], T_r=1.0, state_source=s, observer=obs)
             for s in ("measurement", "estimate", "estimate")]
    scns = [ff.Scenario(plant=dc, faults=(Bias("omega", b, start=0.3),), monitored=("omega",), dt=1e-3, horizon=2.0,
                        theta=None, T_r=1.0, reference=(ff.Step(0.0, math.inf, 1.0),)) for b in (0.05, 0.05, -0.1)]
    batch = simulate_batch(scns, observers=[obs] * 3, controllers=ctrls, log_every=1, engine="simd")
    for s, c, b in zip(scns, ctrls, batch):
        assert_same_run(b, ff.simulate(s, observer=obs, controller=c), atol=1e-9, relative=True)
    assert not np.allclose(batch[0].u, batch[1].u)
    I, lanes, shared = _batch_layout_and_structure(scns, obs, ctrls)
    src = BK.generate_source(I, lanes, shared)
    rows = BK.buffer_rows(I)
    xhat = rows["P"] + pack_run(scns[0], obs, ctrls[0]).layout.P_slices["cp"].start + CP_XHAT
    assert f"Bc[{xhat * lanes} + l]" in src       # the mixed batch reads x_c's source per lane


def _batch_layout_and_structure(scns, obs, ctrls):
    from forklift_ftc.sim.simulate import pack_run

    specs = [pack_run(s, obs, c) for s, c in zip(scns, ctrls)]
    I = specs[0].layout.I
    return I, BK.LANES, BK.batch_structure(np.array([sp.P for sp in specs]), BK.literal_classes(I))


def test_the_gains_and_the_state_update_share_a_lane_loop_only_where_they_commute():
    """The generator fuses the gains' adaptation into the update's lane loop only where neither
    body writes a buffer row the other reads or writes and their names are disjoint; S1's kernel
    is fused, and fused or not its batch equals the scalar kernel (the lane tests above)."""
    ok = BK.bodies_commute(["v1 = Bc[16 + l]", "Bc[32 + l] = v1"], ["v2 = (Bc[48 + l] == Bc[0])", "Bc[64 + l] = v2"])
    assert ok
    assert not BK.bodies_commute(["v1 = Bc[16 + l]", "Bc[32 + l] = v1"], ["v2 = Bc[32 + l]", "Bc[64 + l] = v2"])
    assert not BK.bodies_commute(["v1 = Bc[16 + l]", "Bc[32 + l] = v1"], ["v2 = Bc[48 + l]", "Bc[16 + l] = v2"])
    assert not BK.bodies_commute(["Bc[32 + l] = 1.0"], ["Bc[32 + l] = 2.0"])
    assert not BK.bodies_commute(["Bc[32] = 1.0"], ["v1 = Bc[32 + l]"])
    assert not BK.bodies_commute(["v1 = Bc[16 + l]", "Bc[32 + l] = v1"], ["v1 = Bc[48 + l]", "Bc[64 + l] = v1"])
    scn = ff.paper.paper_scenario("S1", dt=1e-3)
    obs = ff.design_observer(scn.plant, scn.monitored, dt=1e-3)
    ctrl = ff.design_controller(scn.plant, monitored=scn.monitored)
    spec = pack_run(scn, obs, ctrl)
    src = BK.generate_source(spec.layout.I, BK.LANES, BK.batch_structure(spec.P[None, :], BK.literal_classes(spec.layout.I)))
    assert BK._ADVANCE_FUSED in src and BK._ADVANCE_LOOPS not in src


def test_one_lane_kernels_compile_with_the_slp_vectorizer_and_leave_numba_config_as_it_was():
    """The one-lane kernel (a single run) and the real-time step are compiled at import with LLVM's
    SLP vectorizer (``SLP_LANES``), for the argument types their callers pass (one specialisation,
    no second compile at the call); numba's own switch is back to its value afterwards.  The
    batch's 16-lane kernel is not.  Their bits are the scalar kernel's (the engine tests)."""
    import numba

    before = numba.config.SLP_VECTORIZE
    scn = ff.paper.paper_scenario("S2", dt=1e-3).replace(horizon=0.05)
    obs = ff.design_observer(scn.plant, scn.monitored, dt=1e-3)
    ctrl = ff.design_controller(scn.plant, monitored=scn.monitored)
    one = ff.simulate(scn, observer=obs, controller=ctrl, engine="simd")
    assert numba.config.SLP_VECTORIZE == before
    spec = pack_run(scn, obs, ctrl)
    shared = BK.batch_structure(spec.P[None, :], BK.literal_classes(spec.layout.I))
    mod = BK.kernel_for(spec.layout.I, 1, shared)
    assert mod.SLP and len(mod.chunk_run.signatures) == 1
    assert "\nSLP = False " in BK.generate_source(spec.layout.I, BK.LANES, shared)
    rt = ff.RealtimeFTC.from_scenario(scn, obs, ctrl)
    assert len(rt._step.signatures) == 1 and numba.config.SLP_VECTORIZE == before
    assert_same_run(one, ff.simulate(scn, observer=obs, controller=ctrl, engine="scalar"))
