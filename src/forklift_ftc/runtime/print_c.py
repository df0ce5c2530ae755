"""Print the step (:mod:`.step`) as C99 for one design: a header and a source file.

The step's program is specialised for the design (:class:`.ir.Specialiser`): every loop is
unrolled over the design's dimensions, every switch of the design is decided (dead branches
dropped) and every exact zero and unit of the gains is folded; the gains stay named constants of
one ``static const`` structure.  The result is straight-line C with no heap, no recursion and no
global mutable state: the caller owns the state ``ftc_state_t`` and the workspace ``ftc_work_t``.

Both structures hold only ``ftc_real`` arrays in the order of the kernel's flat X and W arrays
(:mod:`.schema`; blocks of size zero are left out), so a pointer to a float64 X or W of the numba
kernel is a pointer to the C structure of a double build: the Python wrapper
(:mod:`forklift_ftc.codegen`) runs the C step on the kernel's own arrays.

Floating-point order: as the definition writes it, term by term (see :mod:`.ir`); compile without
``-ffast-math`` to keep it.
"""

from __future__ import annotations

import math
import re

import numpy as np

from . import elementary as EL
from . import schema as S
from .ir import SPACES, Assign, Bin, CallFn, Comment, Const, Elem, ExprPrinter, Ext, For, If, Ref, Specialiser, Sym
from .step import program


class CTypes:
    """The scalar type of a build: ``double`` or ``float`` (the maths functions and literals follow)."""

    def __init__(self, real: str):
        if real not in ("double", "float"):
            raise ValueError(f"real must be 'double' or 'float', got {real!r}")
        self.real = real
        self.suffix = "f" if real == "float" else ""

    def lit(self, v) -> str:
        if isinstance(v, bool):
            return "1" if v else "0"
        if isinstance(v, (int, np.integer)):
            return f"{int(v)}"
        v = float(v)
        if self.suffix and math.isfinite(v):       # single precision: beyond its range, as the float would be
            if abs(v) > 3.4028234663852886e38:
                v = math.copysign(math.inf, v)
            elif 0.0 < abs(v) < 1.1754943508222875e-38:
                v = 0.0
        if math.isnan(v):
            return "NAN"
        if math.isinf(v):
            return "INFINITY" if v > 0 else "(-INFINITY)"
        s = repr(v)
        if "e" not in s and "." not in s:
            s += ".0"
        s = s + self.suffix
        return f"({s})" if s.startswith("-") else s

    def fn(self, name: str) -> str:
        if name == "sin":              # theta's phase: in double (TIME_GAINS); the step's sine
            return "ftc_sin"
        if name == "tanh":             # the step's tanh in double (the numba kernels' bits); tanhf in float
            return "tanhf" if self.suffix else "ftc_tanh"
        return {"abs": "fabs", "sqrt": "sqrt"}[name] + self.suffix


#: the time-valued states and gains (the step's arrays of ctype "time", runtime/step.py), kept in
#: double in a single-precision build; theta's sin is evaluated in double too
TIME_STATES = tuple(a.name for a in program().arrays.values() if a.space == "X" and a.ctype == "time")
TIME_GAINS = tuple(a.name for a in program().arrays.values() if a.space == "P" and a.ctype == "time")


def _fields(fields, sizes, parts):
    """``[(name, size, block, offset in block)]`` of a C structure in the order of the flat array;
    ``parts``: block -> [(part name, start, size)] for blocks with named sub-blocks."""
    out = []
    for blk in fields:
        n = sizes[blk]
        if blk in parts:
            for nm, start, sz in parts[blk]:
                out.append((nm, sz, blk, start))
        else:
            out.append((blk, n, blk, 0))
    return out


def state_fields(n, m, p, q):
    """The fields of ``ftc_state_t`` (X), with the plant's own state ``x`` (used by simulations only)."""
    KT = S.THR_POLES
    dsl = S.dstate_slices(q)
    xsl = S.xpar_slices(q, p)
    size = S.x_sizes(n, m, p, q)
    parts = {
        "dstate": [(k, v.start, v.stop - v.start) for k, v in dsl.items()]
        + [("spare", dsl["init"].stop, size["dstate"] - dsl["init"].stop)],
        "wthr": [("wthr_x", S.WTHR_X, KT), ("wthr_u", S.WTHR_U, KT), ("wthr_s", S.WTHR_S, KT)],
        "par": [("par_" + k, v.start, v.stop - v.start) for k, v in xsl.items()],
    }
    return _fields(S.X_FIELDS, size, parts)


