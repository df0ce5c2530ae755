"""The lane bodies' two last steps (runtime/print_lanes.demand_order, runtime/lane_ir.py).

Contracts: the demand order only reorders (the same statements, every value defined before its
first read, every load of a buffer entry before the store to it, the stores in their order); a
block lowered straight to LLVM IR computes what the same statements compiled as numba source
compute, to the bit, on inputs with NaN, infinities and signed zeros; a statement outside the
printer's language is refused with a message naming it.
"""

import math
import re

import numpy as np
import pytest
from numba import njit

from forklift_ftc.errors import ParameterError
from forklift_ftc.runtime import elementary as EL
from forklift_ftc.runtime.lane_ir import block, hoisted_names
from forklift_ftc.runtime.print_lanes import LanePrinter, demand_order
from forklift_ftc.runtime import batch_kernel as BK
from forklift_ftc.sim.simulate import pack_run, resolve_designs
from tests.helpers import paper_case

_DEF = re.compile(r"^([vxwp]\d+) = (.*)$")
_NAME = re.compile(r"\b[vxwp]\d+\b")


def _check_order(before, after):
    assert sorted(before) == sorted(after)
    stores = [ln for ln in before if not _DEF.match(ln)]
    assert [ln for ln in after if not _DEF.match(ln)] == stores        # the other statements keep their order
    seen, stored = set(), set()
    for ln in after:
        m = _DEF.match(ln)
        expr = m.group(2) if m else ln.split(" = ", 1)[-1] if ln.startswith("Bc[") else ln
        for u in _NAME.findall(expr):
            assert u in seen, f"{u} read before it is defined in {ln!r}"
        if m:
            seen.add(m.group(1))
            load = re.match(r"^(Bc\[\d+ \+ l\])", m.group(2))
            if load:
                assert load.group(1) not in stored, f"{ln!r} loads an entry after its store"
        elif ln.startswith("Bc["):
            stored.add(ln.split(" = ")[0])


def test_demand_order_only_reorders_on_a_printed_kernel():
    """On every lane loop of a printed kernel with per-lane fault kinds and windows."""
    from forklift_ftc.faults import Bias, Dropout, Gain, Stuck

    base = paper_case("S1", horizon=1.0)
    scns = [base.replace(faults=(Bias("gamma", 0.05, start=0.3), Dropout("p", start=0.5, end=0.6))),
            base.replace(faults=(Gain("delta", gain=0.4, start=0.2), Stuck("gamma", value=0.01, start=0.7)))]
    specs = [pack_run(s, *resolve_designs(s, None, None)) for s in scns]
    I = specs[0].layout.I
    shared = BK.batch_structure(np.stack([sp.P for sp in specs]), BK.literal_classes(I))
    pr = LanePrinter(I, 16, dict(shared)).print_all()
    for name, body in pr.bodies.items():
        assert demand_order(body) == body, name                 # printed in demand order already
        _check_order(list(reversed([ln for ln in body if _DEF.match(ln)])) + [ln for ln in body if not _DEF.match(ln)],
                     demand_order(list(reversed([ln for ln in body if _DEF.match(ln)]))
                                  + [ln for ln in body if not _DEF.match(ln)]))


def test_demand_order_by_hand():
    body = ["x1 = Bc[0 + l]", "x2 = Bc[16 + l]", "v3 = (x1 * x2)", "v4 = (x2 + 1.0)", "Bc[16 + l] = v3",
            "Bc[0 + l] = v4", "ndiv += int((v3 > 0.5))"]
    out = demand_order(body)
    _check_order(body, out)
    # the load of the entry a store writes first, then what the store reads, depth first; v4 only
    # where its store needs it, after the first store
    assert out == ["x2 = Bc[16 + l]", "x1 = Bc[0 + l]", "v3 = (x1 * x2)", "Bc[16 + l] = v3", "v4 = (x2 + 1.0)",
                   "Bc[0 + l] = v4", "ndiv += int((v3 > 0.5))"]


_LINES = [
    "x1 = Bc[0 + l]",
    "x2 = Bc[4 + l] + zero",
    "p3 = Bc[8 + l]",
    "v4 = ((x1 * h1) + (x2 / p3))",
    "v5 = ((x1 - x2) * (-hs2))",
    "v6 = select((v4 > v5), v4, v5)",
    "v7 = select(math.isnan(v6), NAN, abs(v6))",
    "v8 = math.sqrt(abs(x2))",
    "v9 = lane_tanh(((v4 - h1) / 0.3))",
    "v10 = ftc_sin(x1)",
    "v11 = lane_sin(x2)",
    "v12 = ((x1 == x2) | (not (x1 != x1)))",
    "v13 = select((v12 & hs3), 1.0, x1)",
    "v14 = select(((x1 <= 0.0) & (x2 >= 0.0)), INF, (-INF))",
    "v15 = nzb[U(nzo + 4 + l)]",
    "Bc[12 + l] = v7",
    "Bc[16 + l] = (v8 + v9)",
    "Bc[20 + l] = (v10 + v11)",
    "Bc[24 + l] = v13",
    "Bc[28 + l] = v14",
    "Bc[0 + l] = (v15 + v6)",
    "ndiv += int((abs(x1) > SIN_LIMIT))",
    "ndiv += int(math.isnan(x2))",
]
_PRE = ["h1 = Bc[32]", "h0 = (h1 > 0.25)"]
_STEP = ["hs2 = (h1 * t)", "hs3 = ((t < dt) | h0)"]


