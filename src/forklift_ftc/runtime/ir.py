"""A small intermediate representation of the run-time step, and the pass that specialises it.

The step of theory §6 is defined once (:mod:`.step`) as a program of this IR: statements
(assignment, ``for`` over a dimension, ``if``/``else``) over scalar expressions that read and
write named arrays.  Printers turn the program into source for a target:

* :mod:`.print_numba`: numba loops over the run-time dimensions on the kernel's flat arrays
  (one compiled kernel serves every design);
* :mod:`.print_c`: C99 for one design, after :func:`specialise` has unrolled every loop, folded
  every quantity that depends on the design only (dimensions, switches, structural zeros and
  ones of the gains) and dropped the dead branches.

Floating-point order: a sum is accumulated left to right in the order the program writes it
(``v = 0; v = v + a0; v = v + a1 ...``); specialisation drops exact zero terms (``0 * x``,
``x + 0``) and unit factors and never reorders, so a specialised program computes the same
numbers as the generic one wherever no dropped term is infinite or NaN.

Arrays live in one of five spaces: ``"P"`` (parameters, read-only), ``"I"`` (integer
structure: the monitored indices and slots), ``"X"`` (the evolving state), ``"W"`` (the step's
workspace and outputs) and ``"in"`` (arguments).  An array is a strided view of its block:
``flat = block offset + sub + sum(index_k * stride_k)``.

Nothing here knows the step, the paper or the forklift.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field


#: the names of the array arguments (the spaces of :class:`Arr`); "noise" is a 2-D array
#: (steps, channels) indexed ``noise[k, j]``
SPACES = ("X", "P", "I", "W", "noise")


# ---- expressions --------------------------------------------------------------------------------
class Expr:
    """A scalar expression (float, int or bool)."""

    __slots__ = ()

    # arithmetic
    def __add__(self, o):
        return Bin("+", self, wrap(o))

    def __radd__(self, o):
        return Bin("+", wrap(o), self)

    def __sub__(self, o):
        return Bin("-", self, wrap(o))

    def __rsub__(self, o):
        return Bin("-", wrap(o), self)

    def __mul__(self, o):
        return Bin("*", self, wrap(o))

    def __rmul__(self, o):
        return Bin("*", wrap(o), self)

    def __truediv__(self, o):
        return Bin("/", self, wrap(o))

    def __rtruediv__(self, o):
        return Bin("/", wrap(o), self)

    def __neg__(self):
        return Neg(self)

    # comparisons (== and != are the methods eq / ne: Expr objects stay hashable)
    def __lt__(self, o):
        return Cmp("<", self, wrap(o))

    def __le__(self, o):
        return Cmp("<=", self, wrap(o))

    def __gt__(self, o):
        return Cmp(">", self, wrap(o))

    def __ge__(self, o):
        return Cmp(">=", self, wrap(o))

    def eq(self, o):
        return Cmp("==", self, wrap(o))

    def ne(self, o):
        return Cmp("!=", self, wrap(o))

    def __getitem__(self, idx):
        raise TypeError("only arrays can be indexed")


def wrap(v) -> Expr:
    """A Python number as a constant; an Expr as it is."""
    if isinstance(v, Expr):
        return v
    if isinstance(v, bool):
        return Const(v)
    if isinstance(v, (int, float)):
        return Const(v)
    raise TypeError(f"cannot use {type(v).__name__} in an IR expression")


@dataclass(frozen=True, eq=False)
class Const(Expr):
    value: object


@dataclass(frozen=True, eq=False)
class Sym(Expr):
    """A named scalar: ``kind`` "dim" (a dimension), "arg" (a function argument), "local" (a
    variable of the function), "loop" (a loop index), "index" (an integer derived from the
    dimensions, see :class:`Ext`)."""

    name: str
    kind: str
    ctype: str = "double"


@dataclass(frozen=True, eq=False)
class Ext(Expr):
    """An integer the printers spell as ``source`` (numba) and the specialiser computes as
    ``fn(dims)`` (a dict of the dimensions)."""

    source: str
    fn: object


@dataclass(frozen=True, eq=False)
class Bin(Expr):
    op: str
    a: Expr
    b: Expr


@dataclass(frozen=True, eq=False)
class Neg(Expr):
    a: Expr


@dataclass(frozen=True, eq=False)
class Cmp(Expr):
    op: str
    a: Expr
    b: Expr


@dataclass(frozen=True, eq=False)
class Logic(Expr):
    """``and`` / ``or`` of two conditions (short-circuit), ``not`` of one (b is None)."""

    op: str
    a: Expr
    b: Expr | None = None


@dataclass(frozen=True, eq=False)
class Call(Expr):
    """A function of the target's maths library: abs, sqrt, tanh, sin, isnan, int."""

    fn: str
    args: tuple