def work_fields(n, m, p, q, d):
    return _fields(S.W_FIELDS, S.w_sizes(n, m, p, q, d), {})


class CPrinter(ExprPrinter):
    """Prints the specialised step of one packed design.

    Parameters
    ----------
    layout : .layout.Layout
    P : ndarray (nP,)    the packed parameters (:func:`.layout.pack_parameters`)
    dt : float           the sample time [s]
    rho0 : float         the adaptive gains' initial value
    real : {"double", "float"}
    """

    LOGIC = {"and": "&&", "or": "||"}
    NEG_INNER = 8                             # -(-x), !(!c): C's -- and !! would read otherwise

    def __init__(self, layout, P, *, dt, rho0, real="double", truth=False, reference="table"):
        if truth and reference != "table":
            raise ValueError("a simulated run (truth=True) takes its reference from the packed table")
        self.layout = layout
        self.dt = float(dt)
        self.rho0 = float(rho0)
        self.P = np.asarray(P, dtype=float)
        self.t = CTypes(real)
        dims = layout.dims
        offsets = {}
        for k, sl in layout.P_slices.items():
            offsets[("P", k)] = sl.start
        for k, sl in layout.X_slices.items():
            offsets[("X", k)] = sl.start
        for k, sl in layout.W_slices.items():
            offsets[("W", k)] = sl.start
        offsets[("I", "S")] = S.OFF_S
        offsets[("in", "r")] = 0
        self.reference = reference
        self.spec = Specialiser(program(reference), dims=dims, offsets=offsets,
                                values={"P": self.P, "I": np.asarray(layout.I)})
        self.gains = {}                       # name -> Arr of the P arrays the step reads
        names = ("theta_eval", "process", "advance_algorithm")
        if truth:                             # the simulated truth too, for a C single run (never an ECU's)
            names += ("measure", "fault_equivalent", "advance_plant")
        self.truth = truth
        self.functions = {name: self.spec.run(name) for name in names}

    # expressions (operators: ir.ExprPrinter)
    def leaf(self, e, prec) -> str:
        t = self.t
        if isinstance(e, Const):
            return t.lit(e.value)
        if isinstance(e, (bool, int, float, np.floating, np.integer)):
            return t.lit(e)
        if isinstance(e, Sym):
            return "FTC_DT" if e.name == "dt" else e.name
        if isinstance(e, Ref) and e.arr.space == "noise":
            return f"noise[({self.expr(e.idx[0])}) * FTC_NN + {self.expr(e.idx[1])}]"
        if isinstance(e, Elem):
            a = e.arr
            idx = "".join(f"[{i}]" for i in e.idx)
            if a.space in ("X", "W") and not e.idx:
                idx = "[0]"                       # a one-entry field of the structure
            if a.space == "P":
                self.gains[a.name] = a
                return f"G.{a.name}{idx}"
            if a.space == "X":
                return f"x->{a.name}{idx}"
            if a.space == "W":
                return f"w->{a.name}{idx}"
            if a.space == "in":
                return f"r{idx}"
            raise ValueError(f"cannot print an element of space {a.space}")
        raise TypeError(f"cannot print {type(e).__name__}")

    def call(self, e) -> str:
        if e.fn == "int":
            return f"(int){self.expr(e.args[0], self.NEG_INNER)}"
        if e.fn == "isnan":
            return f"isnan({self.expr(e.args[0])})"
        return f"{self.t.fn(e.fn)}({', '.join(self.expr(a) for a in e.args)})"

    def select(self, e, prec) -> str:
        return f"({self.expr(e.cond, 1)} ? {self.expr(e.a, 1)} : {self.expr(e.b, 1)})"

    def negate(self, e, prec) -> str:
        return f"!{self.expr(e.a, self.NEG_INNER)}"

    def stmts(self, stmts, ind, out):
        for s in stmts:
            if isinstance(s, Comment):
                out.append(f"{ind}/* {s.text} */")
            elif isinstance(s, Assign):
                tgt = s.target.name if isinstance(s.target, Sym) else self.expr(s.target)
                v = s.value
                if (isinstance(v, Bin) and v.op in "+-" and isinstance(v.a, type(s.target))
                        and self.expr(v.a) == tgt):
                    out.append(f"{ind}{tgt} {v.op}= {self.expr(v.b, self.PREC[v.op] + 1)};")
                else:
                    out.append(f"{ind}{tgt} = {self.expr(v)};")
            elif isinstance(s, If):
                out.append(f"{ind}if ({self.expr(s.cond)}) {{")
                self.stmts(s.body, ind + "    ", out)
                while len(s.orelse) == 1 and isinstance(s.orelse[0], If):     # else { if } -> else if
                    s = s.orelse[0]
                    out.append(f"{ind}}} else if ({self.expr(s.cond)}) {{")
                    self.stmts(s.body, ind + "    ", out)
                if s.orelse:
                    out.append(f"{ind}}} else {{")
                    self.stmts(s.orelse, ind + "    ", out)
                out.append(f"{ind}}}")
            else:
                raise TypeError(type(s).__name__)

    def function(self, name, signature) -> list:
        fn = self.functions[name]
        body = []
        self.stmts(fn.body, "    ", body)
        out = [signature + " {"]
        types = {"double": self.t.real, "int": "int", "bool": "int"}
        by_type = {}
        for nm, ct in fn.locals.items():
            by_type.setdefault(types[ct], []).append(nm)
        for ct, names in by_type.items():
            out.append(f"    {ct} {', '.join(names)};")
        if fn.ret is not None:
            body.append(f"    return {self.expr(fn.ret)};")
        text = "\n".join(body)
        for par in re.findall(r"(\w+)\s*(?:\[[^\]]*\])?\s*[,)]", signature.split("(", 1)[1]):
            if not (_mentions(text, par) or f"{par}->" in text):
                out.append(f"    (void){par};")
        out += body
        out.append("}")
        return out

    # the files
    def sources(self, *, header_name="ftc.h", banner=""):
        """``(header text, source text)``."""
        lay = self.layout
        d = lay.dims
        n, m, p, q, dd = d["n"], d["m"], d["p"], d["q"], d["d"]
        real = self.t.real
        fns = []
        fns += self.function("theta_eval", "static void theta_eval(ftc_work_t *w, double t)")
        fns.append("")
        rarg = "const ftc_real r[FTC_M], " if self.reference == "input" else ""
        fns += self.function("process", "void ftc_process(ftc_state_t *x, ftc_work_t *w, " + rarg + "double t)")
        fns.append("")
        fns += self.function("advance_algorithm", "void ftc_advance(ftc_state_t *x, ftc_work_t *w)")
        if self.truth:
            fns.append("")
            fns += self.function("measure", "static void ftc_measure(ftc_state_t *x, ftc_work_t *w, const double *noise, "
                                            "long k, double t)")
            fns.append("")
            fns += self.function("fault_equivalent", "static void ftc_fault_equivalent(ftc_work_t *w)")
            fns.append("")
            fns += self.function("advance_plant", "static int ftc_advance_plant(ftc_state_t *x, ftc_work_t *w)")
            fns += ["", "/* a whole simulated run, steps 0 .. k1-1 (simulation only): noise (k1, FTC_NN) the run's noise",
                    "   samples, u_out (k1, FTC_M) the commands; returns the steps done (fewer where the run diverged) */",
                    "long ftc_simulate(ftc_state_t *x, ftc_work_t *w, const double *noise, long k1, double *u_out) {",
                    "    long k;", "    int i;",
                    "    for (k = 0; k < k1; ++k) {", "        const double t = (double)k * FTC_DT;",
                    "        theta_eval(w, t);", "        ftc_measure(x, w, noise, k, t);", "        ftc_process(x, w, t);",
                    "        ftc_fault_equivalent(w);",
                    "        for (i = 0; i < FTC_M; ++i) {", "            u_out[k * FTC_M + i] = w->u[i];", "        }",
                    "        ftc_advance(x, w);",
                    "        if (ftc_advance_plant(x, w) != 0) {", "            return k + 1;", "        }", "    }",
                    "    return k1;", "}"]
        # the header
        xf = [f for f in state_fields(n, m, p, q) if f[1] > 0]
        wf = [f for f in work_fields(n, m, p, q, dd) if f[1] > 0]
        nX, nW = lay.nX, lay.nW
        h = [f"/* {header_name}: the run-time step of a forklift-ftc design, printed by forklift_ftc.runtime.print_c.",
             c_comment_lines(banner.rstrip()), "*/", "#ifndef FTC_H", "#define FTC_H", "",
             f"typedef {real} ftc_real;", "",
             f"#define FTC_N {n}        /* plant states */", f"#define FTC_M {m}        /* inputs */",
             f"#define FTC_P {p}        /* sensors */", f"#define FTC_Q {q}        /* monitored sensors */",
             f"#define FTC_D {dd}        /* known disturbances */",
             f"#define FTC_NN {max(1, d['nn'])}       /* noise channels of a simulated run */",
             f"#define FTC_NX {nX}      /* entries of ftc_state_t */", f"#define FTC_NW {nW}      /* entries of ftc_work_t */",
             "", "/* the evolving state: the caller owns it (init, then step) */", "typedef struct {"]
        docs_x = {"x": "the plant's state (simulation only; the step does not use it)", "z": "filtered outputs",
                  "xh": "observer state [x_hat; z_hat]", "rho": "adaptive injection gains",
                  "xs": "reference-model state", "integ": "sliding-surface integral", "sig_off": "surface offset",
                  "yhold": "last valid reading (dropout hold)", "flag": "latched fault flags (0/1)",
                  "onset": "time the statistic began to exceed its threshold [s] (-1: not)",
                  "flag_time": "time each flag was raised [s] (-1: never)", "ftc": "corrected set of the controller",
                  "init": "surface offset initialised (0/1)", "spare": "unused",
                  "wthr_x": "threshold filter states (bound of ||x||)", "wthr_u": "threshold filter states (||u||)",
                  "wthr_s": "threshold filter states (||x_hat||)", "par_g": "parity relation states",
                  "par_v1": "decision smoothing, stage 1", "par_v2": "decision smoothing, stage 2",
                  "par_age": "samples since a relation (re)started", "par_y_prev": "previous reading less H theta"}
        for nm, sz, _, _ in xf:
            ty = "double" if nm in TIME_STATES else "ftc_real"      # time in double (TIME_STATES)
            h.append(f"    {ty} {nm}[{sz}];  /* {docs_x.get(nm, '')} */")
        h += ["} ftc_state_t;", "", "/* the workspace and outputs of one step (u, fd = the tested f_hat, Jt, ...) */",
              "typedef struct {"]
        docs_w = {"y": "raw reading (NaN = dropout)", "f": "true fault (simulation only)", "y_used": "held reading",
                  "e_y": "output error", "s": "sliding output", "nu": "injection", "f_hat": "observer's fault estimate",
                  "x_c": "state fed back", "e_t": "tracking error", "u": "control input", "r": "reference",
                  "sigma": "sliding surface", "theta": "known disturbance", "y_m": "corrected measurement",
                  "invalid": "dropout marks (0/1)", "dxh": "scratch: state derivative", "dx": "simulation only",
                  "clean": "simulation only", "Jt": "threshold tested at this step", "unorm": "||u||",
                  "fd": "the fault estimate the decision tests"}
        for nm, sz, _, _ in wf:
            h.append(f"    ftc_real {nm}[{sz}];  /* {docs_w.get(nm, '')} */")
        h += ["} ftc_work_t;", "",
              "/* the initial state (no flags, rho = rho0) and a zero workspace */",
              "void ftc_init(ftc_state_t *x, ftc_work_t *w);",
              "/* back to the initial state */", "void ftc_reset(ftc_state_t *x, ftc_work_t *w);",
              "/* the structures' sizes in bytes (for a wrapper's check) */",
              "unsigned long ftc_sizeof_state(void);", "unsigned long ftc_sizeof_work(void);",
              *(["/* r[FTC_M]: the reference command of the controller (with no controller: the input applied to",
                 "   the plant, u = r) */"] if rarg else []),
              "/* one sample: y[FTC_P] measured at time t [s] (NaN = dropout); then w->u is the command, w->fd the",
              "   estimates the flags test, w->Jt their thresholds, x->flag the latched flags; the states advance by",
              "   FTC_DT */",
              f"void ftc_step(ftc_state_t *x, ftc_work_t *w, const ftc_real y[FTC_P], {rarg}double t);",
              "/* the two halves of ftc_step, for a diagnosis of logged inputs: ftc_process, then set w->u and",
              "   w->unorm[0] to the applied input and its norm, then ftc_advance */",
              f"void ftc_process(ftc_state_t *x, ftc_work_t *w, {rarg}double t);",
              "void ftc_advance(ftc_state_t *x, ftc_work_t *w);",
              *(["/* a simulated run (simulation builds only) */",
                 "long ftc_simulate(ftc_state_t *x, ftc_work_t *w, const double *noise, long k1, double *u_out);"]
                if self.truth else []), "", "#endif", ""]
        # the gains (only those the specialised step reads, whole arrays)
        g = ["/* the design's gains and switches: constants */", "static const struct {"]
        ginit = []
        for nm, a in sorted(self.gains.items()):
            shape = tuple(int(self.spec._int(s, {})) for s in a.shape)
            vals = self._gain_values(a, shape)
            dims_txt = "".join(f"[{k}]" for k in shape)
            timed = nm in TIME_GAINS
            g.append(f"    {'double' if timed else 'ftc_real'} {nm}{dims_txt};" + (f"  /* {a.doc} */" if a.doc else ""))
            ginit.append(f"    {self._init(vals, double=timed)},  /* {nm} */")
        g.append("} G = {")
        g += ginit
        g.append("};")
        X0 = self._initial_state()
        x0 = ["static const ftc_state_t FTC_X0 = {"]
        for nm, sz, blk, start in xf:
            o = lay.X_slices[blk].start + start
            x0.append(f"    {self._init(X0[o:o + sz], double=nm in TIME_STATES)},  /* {nm} */")
        x0.append("};")
        w0 = ["static const ftc_work_t FTC_W0 = {"]
        for nm, sz, _, _ in wf:
            w0.append(f"    {self._init(np.zeros(sz))},")
        w0.append("};")
        body = [f"/* ftc.c: the run-time step of a forklift-ftc design, printed by forklift_ftc.runtime.print_c.",
                c_comment_lines(banner.rstrip()), "*/", "#include <math.h>", "#include <stdint.h>",
                "#include <string.h>", f'#include "{header_name}"', "", EL.c_source(), "",
                f"#define FTC_DT {self.t.lit(self.dt)}  /* sample time [s] */", ""]
        body += g + [""] + x0 + [""] + w0 + [""] + fns + [
            "",
            "void ftc_init(ftc_state_t *x, ftc_work_t *w) {", "    *x = FTC_X0;", "    *w = FTC_W0;", "}", "",
            "void ftc_reset(ftc_state_t *x, ftc_work_t *w) {", "    ftc_init(x, w);", "}", "",
            "unsigned long ftc_sizeof_state(void) {", "    return (unsigned long)sizeof(ftc_state_t);", "}", "",
            "unsigned long ftc_sizeof_work(void) {", "    return (unsigned long)sizeof(ftc_work_t);", "}", "",
            f"void ftc_step(ftc_state_t *x, ftc_work_t *w, const ftc_real y[FTC_P], {rarg}double t) {{",
            "    int i;", "    for (i = 0; i < FTC_P; ++i) {", "        w->y[i] = y[i];", "    }",
            "    theta_eval(w, t);", f"    ftc_process(x, w, {'r, ' if rarg else ''}t);", "    ftc_advance(x, w);", "}", ""]
        return "\n".join(h), "\n".join(body)

    def _gain_values(self, a, shape):
        base = self.layout.P_slices[a.block].start + int(self.spec._int(a.sub, {}))
        strides = [int(self.spec._int(s, {})) for s in a.strides]
        out = np.empty(shape)
        for idx in np.ndindex(*shape) if shape else [()]:
            out[idx] = self.P[base + sum(i * s for i, s in zip(idx, strides))]
        return out

    def _init(self, vals, double=False) -> str:
        v = np.asarray(vals, dtype=float)
        if v.ndim == 0:
            return (CTypes("double") if double else self.t).lit(float(v))
        return "{" + ", ".join(self._init(x, double) for x in v) + "}"

    def _initial_state(self):
        from .layout import initial_state

        return initial_state(self.layout, self.rho0)


