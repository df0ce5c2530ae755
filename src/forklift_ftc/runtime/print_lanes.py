"""Print the step (:mod:`.step`) as the bodies of numba loops over SIMD lanes, one lane per run.

The lane kernel of :mod:`.batch_kernel` runs ``LANES`` runs side by side: every operation of the
step is a loop over the lanes, innermost, on a lane-chunk buffer ``Bc`` whose row ``r`` holds
entry ``r`` of every lane's X, W and P (``Bc[r * LANES + l]``).  This module prints those loop
bodies from the one definition of the step, for one layout and one batch structure:

1. **Specialise** (:class:`.ir.Specialiser`) the step's functions for the layout, with the
   parameters the batch shares as compiled-in literals (``shared``: structural zeros and ones of
   the matrices, fault kinds, sensors, modes; :func:`.batch_kernel.batch_structure`) and every
   other parameter left a run-time read.  Loops are unrolled, the decided switches and their dead
   branches dropped, exact zeros and units folded; the order of every sum is the definition's.
2. **If-convert**: the branches left (per-lane fault kinds and windows, dropout, latching,
   re-initialisation, controller or observer on/off per lane ...) become straight-line code.
   Both sides are computed and every value that a branch assigns is merged with one ``select``
   (an LLVM select, no control flow: the lanes stay vectorised).  Both sides are pure: a
   division by zero or the NaN of a dropout on the side not taken is discarded by the select.
   A merge is printed where something reads it (a branch's temporaries that nothing reads after
   it cost nothing), and an expression printed twice in a loop is one value.
3. **Place** each value by what it depends on: on the batch's shared parameters only (computed
   once per kernel call, before the step loop), on the time as well (once per step, before the
   lane loops: a theta or a fault window the runs share), or on a lane (inside the lane loop).
4. **Store** only what is read later: the state X where it changed; a workspace entry W where a
   later lane loop or the next step reads it from the buffer, or, on a logged step, the record.
   A state whose new value is a select that may keep the old one is loaded ``+ zero`` (a run-time
   0.0), else the x86 back end turns the store of the select into a masked store (slow on AMD Zen).
5. **Order** each loop's statements by demand (:func:`demand_order`): every value printed just
   before its first use, so that fewer values stay live across the body.

The step is printed as four lane loops (:data:`SEGMENTS`): theta, the algorithm's output and
the simulated measurement, the algorithm's and the plant's update, and the adaptive gains (their
tanh runs without the register pressure of the observer update).  A sine in a lane loop is the
branch-free :func:`.elementary.lane_sin` (the step's sine below ``SIN_LIMIT``); lanes whose
argument is beyond it are recomputed by a fix-up loop printed from the same definition.  Every
other sine (the fix-up's, one the lanes share, computed once per step outside the vector loop,
and the one-lane real-time step's) is :func:`.elementary.ftc_sin` itself, the same function with
its branch.  ``tanh`` is :func:`.elementary.lane_tanh`.

With ``segments=REALTIME_SEGMENTS``, one lane and ``exact=True`` the same printer makes the
real-time step (:func:`.batch_kernel.realtime_kernel_for`): no logged variant, no fix-up loop
(the sine is :func:`.elementary.ftc_sin`), and the workspace entries named in ``keep`` (the
outputs the caller reads) stored at every step.

Nothing here knows the paper or the forklift.
"""

from __future__ import annotations

import math
import re

import numpy as np

from . import schema as S
from .ir import Bin, Call, Cmp, Comment, Const, Elem, If, Logic, Neg, Ref, Select, Specialiser, Sym, Assign
from .layout import layout_of
from .step import program

#: where a value is computed: once per kernel call, once per step, per lane
CALL, STEP, LANE = 0, 1, 2

#: the lane loops of one step, in order: (name, the step's functions it runs in sequence)
SEGMENTS = (("theta", ("theta_eval",)),
            ("output", ("measure", "process", "fault_equivalent")),
            ("update", ("advance_algorithm", "advance_plant")),
            ("gains", ("adapt_gains",)))