@dataclass(frozen=True, eq=False)
class Select(Expr):
    """``a if cond else b``."""

    cond: Expr
    a: Expr
    b: Expr


def land(a, b):
    return Logic("and", wrap(a), wrap(b))


def lor(a, b):
    return Logic("or", wrap(a), wrap(b))


def lnot(a):
    return Logic("not", wrap(a))


def fabs(a):
    return Call("abs", (wrap(a),))


def sqrt(a):
    return Call("sqrt", (wrap(a),))


def tanh(a):
    return Call("tanh", (wrap(a),))


def sin(a):
    return Call("sin", (wrap(a),))


def isnan(a):
    return Call("isnan", (wrap(a),))


def to_int(a):
    return Call("int", (wrap(a),))


def select(cond, a, b):
    return Select(wrap(cond), wrap(a), wrap(b))


NAN = Const(math.nan)


@dataclass(frozen=True, eq=False)
class Arr:
    """A named strided view of block ``block`` of space ``space``.

    ``shape`` and ``strides``: tuples of integer expressions (dimensions, constants, Ext);
    ``sub``: the offset of the view in its block.  ``ctype``: "double", "int" (structure) or "time"
    (a time or a rate of time: a single-precision print keeps it in double).  ``arr[i]`` /
    ``arr[i, j]`` is a :class:`Ref`.
    """

    name: str
    space: str
    block: str
    shape: tuple
    strides: tuple
    sub: Expr = field(default_factory=lambda: Const(0))
    ctype: str = "double"
    doc: str = ""

    def __getitem__(self, idx):
        if not isinstance(idx, tuple):
            idx = (idx,)
        if len(idx) != len(self.shape):
            raise TypeError(f"array {self.name} has {len(self.shape)} indices, got {len(idx)}")
        return Ref(self, tuple(wrap(i) for i in idx))


@dataclass(frozen=True, eq=False)
class Ref(Expr):
    arr: Arr
    idx: tuple


# ---- statements ---------------------------------------------------------------------------------
@dataclass(eq=False)
class Assign:
    target: object          # Ref or Sym (local)
    value: Expr


@dataclass(eq=False)
class For:
    var: Sym
    stop: Expr
    body: list


@dataclass(eq=False)
class If:
    cond: Expr
    body: list
    orelse: list


@dataclass(eq=False)
class Comment:
    text: str


@dataclass(eq=False)
class CallFn:
    """A call of another function of the program: ``args`` the caller's values of the callee's
    scalar arguments (in its order; the arrays are passed through).  The specialiser inlines it."""

    name: str
    args: tuple


@dataclass(eq=False)
class Function:
    """A function of the program: ``args`` (names of its arguments, in order; the array spaces
    among them are arrays), ``body``, and ``ret`` the local it returns (None: nothing)."""

    name: str
    args: tuple
    body: list
    doc: str = ""
    ret: object = None


@dataclass(eq=False)
class Program:
    """The functions, the dimensions and the arrays they use."""

    functions: dict
    dims: tuple
    arrays: dict

    def function(self, name: str) -> Function:
        return self.functions[name]