def c_comment(text: str) -> str:
    """``text`` (one line) as it may stand inside a C block comment: ``/*`` and ``*/`` broken by a
    backslash (``/\\*``, ``*\\/``), trigraphs broken (``?\\?=``; C99 reads them in comments too)
    and every non-printable character (a line break, a tab, a control character) written as its
    Python escape (``\\n``).  Printable text without those sequences is returned as it is."""
    text = re.sub(r"(?<=/)(?=\*)|(?<=\*)(?=/)", r"\\", text)
    text = re.sub(r"\?(?=\?[=(/)'<!>-])", "?\\\\", text)
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


def c_comment_lines(text: str) -> str:
    """A multi-line ``text`` (``\\n`` between its lines) for a C block comment: :func:`c_comment`
    of each line."""
    return "\n".join(c_comment(line) for line in text.split("\n"))


def c_string(text: str) -> str:
    """``text`` as a C string literal (with its quotes): printable ASCII as it is but ``\\``, ``"``
    and ``?`` (trigraphs) escaped, ``\\n`` / ``\\t`` / ``\\r`` as their escapes, every other
    character as the octal escapes of its UTF-8 bytes (the program prints the text's UTF-8)."""
    out = []
    for ch in text:
        if ch in '\\"?':
            out.append("\\" + ch)
        elif ch in "\n\t\r":
            out.append({"\n": "\\n", "\t": "\\t", "\r": "\\r"}[ch])
        elif " " <= ch <= "~":
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8"))
    return '"' + "".join(out) + '"'


