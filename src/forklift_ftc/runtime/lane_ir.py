"""Lower the printed lane-loop bodies (:mod:`.print_lanes`) straight to LLVM IR, as numba intrinsics.

The lane printer prints the step as straight-line statements of a small language: ``name = expr``
definitions, ``Bc[r + l] = name`` stores and ``ndiv``/``nbig`` integer counts, where ``expr`` is
made of names, numbers, buffer loads (``Bc[r + l]``, ``Bc[r]``, ``nzb[U(nzo + r + l)]``), the
float operators ``+ - * /``, comparisons, ``&``/``|``/``not`` on conditions, ``select``, ``abs``,
``math.sqrt``, ``math.isnan`` and the step's own ``lane_tanh``, ``lane_sin`` and ``ftc_sin``.
Compiled as numba source, each of those thousands of operations is typed and lowered one at a
time by numba's front end (about 7 of a lane kernel's 10 s of compile time).  Here a whole body is
one numba intrinsic: typed once, its IR emitted by one pass over the statements, each statement
the instruction numba would emit for it (``fadd``/``fsub``/``fmul``/``fdiv``, ``fcmp`` with
Python's semantics, ``select``, ``llvm.fabs``/``llvm.sqrt``, ``fcmp uno``; the three functions
called as the compiled numba functions they are).  The kernel's fast-math flags are added to every
instruction by numba's own pass over the module, and LLVM optimises and vectorises the lane loop
around it as before: the same operations in the same order, so the same bits.

The values hoisted out of the lane loops (``h``: once per kernel call, ``hs``: once per step) are
returned by the ``pre`` and ``step`` blocks as tuples of float64 (``Hc``, ``Hs``; conditions as
0.0/1.0) and passed to the bodies: the intrinsics are inlined where they are called, so those are
SSA values of the kernel, as numba's own locals were, and LLVM keeps them (in registers or
spilled once per call) as it did.  Measured on S1's kernel (AMD Zen 1): the same instruction
count as the numba-lowered kernel of the same statements (3946 against 3944), compile 11.5 -> 3.5-5
s in fresh processes.

With ``NUMBA_DISABLE_JIT=1`` a block is the same statements as a plain Python function (the
kernels then run as Python, as numba's own functions do), which gives the compiled bits.

Nothing here knows the paper or the forklift.
"""

from __future__ import annotations

import ast
import math
import re

import numba
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from ..errors import ParameterError
from . import elementary as EL

_F64 = ir.DoubleType()
_I1 = ir.IntType(1)
_I64 = ir.IntType(64)

#: the functions a body may call, by the name the printer gives them
_NUMBA_FUNCTIONS = {"lane_tanh": EL.lane_tanh, "lane_sin": EL.lane_sin, "ftc_sin": EL.ftc_sin}
#: named constants of the printed text
_CONSTANTS = {"NAN": math.nan, "INF": math.inf, "SIN_LIMIT": EL.SIN_LIMIT}
#: Python's comparisons on floats as LLVM's (``!=`` is true for a NaN, the others false)
_FCMP = {ast.Lt: ("<", True), ast.LtE: ("<=", True), ast.Gt: (">", True), ast.GtE: (">=", True),
         ast.Eq: ("==", True), ast.NotEq: ("!=", False)}
_FBIN = {ast.Add: "fadd", ast.Sub: "fsub", ast.Mult: "fmul", ast.Div: "fdiv"}
_IBIN = {ast.Add: "add", ast.Sub: "sub", ast.Mult: "mul"}


def hoisted_names(pre, step):
    """Where each value hoisted by ``pre`` and ``step`` (printed lines) lives in ``H``.

    Returns
    -------
    dict   name -> (``"Hc"`` (``pre``'s, once per call) or ``"Hs"`` (``step``'s, once per step), its
           index in that tuple, whether it is a condition: held there as 0.0/1.0)
    """
    out = {}
    for space, lines in (("Hc", pre), ("Hs", step)):
        j = 0
        for ln in lines:
            node = ast.parse(ln).body[0]
            if not (isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name)):
                raise ParameterError(f"lane IR: a hoisted line must define a name, got {ln!r}")
            name = node.targets[0].id
            if name in out:
                raise ParameterError(f"lane IR: {name} is hoisted twice")
            out[name] = (space, j, _is_condition(node.value, out))
            j += 1
    return out