def _numba_source_kernel():
    """The same statements compiled as numba source, as the lane kernels were before lane_ir."""
    src = ("def ref(Bc, nzb, nzo, t, dt, zero):\n" + "".join(f"    {ln}\n" for ln in _PRE) + "".join(f"    {ln}\n" for ln in _STEP)
           + "    ndiv = 0\n    for l in range(4):\n" + "".join(f"        {ln}\n" for ln in _LINES) + "    return ndiv\n")
    ns = {"select": EL.select, "lane_tanh": EL.lane_tanh, "lane_sin": EL.lane_sin, "ftc_sin": EL.ftc_sin,
          "math": math, "NAN": math.nan, "INF": math.inf, "SIN_LIMIT": EL.SIN_LIMIT, "U": np.uint64}
    exec(src, ns)
    return njit(fastmath=EL.FASTMATH, error_model=EL.ERROR_MODEL)(ns["ref"])


@pytest.mark.compile
def test_a_block_lowered_to_llvm_computes_the_numba_sources_bits():
    hidx = hoisted_names(_PRE, _STEP)
    assert hidx["h0"][2] and hidx["hs3"][2] and not hidx["hs2"][2]      # conditions, held as 0.0/1.0
    pre, step = block(_PRE, hidx, returns="Hc"), block(_STEP, hidx, returns="Hs")
    body = block(_LINES, hidx, count="ndiv")

    @njit(fastmath=EL.FASTMATH, error_model=EL.ERROR_MODEL)
    def lowered(Bc, nzb, nzo, t, dt, zero):
        Hc = pre(Bc, (), (), nzb, nzo, t, dt, zero, 0)
        Hs = step(Bc, Hc, (), nzb, nzo, t, dt, zero, 0)
        ndiv = 0
        for l in range(4):
            ndiv += body(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)
        return ndiv

    ref = _numba_source_kernel()
    rng = np.random.default_rng(3)
    special = np.array([0.0, -0.0, math.nan, math.inf, -math.inf, 1e300, 1e-310, 7.0, -7.0])
    for trial in range(40):
        B = rng.normal(0.0, 2.0, 36) * 10.0 ** rng.integers(-3, 6, 36)
        pick = rng.random(36) < 0.3
        B[pick] = rng.choice(special, pick.sum())
        B[32] = rng.choice([0.1, 0.5, math.nan])
        nzb = rng.normal(size=16)
        a, b = B.copy(), B.copy()
        t = float(rng.choice([0.0, 0.05, 0.3]))
        na = lowered(a, nzb, 4, t, 0.1, 0.0)
        nb = ref(b, nzb, 4, t, 0.1, 0.0)
        assert na == nb, trial
        np.testing.assert_array_equal(a.view(np.int64), b.view(np.int64), err_msg=f"trial {trial}")


@pytest.mark.parametrize("line, offending", [
    ("v1 = (Bc[0 + l] ** 2.0)", "Bc[0 + l] ** 2.0"),
    ("v1 = math.exp(Bc[0 + l])", "math.exp(Bc[0 + l])"),
    ("print(Bc[0 + l])", "print(Bc[0 + l])"),
    ("Bc[k] = 1.0", "'k'"),
    ("v1 += 1.0", "v1 += 1.0"),
    ("v1 = k", "'k'"),
])
def test_a_statement_outside_the_language_is_refused_by_name(line, offending):
    from llvmlite import ir

    from forklift_ftc.runtime.lane_ir import _Lowering

    f64 = ir.DoubleType()
    fn = ir.Function(ir.Module(), ir.FunctionType(ir.VoidType(), [f64.as_pointer(), ir.IntType(64)]), "f")
    builder = ir.IRBuilder(fn.append_basic_block())
    low = _Lowering(None, builder, {"Bc": fn.args[0], "l": fn.args[1]}, {})
    with pytest.raises(ParameterError, match=re.escape(offending)):
        low.statement(line)


_NOJIT_CODE = """
import sys
import numpy as np
import forklift_ftc as ff
from forklift_ftc.realtime import RealtimeFTC
from forklift_ftc.sim.batch import simulate_batch

scn = ff.paper.paper_scenario("S1", dt=1e-3).replace(horizon=0.05)
scns = [scn.replace(faults=(ff.faults.Gain("gamma", gain=g, start=0.01), ff.faults.Noise("p", sd=1e-3, seed=3)))
        for g in (0.3, 0.6)]
runs = simulate_batch(scns, log_every=1, engine="simd")
obs = ff.design_observer(scn.plant, scn.monitored, dt=1e-3)
rt = RealtimeFTC.from_scenario(scn, obs, ff.design_controller(scn.plant, monitored=scn.monitored))
u = [rt.step(np.full(6, 0.01 * k), k * 1e-3).copy() for k in range(20)]
np.savez(sys.argv[1], x=np.stack([r.x for r in runs]), f=np.stack([r.f_hat for r in runs]), u=np.stack(u))
"""


@pytest.mark.slow
@pytest.mark.compile
def test_with_numba_disabled_the_blocks_run_as_python_and_give_the_same_bits(tmp_path):
    """``NUMBA_DISABLE_JIT=1``: the lane kernel and the real-time step run their printed statements
    as plain Python (:func:`lane_ir.block`'s fallback) and give the compiled kernels' bits."""
    import os
    import subprocess
    import sys

    out = {}
    for nojit in ("0", "1"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=nojit, FORKLIFT_FTC_KERNEL_DIR=str(tmp_path / f"k{nojit}"))
        path = tmp_path / f"r{nojit}.npz"
        proc = subprocess.run([sys.executable, "-c", _NOJIT_CODE, str(path)], env=env, capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[nojit] = np.load(path)
    for k in ("x", "f", "u"):
        assert out["0"][k].size > 0
        np.testing.assert_array_equal(out["1"][k], out["0"][k])