def _mentions(text: str, name: str) -> bool:
    return re.search(r"(?<![\w.>])" + re.escape(name) + r"(?!\w)", text) is not None if name.isidentifier() \
        else name in text


# ---- the generic C kernel: loops over run-time dimensions on the kernel's flat arrays -------------
class GenericCPrinter(CPrinter):
    """Prints the whole program (the algorithm and the simulated truth) as C over the kernel's flat
    arrays, as :mod:`.print_numba` prints it for numba: one compiled library serves every design
    (``forklift_ftc.codegen.KernelC``).  The integers the schema derives from the dimensions (the
    :class:`.ir.Ext` of the program) come in the array ``E`` (:meth:`ext_values`)."""

    def __init__(self):                          # noqa: D107 (no design: nothing to specialise)
        self.t = CTypes("double")
        self.prog = program()
        self.exts = {}                           # Ext source -> index into E
        self.gains = {}

    def ext_values(self, dims) -> np.ndarray:
        """``E`` for a layout's dimensions (int64, in the order of :attr:`exts`)."""
        out = np.zeros(max(1, len(self.exts)), dtype=np.int64)
        for src, (k, e) in self.exts.items():
            out[k] = int(e.fn(dims))
        return out

    def leaf(self, e, prec) -> str:
        if isinstance(e, Ext):
            if e.source.isidentifier():
                return f"{int(e.fn({}))}"
            if e.source not in self.exts:
                self.exts[e.source] = (len(self.exts), e)
            return f"E[{self.exts[e.source][0]}]"
        if isinstance(e, Sym):
            return e.name
        if isinstance(e, Ref):
            a = e.arr
            if a.space == "noise":
                return f"noise[({self.expr(e.idx[0])}) * nn + ({self.expr(e.idx[1])})]"
            self._blocks.add((a.space, a.block))
            return f"{a.space}[{self.flat('OFF_S' if a.space == 'I' else f'{a.space.lower()}o_{a.block}', e)}]"
        return super().leaf(e, prec)

    def generic_stmts(self, stmts, ind, out, locs):
        for s in stmts:
            if isinstance(s, CallFn):
                callee = self.prog.function(s.name)
                vals = iter(s.args)
                args = [a if a in SPACES else self.expr(next(vals)) for a in callee.args]
                out.append(f"{ind}{s.name}({', '.join(args + ['E'])});")
            elif isinstance(s, For):
                locs[s.var.name] = "int"
                out.append(f"{ind}for ({s.var.name} = 0; {s.var.name} < {self.expr(s.stop)}; ++{s.var.name}) {{")
                self.generic_stmts(s.body, ind + "    ", out, locs)
                out.append(f"{ind}}}")
            elif isinstance(s, If):
                out.append(f"{ind}if ({self.expr(s.cond)}) {{")
                self.generic_stmts(s.body, ind + "    ", out, locs)
                while len(s.orelse) == 1 and isinstance(s.orelse[0], If):
                    s = s.orelse[0]
                    out.append(f"{ind}}} else if ({self.expr(s.cond)}) {{")
                    self.generic_stmts(s.body, ind + "    ", out, locs)
                if s.orelse:
                    out.append(f"{ind}}} else {{")
                    self.generic_stmts(s.orelse, ind + "    ", out, locs)
                out.append(f"{ind}}}")
            elif isinstance(s, Assign) and isinstance(s.target, Sym):
                locs[s.target.name] = s.target.ctype
                out.append(f"{ind}{s.target.name} = {self.expr(s.value)};")
            else:
                self.stmts([s], ind, out)

    _ARGS = {"t": "double t", "dt": "double dt", "k": "int64_t k", "X": "double *restrict X",
             "P": "const double *restrict P", "I": "const int64_t *restrict I", "W": "double *restrict W",
             "noise": "const double *restrict noise", "observe": "int observe"}

    def generic_function(self, fn) -> list:
        self._blocks = set()
        body, locs = [], {}
        self.generic_stmts(fn.body, "    ", body, locs)
        if fn.ret is not None:
            body.append(f"    return {fn.ret.name};")
        args = ", ".join([self._ARGS[a] for a in fn.args] + ["const int64_t *restrict E"])
        out = [f"/* {fn.doc} */", f"static {'int' if fn.ret is not None else 'void'} {fn.name}({args}) {{"]
        out.append("    const int64_t " + ", ".join(f"{d} = I[{k}]" for k, d in enumerate(S.DIMS)) + ";")
        for space, block in sorted(self._blocks):
            if space == "I":
                continue
            fields = {"P": S.P_FIELDS, "X": S.X_FIELDS, "W": S.W_FIELDS}[space]
            out.append(f"    const int64_t {space.lower()}o_{block} = I[OFF_{space} + {fields.index(block)}];")
        types = {"double": "double", "int": "int64_t", "bool": "int"}
        by_type = {}
        for nm, ct in locs.items():
            by_type.setdefault(types[ct], []).append(nm)
        for ct, names in sorted(by_type.items()):
            out.append(f"    {ct} {', '.join(names)};")
        used = "\n".join(body)
        dims_used = [d for d in S.DIMS if _mentions(used, d)]
        unused = [d for d in S.DIMS if d not in dims_used] + [a for a in fn.args if not _mentions(used, a)]
        if "E[" not in used and ", E)" not in used:
            unused.append("E")
        out += [f"    (void){u};" for u in unused]
        out += body
        out.append("}")
        return out

    def source(self) -> str:
        """The C source of the generic kernel (``ftc_kernel.c``)."""
        fns = []
        for fn in self.prog.functions.values():
            fns += self.generic_function(fn) + [""]
        rec = ["/* one log row [t, x, y, f, f_hat, flags, rho, u, r, xs, sigma, nu, J, f_obs] (schema.RECORD) */",
               "static void record(double *restrict rec, int64_t width, int64_t row, double t, const double *restrict X,",
               "                   const int64_t *restrict I, const double *restrict W) {",
               "    const int64_t " + ", ".join(f"{d} = I[{k}]" for k, d in enumerate(S.DIMS)) + ";",
               "    int64_t c = 1, i;", "    double *r = rec + row * width;", "    (void)d; (void)nf; (void)ns; (void)nn;",
               "    r[0] = t;"]
        for col, space, fld, dim in S.RECORD:
            fields = S.X_FIELDS if space == "X" else S.W_FIELDS
            rec.append(f"    for (i = 0; i < {dim}; ++i) r[c + i] = {space}[I[OFF_{space} + {fields.index(fld)}] + i];"
                       f"  /* {col} */")
            rec.append(f"    c += {dim};")
        rec.append("}")
        run = [
            "/* steps k0 .. k1-1 of one run (kernel.run): returns the next row; *k_end, *status as the kernel's */",
            "int64_t ftc_run(int64_t k0, int64_t k1, double dt, double *restrict X, const double *restrict P,",
            "                const int64_t *restrict I, double *restrict W, const double *restrict noise, int64_t kn0,",
            "                int64_t log_every, double *restrict rec, int64_t rows, int64_t width, int64_t row0,",
            "                const int64_t *restrict E, int64_t *k_end, int64_t *status) {",
            "    int64_t k = k0, row = row0;", "    int st = 0;",
            "    while (k < k1) {", "        double t = (double)k * dt;",
            "        theta_eval(t, P, I, W, E);", "        measure(k - kn0, t, X, P, I, W, noise, E);",
            "        process(t, dt, X, P, I, W, E);", "        fault_equivalent(I, W, E);",
            "        if (k % log_every == 0 && row < rows) {", "            record(rec, width, row, t, X, I, W);",
            "            ++row;", "        }",
            "        advance_algorithm(dt, X, P, I, W, E);", "        st = advance_plant(dt, X, P, I, W, E);",
            "        ++k;", "        if (st != 0) {", "            break;", "        }", "    }",
            "    *k_end = k;", "    *status = st;", "    return row;", "}", "",
            "/* the observer over recorded data (kernel.replay): Y (K, p), Uin (K, m), Un (K,); returns the next row */",
            "int64_t ftc_replay(int64_t k0, double dt, const double *restrict Y, const double *restrict Uin,",
            "                   const double *restrict Un, int64_t K, double *restrict X, const double *restrict P,",
            "                   const int64_t *restrict I, double *restrict W, int64_t log_every, double *restrict rec,",
            "                   int64_t rows, int64_t width, int64_t row0, const int64_t *restrict E) {",
            "    const int64_t m = I[1], p = I[2];", "    int64_t kk, i, row = row0;",
            "    for (kk = 0; kk < K; ++kk) {", "        const int64_t k = k0 + kk;", "        const double t = (double)k * dt;",
            "        for (i = 0; i < p; ++i) {", f"            W[I[OFF_W + {S.W_FIELDS.index('y')}] + i] = Y[kk * p + i];",
            f"            W[I[OFF_W + {S.W_FIELDS.index('f')}] + i] = NAN;", "        }",
            "        theta_eval(t, P, I, W, E);", "        process(t, dt, X, P, I, W, E);",
            "        for (i = 0; i < m; ++i) {", f"            W[I[OFF_W + {S.W_FIELDS.index('u')}] + i] = Uin[kk * m + i];",
            "        }", f"        W[I[OFF_W + {S.W_FIELDS.index('unorm')}]] = Un[kk];",
            "        if (k % log_every == 0 && row < rows) {", "            record(rec, width, row, t, X, I, W);",
            "            ++row;", "        }", "        advance_algorithm(dt, X, P, I, W, E);", "    }", "    return row;", "}", ""]
        head = ["/* ftc_kernel.c: the whole step (theory §6) over the kernel's flat arrays, printed by",
                "   forklift_ftc.runtime.print_c.GenericCPrinter from runtime/step.py. Do not edit. */",
                "#include <math.h>", "#include <stdint.h>", "#include <string.h>", "", EL.c_source(), "",
                f"#define OFF_P {S.OFF_P}", f"#define OFF_X {S.OFF_X}", f"#define OFF_W {S.OFF_W}",
                f"#define OFF_S {S.OFF_S}", ""]
        return "\n".join(head + fns + rec + [""] + run)