class Builder:
    """Writes a :class:`Program` with Python control flow as context managers::

        b = Builder()
        n, = b.dims("n")
        with b.function("f", ("t",)):
            v = b.local("v")
            b.set(v, 0.0)
            with b.loop("i", n) as i:
                b.set(v, v + A[i] * x[i])
    """

    def __init__(self):
        self._functions = {}
        self._dims = []
        self._arrays = {}
        self._stack = None
        self._last_if = None

    # declarations
    def dims(self, *names):
        out = []
        for nm in names:
            s = Sym(nm, "dim", "int")
            self._dims.append(s)
            out.append(s)
        return tuple(out)

    def array(self, name, space, block, shape, strides=None, sub=0, *, ctype="double", doc=""):
        shape = tuple(wrap(s) for s in shape)
        if strides is None:                      # row-major
            strides = []
            acc = Const(1)
            for s in reversed(shape):
                strides.append(acc)
                acc = s if (isinstance(acc, Const) and acc.value == 1) else Bin("*", acc, s)
            strides = tuple(reversed(strides))
        a = Arr(name, space, block, shape, tuple(wrap(s) for s in strides), wrap(sub), ctype, doc)
        if name in self._arrays:
            raise ValueError(f"array {name!r} declared twice")
        self._arrays[name] = a
        return a

    def local(self, name, ctype="double"):
        return Sym(name, "local", ctype)

    # structure
    @contextlib.contextmanager
    def function(self, name, args=(), doc=""):
        body = []
        self._stack = [body]
        self._ret = None
        specs = [a.split(":") if ":" in a else (a, "int" if a == "k" else "double") for a in args]   # "name:ctype"
        yield tuple(Sym(a, "arg", ct) for a, ct in specs if a not in SPACES)
        self._functions[name] = Function(name, tuple(a for a, _ in specs), body, doc, self._ret)
        self._stack = None

    def returns(self, local):
        """The function returns ``local`` (an int or float local) at its end."""
        self._ret = local

    def _emit(self, stmt):
        self._stack[-1].append(stmt)
        self._last_if = stmt if isinstance(stmt, If) else None

    def set(self, target, value):
        if not isinstance(target, (Ref, Sym)):
            raise TypeError("assign to an array element or a local")
        self._emit(Assign(target, wrap(value)))

    def comment(self, text):
        self._emit(Comment(text))

    def call(self, name, *args):
        """Call function ``name`` (defined before) with the values of its scalar arguments."""
        if name not in self._functions:
            raise NameError(f"function {name!r} is not defined (yet)")
        self._emit(CallFn(name, tuple(wrap(a) for a in args)))

    @contextlib.contextmanager
    def loop(self, var, stop):
        v = Sym(var, "loop", "int")
        body = []
        self._stack.append(body)
        yield v
        self._stack.pop()
        self._emit(For(v, wrap(stop), body))

    @contextlib.contextmanager
    def when(self, cond):
        body = []
        self._stack.append(body)
        yield
        self._stack.pop()
        self._emit(If(wrap(cond), body, []))

    @contextlib.contextmanager
    def otherwise(self):
        node = self._last_if
        if node is None:
            raise SyntaxError("otherwise() must follow when()")
        body = []
        self._stack.append(body)
        yield
        self._stack.pop()
        node.orelse = body
        self._last_if = None

    def program(self) -> Program:
        return Program(dict(self._functions), tuple(self._dims), dict(self._arrays))