#: the real-time step's loops (one lane, :func:`.batch_kernel.realtime_kernel_for`): the measured
#: sample in, no simulated plant
REALTIME_SEGMENTS = (("theta", ("theta_eval",)),
                     ("output", ("process",)),
                     ("update", ("advance_algorithm",)),
                     ("gains", ("adapt_gains",)))


def _lit(v) -> str:
    """A number or a bool as numba source (integers as floats: the lanes hold every value as a
    float64, and the integers of the step are small)."""
    if isinstance(v, (bool, np.bool_)):
        return "True" if v else "False"
    v = float(v)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INF" if v > 0 else "(-INF)"
    s = repr(v + 0.0)
    return f"({s})" if s.startswith("-") else s


class _Value:
    """A printed operand: its source text, where it is computed, whether it is a condition; or,
    with ``text`` None, a merge of two values not printed yet (``lazy`` = (condition, if true, if
    false)): it is printed where something reads it, so that a branch's temporaries that nothing
    reads after it cost nothing."""

    __slots__ = ("text", "level", "cond", "lazy")

    def __init__(self, text, level, cond=False, lazy=None):
        self.text, self.level, self.cond, self.lazy = text, level, cond, lazy


class LanePrinter:
    """The lane-loop bodies of the step for layout ``I``, ``lanes`` lanes and the batch structure
    ``shared`` ({parameter index: literal, or None: the same run-time value in every lane}).

    ``segments`` are the lane loops to print (:data:`SEGMENTS`, or :data:`REALTIME_SEGMENTS`),
    ``keep`` the W fields stored at every step whoever reads them, ``exact`` the one-lane form
    (no logged output loop, no theta fix-up loop: the sine is :func:`.elementary.ftc_sin`).

    Call :meth:`print_all` once; the attributes :attr:`pre` (once per call), :attr:`step` (once per
    step), :attr:`bodies` (name -> lane-loop body, per :data:`SEGMENTS`, ``"output_log"`` the
    output loop of a logged step, ``"theta_fix"`` the fix-up) and :attr:`fixup` (whether any lane
    computes a sine) are then the printed source (un-indented lines).
    """

    def __init__(self, I, lanes: int, shared=None, *, segments=SEGMENTS, keep=(), exact=False):
        lay = layout_of(I)
        I = lay.I
        self.layout = lay
        self.L = int(lanes)
        self.nn = lay.dims["nn"]
        self.shared = dict(shared or {})
        self.segments = tuple(segments)
        # each printed loop's place in the step (the logged output loop and theta's fix-up loop
        # stand where their loops stand)
        self.order = {name: k for k, (name, _) in enumerate(self.segments)}
        self.keep = {lay.W_slices[f].start + k for f in keep
                     for k in range(lay.W_slices[f].stop - lay.W_slices[f].start)}
        self.exact = bool(exact)
        self.rows = {"X": 0, "W": lay.nX, "P": lay.nX + lay.nW}
        self.ACT = lay.nX + lay.nW + lay.nP
        self.DIV = self.ACT + 1
        self.NB = self.DIV + 1
        values = [None] * lay.nP
        for j, v in self.shared.items():
            if v is not None:
                values[int(j)] = float(v)
        offsets = {("I", "S"): S.OFF_S}
        for space, sl in (("P", lay.P_slices), ("X", lay.X_slices), ("W", lay.W_slices)):
            for k, s in sl.items():
                offsets[(space, k)] = s.start
        spec = Specialiser(program("table"), dims=lay.dims, offsets=offsets, values={"P": values, "I": I},
                           omit=("adapt_gains",))          # its own lane loop (SEGMENTS)
        self.fns = {name: spec.run(name) for _, fns in self.segments for name in fns}
        # the record's rows of the lane buffer (kernel.record's columns after t)
        base = {"X": (0, lay.X_slices), "W": (lay.nX, lay.W_slices)}
        self.record = [base[blk][0] + base[blk][1][f].start + k for _, blk, f, size in S.RECORD
                       for k in range(lay.dims[size])]
        self.recorded_w = {r - lay.nX for r in self.record if r >= lay.nX}

    # ---- the whole print ----------------------------------------------------------------------
    def print_all(self):
        """Print every lane loop: a first pass finds what each loop reads from the buffer before
        writing it and which states a select may keep, the second prints with those stores."""
        self._plan = None
        self._emit_all()
        plan = {"rbw": {}, "written": {}, "zero": set()}
        for name, seg in self._segs.items():
            plan["rbw"][name] = seg["rbw"]
            plan["written"][name] = {flat for space, flat in seg["env"] if space == "W"}
            plan["zero"] |= {(name,) + key for key in seg["zero"]}
        self._plan = plan
        self._emit_all()
        return self

    def _emit_all(self):
        self.pre, self.step, self._hoisted = [], [], {}
        self._tmp = 0
        self.bodies, self._segs = {}, {}
        self._forward = {}                # W entries a loop leaves lane-invariant: used as they are later
        for name, fns in self.segments:
            if name == "output" and not self.exact:
                self._segment("output_log", fns, logging=True)
            self._segment(name, fns, logging=False)
            if name == "theta" and not self.exact:
                self._segment("theta_fix", fns, logging=False, exact_sin=True)
        self.fixup = any("lane_sin(" in ln for ln in self.bodies["theta"])

    # ---- one lane loop ------------------------------------------------------------------------
    def _segment(self, name, fns, *, logging, exact_sin=False):
        seg = {"lines": [], "env": {}, "loads": {}, "rbw": set(), "zero": set(), "merged": set(),
               "logging": logging, "exact_sin": exact_sin, "name": name.split("_")[0], "key": name, "cse": {}}
        self._seg = seg
        ret = None
        for fn in fns:
            u = self.fns[fn]
            seg["locals"] = {}
            self._stmts(u.body)
            if u.ret is not None:
                ret = self._ex(u.ret)
        # stores: X where changed, W where read later
        lines = seg["lines"]
        for (space, flat), v in seg["env"].items():
            v = self._use(v)
            if space == "X":
                store = v.text != seg["loads"].get(("X", flat))
            else:
                store = self._store_w(flat, v, seg)
            if store:
                lines.append(f"{self._ref(space, flat)} = {v.text}")
                if v.text in seg["merged"] and (space, flat) in seg["loads"]:
                    seg["zero"].add((space, flat))      # a select that may keep the loaded value
        if ret is not None:                       # the plant's status: the lane's divergence row
            ret = self._use(ret)
            dv = self._bind(_Value(f"select({ret.text} > 0.5, 1.0, 0.0)", ret.level))
            lines.append(f"Bc[{self.DIV * self.L} + l] = {dv.text}")
            lines.append(f"ndiv += int({dv.text} * Bc[{self.ACT * self.L} + l] > 0.5)")
        self.bodies[name] = demand_order(lines)
        self._segs[name] = seg

    def _store_w(self, flat, v, seg):
        """Whether the lane loop stores its final value ``v`` of W entry ``flat``: where the record
        reads it (a logged step), or a loop reads it from the buffer (a later loop of this step, or
        an earlier one at the next step).  A value the same in every lane that only later loops
        read, and no other loop writes, is not stored: they use it as it is."""
        if (seg["logging"] and flat in self.recorded_w) or flat in self.keep:
            return True
        plan = self._plan
        if plan is None:
            return True
        order = self.order
        me = order[seg["name"]]
        readers = {order[s.split("_")[0]] for s, r in plan["rbw"].items() if flat in r}
        if not readers:
            return flat in self.recorded_w and seg["name"] != "output"    # the record of a later logged step
        writers = {order[s.split("_")[0]] for s, w in plan["written"].items() if flat in w}
        if v.level < LANE and min(readers) > me and writers == {me}:
            self._forward[flat] = v
            return False
        return True

    # ---- statements: if-conversion --------------------------------------------------------------
    def _stmts(self, stmts):
        seg = self._seg
        for s in stmts:
            if isinstance(s, Comment):
                continue
            if isinstance(s, Assign):
                v = self._bind(self._ex(s.value))
                if isinstance(s.target, Sym):
                    seg["locals"][s.target.name] = v
                else:
                    self._write(s.target, v)
            elif isinstance(s, If):
                c = self._bind(self._ex(s.cond))
                env0, loc0 = dict(seg["env"]), dict(seg["locals"])
                self._stmts(s.body)
                env1, loc1 = seg["env"], seg["locals"]
                seg["env"], seg["locals"] = dict(env0), dict(loc0)
                self._stmts(s.orelse)
                env2, loc2 = seg["env"], seg["locals"]
                seg["env"] = self._merge(c, env0, env1, env2, state=True)
                seg["locals"] = self._merge(c, loc0, loc1, loc2, state=False)
            else:
                raise TypeError(f"cannot print {type(s).__name__} in a lane loop")

    def _merge(self, c, base, a, b, *, state):
        out = dict(base)
        for key in dict.fromkeys([*a, *b]):
            va, vb = a.get(key), b.get(key)
            if va is base.get(key) and vb is base.get(key):
                continue
            if state:                            # an entry one side leaves: its value at the loop's start
                va = va if va is not None else self._load(*key)
                vb = vb if vb is not None else self._load(*key)
            elif va is None or vb is None:       # a local of one side only: that side's
                out[key] = va if vb is None else vb
                continue
            if va is vb or (va.text is not None and va.text == vb.text):
                out[key] = va
                continue
            out[key] = _Value(None, max(c.level, va.level, vb.level), va.cond, lazy=(c, va, vb))
        return out

    def _use(self, v):
        """``v`` printed (a lazy merge becomes one select, printed once)."""
        if v.text is None:
            c, a, b = v.lazy
            a, b = self._use(a), self._use(b)
            m = (a if a.text == b.text else
                 self._bind(_Value(f"select({c.text}, {a.text}, {b.text})", v.level, v.cond), force=True))
            v.text, v.level, v.lazy = m.text, m.level, None
        return v

    # ---- arrays -------------------------------------------------------------------------------
    def _ref(self, space, flat):
        return f"Bc[{(self.rows[space] + flat) * self.L} + l]"

    def _load(self, space, flat):
        """The value of X/W entry ``flat`` at the start of the lane loop (a load, once)."""
        seg = self._seg
        key = (space, flat)
        if space == "W" and flat in self._forward:
            return self._forward[flat]
        name = seg["loads"].get(key)
        if name is None:
            if space == "W":
                seg["rbw"].add(flat)
            plan = self._plan
            # (one lane: no vector store to keep unmasked)
            zero = not self.exact and plan is not None and (seg["key"],) + key in plan["zero"]
            name = self._new("x" if space == "X" else "w")
            seg["lines"].append(f"{name} = {self._ref(space, flat)}" + (" + zero" if zero else ""))
            seg["loads"][key] = name
        return _Value(name, LANE)

    def _write(self, el, v):
        seg = self._seg
        if el.arr.space not in ("X", "W"):
            raise ValueError(f"the step writes {el.arr.name} of space {el.arr.space}")
        key = (el.arr.space, el.flat)
        seg["env"][key] = v

    # ---- expressions --------------------------------------------------------------------------
    def _new(self, prefix="v"):
        self._tmp += 1
        return f"{prefix}{self._tmp}"

    def _bind(self, v, force=False):
        """``v`` as a name (or itself where it is a name or a literal already), computed where its
        level says: before the step loop, before the lane loops, or in the lane loop."""
        if not force and (v.text.isidentifier() or v.text in ("True", "False") or _is_number(v.text)):
            return v
        if v.level == LANE:
            seg = self._seg
            hit = seg["cse"].get(v.text)           # the same pure expression of the same names: one value
            if hit is not None:
                return hit
            name = self._new()
            seg["lines"].append(f"{name} = {v.text}")
            if v.text.startswith("select("):
                seg["merged"].add(name)
            out = seg["cse"][v.text] = _Value(name, LANE, v.cond)
            return out
        name = self._hoisted.get(v.text)
        if name is None:
            name = self._hoisted[v.text] = self._new("h" if v.level == CALL else "hs")
            (self.pre if v.level == CALL else self.step).append(f"{name} = {v.text}")
        return _Value(name, v.level, v.cond)

    def _ex(self, e) -> _Value:
        if isinstance(e, (bool, int, float, np.bool_, np.integer, np.floating)):
            return _Value(_lit(e), CALL, isinstance(e, (bool, np.bool_)))
        if isinstance(e, Const):
            return self._ex(e.value)
        if isinstance(e, Sym):
            if e.kind == "local":
                v = self._seg["locals"].get(e.name)
                if v is None:
                    raise ValueError(f"local {e.name} read before it is set")
                return self._use(v)
            if e.name == "t":
                return _Value("t", STEP)
            if e.name == "dt":
                return _Value("dt", CALL)
            if e.name == "k":
                return _Value("k", STEP)
            raise ValueError(f"unknown argument {e.name}")
        if isinstance(e, Elem):
            a = e.arr
            if a.space in ("P", "I"):
                if e.value is not None:
                    return self._ex(e.value)
                j = e.flat
                if j in self.shared and self.L > 1:       # one value for every lane: loaded once per call
                    return self._bind(_Value(f"Bc[{(self.rows['P'] + j) * self.L}]", CALL))
                seg = self._seg
                key = ("P", j)
                name = seg["loads"].get(key)
                if name is None:
                    name = self._new("p")
                    seg["lines"].append(f"{name} = {self._ref('P', j)}")
                    seg["loads"][key] = name
                return _Value(name, LANE)
            v = self._seg["env"].get((a.space, e.flat))
            return self._use(v) if v is not None else self._load(a.space, e.flat)
        if isinstance(e, Ref) and e.arr.space == "noise":
            return self._noise(e)
        if isinstance(e, Bin):
            a, b = self._ex(e.a), self._ex(e.b)
            return _Value(f"({a.text} {e.op} {b.text})", max(a.level, b.level))
        if isinstance(e, Neg):
            a = self._ex(e.a)
            return _Value(f"(-{a.text})", a.level)
        if isinstance(e, Cmp):
            a, b = self._ex(e.a), self._ex(e.b)
            return _Value(f"({a.text} {e.op} {b.text})", max(a.level, b.level), True)
        if isinstance(e, Logic):
            a = self._ex(e.a)
            if e.op == "not":
                return _Value(f"(not {a.text})", a.level, True)
            b = self._ex(e.b)
            op = "&" if e.op == "and" else "|"
            return _Value(f"({a.text} {op} {b.text})", max(a.level, b.level), True)
        if isinstance(e, Select):
            c, a, b = self._ex(e.cond), self._ex(e.a), self._ex(e.b)
            if a.text == b.text:
                return a
            return _Value(f"select({c.text}, {a.text}, {b.text})", max(c.level, a.level, b.level), a.cond)
        if isinstance(e, Call):
            return self._call(e)
        raise TypeError(f"cannot print {type(e).__name__} in a lane loop")

    def _call(self, e) -> _Value:
        x = self._ex(e.args[0])
        fn = e.fn
        if fn == "int":                          # the step's integers are held as floats
            return x
        if fn == "abs":
            return _Value(f"abs({x.text})", x.level)
        if fn == "sqrt":
            return _Value(f"math.sqrt({x.text})", x.level)
        if fn == "isnan":
            return _Value(f"math.isnan({x.text})", x.level, True)
        if fn == "tanh":
            return _Value(f"lane_tanh({x.text})", x.level)
        if fn == "sin":
            if self.exact or x.level < LANE or self._seg["exact_sin"] or self._seg["name"] != "theta":
                # one lane, a sine the lanes share (once per step, outside the vector loop), the
                # fix-up or a lane sine outside theta: the step's sine with its branch
                return _Value(f"ftc_sin({x.text})", x.level)
            # theta's vector loop: branch-free; lanes beyond SIN_LIMIT are redone by the fix-up
            x = self._bind(x)
            self._seg["lines"].append(f"nbig += int(abs({x.text}) > SIN_LIMIT)")
            return _Value(f"lane_sin({x.text})", LANE)
        raise ValueError(f"no lane form of {fn}")

    def _noise(self, e) -> _Value:
        """``noise[k, col]``: the lane's sample of noise channel ``col`` at this step (the kernel's
        noise block ``nzb``, drawn a block of steps at a time); 0.0 where the column is not a
        channel (a run without noise)."""
        col = e.idx[1]
        cv = col.value if isinstance(col, (Const, Elem)) else None

        def sample(j):
            return self._bind(_Value(f"nzb[U(nzo + {j * self.L} + l)]", LANE))

        if cv is not None:
            j = int(cv)
            return sample(j) if 0 <= j < self.nn else _Value("0.0", CALL)
        c = self._bind(self._ex(col))
        v = _Value("0.0", CALL)
        for j in range(self.nn):                 # a per-lane column: a select over the channels
            v = self._bind(_Value(f"select({c.text} == {float(j)}, {sample(j).text}, {v.text})", LANE))
        return v