def _is_condition(node, known):
    """Whether a printed expression is a condition (a comparison, a logic operation, ``isnan``, or
    a select or name of one), given the hoisted names ``known`` so far."""
    if isinstance(node, (ast.Compare, ast.BoolOp)):
        return True
    if isinstance(node, ast.UnaryOp):
        return isinstance(node.op, ast.Not) or _is_condition(node.operand, known)
    if isinstance(node, ast.BinOp):
        return isinstance(node.op, (ast.BitAnd, ast.BitOr))
    if isinstance(node, ast.Constant):
        return isinstance(node.value, bool)
    if isinstance(node, ast.Name):
        return node.id in ("True", "False") or (node.id in known and known[node.id][2])
    if isinstance(node, ast.Call):
        f = node.func
        if isinstance(f, ast.Attribute) and f.attr == "isnan":
            return True
        if isinstance(f, ast.Name) and f.id == "select":
            return _is_condition(node.args[1], known)
    return False


class _Lowering:
    """One block's statements lowered into ``builder`` (see :func:`block`)."""

    def __init__(self, context, builder, args, hidx):
        self.context, self.builder = context, builder
        self.args, self.hidx = args, hidx
        self.env = {}
        self.counts = {}
        self.fns = {}

    # ---- memory --------------------------------------------------------------------------------
    def _ptr(self, arr, index):
        return self.builder.gep(arr, [index], inbounds=True)

    def load(self, arr, index):
        return self.builder.load(self._ptr(arr, index))

    def hoisted(self, name):
        space, j, cond = self.hidx[name]
        v = self.builder.extract_value(self.args[space], j)
        return self.builder.fcmp_unordered("!=", v, ir.Constant(_F64, 0.0)) if cond else v

    # ---- statements ----------------------------------------------------------------------------
    def statement(self, text):
        node = ast.parse(text, mode="exec").body[0]
        b = self.builder
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            tgt = node.targets[0]
            val = self.expr(node.value)
            if isinstance(tgt, ast.Name):
                self.env[tgt.id] = val
                return
            if isinstance(tgt, ast.Subscript) and isinstance(tgt.value, ast.Name) and tgt.value.id == "Bc":
                if val.type != _F64:
                    val = b.uitofp(val, _F64)
                b.store(val, self._ptr(self.args["Bc"], self.index(tgt.slice)))
                return
        if isinstance(node, ast.AugAssign) and isinstance(node.op, ast.Add) and isinstance(node.target, ast.Name):
            val = self.expr(node.value)
            if val.type != _I64:
                raise ParameterError(f"lane IR: count {text!r} is not an integer")
            prev = self.counts.get(node.target.id, ir.Constant(_I64, 0))
            self.counts[node.target.id] = b.add(prev, val)
            return
        raise ParameterError(f"lane IR: cannot lower the statement {text!r}")

    # ---- expressions ---------------------------------------------------------------------------
    def index(self, node):
        """An integer index expression (``r + l``, ``U(nzo + r + l)``, ``r``)."""
        b = self.builder
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "U":
            return self.index(node.args[0])
        if isinstance(node, ast.Constant) and isinstance(node.value, int) and not isinstance(node.value, bool):
            return ir.Constant(_I64, node.value)
        if isinstance(node, ast.Name) and node.id in ("l", "nzo"):
            return self.args[node.id]
        if isinstance(node, ast.BinOp) and type(node.op) in _IBIN:
            return getattr(b, _IBIN[type(node.op)])(self.index(node.left), self.index(node.right))
        raise ParameterError(f"lane IR: cannot lower the index {ast.unparse(node)!r}")

    def _cond(self, v):
        return v if v.type == _I1 else self.builder.fcmp_unordered("!=", v, ir.Constant(_F64, 0.0))

    def _float(self, v):
        if v.type == _F64:
            return v
        if v.type == _I1:
            return self.builder.uitofp(v, _F64)
        return self.builder.sitofp(v, _F64)

    def expr(self, node):
        b = self.builder
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool):
                return ir.Constant(_I1, int(v))
            if isinstance(v, (int, float)):
                return ir.Constant(_F64, float(v))
        elif isinstance(node, ast.Name):
            n = node.id
            if n in self.env:
                return self.env[n]
            if n in self.hidx:
                return self.hoisted(n)
            if n in ("t", "dt", "zero"):
                return self.args[n]
            if n in _CONSTANTS:
                return ir.Constant(_F64, _CONSTANTS[n])
        elif isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id in ("Bc", "nzb"):
            return self.load(self.args[node.value.id], self.index(node.slice))
        elif isinstance(node, ast.BinOp):
            a, c = self.expr(node.left), self.expr(node.right)
            op = type(node.op)
            if op in _FBIN and a.type == _F64 and c.type == _F64:
                return getattr(b, _FBIN[op])(a, c)
            if op in (ast.BitAnd, ast.BitOr) and a.type == _I1 and c.type == _I1:
                return b.and_(a, c) if op is ast.BitAnd else b.or_(a, c)
        elif isinstance(node, ast.UnaryOp):
            a = self.expr(node.operand)
            if isinstance(node.op, ast.USub) and a.type == _F64:
                return b.fneg(a)
            if isinstance(node.op, ast.Not):
                return b.not_(self._cond(a))
        elif isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _FCMP:
            a, c = self.expr(node.left), self.expr(node.comparators[0])
            if a.type == _F64 and c.type == _F64:
                op, ordered = _FCMP[type(node.ops[0])]
                return (b.fcmp_ordered if ordered else b.fcmp_unordered)(op, a, c)
        elif isinstance(node, ast.Call):
            return self.call(node)
        raise ParameterError(f"lane IR: cannot lower the expression {ast.unparse(node)!r}")

    def call(self, node):
        b = self.builder
        f = node.func
        name = f.id if isinstance(f, ast.Name) else (f"math.{f.attr}" if isinstance(f, ast.Attribute)
                                                     and isinstance(f.value, ast.Name) and f.value.id == "math" else None)
        args = [self.expr(a) for a in node.args]
        if name == "select" and len(args) == 3:
            c, x, y = args
            if x.type != y.type:
                x, y = self._float(x), self._float(y)
            return b.select(self._cond(c), x, y)
        if name == "int" and len(args) == 1:
            a = args[0]
            return b.zext(a, _I64) if a.type == _I1 else b.fptosi(a, _I64)
        if name in ("abs", "math.sqrt") and len(args) == 1 and args[0].type == _F64:
            fn = b.module.declare_intrinsic("llvm.fabs" if name == "abs" else "llvm.sqrt", [_F64])
            return b.call(fn, args)
        if name == "math.isnan" and len(args) == 1 and args[0].type == _F64:
            return b.fcmp_unordered("uno", args[0], args[0])
        if name in _NUMBA_FUNCTIONS and len(args) == 1 and args[0].type == _F64:
            impl = self.fns.get(name)
            if impl is None:
                tctx = self.context.typing_context
                fnty = tctx.resolve_value_type(_NUMBA_FUNCTIONS[name])
                sig = fnty.get_call_type(tctx, (types.float64,), {})
                impl = self.fns[name] = self.context.get_function(fnty, sig)
            return impl(b, (args[0],))
        raise ParameterError(f"lane IR: cannot lower the call {ast.unparse(node)!r}")