# ---- printing ------------------------------------------------------------------------------------
class ExprPrinter:
    """Prints IR expressions with the fewest parentheses that keep their order (binary operators
    are left-associative: ``a - (b - c)`` keeps its parentheses, so no sum is re-associated).

    A target gives its leaves (:meth:`leaf`: constants, symbols, array elements), its function
    calls (:meth:`call`), ``if``-expressions (:meth:`select`), logical negation (:meth:`negate`)
    and the tokens of :data:`LOGIC`; :data:`NEG_INNER` is the precedence the operand of a unary
    minus is printed at (above ``neg`` where ``--x`` means something else)."""

    PREC = {"or": 1, "and": 2, "not": 3, "cmp": 4, "+": 5, "-": 5, "*": 6, "/": 6, "neg": 7}
    LOGIC = {"and": "and", "or": "or"}
    NEG_INNER = 7

    def leaf(self, e, prec):                     # pragma: no cover - every target defines it
        raise TypeError(f"cannot print {type(e).__name__}")

    def call(self, e) -> str:                    # pragma: no cover
        raise NotImplementedError

    def select(self, e, prec) -> str:            # pragma: no cover
        raise NotImplementedError

    def negate(self, e, prec) -> str:            # pragma: no cover
        raise NotImplementedError

    def expr(self, e, prec: int = 0) -> str:
        """The source of ``e``, parenthesised where its precedence is below ``prec``."""
        P = self.PREC
        if isinstance(e, Bin):
            p = P[e.op]
            s = f"{self.expr(e.a, p)} {e.op} {self.expr(e.b, p + 1)}"
        elif isinstance(e, Neg):
            p = P["neg"]
            s = f"-{self.expr(e.a, self.NEG_INNER)}"
        elif isinstance(e, Cmp):
            p = P["cmp"]
            s = f"{self.expr(e.a, p + 1)} {e.op} {self.expr(e.b, p + 1)}"
        elif isinstance(e, Logic) and e.op != "not":
            p = P[e.op]
            s = f"{self.expr(e.a, p)} {self.LOGIC[e.op]} {self.expr(e.b, p + 1)}"
        elif isinstance(e, Logic):
            return self.negate(e, prec)
        elif isinstance(e, Call):
            return self.call(e)
        elif isinstance(e, Select):
            return self.select(e, prec)
        else:
            return self.leaf(e, prec)
        return f"({s})" if p < prec else s

    def flat(self, base: str, ref) -> str:
        """The flat index of an array element: ``base + sub + sum(index_k * stride_k)`` (zero
        terms and unit strides left out)."""
        a, P = ref.arr, self.PREC
        parts = [base]
        if not (isinstance(a.sub, Const) and a.sub.value == 0):
            parts.append(self.expr(a.sub, P["+"] + 1))
        for i, st in zip(ref.idx, a.strides):
            if isinstance(i, Const) and i.value == 0:
                continue
            if isinstance(st, Const) and st.value == 1:
                parts.append(self.expr(i, P["+"] + 1))
            else:
                parts.append(f"{self.expr(i, P['*'])} * {self.expr(st, P['*'] + 1)}")
        return " + ".join(parts)


# ---- specialisation ------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Elem(Expr):
    """One element of an array after specialisation: ``arr`` at integer indices ``idx``, flat
    position ``flat`` in its space; ``value`` its design-time value for P and I (None for X, W)."""

    arr: Arr
    idx: tuple
    flat: int
    value: object = None


@dataclass
class Unrolled:
    """A specialised function: straight-line statements (Assign, If, Comment) over :class:`Elem`
    and dynamic locals; ``locals`` the locals it assigns (name -> ctype)."""

    name: str
    args: tuple
    body: list
    locals: dict
    ret: object = None          # the returned value (an Expr or a number), None: nothing


class _Dyn:
    """Marker: a local whose value is only known at run time."""


_DYN = _Dyn()


def _is_num(v):
    return isinstance(v, (bool, int, float)) and not isinstance(v, Expr)


def _c(v):
    return v if isinstance(v, Expr) else Const(v)


