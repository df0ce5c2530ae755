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
from .ir import SPACES, Arr, Assign, Bin, Call, CallFn, Cmp, Comment, Const, Expr, Ext, For, If, Logic, Neg, Ref, \
    Select, Sym
from .step import program

TARGET = Path(__file__).with_name("_step_numba.py")

_SPACE_TABLE = {"P": ("OFF_P", S.P_FIELDS, "po"), "X": ("OFF_X", S.X_FIELDS, "xo"), "W": ("OFF_W", S.W_FIELDS, "wo")}
_PREC = {"or": 1, "and": 2, "not": 3, "cmp": 4, "+": 5, "-": 5, "*": 6, "/": 6, "neg": 7}


class _Fn:
    """State of printing one function: the offsets and derived integers it hoists."""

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


def _num(v) -> str:
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, int):
        return str(v)
    if math.isnan(v):
        return "math.nan"
    return repr(float(v))


def expr(e: Expr, f: _Fn, prec: int = 0) -> str:
    """Python source of ``e`` (parenthesised where its precedence is below ``prec``)."""
    if isinstance(e, Const):
        s = _num(e.value)
        return f"({s})" if s.startswith("-") and prec > 0 else s
    if isinstance(e, Sym):
        return e.name
    if isinstance(e, Ext):
        return f.ext(e)
    if isinstance(e, Ref):
        if e.arr.space == "noise":                  # the 2-D (steps, channels) array of noise samples
            return f"noise[U({expr(e.idx[0], f)}), U({expr(e.idx[1], f)})]"
        return f"{e.arr.space}[U({index(e, f)})]"
    if isinstance(e, Bin):
        p = _PREC[e.op]
        s = f"{expr(e.a, f, p)} {e.op} {expr(e.b, f, p + 1)}"     # left-associative: the order is kept
        return f"({s})" if p < prec else s
    if isinstance(e, Neg):
        s = f"-{expr(e.a, f, _PREC['neg'])}"
        return f"({s})" if _PREC["neg"] < prec else s
    if isinstance(e, Cmp):
        p = _PREC["cmp"]
        s = f"{expr(e.a, f, p + 1)} {e.op} {expr(e.b, f, p + 1)}"
        return f"({s})" if p < prec else s
    if isinstance(e, Logic):
        if e.op == "not":
            p = _PREC["not"]
            s = f"not {expr(e.a, f, p)}"
        else:
            p = _PREC[e.op]
            s = f"{expr(e.a, f, p)} {e.op} {expr(e.b, f, p + 1)}"
        return f"({s})" if p < prec else s
    if isinstance(e, Call):
        name = {"abs": "abs", "int": "int", "sqrt": "math.sqrt", "tanh": "math.tanh", "sin": "math.sin",
                "isnan": "math.isnan"}[e.fn]
        return f"{name}({', '.join(expr(a, f) for a in e.args)})"
    if isinstance(e, Select):
        s = f"{expr(e.a, f, 1)} if {expr(e.cond, f, 1)} else {expr(e.b, f, 0)}"
        return f"({s})" if prec > 0 else s
    raise TypeError(f"cannot print {type(e).__name__}")


def index(r: Ref, f: _Fn) -> str:
    """The flat index of an array element: ``base + sub + sum(i_k * stride_k)``."""
    a = r.arr
    parts = [f.base(a)]
    if not (isinstance(a.sub, Const) and a.sub.value == 0):
        parts.append(expr(a.sub, f, _PREC["+"] + 1))
    for i, s in zip(r.idx, a.strides):
        if isinstance(i, Const) and i.value == 0:
            continue
        if isinstance(s, Const) and s.value == 1:
            parts.append(expr(i, f, _PREC["+"] + 1))
        else:
            parts.append(f"{expr(i, f, _PREC['*'])} * {expr(s, f, _PREC['*'] + 1)}")
    return " + ".join(parts)


def _stmts(stmts, f: _Fn, ind: str, out: list):
    if not stmts:
        out.append(f"{ind}pass")
    for s in stmts:
        if isinstance(s, Comment):
            out.append(f"{ind}# --- {s.text}")
        elif isinstance(s, Assign):
            tgt = s.target.name if isinstance(s.target, Sym) else expr(s.target, f)
            out.append(f"{ind}{tgt} = {expr(s.value, f)}")
        elif isinstance(s, CallFn):
            callee = program().function(s.name)
            vals = iter(s.args)
            args = [a if a in SPACES else expr(next(vals), f) for a in callee.args]
            out.append(f"{ind}{s.name}({', '.join(args)})")
        elif isinstance(s, For):
            out.append(f"{ind}for {s.var.name} in range({expr(s.stop, f)}):")
            _stmts(s.body, f, ind + "    ", out)
        elif isinstance(s, If):
            out.append(f"{ind}if {expr(s.cond, f)}:")
            _stmts(s.body, f, ind + "    ", out)
            while len(s.orelse) == 1 and isinstance(s.orelse[0], If):     # else: if -> elif
                s = s.orelse[0]
                out.append(f"{ind}elif {expr(s.cond, f)}:")
                _stmts(s.body, f, ind + "    ", out)
            if s.orelse:
                out.append(f"{ind}else:")
                _stmts(s.orelse, f, ind + "    ", out)
        else:
            raise TypeError(type(s).__name__)


def print_function(fn, names: set) -> str:
    f = _Fn()
    body = []
    _stmts(fn.body, f, "    ", body)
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


def source() -> str:
    """The module text of the printed step."""
    prog = program()
    names = set()
    fns = "\n\n".join(print_function(fn, names) for fn in prog.functions.values())
    imports = ", ".join(sorted({"OFF_P", "OFF_S", "OFF_W", "OFF_X", "dstate_offsets", "par_size", "thr_offsets",
                                "xpar_offsets"} | names))
    text = (
        '"""The step of theory §6 as numba functions: PRINTED by runtime/print_numba.py from the definition in\n'
        'runtime/step.py. Do not edit: change step.py and run `python -m forklift_ftc.runtime.print_numba --write`."""\n'
        "# flake8: noqa\n"
        "import math\n\n"
        "from numba import njit\n\n"
        f"from .schema import ({imports})\n\n"
        "U = __import__('numpy').uint64\n"
        'FASTMATH = {"reassoc", "contract", "nsz"}   # no nnan/ninf: NaN marks dropouts and divergence\n\n\n'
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
