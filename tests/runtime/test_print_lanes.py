"""The lane printer (runtime/print_lanes.py): straight-line lane loops from the step's definition.

No kernel is compiled here: these check the printed source's structure (the lane kernels' numbers
are checked against the scalar kernel in test_batch_simd.py and test_engine_structure*.py)."""

import re

import numpy as np
import pytest

from forklift_ftc.faults import Bias, Dropout, Gain, Stuck
from forklift_ftc.runtime import batch_kernel as BK
from forklift_ftc.runtime.print_lanes import LanePrinter
from forklift_ftc.sim.simulate import pack_run, resolve_designs
from tests.helpers import paper_case


def _batch(scns, **kw):
    specs = [pack_run(s, *resolve_designs(s, None, None), **kw) for s in scns]
    I = specs[0].layout.I
    Ps = np.stack([sp.P for sp in specs])
    return specs[0].layout, I, BK.batch_structure(Ps, BK.literal_classes(I))


@pytest.fixture(scope="module")
def mixed():
    """Runs whose fault kinds, sensors and windows differ (per-lane branches)."""
    base = paper_case("S1", horizon=1.0)
    scns = [base.replace(faults=(Bias("gamma", 0.05, start=0.3), Dropout("p", start=0.5, end=0.6))),
            base.replace(faults=(Gain("delta", gain=0.4, start=0.2), Stuck("gamma", value=0.01, start=0.7))),
            base.replace(faults=(Stuck("p", value=0.02, start=0.1), Bias("delta", -0.03, start=0.4)))]
    lay, I, shared = _batch(scns)
    return lay, I, shared, LanePrinter(I, 16, dict(shared)).print_all()


def test_lane_loops_are_straight_line_code(mixed):
    """Every branch of the step that differs between the lanes is a select: no statement of a lane
    loop is an if, else, while or for."""
    _, _, _, pr = mixed
    for name, body in pr.bodies.items():
        for line in body:
            assert not re.match(r"\s*(if|else|elif|while|for)\b", line), (name, line)
    text = "\n".join(pr.bodies["output"])
    assert text.count("select(") > 20           # the per-lane fault kinds, latches, dropout hold


def test_per_lane_fault_rows_are_read_per_lane_and_shared_ones_compiled_in(mixed):
    lay, I, shared, pr = mixed
    rows = BK.buffer_rows(I)
    ftab = rows["P"] + lay.P_slices["ftab"].start
    text = "\n".join(pr.bodies["output"])
    # row 0's kind differs between the runs: read in the lane loop; its sensor too
    assert f"Bc[{ftab * 16} + l]" in text
    assert f"Bc[{(ftab + 1) * 16} + l]" in text
    # the times are never compiled in: the same start in no two runs here, so per lane as well
    assert f"Bc[{(ftab + 2) * 16} + l]" in text


def test_workspace_is_stored_only_where_it_is_read_later(mixed):
    """The reading y is only read by the record: stored on a logged step, not on the others; the
    sliding variable s is read by the gains' loop: stored on both."""
    lay, I, _, pr = mixed
    rows = BK.buffer_rows(I)

    def stored(body, field, k=0):
        row = rows["W"] + lay.W_slices[field].start + k
        return any(ln.startswith(f"Bc[{row * 16} + l] =") for ln in body)

    assert stored(pr.bodies["output_log"], "y") and not stored(pr.bodies["output"], "y")
    assert stored(pr.bodies["output_log"], "s") and stored(pr.bodies["output"], "s")
    assert not stored(pr.bodies["gains"], "s")


def test_shared_theta_is_computed_once_per_step_and_not_stored():
    """A theta the runs share is a value of the step (before the lane loops), used as it is by the
    later loops: the theta loop stores nothing and no later loop loads W[theta]."""
    import forklift_ftc as ff

    base = paper_case("S1", horizon=1.0).replace(theta=ff.Theta(amplitude=0.5, omega=2.0, phase=0.1))
    lay, I, shared = _batch([base.replace(faults=(Bias("gamma", b, start=0.3),)) for b in (0.01, 0.02)])
    pr = LanePrinter(I, 16, dict(shared)).print_all()
    row = BK.buffer_rows(I)["W"] + lay.W_slices["theta"].start
    assert any("ftc_sin(" in ln for ln in pr.step)        # the step's sine, once per step
    assert pr.bodies["theta"] == [] and not pr.fixup
    assert not any(f"Bc[{row * 16} + l]" in ln for b in pr.bodies.values() for ln in b)


def test_a_layout_not_made_by_make_layout_is_refused(mixed):
    _, I, _, _ = mixed
    bad = np.array(I)
    bad[0] += 1
    with pytest.raises(ValueError, match="make_layout"):
        LanePrinter(bad, 16)


def test_a_switch_is_compiled_in_only_where_the_batch_shares_its_zero(mixed):
    """The decision smoothing's eps, the sequential decision's h and the boundary layer eps_l: 0
    turns the feature off and is compiled in (its branch folds away); any other shared value stays
    a run-time value, so a batch with another smoothing reuses the kernel."""
    from forklift_ftc.runtime import schema as S

    lay, I, _, _ = mixed
    cls = BK.literal_classes(I)
    par = lay.P_slices["par"].start
    npr = int(S.par_size(lay.dims["p"], lay.dims["m"]))
    eps = [par + i * npr + S.PAR_EPS for i in range(lay.dims["q"])]
    epsl = lay.P_slices["op"].start + S.OP_EPSL
    assert all(cls[j] == BK.LIT_ZERO for j in eps + [epsl])
    Ps = np.zeros((2, lay.nP))
    Ps[:, eps[1]] = 0.3
    st = dict(BK.batch_structure(Ps, cls))
    assert st[eps[0]] == 0.0 and st[eps[1]] is None


def test_the_real_time_step_is_printed_for_its_design():
    """RealtimeFTC's step (batch_kernel.generate_realtime_source): straight-line code for the
    design's dimensions (the only loop copies the sample in), no simulated plant, and every matrix
    entry it reads a nonzero gain of the design (the structural zeros are compiled out)."""
    from forklift_ftc.realtime import pack_realtime

    scn = paper_case("S1")
    obs, ctrl = resolve_designs(scn, None, None)
    lay, P, _ = pack_realtime(obs, ctrl, theta=scn.theta, reference=scn.reference)
    shared = BK.batch_structure(P[None, :], BK.literal_classes(lay.I))
    src = BK.generate_realtime_source(lay.I, shared)
    body = src[src.index("def rt_step"):]
    assert re.findall(r"\bfor \w+ in range\((\w+)\)", body) == ["NY"]
    assert "if " not in body.replace('"""', "").split("dt = Bc")[1]       # branches: selects
    rows = BK.buffer_rows(lay.I)
    reads = {int(k) for k in re.findall(r"Bc\[(\d+) \+ l\]", body)}
    matrices = {j for f in ("An", "Bn", "L", "C", "H", "Wf", "K", "Ss", "As", "Bs")
                for j in range(lay.P_slices[f].start, lay.P_slices[f].stop)}
    read_p = {k - rows["P"] for k in reads if rows["P"] <= k < rows["P"] + lay.nP}
    assert read_p & matrices, "the gains are run-time reads"
    assert all(P[j] != 0.0 for j in read_p & matrices)
    assert not any(rows["P"] + lay.nP <= k < rows["NB"] for k in reads)     # no act/div rows: no plant