def _python_block(lines, hidx, count, out):
    """:func:`block` as plain Python, for ``NUMBA_DISABLE_JIT=1`` (the kernels then run as Python:
    the same statements, executed one by one, with the step's elementary functions in Python)."""
    nodes = [ast.parse(ln).body[0] for ln in lines]
    defined = {n.targets[0].id for n in nodes if isinstance(n, ast.Assign) and isinstance(n.targets[0], ast.Name)}
    used = set(re.findall(r"\b\w+\b", "\n".join(lines)))
    head = [f"{name} = ({space}[{j}] != 0.0)" if cond else f"{name} = {space}[{j}]"
            for name, (space, j, cond) in hidx.items() if name in used and name not in defined]
    tail = (f"return ({''.join(f'float({n}), ' for n in out)})" if out is not None
            else f"return {count}" if count else "return 0")
    src = ("def run_block(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l):\n"
           + "".join(f"    {ln}\n" for ln in head + ([f"{count} = 0"] if count else []) + list(lines) + [tail]))
    ns = {"select": EL.select, "math": math, "U": int, **_NUMBA_FUNCTIONS, **_CONSTANTS}
    exec(compile(src, "<lane_ir block>", "exec"), ns)
    return ns["run_block"]


def _tuple_type(n):
    return types.UniTuple(types.float64, n) if n else types.Tuple(())