#: a name the printer gives a lane value (:meth:`LanePrinter._new`: a value, a state, workspace
#: or parameter load); the hoisted ``h``/``hs`` names are computed outside the lane loops
_LANE_NAME = re.compile(r"\b[vxwp]\d+\b")
_DEF = re.compile(r"^([vxwp]\d+) = (.*)$")
_LOAD = re.compile(r"^(Bc\[\d+ \+ l\])( \+ zero)?$")
_STORE = re.compile(r"^(Bc\[\d+ \+ l\]) = ")


def demand_order(lines):
    """A lane loop's body with each value printed just before its first use.

    The printer emits a loop's loads where the step first reads them and its stores at the end;
    printed in that order, values computed early and read late stay live across the body (about
    200 spilled 4-lane vectors in S1's kernel).  Here the statements that are not definitions (the
    stores, in their order, and the integer counts ``ndiv``/``nbig``) are kept in order, and
    before each one every value it reads that is not printed yet is printed, its operands first
    (depth first, in the order the expression reads them).  Every load of a buffer entry is
    printed before the store to that entry, so each load still reads the value at the loop's
    start.  Only the order of the statements changes, not one operation or operand: the bits are
    the same.  Measured on S1's kernel (AMD Zen 1): spilled vectors 209 -> 89 stored, 138 -> 105
    reloaded; the run time moved by 0.83-1.04x in in-process A/B runs of S1, S4, S7 and noisy S1
    (most below 1, within this machine's noise).

    Parameters
    ----------
    lines : list of str   a straight-line body as :class:`LanePrinter` prints it (``name = expr``
        definitions, ``Bc[.. + l] = name`` stores, ``ndiv``/``nbig`` counts)

    Returns
    -------
    list of str   the same statements, reordered
    """
    defs, loads = {}, {}
    for ln in lines:
        m = _DEF.match(ln)
        if m:
            defs[m.group(1)] = (ln, m.group(2))
            ld = _LOAD.match(m.group(2))
            if ld:
                loads.setdefault(ld.group(1), []).append(m.group(1))
    out, done = [], set()

    def emit(root):                       # depth first, iterative (a sum's chain can be long)
        stack = [(root, False)]
        while stack:
            name, ready = stack.pop()
            if name in done or name not in defs:
                continue
            if ready:
                done.add(name)
                out.append(defs[name][0])
                continue
            stack.append((name, True))
            for u in reversed(_LANE_NAME.findall(defs[name][1])):
                if u not in done:
                    stack.append((u, False))

    for ln in lines:
        m = _DEF.match(ln)
        if m and defs.get(m.group(1), (None,))[0] == ln:
            continue
        st = _STORE.match(ln)
        for name in (loads.get(st.group(1), []) if st else []):
            emit(name)
        for u in _LANE_NAME.findall(ln):
            emit(u)
        out.append(ln)
    for name in defs:                     # (a value nothing reads: kept, in its place at the end)
        emit(name)
    if len(out) != len(lines):
        raise AssertionError(f"demand_order: {len(lines)} statements in, {len(out)} out")
    return out


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return text in ("NAN", "INF", "(-INF)") or (text.startswith("(-") and _is_number(text[2:-1]))
    return True
