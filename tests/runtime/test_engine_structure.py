"""The generated kernels' specialisation: shared parameters compiled in, the one-lane
single-run engine, and runs without the observer.

Contracts: whatever is compiled in, a run equals the scalar kernel's run to <= 1e-12 (flags and
flag times exactly); ``observe=False`` leaves the plant trajectory of a loop that does not use the
observer unchanged (to the bit in the scalar kernel) and zeroes the observer outputs.
"""

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import ArgumentTypeError, ParameterError
from forklift_ftc.faults import Bias, Gain
from forklift_ftc.runtime import batch_kernel as BK
from forklift_ftc.sim.batch import simulate_batch
from forklift_ftc.sim.scenario import known_disturbance

from tests.helpers import DT, TOL, assert_same_run, paper_case


def _close(a, b):
    """``a`` equals ``b`` to TOL relative to max(1, |b|), flags and flag times exactly."""
    assert_same_run(a, b, atol=TOL, relative=True)


def test_batch_structure_by_hand():
    Ps = np.array([[0.0, 1.0, 2.5, math.inf, 3.0, -0.0, 9.0, -2.0],
                   [0.0, 1.0, 2.5, math.inf, 4.0, 0.0, 9.0, -2.0]])
    # shared: 0 (literal 0), 1 (literal 1), 2 (not an integer: read once), 3 (inf: read once),
    # 5 (-0.0 == 0.0: literal 0), 6 (9 > LITERAL_MAX: read once), 7 (literal -2); 4 differs
    assert BK.batch_structure(Ps) == ((0, 0.0), (1, 1.0), (2, None), (3, None), (5, 0.0), (6, None), (7, -2.0))
    assert BK.batch_structure(Ps[:1])[4] == (4, 3.0)
    with pytest.raises(ParameterError, match="Ps must be"):
        BK.batch_structure(np.zeros(3))


def test_structural_zeros_vanish_from_the_source():
    scn = paper_case("S1", horizon=0.5)
    from forklift_ftc.sim.simulate import pack_run, resolve_designs

    od, cd = resolve_designs(scn, None, None)
    sp = pack_run(scn, od, cd)
    full = BK.generate_source(sp.layout.I, 16)
    spec = BK.generate_source(sp.layout.I, 16, BK.batch_structure(sp.P[None, :]))
    # C = I and Cinv = I: their 60 zero entries are gone and the ones are plain copies
    assert spec.count(" * ") < full.count(" * ") - 100
    assert "shared parameters" in spec


