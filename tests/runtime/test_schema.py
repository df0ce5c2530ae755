"""runtime/schema.py is the one definition of the flat-array layouts: its sub-blocks tile their
blocks, the packer's layout and the record follow it, and no other module does offset arithmetic
on the flat arrays (issue 24)."""

from __future__ import annotations

import re

import pytest

import forklift_ftc as ff
from forklift_ftc.runtime import kernel as K
from forklift_ftc.runtime import schema as S
from forklift_ftc.runtime.layout import initial_state, make_layout
from tests.helpers import ROOT


def _tiles(slices: dict, size: int) -> bool:
    """Whether the slices, in order, cover 0 .. size without gap or overlap."""
    o = 0
    for sl in slices.values():
        if sl.start != o or sl.stop < sl.start:
            return False
        o = sl.stop
    return o == size


@pytest.mark.parametrize("n, m, p, q", [(6, 2, 5, 3), (2, 1, 1, 1), (4, 3, 4, 4)])
def test_sub_blocks_tile_their_blocks_and_the_layout_follows_the_schema(n, m, p, q):
    lay = make_layout(n=n, m=m, p=p, q=q, d=2, nf=3, ns=2, nn=1, monitored=range(q))
    size = lambda blocks, name: blocks[name].stop - blocks[name].start      # noqa: E731
    assert _tiles(S.thr_slices(q), size(lay.P_slices, "thr"))
    assert _tiles(S.xpar_slices(q, p), size(lay.X_slices, "par"))
    ds = S.dstate_slices(q)
    assert _tiles(ds, ds["init"].stop) and size(lay.X_slices, "dstate") == ds["init"].stop + 1   # + the spare
    npr = S.par_size(p, m)
    assert _tiles({"scalars": slice(0, S.PAR_F0), **S.par_row_slices(p, m)}, npr)
    assert size(lay.P_slices, "par") == q * npr
    assert size(lay.X_slices, "wthr") == S.WTHR_SIZE == S.WTHR_S + S.THR_POLES
    cols = S.record_columns(n, m, p, q)
    assert _tiles({k: v for k, v in cols.items() if k != "_width"}, cols["_width"])
    # the views of a state name the schema's parts, and reject others
    X = initial_state(lay, 2.5)
    assert (lay.view(X, "dstate", "flag_time") == -1.0).all() and (lay.view(X, "dstate", "flag") == 0.0).all()
    assert (lay.view(X, "rho") == 2.5).all() and lay.view(X, "par", "y_prev").shape == (p,)
    with pytest.raises(ff.errors.ParameterError, match="no named part"):
        lay.view(X, "dstate", "y_prev")


def test_fault_kinds_are_one_enum():
    kinds = {ff.faults.Gain: S.FaultKind.GAIN, ff.faults.Stuck: S.FaultKind.STUCK, ff.faults.Bias: S.FaultKind.BIAS,
             ff.faults.Drift: S.FaultKind.DRIFT, ff.faults.Noise: S.FaultKind.NOISE,
             ff.faults.Dropout: S.FaultKind.DROPOUT, ff.faults.Saturation: S.FaultKind.SATURATION}
    assert all(cls.kind is kind for cls, kind in kinds.items()) and len(set(kinds.values())) == len(S.FaultKind)
    assert (K._GAIN, K._SAT) == (int(S.FaultKind.GAIN), int(S.FaultKind.SATURATION))


#: the patterns of issue 24: sub-block offsets of "thr" and of "dstate" written out by hand
OFFSET_ARITHMETIC = re.compile(r"4 \* KT|2 \* q \* KT|2 \* q:|ds\[2|\b[2-5] \* q\b(?! \*)")


def test_no_offset_arithmetic_outside_the_schema():
    src = ROOT / "src" / "forklift_ftc"
    files = [*src.glob("runtime/*.py"), *src.glob("sim/*.py"), *src.glob("campaign/*.py"), src / "realtime.py"]
    hits = [f"{path.relative_to(src)}:{k}: {line.strip()}"
            for path in sorted(files) if path.name != "schema.py"
            for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if OFFSET_ARITHMETIC.search(line)]
    assert hits == []
