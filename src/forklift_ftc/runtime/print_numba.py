"""Print the step (:mod:`.step`) as numba functions over the kernel's flat arrays.

The printed functions loop over the run-time dimensions read from ``I`` and read every parameter
from ``P`` at run time, so one compiled kernel serves every design (the scalar engine,
:mod:`.kernel`).  The output is the module ``_step_numba.py`` beside this one, kept in the
repository so that numba's cache works on an ordinary file; ``tests/runtime/test_step_ir.py``
fails when it is not what this printer makes of the current definition.  Regenerate with::

    python -m forklift_ftc.runtime.print_numba --write
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

from . import schema as S
from .ir import SPACES, Arr, Assign, CallFn, Comment, Const, ExprPrinter, Ext, For, If, Ref, Sym
from .elementary import FASTMATH
from .step import program

TARGET = Path(__file__).with_name("_step_numba.py")

_SPACE_TABLE = {"P": ("OFF_P", S.P_FIELDS, "po"), "X": ("OFF_X", S.X_FIELDS, "xo"), "W": ("OFF_W", S.W_FIELDS, "wo")}
_CALLS = {"abs": "abs", "int": "int", "sqrt": "math.sqrt", "tanh": "lane_tanh", "sin": "ftc_sin",
          "isnan": "math.isnan"}


class NumbaPrinter(ExprPrinter):
    """Prints one function as numba source; keeps the offsets and derived integers it hoists."""

    def __init__(self):
        self.blocks = {}          # (space, block) -> local name
        self.exts = {}            # source -> local name
        self.names = set()        # schema constants used by name

    def base(self, arr: Arr) -> str:
        if arr.space == "I":
            return "OFF_S"
        key = (arr.space, arr.block)
        if key not in self.blocks:
            self.blocks[key] = f"{_SPACE_TABLE[arr.space][2]}_{arr.block}"
        return self.blocks[key]

    def ext(self, e: Ext) -> str:
        if e.source.isidentifier():
            self.names.add(e.source)
            return e.source
        if e.source not in self.exts:
            self.exts[e.source] = f"e{len(self.exts)}"
        return self.exts[e.source]

    def leaf(self, e, prec):
        if isinstance(e, Const):
            s = _num(e.value)
            return f"({s})" if s.startswith("-") and prec > 0 else s
        if isinstance(e, Sym):
            return e.name
        if isinstance(e, Ext):
            return self.ext(e)
        if isinstance(e, Ref):
            if e.arr.space == "noise":              # the 2-D (steps, channels) array of noise samples
                return f"noise[U({self.expr(e.idx[0])}), U({self.expr(e.idx[1])})]"
            return f"{e.arr.space}[U({self.flat(self.base(e.arr), e)})]"
        raise TypeError(f"cannot print {type(e).__name__}")

    def call(self, e) -> str:
        return f"{_CALLS[e.fn]}({', '.join(self.expr(a) for a in e.args)})"

    def select(self, e, prec) -> str:
        s = f"{self.expr(e.a, 1)} if {self.expr(e.cond, 1)} else {self.expr(e.b, 0)}"
        return f"({s})" if prec > 0 else s

    def negate(self, e, prec) -> str:
        p = self.PREC["not"]
        s = f"not {self.expr(e.a, p)}"
        return f"({s})" if p < prec else s

    def stmts(self, stmts, ind: str, out: list):
        if not stmts:
            out.append(f"{ind}pass")
        for s in stmts:
            if isinstance(s, Comment):
                out.append(f"{ind}# --- {s.text}")
            elif isinstance(s, Assign):
                tgt = s.target.name if isinstance(s.target, Sym) else self.expr(s.target)
                out.append(f"{ind}{tgt} = {self.expr(s.value)}")
            elif isinstance(s, CallFn):
                callee = program().function(s.name)
                vals = iter(s.args)
                args = [a if a in SPACES else self.expr(next(vals)) for a in callee.args]
                out.append(f"{ind}{s.name}({', '.join(args)})")
            elif isinstance(s, For):
                out.append(f"{ind}for {s.var.name} in range({self.expr(s.stop)}):")
                self.stmts(s.body, ind + "    ", out)
            elif isinstance(s, If):
                out.append(f"{ind}if {self.expr(s.cond)}:")
                self.stmts(s.body, ind + "    ", out)
                while len(s.orelse) == 1 and isinstance(s.orelse[0], If):     # else: if -> elif
                    s = s.orelse[0]
                    out.append(f"{ind}elif {self.expr(s.cond)}:")
                    self.stmts(s.body, ind + "    ", out)
                if s.orelse:
                    out.append(f"{ind}else:")
                    self.stmts(s.orelse, ind + "    ", out)
            else:
                raise TypeError(type(s).__name__)


def _num(v) -> str:
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, int):
        return str(v)
    if math.isnan(v):
        return "math.nan"
    return repr(float(v))


def print_function(fn, names: set) -> str:
    f = NumbaPrinter()
    body = []
    f.stmts(fn.body, "    ", body)
    if fn.ret is not None:
        body.append(f"    return {fn.ret.name}")
    head = [f"@njit(cache=True, fastmath=FASTMATH)", f"def {fn.name}({', '.join(fn.args)}):",
            f'    """{fn.doc} (printed from runtime/step.py)."""']
    head.append("    " + ", ".join(S.DIMS) + " = " + ", ".join(f"I[{k}]" for k in range(len(S.DIMS))))
    for (space, block), name in f.blocks.items():
        off, fields, _ = _SPACE_TABLE[space]
        head.append(f"    {name} = I[U({off} + {fields.index(block)})]")
    for src, name in f.exts.items():
        head.append(f"    {name} = {src}")
    names |= f.names
    return "\n".join(head + body) + "\n"


def print_record() -> str:
    """``record(rec, row, t, X, I, W)``: one log row, ``t`` then the columns of :data:`.schema.RECORD`
    in order, each a copy of its X or W field."""
    lines = ["@njit(cache=True, fastmath=FASTMATH)", "def record(rec, row, t, X, I, W):",
             '    """One log row [t, ' + ", ".join(c for c, *_ in S.RECORD) + '] (printed from schema.RECORD)."""',
             "    " + ", ".join(S.DIMS) + " = " + ", ".join(f"I[{k}]" for k in range(len(S.DIMS))),
             "    r = U(row)", "    rec[r, 0] = t", "    c = 1"]
    for col, space, field, dim in S.RECORD:
        off, fields = ("OFF_X", S.X_FIELDS) if space == "X" else ("OFF_W", S.W_FIELDS)
        lines += [f"    o = I[U({off} + {fields.index(field)})]   # {col}: {space}[{field}]",
                  f"    for i in range({dim}):", f"        rec[r, U(c + i)] = {space}[U(o + i)]", f"    c += {dim}"]
    return "\n".join(lines) + "\n"


def source() -> str:
    """The module text of the printed step."""
    prog = program()
    names = set()
    fns = "\n\n".join([print_function(fn, names) for fn in prog.functions.values()] + [print_record()])
    imports = ", ".join(sorted({"OFF_P", "OFF_S", "OFF_W", "OFF_X", "dstate_offsets", "par_size", "thr_offsets",
                                "xpar_offsets"} | names))
    text = (
        '"""The step of theory §6 as numba functions: PRINTED by runtime/print_numba.py from the definition in\n'
        'runtime/step.py. Do not edit: change step.py and run `python -m forklift_ftc.runtime.print_numba --write`."""\n'
        "# flake8: noqa\n"
        "import math\n\n"
        "from numba import njit\n\n"
        "# IEEE in the definition's order; the step's sine and tanh, the same bits in every target\n"
        "from .elementary import FASTMATH, ftc_sin, lane_tanh\n"
        f"from .schema import ({imports})\n\n"
        "U = __import__('numpy').uint64\n\n\n"
        + fns)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    return text + f"\n\nSOURCE_HASH = {digest!r}\n"


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description="print the step as numba functions")
    ap.add_argument("--write", action="store_true", help=f"write {TARGET.name}")
    a = ap.parse_args(argv)
    text = source()
    if a.write:
        TARGET.write_text(text)
        print(f"wrote {TARGET}")
    else:
        print(text)


if __name__ == "__main__":
    main()