@pytest.mark.compile
def test_same_sensor_batch_and_single_run_engine_equal_scalar():
    """All runs fault the same sensor (the fault row's sensor is compiled in) and the one-lane
    single-run engine: both equal the scalar kernel."""
    base = paper_case("S1", horizon=2.0)
    scns = [base.replace(faults=(Bias("gamma", b, start=0.6),)) for b in (0.05, -0.08, 0.01)]
    scns.append(base.replace(faults=(Gain("gamma", gain=0.4, start=0.6), Bias("gamma", 0.03, start=1.1))))
    batch = simulate_batch(scns, log_every=3, engine="simd")
    for s, b in zip(scns, batch):
        _close(b, ff.simulate(s, log_every=3))
    one = ff.simulate(scns[0], log_every=3, engine="simd")
    _close(one, ff.simulate(scns[0], log_every=3))
    assert np.isfinite(one.flag_times[0])                # the bias on gamma is flagged
    # two lane chunks (the same structure, so the same kernel): on one thread or two, bit for bit
    big = scns * 5
    for a, b in zip(simulate_batch(big, log_every=3, engine="simd", threads=1),
                    simulate_batch(big, log_every=3, engine="simd", threads=2)):
        for f in ("x", "f_hat", "rho", "u", "nu", "flag_times"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


@pytest.mark.compile
@pytest.mark.parametrize("phases", [(2.0e6,) * 3, (2.0e6, 0.3, 2.0e6 + 1.0)])    # 2e6: beyond SIN_LIMIT
def test_theta_once_per_step_or_per_lane_equals_scalar(phases):
    """Runs that share theta get it computed once per step, before the lane loops (no per-lane
    sine, store and reload); runs with their own theta get it in a lane loop, where the lanes
    whose argument is beyond SIN_LIMIT are recomputed by the fix-up loop (ftc_sin: the C
    library's sin there).  Every run equals the scalar kernel, on logged and on unlogged steps
    (log_every 3), on both sides of SIN_LIMIT."""
    base = paper_case("S1", horizon=1.5)
    scns = [base.replace(theta=ff.Theta(amplitude=0.7, omega=3.0, phase=ph), faults=(Gain("gamma", gain=g, start=0.4),))
            for g, ph in zip((0.3, 0.6, 0.9), phases)]
    assert any(abs(3.0 * 1.5 + ph) > BK.SIN_LIMIT for ph in phases)
    from forklift_ftc.sim.simulate import pack_run, resolve_designs

    Ps = np.stack([pack_run(s, *resolve_designs(s, None, None)).P for s in scns])
    I = pack_run(scns[0], *resolve_designs(scns[0], None, None)).layout.I
    src = BK.generate_source(I, 16, BK.batch_structure(Ps, BK.literal_classes(I)))
    if len(set(phases)) == 1:        # theta's sine once per step, before the lane loops (the step's
        # ftc_sin, with its branch: no libm sine called to be discarded): no fix-up loop
        assert "ftc_sin(" in src and "math.sin(" not in src and "nbig +=" not in src and "if nbig > 0.0" not in src
    else:                            # per lane, branch-free, and the fix-up loop
        assert "lane_sin(" in src and "nbig +=" in src and "if nbig > 0.0" in src
    for s, b in zip(scns, simulate_batch(scns, log_every=3, engine="simd")):
        _close(b, ff.simulate(s, log_every=3))
        # the lanes' theta is the one evaluation of H theta(t): y = C x + f + H theta
        np.testing.assert_allclose(b.y - b.x @ s.plant.C.T - b.f, known_disturbance(s.plant, s.theta, b.t),
                                   rtol=0, atol=TOL)


@pytest.mark.compile
def test_observe_false_keeps_the_plant_trajectory():
    scn = paper_case("S3", horizon=3.0, controller="noftc").replace(faults=())
    on = ff.simulate(scn, log_every=5)
    off = ff.simulate(scn, log_every=5, observe=False)
    np.testing.assert_array_equal(off.x, on.x)          # FTC off: the loop does not use the observer
    np.testing.assert_array_equal(off.u, on.u)
    assert np.abs(on.f_hat).max() > 0.0
    assert not off.f_hat.any() and not off.nu.any() and not off.flags.any()
    assert np.all(off.rho == on.rho[0])                  # the adaptive gains stay at rho0
    # simd: a batch mixing runs with and without the observer, and one without only
    faulty = paper_case("S3", horizon=3.0, controller="noftc")
    mixed = simulate_batch([scn, scn, faulty], log_every=5, engine="simd", observe=[False, True, True])
    _close(mixed[0], off)
    _close(mixed[1], on)
    _close(mixed[2], ff.simulate(faulty, log_every=5))
    alone = simulate_batch([scn, scn], log_every=5, engine="simd", observe=False)
    _close(alone[0], off)


def test_observe_and_engine_errors():
    scn = paper_case("S1", horizon=0.5)
    with pytest.raises(ParameterError, match="observe=False needs"):
        ff.simulate(scn, observe=False)                  # ISMC uses the observer
    with pytest.raises(ArgumentTypeError, match="observe must be a bool"):
        ff.simulate(scn, observe="no")
    with pytest.raises(ParameterError, match="one bool per scenario"):
        simulate_batch([scn, scn], observe=[True])
    with pytest.raises(ParameterError, match="engine must be"):
        ff.simulate(scn, engine="gpu")
    with pytest.raises(ParameterError, match="whole runs"):
        ff.simulate(scn, engine="simd", t_end=0.2)


def test_structure_dict_is_checked():
    a = paper_case("S1", horizon=0.2)
    b = a.replace(faults=(Gain("p", gain=0.5, start=0.1),))
    with pytest.raises(ParameterError, match="unknown parameter block 'Q'"):
        simulate_batch([a, b], engine="simd", structure={"Q": None})
    with pytest.raises(ParameterError, match="indices of block 'C' must lie in"):
        simulate_batch([a, b], engine="simd", structure={"C": [36]})
    with pytest.raises(ParameterError, match="block 'ftab' entries \\[1\\] differ"):
        simulate_batch([a, b], engine="simd", structure={"ftab": [1]})   # the fault's sensor differs
    with pytest.raises(ParameterError, match="structure must be"):
        simulate_batch([a, b], engine="simd", structure="all")
    with pytest.raises(ArgumentTypeError, match="structure must be"):
        simulate_batch([a, b], engine="simd", structure=3)


def test_run_case_and_cli_engine_option():
    from forklift_ftc.cli import main
    from forklift_ftc.comparison import run_case

    scn = paper_case("S1", horizon=0.2)
    with pytest.raises(ParameterError, match="engine must be"):
        run_case(scn, engine="gpu")
    assert main(["simulate", "--config", "examples/s1_gain_fault.toml", "--engine", "gpu"]) == 2
    # reproduce hands its engine to run_case (a bad one is refused there, before any simulation)
    from forklift_ftc.paper import reproduce

    with pytest.raises(ParameterError, match="engine must be"):
        reproduce(["S1"], dt=DT, engine="gpu")
    assert main(["reproduce", "--scenario", "S1", "--engine", "gpu"]) == 2


def test_times_and_magnitudes_are_not_compiled_in():
    """Runs that differ only in fault times, magnitudes or gains share one generated kernel (no
    recompilation); the structure (zeros and ones of the matrices, kinds, sensors) is compiled in."""
    from forklift_ftc.sim.simulate import pack_run, resolve_designs

    def source(scn):
        od, cd = resolve_designs(scn, None, None)
        sp = pack_run(scn, od, cd)
        cls = BK.literal_classes(sp.layout.I)
        st = dict(BK.batch_structure(sp.P[None, :], cls))
        return sp, st, BK.generate_source(sp.layout.I, 1, tuple(st.items()))

    a = paper_case("S1", horizon=1.0).replace(faults=(Gain("gamma", gain=0.0, start=4.0, end=7.0),))
    b = a.replace(faults=(Gain("gamma", gain=1.0, start=2.0, end=3.0),), T_r=5.0)
    sa, st, src_a = source(a)
    assert source(b)[2] == src_a
    S = sa.layout.P_slices
    ftab = S["ftab"].start
    assert st[ftab + 0] == float(ff.faults.GAIN) and st[ftab + 1] == 0.0       # kind and sensor: literals
    assert st[ftab + 2] is None and st[ftab + 4] is None                       # start time and gain: not
    C = sa.P[S["C"]]
    assert all(st[S["C"].start + k] == C[k] for k in range(C.size))            # C = I: literal
    assert st[S["cp"].start + 5] is None                                       # sigma0 (a gain)
