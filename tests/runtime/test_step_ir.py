"""The step defined once (runtime/step.py) and its printers: numba (the kernel) and C99 (codegen)."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc import codegen
from forklift_ftc.faults import Bias
from forklift_ftc.runtime import _step_numba, kernel, print_numba
from forklift_ftc.runtime.ir import Builder, Specialiser

from tests.helpers import paper_case, quadruple_tank

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                              reason="no C compiler on this machine")


def test_printed_numba_module_is_the_definition():
    """_step_numba.py is what print_numba makes of step.py today, and the kernel runs it."""
    assert print_numba.TARGET.read_text() == print_numba.source(), \
        "run: python -m forklift_ftc.runtime.print_numba --write"
    for name in ("theta_eval", "process", "advance_algorithm"):
        assert getattr(kernel, name) is getattr(_step_numba, name)


def test_specialiser_keeps_order_and_folds_only_exact_zeros_and_units():
    b = Builder()
    n, = b.dims("n")
    A = b.array("A", "P", "A", (n,))
    x = b.array("x", "X", "x", (n,))
    y = b.array("y", "W", "y", (1,))
    v = b.local("v")
    with b.function("f", ("X", "P", "W")):
        b.set(v, 0.0)
        with b.loop("i", n) as i:
            b.set(v, v + A[i] * x[i])
        with b.when(A[1] > 0.5):                 # decided at design time
            b.set(v, v * 2.0)
        b.set(y[0], v)
    prog = b.program()
    sp = Specialiser(prog, dims={"n": 4}, offsets={("P", "A"): 0, ("X", "x"): 0, ("W", "y"): 0},
                     values={"P": np.array([0.0, 1.0, 0.0, 3.0])})
    fn = sp.run("f")
    from forklift_ftc.runtime.print_c import CPrinter

    pr = CPrinter.__new__(CPrinter)                    # the expression printer alone
    pr.t = __import__("forklift_ftc.runtime.print_c", fromlist=["CTypes"]).CTypes("double")
    pr.gains = {}
    out = []
    pr.stmts(fn.body, "", out)
    text = "\n".join(out)
    # A[0] = A[2] = 0 are dropped, A[1] = 1 is a unit; A[3] stays named; the sum keeps its order
    assert text.splitlines() == ["v = x->x[1];", "v += G.A[3] * x->x[3];", "v = v * 2.0;", "w->y[0] = v;"]


@pytest.fixture(scope="module")
def s1():
    scn = paper_case("S1")
    return scn, ff.simulate(scn)


@needs_cc
def test_c_step_equals_the_kernel_closed_loop(s1, tmp_path):
    """The generated C (double) in the loop in place of the kernel's algorithm: the same run to
    rounding (the C keeps the definition's order without fast-math, numba reassociates: 1e-15
    per operation, grown by the loop to ~1e-13 of each signal's peak), flags and flag times equal."""
    scn, ref = s1
    res, _ = codegen.simulate_c(scn, tmp_path / "s1")
    for f in ("x", "u", "rho", "sigma", "J"):
        a, b = getattr(ref, f), getattr(res, f)
        assert np.allclose(b, a, rtol=0, atol=1e-10 * np.max(np.abs(a))), f
    a, b = ref.f_hat, res.f_hat
    assert np.allclose(b, a, rtol=0, atol=1e-10 * np.max(np.abs(a)))
    assert np.array_equal(ref.flags, res.flags)
    np.testing.assert_array_equal(ref.flag_times, res.flag_times)


@needs_cc
def test_c_step_two_input_plant(tmp_path):
    """The quadruple tank (two inputs, theta through H, a square-root norm of sigma): C = kernel."""
    pl = quadruple_tank().replace(H=[[0.1], [0.0], [0.05], [0.0]])
    ctrl = ff.design_controller(pl, monitored=["h3"], reference_poles=(-0.1, -0.12, -0.14, -0.16),
                                error_poles=(-0.3, -0.35, -0.4, -0.45), tracked=("h1", "h2"), T_r=30.0,
                                tau=0.05, kappa_th=0.01)
    obs = ff.design_observer(pl, ["h3"], dt=1e-2, poles=(-1.0, -1.1, -1.2, -1.3), kappa=5.0)
    scn = ff.Scenario(plant=pl, monitored=["h3"], controller="ismc", theta=ff.Theta(amplitude=0.2, omega=0.05),
                      horizon=60.0, dt=1e-2, T_r=30.0, faults=(Bias("h3", 0.5, start=20.0),),
                      reference=(ff.Step(5.0, 60.0, 1.0, 0), ff.Step(5.0, 60.0, 0.5, 1)))
    ref = ff.simulate(scn, observer=obs, controller=ctrl)
    res, _ = codegen.simulate_c(scn, tmp_path / "qt", observer=obs, controller=ctrl)
    for f in ("x", "u", "f_hat"):
        a, b = getattr(ref, f), getattr(res, f)
        assert np.allclose(b, a, rtol=0, atol=1e-9 * max(1.0, np.max(np.abs(a)))), f
    np.testing.assert_array_equal(ref.flag_times, res.flag_times)
    assert ref.flag_times[0] == pytest.approx(20.0, abs=0.5)


@needs_cc
def test_c_build_has_no_heap_and_reports_stack(s1, tmp_path):
    scn, _ = s1
    obs, ctrl = ff.sim.designs_for_scenario(scn)
    proj = codegen.generate_c(obs, ctrl, theta=scn.theta, reference=scn.reference, description="S1")
    proj.write(tmp_path)
    info = codegen.inspect_build(tmp_path)
    assert info["heap"] == []
    assert {"ftc_step", "ftc_process", "ftc_advance"} <= set(info["stack_bytes"])
    src = proj.files["ftc.c"]
    assert "static const struct" in src and "malloc" not in src
    # every gain the step reads is a nonzero constant: the structural zeros are folded away
    P = ff.realtime.RealtimeFTC.from_scenario(scn, obs, ctrl)
    for m in re.finditer(r"G\.L\[(\d+)\]\[(\d+)\]", src):
        assert obs.L[int(m.group(1)), int(m.group(2))] != 0.0
    del P


@needs_cc
def test_single_precision_flags_s1_within_one_step(s1, tmp_path):
    scn, ref = s1
    res, _ = codegen.simulate_c(scn, tmp_path / "f32", real="float")
    assert np.all(np.isnan(res.flag_times) == np.isnan(ref.flag_times))
    ok = ~np.isnan(ref.flag_times)
    assert np.all(np.abs(res.flag_times[ok] - ref.flag_times[ok]) <= scn.dt * 1.0001)


@needs_cc
def test_main_c_streams_a_log_as_the_wrapper_steps(s1, tmp_path):
    """ftc_main reads a CSV (t, y...) and prints (t, u, f_hat, J, flags) equal to the ctypes step."""
    scn, ref = s1
    obs, ctrl = ff.sim.designs_for_scenario(scn)
    proj = codegen.generate_c(obs, ctrl, theta=scn.theta, reference=scn.reference)
    d = proj.write(tmp_path / "p")
    exe = codegen.build(d, target="ftc_main")
    k = 300
    lines = ["t," + ",".join(proj.sensors)]
    for i in range(k):
        y = ["" if (i == 50 and j == 0) else repr(float(v)) for j, v in enumerate(ref.y[i])]   # one dropout
        lines.append(f"{float(ref.t[i])!r}," + ",".join(y))
    r = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
    out = np.genfromtxt(r.stdout.splitlines()[1:], delimiter=",")
    cs = codegen.CStep(proj, tmp_path / "lib")
    q = len(proj.monitored)
    for i in range(k):
        y = ref.y[i].copy()
        if i == 50:
            y[0] = np.nan
        cs.step(y, ref.t[i])
        np.testing.assert_allclose(out[i, 1:2], cs.u, rtol=1e-15, atol=0)
        np.testing.assert_allclose(out[i, 2:2 + q], cs.f_hat, rtol=1e-15, atol=0)
        assert np.array_equal(out[i, 2 + 2 * q:], cs.flags > 0.5)


@needs_cc
def test_generic_c_kernel_equals_the_scalar_engine_on_a_noisy_batch():
    """engine="c": the whole step (truth included) printed as generic C over the kernel's arrays;
    a noisy batch (in-kernel noise streams, a stuck fault, a dropout) equals the scalar engine to
    rounding, flags and flag times exactly; and bit for bit, since both compute every sum in the
    definition's order with IEEE rounding (no reassociation, no contraction; the C library's sin
    and tanh)."""
    from forklift_ftc.faults import Dropout, Noise, Stuck
    from forklift_ftc.sim.batch import simulate_batch

    scn = paper_case("S1").replace(horizon=6.0)
    scns = [scn.replace(faults=(Noise("p", sd=0.002, start=0.0, seed=7), Stuck("delta", value=0.03, start=4.5))),
            scn.replace(faults=scn.faults + (Dropout("p", start=2.0, end=2.06), Noise("gamma", sd=0.001, seed=8)))]
    A = simulate_batch(scns, engine="scalar", log_every=1)
    B = simulate_batch(scns, engine="c", log_every=1)
    for a, b in zip(A, B):
        for f in ("x", "u", "f_hat", "rho"):
            x, y = getattr(a, f), getattr(b, f)
            assert np.allclose(y, x, rtol=0, atol=1e-10 * np.nanmax(np.abs(x)), equal_nan=True), f
        np.testing.assert_array_equal(a.flag_times, b.flag_times)
        for f in ("x", "y", "u", "f_hat", "f_obs", "rho", "J", "sigma", "nu", "flags"):
            np.testing.assert_array_equal(getattr(b, f), getattr(a, f), err_msg=f)
    assert not np.isnan(A[0].flag_times).all()


@needs_cc
def test_log_diagnosis_through_the_c_step(s1):
    """diagnose(engine="c"): the replay of a log (the observer with logged inputs, a parity-relation
    design, a dropout) through the C step equals the numba replay to rounding, the same flags."""
    from forklift_ftc.sim.diagnose import diagnose

    scn, res = s1
    obs = ff.design_observer(scn.plant, list(scn.monitored), dt=scn.dt, parity=True)
    y = res.y.copy()
    y[3000:3040, 3] = np.nan                         # a 40 ms dropout of p
    a = diagnose(obs, y, res.u, theta=scn.theta)
    b = diagnose(obs, y, res.u, theta=scn.theta, engine="c")
    assert np.allclose(b.f_hat, a.f_hat, rtol=0, atol=1e-10 * np.nanmax(np.abs(a.f_hat)), equal_nan=True)
    np.testing.assert_array_equal(a.flag_times, b.flag_times)
    with pytest.raises(ff.errors.ParameterError, match="engine"):
        diagnose(obs, y, res.u, engine="gpu")


@needs_cc
def test_specialised_c_simulation_of_a_run_equals_the_kernel(tmp_path):
    """generate_c_packed(truth=True): the run's truth specialised too (only its fault rows left,
    their windows at run time); ftc_simulate's commands equal the kernel's run to rounding."""
    import ctypes

    from forklift_ftc.runtime.layout import initial_state
    from forklift_ftc.sim.simulate import pack_run, resolve_designs

    scn = paper_case("S2").replace(horizon=6.0)
    obs, ctrl = resolve_designs(scn, None, None)
    spec = pack_run(scn, obs, ctrl)
    lay = spec.layout
    proj = codegen.generate_c_packed(lay, spec.P, observer=obs, controller=ctrl, truth=True)
    assert "ftc_simulate" in proj.files["ftc.c"] and "G.ft_kind" not in proj.files["ftc.c"]   # kinds decided
    d = proj.write(tmp_path)
    lib = ctypes.CDLL(str(codegen.compile_c(d, ["ftc.c"], "libsim.so")))
    lib.ftc_simulate.restype = ctypes.c_long
    lib.ftc_simulate.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_long, ctypes.c_void_p]
    k = scn.n_steps
    X, W = initial_state(lay, obs.rho0), np.zeros(lay.nW)
    U = np.zeros((k, lay.dims["m"]))
    Nz = np.zeros((k, 1))
    assert lib.ftc_simulate(X.ctypes.data, W.ctypes.data, Nz.ctypes.data, k, U.ctypes.data) == k
    ref = ff.simulate(scn, observer=obs, controller=ctrl, log_every=1)
    assert np.allclose(U, ref.u, rtol=0, atol=1e-10 * np.max(np.abs(ref.u)))
    flags = lay.view(X, "dstate", "flag_time")
    np.testing.assert_array_equal(np.where(flags < 0, np.nan, flags), ref.flag_times)