class Specialiser:
    """Unrolls and folds a :class:`Program` for one design.

    Parameters
    ----------
    program : Program
    dims : dict       the dimensions, name -> int
    offsets : dict    (space, block) -> the block's offset in its space
    values : dict     space -> the flat design-time array of the space ("P", "I"); reads of other
                      spaces stay run-time reads, and so do the entries of a sequence that are None
                      (the lane kernels: a parameter that differs between the lanes)
    args : dict       arguments known at design time (name -> number); the others stay symbols
    omit : iterable   functions whose calls are left out (a target that runs them apart)
    """

    def __init__(self, program, *, dims, offsets, values, args=None, omit=()):
        self.program = program
        self.dims = dict(dims)
        self.offsets = offsets
        self.values = values
        self.args = dict(args or {})
        self.omit = frozenset(omit)

    # integer / static evaluation
    def _int(self, e, env):
        v = num(self._eval(e, env))
        if v is None:
            raise ValueError(f"index is not known at design time: {e}")
        return int(v)

    def _elem(self, ref, env):
        a = ref.arr
        idx = tuple(self._int(i, env) for i in ref.idx)
        for k, (i, s) in enumerate(zip(idx, a.shape)):
            ext = self._int(s, env)
            if not 0 <= i < ext:
                raise IndexError(f"{a.name}{list(idx)}: index {k} out of range {ext}")
        flat = self.offsets[(a.space, a.block)] + self._int(a.sub, env)
        for i, s in zip(idx, a.strides):
            flat += i * self._int(s, env)
        vals = self.values.get(a.space)
        v = None if vals is None else vals[flat]
        if v is not None:                    # known at design time (None: a run-time read of P)
            v = int(v) if a.ctype == "int" else float(v)
        return Elem(a, idx, flat, v)

    def _eval(self, e, env):
        """A number where ``e`` is a constant, else a folded Expr (Elem of P/I: design-time known,
        see :func:`num`)."""
        if isinstance(e, Const):
            return e.value
        if isinstance(e, Sym):
            if e.kind in ("dim",):
                return self.dims[e.name]
            if e.kind == "arg":
                return self.args.get(e.name, e)     # known at design time, a caller's value, or a symbol
            if e.kind in ("loop",):
                return env[e.name]
            if e.kind == "local":
                v = env.get(e.name, _DYN)
                return e if v is _DYN else v
            raise ValueError(f"unknown symbol kind {e.kind}")
        if isinstance(e, Ext):
            return int(e.fn(self.dims))
        if isinstance(e, Ref):
            if e.arr.space == "noise":               # run-time rows (the step k): a residual read
                return Ref(e.arr, tuple(_c(self._eval(i, env)) for i in e.idx))
            return self._elem(e, env)
        if isinstance(e, Bin):
            a, b = self._eval(e.a, env), self._eval(e.b, env)
            if _is_num(a) and _is_num(b):
                return _binop(e.op, a, b)
            return _fold_bin(e.op, a, b)
        if isinstance(e, Neg):
            a = self._eval(e.a, env)
            return -a if _is_num(a) else Neg(_c(a))
        if isinstance(e, Cmp):
            a, b = self._eval(e.a, env), self._eval(e.b, env)
            va, vb = num(a), num(b)
            if va is not None and vb is not None:
                return _cmp(e.op, va, vb)
            return Cmp(e.op, _c(a), _c(b))
        if isinstance(e, Logic):
            a = self._eval(e.a, env)
            va = num(a)
            if e.op == "not":
                if va is not None:
                    return not va
                if isinstance(a, Logic) and a.op == "not":       # not not c -> c
                    return a.a
                return Logic("not", _c(a))
            if va is not None:                   # short-circuit at design time
                if e.op == "and" and not va:
                    return False
                if e.op == "or" and va:
                    return True
                b = self._eval(e.b, env)
                vb = num(b)
                return bool(vb) if vb is not None else b
            b = self._eval(e.b, env)
            vb = num(b)
            if vb is not None:
                if e.op == "and":
                    return a if vb else False
                return True if vb else a
            return Logic(e.op, _c(a), _c(b))
        if isinstance(e, Call):
            args = [self._eval(x, env) for x in e.args]
            if all(_is_num(x) for x in args) or (e.fn in ("int", "isnan") and all(num(x) is not None for x in args)):
                return _call(e.fn, [num(x) for x in args])
            return Call(e.fn, tuple(_c(x) for x in args))
        if isinstance(e, Select):
            c = self._eval(e.cond, env)
            vc = num(c)
            if vc is not None:
                return self._eval(e.a if vc else e.b, env)
            return Select(_c(c), _c(self._eval(e.a, env)), _c(self._eval(e.b, env)))
        raise TypeError(f"cannot evaluate {type(e).__name__}")

    def _static_space(self, space):
        return space in self.values

    # statements
    def run(self, name) -> Unrolled:
        fn = self.program.functions[name]
        out = []
        env = {}
        locs = {}
        self._stmts(fn.body, env, out, locs)
        ret = None if fn.ret is None else self._eval(fn.ret, env)
        out = _prune_unread(out, ret)
        locs = {k: v for k, v in locs.items() if _assigns(out, k)}
        return Unrolled(fn.name, tuple(a for a in fn.args if a not in self.args), out, locs, ret)

    def _assigned(self, stmts, acc):
        for s in stmts:
            if isinstance(s, Assign) and isinstance(s.target, Sym):
                acc[s.target.name] = s.target
            elif isinstance(s, For):
                self._assigned(s.body, acc)
            elif isinstance(s, If):
                self._assigned(s.body, acc)
                self._assigned(s.orelse, acc)
        return acc

    def _materialise(self, sym, env, out, locs):
        v = env.get(sym.name, _DYN)
        if v is not _DYN:
            out.append(Assign(sym, _c(v)))
            locs[sym.name] = sym.ctype
            env[sym.name] = _DYN

    def _stmts(self, stmts, env, out, locs):
        for s in stmts:
            if isinstance(s, Comment):
                out.append(s)
            elif isinstance(s, Assign):
                v = self._eval(s.value, env)
                if isinstance(s.target, Sym):
                    if num(v) is not None:
                        env[s.target.name] = v
                    else:
                        env[s.target.name] = _DYN
                        locs[s.target.name] = s.target.ctype
                        if not (isinstance(v, Sym) and v.name == s.target.name):
                            out.append(Assign(s.target, v))
                else:
                    el = self._elem(s.target, env)
                    if self._static_space(el.arr.space):
                        raise ValueError(f"the step writes the read-only array {el.arr.name}")
                    out.append(Assign(el, _c(v)))
            elif isinstance(s, CallFn):
                if s.name in self.omit:
                    continue
                fn = self.program.functions[s.name]
                scalars = [a for a in fn.args if a not in SPACES]
                inner = {a: self._eval(v, env) for a, v in zip(scalars, s.args)}
                saved = self.args
                self.args = {**self.args, **{k: v for k, v in inner.items()}}
                self._stmts(fn.body, {}, out, locs)
                self.args = saved
            elif isinstance(s, For):
                stop = self._int(s.stop, env)
                for i in range(stop):
                    env[s.var.name] = i
                    self._stmts(s.body, env, out, locs)
                env.pop(s.var.name, None)
            elif isinstance(s, If):
                c = self._eval(s.cond, env)
                if num(c) is not None:
                    self._stmts(s.body if num(c) else s.orelse, env, out, locs)
                    continue
                # locals assigned in a branch are run-time values after it
                changed = self._assigned(s.body, {})
                self._assigned(s.orelse, changed)
                for sym in changed.values():
                    self._materialise(sym, env, out, locs)
                body, orelse = [], []
                e1 = dict(env)
                self._stmts(s.body, e1, body, locs)
                e2 = dict(env)
                self._stmts(s.orelse, e2, orelse, locs)
                for e in (e1, e2):                     # a branch may have made a local static again
                    for nm, sym in changed.items():
                        if e.get(nm, _DYN) is not _DYN:   # known again at the branch's end
                            (body if e is e1 else orelse).append(Assign(sym, _c(e[nm])))
                            locs[nm] = sym.ctype
                for nm in changed:
                    env[nm] = _DYN
                if body or orelse:
                    if not body:
                        out.append(If(Logic("not", c), orelse, []))
                    else:
                        out.append(If(c, body, orelse))
            else:
                raise TypeError(f"unknown statement {type(s).__name__}")