def _is_hoisted(ty):
    return ty == types.Tuple(()) or (isinstance(ty, types.UniTuple) and ty.dtype == types.float64)


def block(lines, hidx, *, count=None, returns=None):
    """A numba intrinsic running the printed ``lines`` for one lane.

    Parameters
    ----------
    lines : sequence of str   printed statements (:class:`.print_lanes.LanePrinter`'s ``pre``,
        ``step`` or a body)
    hidx : dict               :func:`hoisted_names` of the kernel
    count : str, optional     the integer count the block adds to (``"ndiv"``, ``"nbig"``): the
        intrinsic returns this lane's increment (int64)
    returns : {"Hc", "Hs"}, optional   the block defines those hoisted values and returns them
        as a tuple of float64 (conditions as 0.0/1.0), in the order of ``hidx``

    Returns
    -------
    intrinsic ``f(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)``: Bc and nzb float64 arrays (C order,
    one dimension: the lane buffer, the noise block), Hc and Hs the tuples of the hoisted values
    (``()`` where there are none yet), nzo and l int64 (offset into the noise block, the lane), t,
    dt, zero float64.  It returns the tuple (``returns``), the count's increment (``count``) or 0.
    Inlined where it is called: the hoisted values are SSA values of the kernel, as numba's own
    locals are, and the lane loop around a body vectorises as before.
    """
    lines = tuple(lines)
    for ln in lines:                       # a syntax error surfaces at print time, not in numba's lowering
        ast.parse(ln)
    out = sorted((j, n) for n, (sp, j, _) in hidx.items() if sp == returns) if returns else []
    out = [n for _, n in out]
    if numba.config.DISABLE_JIT:
        return _python_block(lines, hidx, count, out if returns else None)

    @intrinsic
    def run_block(typingctx, Bc, Hc, Hs, nzb, nzo, t, dt, zero, l):
        for a in (Bc, nzb):
            if not (isinstance(a, types.Array) and a.dtype == types.float64 and a.ndim == 1 and a.layout == "C"):
                return None
        if not (_is_hoisted(Hc) and _is_hoisted(Hs)):
            return None
        rty = _tuple_type(len(out)) if returns else types.int64
        sig = rty(Bc, Hc, Hs, nzb, nzo, t, dt, zero, l)

        def codegen(context, builder, signature, args):
            env = {"Bc": context.make_array(signature.args[0])(context, builder, args[0]).data,
                   "nzb": context.make_array(signature.args[3])(context, builder, args[3]).data,
                   "Hc": args[1], "Hs": args[2]}
            for name, j, ty in (("nzo", 4, types.int64), ("t", 5, types.float64), ("dt", 6, types.float64),
                                ("zero", 7, types.float64), ("l", 8, types.int64)):
                env[name] = context.cast(builder, args[j], signature.args[j], ty)
            low = _Lowering(context, builder, env, hidx)
            for ln in lines:
                low.statement(ln)
            extra = set(low.counts) - {count}
            if extra:
                raise ParameterError(f"lane IR: the block counts {sorted(extra)}, expected {count}")
            if returns:
                return context.make_tuple(builder, rty, [low._float(low.env[n]) for n in out])
            return low.counts.get(count, ir.Constant(_I64, 0)) if count else ir.Constant(_I64, 0)

        return sig, codegen

    return run_block