@needs_cc
def test_reference_as_the_steps_argument_equals_the_compiled_table(s1, tmp_path):
    """reference_source="input" (the ECU's default in `codegen`): ftc_step takes r; fed the value
    the compiled table gives at each step, it computes the same numbers bit for bit."""
    scn, ref = s1
    obs, ctrl = ff.sim.designs_for_scenario(scn)
    table = codegen.CStep(codegen.generate_c(obs, ctrl, theta=scn.theta, reference=scn.reference), tmp_path / "t")
    arg = codegen.CStep(codegen.generate_c(obs, ctrl, theta=scn.theta, reference_source="input"), tmp_path / "a")
    w_r = table.project.layout.W_slices["r"]
    for k in range(6000):                               # through the reference step at 2 s and the fault at 4 s
        table.step(ref.y[k], ref.t[k])
        arg.step(ref.y[k], ref.t[k], r=table.W[w_r])
        assert np.array_equal(table.u, arg.u) and np.array_equal(table.f_hat, arg.f_hat)
    assert np.array_equal(table.X, arg.X, equal_nan=True)
    with pytest.raises(ff.errors.ParameterError, match="give r"):
        arg.step(ref.y[0], 0.0)
    with pytest.raises(ff.errors.ParameterError, match="no reference table"):
        codegen.generate_c(obs, ctrl, reference=scn.reference, reference_source="input")