def _reads(e, acc):
    """Add the names of the locals that expression ``e`` reads to ``acc``."""
    if isinstance(e, Sym):
        acc.add(e.name)
    elif isinstance(e, (Bin, Cmp)):
        _reads(e.a, acc)
        _reads(e.b, acc)
    elif isinstance(e, Neg):
        _reads(e.a, acc)
    elif isinstance(e, Logic):
        _reads(e.a, acc)
        if e.b is not None:
            _reads(e.b, acc)
    elif isinstance(e, Call):
        for a in e.args:
            _reads(a, acc)
    elif isinstance(e, Select):
        _reads(e.cond, acc)
        _reads(e.a, acc)
        _reads(e.b, acc)
    elif isinstance(e, (Ref, Elem)):
        for i in e.idx:
            _reads(i, acc)
    return acc


def _stmt_reads(stmts, acc):
    for s in stmts:
        if isinstance(s, Assign):
            _reads(s.value, acc)
        elif isinstance(s, If):
            _reads(s.cond, acc)
            _stmt_reads(s.body, acc)
            _stmt_reads(s.orelse, acc)
    return acc


def _drop_unread(stmts, read):
    out = []
    for s in stmts:
        if isinstance(s, Assign) and isinstance(s.target, Sym) and s.target.name not in read:
            continue
        if isinstance(s, If):
            body, orelse = _drop_unread(s.body, read), _drop_unread(s.orelse, read)
            if not body and not orelse:
                continue
            s = If(s.cond, body, orelse) if body else If(Logic("not", s.cond), orelse, [])
        out.append(s)
    return out