@needs_cc
def test_single_precision_keeps_time_in_double_after_hours(s1, tmp_path):
    """A float build's clock is double (TIME_STATES, TIME_GAINS): 200,000 s into operation, where a
    float's resolution (16 ms) is 16 dt, the observer-only float build still flags the fault at
    the double build's step (a float clock would place it up to 8 ms off)."""
    scn, ref = s1
    obs = ff.design_observer(scn.plant, list(scn.monitored), dt=scn.dt)
    f64 = codegen.CStep(codegen.generate_c(obs, reference_source="input"), tmp_path / "d")
    f32 = codegen.CStep(codegen.generate_c(obs, reference_source="input", real="float"), tmp_path / "f")
    assert f32.state is not None and f32.state.dtype["onset"].base == np.float64
    from forklift_ftc.sim.scenario import known_disturbance

    t0 = 200000.0
    y = ref.y - known_disturbance(scn.plant, scn.theta, ref.t)     # theta removed: the clock's origin moves
    for k in range(4600):
        for c in (f64, f32):
            c.step(y[k], t0 + ref.t[k], r=ref.u[k])

    def flag_time(c):
        X = np.zeros(c.project.layout.nX)
        c.store_state(X)
        return c.project.layout.view(X, "dstate", "flag_time")[0]

    a, b = flag_time(f64), flag_time(f32)
    assert a > t0 + 4.0 and abs(b - a) <= 1e-9