def _prune_unread(stmts, ret=None):
    """Drop the assignments of locals that nothing reads (after specialisation a switch decided at
    design time leaves some), until none is left."""
    while True:
        read = _stmt_reads(stmts, set())
        if ret is not None and not _is_num(ret):
            _reads(ret, read)
        new = _drop_unread(stmts, read)
        if _count(new) == _count(stmts):
            return new
        stmts = new


def _count(stmts):
    return sum(1 + (_count(s.body) + _count(s.orelse) if isinstance(s, If) else 0) for s in stmts)


def _assigns(stmts, name):
    for s in stmts:
        if isinstance(s, Assign) and isinstance(s.target, Sym) and s.target.name == name:
            return True
        if isinstance(s, If) and (_assigns(s.body, name) or _assigns(s.orelse, name)):
            return True
    return False


def _binop(op, a, b):
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "*":
        return a * b
    if op == "/":
        return a / b
    raise ValueError(op)


def _cmp(op, a, b):
    return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b, "==": a == b, "!=": a != b}[op]


def _call(fn, args):
    x = args[0]
    if fn == "abs":
        return abs(x)
    if fn == "sqrt":
        return math.sqrt(x)
    if fn == "tanh":                 # the step's tanh and sine, as every target computes them
        from .elementary import lane_tanh
        return float(lane_tanh(float(x)))
    if fn == "sin":
        from .elementary import ftc_sin
        return float(ftc_sin(float(x)))
    if fn == "isnan":
        return math.isnan(x)
    if fn == "int":
        return int(x)
    raise ValueError(fn)


def num(x):
    """The design-time value of a folded operand (a number, a P/I element, or arithmetic of
    those), or None where it is only known at run time."""
    if _is_num(x):
        return x
    if isinstance(x, Elem):
        return x.value
    if isinstance(x, Const):
        return x.value
    if isinstance(x, Bin):
        a, b = num(x.a), num(x.b)
        return None if a is None or b is None else _binop(x.op, a, b)
    if isinstance(x, Neg):
        a = num(x.a)
        return None if a is None else -a
    if isinstance(x, Call):
        args = [num(a) for a in x.args]
        return None if any(a is None for a in args) else _call(x.fn, args)
    return None


def _fold_bin(op, a, b):
    """``a op b`` with at most one side a plain number: exact zeros and units dropped, never reordered."""
    va, vb = num(a), num(b)
    if isinstance(va, bool) or isinstance(vb, bool):
        return Bin(op, _c(a), _c(b))
    if op == "+":
        if va == 0:
            return b
        if vb == 0:
            return a
    elif op == "-":
        if vb == 0:
            return a
        if va == 0:
            return Neg(_c(b))
    elif op == "*":
        if va == 0 or vb == 0:
            return 0.0
        if va == 1:
            return b
        if vb == 1:
            return a
    elif op == "/":
        if vb == 1:
            return a
    return Bin(op, _c(a), _c(b))
