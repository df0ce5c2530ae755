"""Choose the IR of the run-time step by measurement (issue #24, item 1): CasADi SX, SymEngine and a small own IR.

Not part of the package nor of ``make test``.  It needs casadi, symengine and sympy besides the
project's dependencies, in a venv of its own::

    python3 -m venv /work/irvenv
    /work/irvenv/bin/pip install casadi symengine sympy numpy scipy numba  # + the project's deps
    PYTHONPATH=src /work/irvenv/bin/python scripts/ir_compare.py --keep /tmp/ircmp --out /tmp/ircmp.md

(the note docs/codegen_ir_choice.md quotes its tables; ``--out`` writes only the tables).

For each case (the paper's S1 at dt = 1e-4, and mass-chain-4 with an adaptive threshold and exact
parity relations at dt = 1e-3) it

1. traces the real-time step ``runtime.kernel.rt_step`` of the case's ``RealtimeFTC`` once, by
   :func:`trace_step` below (a transcription of ``theta_eval``, ``process``, ``parity``,
   ``input_norm`` and ``advance_algorithm`` over symbolic values: the dimensions, offsets and every
   gain taken from the packed ``P`` / ``I`` as constants, the branches on parameters taken at trace
   time, the structural zeros and ones folded, the branches on the state or the time as
   ``if_else`` / ``Piecewise``), into one function ``(y, t, X, u_prev) -> (X_next, u, f_hat,
   flags, J)`` (``u_prev``: the previous command, which the parity relations read), as
   (a) a CasADi SX Function (C by ``casadi.CodeGenerator``) and (b) SymEngine expressions
   (common subexpressions by ``symengine.cse``; C by ``symengine.ccode`` and by SymPy's
   ``C99CodePrinter`` on the sympified expressions) and (c) a small IR of our own (:class:`Graph`:
   a hash-consed DAG, the traced order kept, the signals named; C by :func:`own_c`);
2. measures the trace time, the C generation time, lines and bytes of C, the ``gcc -O2`` compile
   time and the ns per step of the generated C called in a C loop (``clock_gettime``), beside the
   numba ``rt_step`` called in a numba loop and ``RealtimeFTC.step`` called from Python;
3. checks each C build against ``RealtimeFTC`` step by step on the simulated measurements of the
   case (a short dropout added on one monitored sensor): the largest relative difference of u,
   f_hat and the state, and whether the flags are equal.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from forklift_ftc.runtime import schema as S

# ---------------------------------------------------------------------------------------------
# constant folding over Python floats: a Python float is a constant, anything else an expression
# ---------------------------------------------------------------------------------------------


def _c(v) -> bool:
    return isinstance(v, (float, int)) and not isinstance(v, bool)


def add(a, b):
    if _c(a) and _c(b):
        return float(a) + float(b)
    if _c(a) and a == 0.0:
        return b
    if _c(b) and b == 0.0:
        return a
    return a + b


def sub(a, b):
    if _c(a) and _c(b):
        return float(a) - float(b)
    if _c(b) and b == 0.0:
        return a
    if _c(a) and a == 0.0:
        return -b
    return a - b


def mul(a, b):
    if _c(a) and _c(b):
        return float(a) * float(b)
    if _c(a):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
        if a == -1.0:
            return -b
    if _c(b):
        if b == 0.0:
            return 0.0
        if b == 1.0:
            return a
        if b == -1.0:
            return -a
    return a * b


def div(a, b):
    if _c(a) and _c(b):
        return float(a) / float(b)
    if _c(a) and a == 0.0:
        return 0.0
    if _c(b) and b == 1.0:
        return a
    return a / b


def neg(a):
    return -float(a) if _c(a) else -a


class Ops:
    """The few non-arithmetic operations the step needs, folded where their operands are constants."""

    def __init__(self, backend: str):
        self.backend = backend
        self.g = None
        if backend == "casadi":
            import casadi as ca

            self.ca = ca
        elif backend == "own":
            pass
        else:
            import symengine as se

            self.se = se
            self._isnan = se.Function("isnan")

    # conditions: a Python bool where known at trace time
    def _cmp(self, op, a, b):
        if _c(a) and _c(b):
            return {"lt": a < b, "le": a <= b, "gt": a > b, "ge": a >= b, "ne": a != b}[op]
        if self.backend == "own":
            if op == "ne":
                return self.g.node("!=", tuple(v if isinstance(v, Node) else self.g.const(v) for v in (a, b)))
            return {"lt": lambda: a < b, "le": lambda: a <= b, "gt": lambda: a > b, "ge": lambda: a >= b}[op]() \
                if isinstance(a, Node) else {"lt": lambda: b > a, "le": lambda: b >= a, "gt": lambda: b < a,
                                             "ge": lambda: b <= a}[op]()
        if self.backend == "casadi":
            return {"lt": lambda: a < b, "le": lambda: a <= b, "gt": lambda: a > b, "ge": lambda: a >= b,
                    "ne": lambda: self.ca.ne(a, b)}[op]()
        se = self.se
        return {"lt": se.Lt, "le": se.Le, "gt": se.Gt, "ge": se.Ge, "ne": se.Ne}[op](a, b)

    def lt(self, a, b):
        return self._cmp("lt", a, b)

    def le(self, a, b):
        return self._cmp("le", a, b)

    def gt(self, a, b):
        return self._cmp("gt", a, b)

    def ge(self, a, b):
        return self._cmp("ge", a, b)

    def ne(self, a, b):
        return self._cmp("ne", a, b)

    def and_(self, a, b):
        if a is False or b is False:
            return False
        if a is True:
            return b
        if b is True:
            return a
        if self.backend == "own":
            return self.g.node("and", (a, b))
        return self.ca.logic_and(a, b) if self.backend == "casadi" else self.se.And(a, b)

    def or_(self, a, b):
        if a is True or b is True:
            return True
        if a is False:
            return b
        if b is False:
            return a
        if self.backend == "own":
            return self.g.node("or", (a, b))
        return self.ca.logic_or(a, b) if self.backend == "casadi" else self.se.Or(a, b)

    def not_(self, a):
        if isinstance(a, bool):
            return not a
        if self.backend == "own":
            return self.g.node("not", (a,))
        return self.ca.logic_not(a) if self.backend == "casadi" else self.se.Not(a)

    def isnan(self, x):
        if _c(x):
            return math.isnan(x)
        if self.backend == "own":
            return self.g.node("isnan", (x,))
        if self.backend == "casadi":       # CasADi folds x != x to 0: |x| < inf is false for NaN (and +-Inf)
            return self.ca.logic_not(self.ca.fabs(x) < self.ca.inf)
        return self.se.Ne(self._isnan(x), 0)

    def if_else(self, c, a, b):
        if c is True:
            return a
        if c is False:
            return b
        if a is b or (_c(a) and _c(b) and a == b):
            return a
        if self.backend == "own":
            a, b = (v if isinstance(v, Node) else self.g.const(v) for v in (a, b))
            return self.g.node("select", (c, a, b))
        if self.backend == "casadi":
            return self.ca.if_else(c, a, b)
        return self.se.Piecewise((a, c), (b, True))

    def _f(self, name, x):
        if _c(x):
            return getattr(math, name)(x)
        if self.backend == "own":
            return self.g.node(name, (x,))
        if self.backend == "casadi":
            return getattr(self.ca, name)(x)
        return {"sqrt": self.se.sqrt, "tanh": self.se.tanh, "sin": self.se.sin, "fabs": abs}[name](x)

    def label(self, v, name):
        """Name a signal in the printed C (the own IR only; the libraries print their own names)."""
        if self.backend == "own" and isinstance(v, Node) and v.op not in ("sym", "const") and v.name is None:
            v.name = name
        return v

    def sqrt(self, x):
        return self._f("sqrt", x)

    def tanh(self, x):
        return self._f("tanh", x)

    def sin(self, x):
        return self._f("sin", x)

    def fabs(self, x):
        return self._f("fabs", x)


def dot(terms, acc=0.0):
    """``acc + c0 x0 + c1 x1 + ...`` in that order (the kernel's order), zeros folded."""
    for c, x in terms:
        acc = add(acc, mul(c, x))
    return acc


# ---------------------------------------------------------------------------------------------
# the step, traced: a transcription of runtime.kernel.rt_step over symbolic values
# ---------------------------------------------------------------------------------------------


def trace_step(ops: Ops, lay, P: np.ndarray, dt: float, y, t, X, u_prev):
    """``rt_step`` over the symbolic inputs ``y`` (p,), ``t``, ``X`` (nX,), ``u_prev`` (m,) (lists of
    expressions); returns ``(X_next, u, f_hat, flags, J)`` as lists.  Assumes ``t >= 0`` (signal
    rows that end before 0 are dropped)."""
    P = [float(v) for v in P]
    dims = lay.dims
    n, m, p, q, d, ns = (dims[k] for k in ("n", "m", "p", "q", "d", "ns"))
    I = [int(v) for v in lay.I]
    mon = I[S.OFF_S:S.OFF_S + q]
    slots = I[S.OFF_S + q:S.OFF_S + q + p]
    X = list(X)
    po = {k: s.start for k, s in lay.P_slices.items()}
    xo = {k: s.start for k, s in lay.X_slices.items()}
    # theta_eval
    th = []
    for j in range(d):
        b = po["th"] + S.THETA_COLUMNS * j
        th.append(ops.label(add(P[b], mul(P[b + 1], ops.sin(add(mul(P[b + 2], t), P[b + 3])))), f"theta_{j}"))

    def h_theta(i):
        return dot((P[po["H"] + i * d + j], th[j]) for j in range(d))

    def signal_value(j):
        v = 0.0
        for r in range(ns):
            b = po["sig"] + S.SIGNAL_COLUMNS * r
            if int(P[b + S.SIG_CH]) != j or P[b + S.SIG_T1] <= 0.0:
                continue
            t0, t1 = P[b + S.SIG_T0], P[b + S.SIG_T1]
            c0 = True if t0 <= 0.0 else ops.le(t0, t)
            c1 = True if t1 == math.inf else ops.lt(t, t1)
            v = add(v, ops.if_else(ops.and_(c0, c1), P[b + S.SIG_VAL], 0.0))
        return v

    # --- dropout hold
    inv, yu = [], []
    for i in range(p):
        nan = ops.isnan(y[i])
        inv.append(ops.label(ops.if_else(nan, 1.0, 0.0), f"invalid_{i}"))
        yu.append(ops.label(ops.if_else(nan, X[xo["yhold"] + i], y[i]), f"y_used_{i}"))
        X[xo["yhold"] + i] = yu[i]
    # --- observer outputs
    op, x_xh, x_rho = po["op"], xo["xh"], xo["rho"]
    delta = P[op + S.OP_DELTA]
    thmode = int(P[op + S.OP_THMODE])
    full = P[op + S.OP_FHMODE] < 0.5
    observe = P[op + S.OP_OBS] > 0.5
    ey = [ops.label(sub(X[xo["z"] + i], X[x_xh + n + i]), f"e_y_{i}") for i in range(p)]
    s, nu, fh = [], [], []
    for i in range(q):
        if not observe:
            s.append(0.0), nu.append(0.0), fh.append(0.0)
            continue
        si = dot((P[po["Dt"] + i * p + j], ey[j]) for j in range(p))
        fi = dot((P[po["Wf"] + i * p + j], ey[j]) for j in range(p))
        s.append(ops.label(si, f"s_{i}"))
        nui = div(mul(X[x_rho + i], si), add(ops.fabs(si), delta))
        nu.append(ops.label(nui, f"nu_{i}"))
        fi = add(nui, fi) if full else nui
        if thmode == 1:
            for j in range(d):
                fi = sub(fi, mul(P[po["H"] + mon[i] * d + j], th[j]))
        fh.append(ops.label(fi, f"f_hat_{i}"))
    # --- parity relations (and the decision smoothing)
    npr = int(S.par_size(p, m))
    s_g, s_v1, s_v2, s_age, _, s_yp = (int(v) for v in S.xpar_offsets(q))
    x_par, o_par = xo["par"], po["par"]
    known = thmode != 2
    anyp = False
    fd = []
    for i in range(q):
        b = o_par + i * npr
        if P[b + S.PAR_ON] < 0.5 or not observe:
            eps = P[b + S.PAR_EPS]
            if eps > 0.0 and observe:
                v1 = add(mul(eps, X[x_par + s_v1 + i]), mul(1.0 - eps, fh[i]))
                X[x_par + s_v1 + i] = v1
                X[x_par + s_v2 + i] = add(mul(eps, X[x_par + s_v2 + i]), mul(1.0 - eps, v1))
                fd.append(X[x_par + s_v2 + i])
            else:
                fd.append(fh[i])
            continue
        anyp = True
        ok = True
        e = 0.0
        for j in range(p):
            f0, f1 = P[b + S.PAR_F0 + j], P[b + S.PAR_F0 + p + j]
            if f0 == 0.0 and f1 == 0.0:
                continue
            yj = sub(y[j], h_theta(j)) if known else y[j]
            yp = X[x_par + s_yp + j]
            ok = ops.and_(ok, ops.and_(ops.not_(ops.isnan(yj)), ops.not_(ops.isnan(yp))))
            e = add(e, mul(f0, yj))
            e = add(e, mul(f1, yp))
        for j in range(m):
            e = add(e, mul(P[b + S.PAR_F0 + 2 * p + j], u_prev[j]))
        e = ops.label(e, f"parity_e_{i}")
        ok = ops.label(ok, f"parity_ok_{i}") if not isinstance(ok, bool) else ok
        eps = P[b + S.PAR_EPS]
        g = add(mul(P[b + S.PAR_LAM], X[x_par + s_g + i]), mul(P[b + S.PAR_GAIN], e))
        v1 = add(mul(eps, X[x_par + s_v1 + i]), mul(1.0 - eps, g))
        v2 = add(mul(eps, X[x_par + s_v2 + i]), mul(1.0 - eps, v1))
        for off, new in ((s_g, g), (s_v1, v1), (s_v2, v2)):
            X[x_par + off + i] = ops.if_else(ok, new, X[x_par + off + i])
        X[x_par + s_age + i] = ops.if_else(ok, add(X[x_par + s_age + i], 1.0), 0.0)
        fd.append(ops.label(X[x_par + s_v2 + i], f"f_dec_{i}"))
    if anyp:
        for j in range(p):
            X[x_par + s_yp + j] = sub(y[j], h_theta(j)) if known else y[j]
    # --- detection and isolation, latched
    T_d = P[op + S.OP_TD]
    o_thr, x_w, x_ds = po["thr"], xo["wthr"], xo["dstate"]
    KT = S.THR_POLES
    t_kx, t_ku, t_j0, _, t_ks, _ = (int(v) for v in S.thr_offsets(q))
    d_fl, d_on, d_ft, d_ftc, d_ini, _ = (int(v) for v in S.dstate_offsets(q))
    Js = []
    for i in range(q):
        dyn = dot((P[o_thr + t_kx + i * KT + k], X[x_w + S.WTHR_X + k]) for k in range(KT))
        dyn = dot(((P[o_thr + t_ku + i * KT + k], X[x_w + S.WTHR_U + k]) for k in range(KT)), dyn)
        dyn = dot(((P[o_thr + t_ks + i * KT + k], X[x_w + S.WTHR_S + k]) for k in range(KT)), dyn)
        J = add(P[o_thr + t_j0 + i], ops.if_else(ops.gt(dyn, 0.0), dyn, 0.0))
        par_on = P[o_par + i * npr + S.PAR_ON] > 0.5
        if par_on:
            J = P[o_par + i * npr + npr - 1]
        J = mul(J, P[op + S.OP_JSCALE])
        Js.append(ops.label(J, f"J_{i}"))
        if not observe:
            continue
        fl, on, ft = X[x_ds + d_fl + i], X[x_ds + d_on + i], X[x_ds + d_ft + i]
        latched = ops.gt(fl, 0.5)
        invc = ops.gt(inv[mon[i]], 0.5)
        warm_ok = True if not par_on else ops.ge(X[x_par + s_age + i], P[o_par + i * npr + S.PAR_WARM])
        exceed = ops.and_(ops.gt(ops.fabs(fd[i]), J), warm_ok)
        on_c = ops.if_else(ops.lt(on, 0.0), t, on)
        fire = ops.ge(sub(t, on_c), T_d - 1e-9 * dt)
        X[x_ds + d_fl + i] = ops.if_else(latched, fl, ops.if_else(invc, 1.0, ops.if_else(
            ops.and_(exceed, fire), 1.0, fl)))
        X[x_ds + d_ft + i] = ops.if_else(latched, ft, ops.if_else(invc, t, ops.if_else(
            ops.and_(exceed, fire), t, ft)))
        X[x_ds + d_on + i] = ops.if_else(latched, on, ops.if_else(invc, on, ops.if_else(exceed, on_c, -1.0)))
    # --- controller
    cp = po["cp"]
    x_xs, x_int, x_off = xo["xs"], xo["integ"], xo["sig_off"]
    if P[cp + S.CP_ON] < 0.5:
        u = [signal_value(j) for j in range(m)]
        r = list(u)
        et = [0.0] * n
    else:
        after = ops.and_(P[cp + S.CP_FTC] > 0.5, ops.ge(t, P[cp + S.CP_TR]))
        changed = ops.lt(X[x_ds + d_ini], 0.5)
        for i in range(q):
            ci = ops.if_else(ops.and_(after, ops.gt(X[x_ds + d_fl + i], 0.5)), 1.0, 0.0)
            changed = ops.or_(changed, ops.ne(ci, X[x_ds + d_ftc + i]))
            X[x_ds + d_ftc + i] = ci
        thknown = P[cp + S.CP_THKNOWN] > 0.5
        ym = [sub(yu[i], h_theta(i)) if thknown else yu[i] for i in range(p)]
        for i in range(q):
            ym[mon[i]] = ops.if_else(ops.gt(X[x_ds + d_ftc + i], 0.5), sub(ym[mon[i]], fh[i]), ym[mon[i]])
        xhat = P[cp + S.CP_XHAT] > 0.5
        xc, et = [], []
        for i in range(n):
            v = X[x_xh + i] if xhat else dot((P[po["Cinv"] + i * p + j], ym[j]) for j in range(p))
            xc.append(ops.label(v, f"x_c_{i}"))
            et.append(ops.label(sub(v, X[x_xs + i]), f"e_t_{i}"))
        r = [ops.label(signal_value(j), f"r_{j}") for j in range(m)]
        for j in range(m):
            v = dot((P[po["Ss"] + j * n + i], et[i]) for i in range(n))
            X[x_off + j] = ops.if_else(changed, v, X[x_off + j])
            X[x_int + j] = ops.if_else(changed, 0.0, X[x_int + j])
        X[x_ds + d_ini] = ops.if_else(changed, 1.0, X[x_ds + d_ini])
        snorm = 0.0
        sg = []
        for j in range(m):
            v = sub(neg(X[x_off + j]), X[x_int + j])
            v = dot(((P[po["Ss"] + j * n + i], et[i]) for i in range(n)), v)
            sg.append(ops.label(v, f"sigma_{j}"))
            snorm = add(snorm, mul(v, v))
        snorm = ops.label(ops.sqrt(snorm), "sigma_norm")
        gain = P[cp + S.CP_TAU] + P[cp + S.CP_KTH]
        if after is not False:
            fn = 0.0
            for i in range(q):
                fn = add(fn, mul(fh[i], fh[i]))
            gain = ops.if_else(after, add(gain, add(mul(P[cp + S.CP_KF], ops.sqrt(fn)), P[cp + S.CP_KAPF])), gain)
        use_sw = P[cp + S.CP_USESW] > 0.5
        gain = ops.label(gain, "sw_gain")
        den = ops.label(add(snorm, P[cp + S.CP_SIG0]), "sigma_den")
        u = []
        for j in range(m):
            v = 0.0
            for i in range(n):
                v = sub(v, add(mul(P[po["K0"] + j * n + i], xc[i]), mul(P[po["K"] + j * n + i], et[i])))
            v = dot(((P[po["N0"] + j * m + jj], r[jj]) for jj in range(m)), v)
            if use_sw:
                vs = v
                for jj in range(m):
                    vs = sub(vs, div(mul(mul(P[po["SsBi"] + j * m + jj], gain), sg[jj]), den))
                v = ops.if_else(ops.gt(den, 0.0), vs, v)
            u.append(ops.label(v, f"u_{j}"))
    unorm = ops.label(ops.sqrt(dot((uj, uj) for uj in u)), "u_norm") if m else 0.0
    # --- advance_algorithm
    a_f = P[op + S.OP_AF]
    if P[cp + S.CP_ON] > 0.5:
        for j in range(m):
            v = dot((P[po["SsAbk"] + j * n + i], et[i]) for i in range(n))
            X[x_int + j] = add(X[x_int + j], mul(dt, v))
        dxs = []
        for i in range(n):
            v = dot((P[po["As"] + i * n + jj], X[x_xs + jj]) for jj in range(n))
            dxs.append(dot(((P[po["Bs"] + i * m + j], r[j]) for j in range(m)), v))
        for i in range(n):
            X[x_xs + i] = add(X[x_xs + i], mul(dt, dxs[i]))
    flags = [X[x_ds + d_fl + i] for i in range(q)]
    if not observe:
        return X, u, fd, flags, Js
    if P[o_thr + S.THR_GD] != 0.0:
        bxh = ops.label(ops.sqrt(dot((X[x_xh + i], X[x_xh + i]) for i in range(n))), "xhat_norm")
        o_hs = o_thr + int(S.thr_offsets(q)[3])
        bx = dot(((P[o_thr + S.THR_HX + k], X[x_w + S.WTHR_X + k]) for k in range(KT)), bxh)
        bx = dot(((P[o_thr + S.THR_HU + k], X[x_w + S.WTHR_U + k]) for k in range(KT)), bx)
        bx = ops.label(dot(((P[o_hs + k], X[x_w + S.WTHR_S + k]) for k in range(KT)), bx), "x_bound")
        for k in range(KT):
            ed, gd = P[o_thr + S.THR_ED + k], P[o_thr + S.THR_GD + k]
            for off, drive in ((S.WTHR_X, bx), (S.WTHR_U, unorm), (S.WTHR_S, bxh)):
                X[x_w + off + k] = add(mul(ed, X[x_w + off + k]), mul(gd, drive))
    dxh = []
    for i in range(n):
        v = dot((P[po["An"] + i * n + jj], X[x_xh + jj]) for jj in range(n))
        v = dot(((P[po["Bn"] + i * m + j], u[j]) for j in range(m)), v)
        v = dot(((P[po["L"] + i * p + j], ey[j]) for j in range(p)), v)
        dxh.append(ops.label(v, f"dxh_{i}"))
    for rr in range(p):
        v = neg(X[x_xh + n + rr])
        v = dot(((P[po["C"] + rr * n + jj], X[x_xh + jj]) for jj in range(n)), v)
        if thmode == 0:
            v = dot(((P[po["H"] + rr * d + j], th[j]) for j in range(d)), v)
        if slots[rr] >= 0:
            v = add(v, nu[slots[rr]])
        v = mul(v, a_f)
        v = dot(((P[po["L"] + (n + rr) * p + j], ey[j]) for j in range(p)), v)
        dxh.append(ops.label(v, f"dxh_{n + rr}"))
    for i in range(n + p):
        X[x_xh + i] = add(X[x_xh + i], mul(dt, dxh[i]))
    lam, eps_l, eta = P[op + S.OP_LAM], P[op + S.OP_EPSL], P[op + S.OP_ETA]
    rmin, rmax = P[op + S.OP_RHOMIN], P[op + S.OP_RHOMAX]
    for i in range(q):
        a = ops.fabs(s[i])
        if eps_l > 0.0:
            sw = ops.tanh(div(sub(a, lam), eps_l))
        else:
            sw = ops.if_else(ops.gt(a, lam), 1.0, ops.if_else(ops.lt(a, lam), -1.0, 0.0))
        ri = add(X[x_rho + i], mul(mul(mul(dt, eta), a), sw))
        X[x_rho + i] = ops.if_else(ops.lt(ri, rmin), rmin, ops.if_else(ops.gt(ri, rmax), rmax, ri))
    for i in range(p):
        X[xo["z"] + i] = add(X[xo["z"] + i], mul(dt * a_f, sub(yu[i], X[xo["z"] + i])))
    return X, u, fd, flags, Js


def state_names(lay) -> list:
    """A C name for every entry of X (its block, its named part, its index)."""
    q, p = lay.dims["q"], lay.dims["p"]
    names = [None] * lay.nX
    parts = {"dstate": S.dstate_slices(q), "par": S.xpar_slices(q, p)}
    for block, sl in lay.X_slices.items():
        for k in range(sl.start, sl.stop):
            names[k] = f"{block}_{k - sl.start}"
        for part, psl in parts.get(block, {}).items():
            for k in range(psl.start, psl.stop):
                names[sl.start + k] = f"{block}_{part}_{k - psl.start}"
    for k in range(lay.nX):
        if names[k].startswith("dstate_") and names[k].count("_") == 1:
            names[k] = f"dstate_spare_{k - lay.X_slices['dstate'].start}"
    return names


# ---------------------------------------------------------------------------------------------
# the backends: build, generate C
# ---------------------------------------------------------------------------------------------

OUT_NAMES = ("X_next", "u", "f_hat", "flags", "J")


def build_casadi(lay, P, dt, workdir: Path) -> dict:
    import casadi as ca

    dims = lay.dims
    t0 = time.perf_counter()
    y, t = ca.SX.sym("y", dims["p"]), ca.SX.sym("t")
    X, up = ca.SX.sym("X", lay.nX), ca.SX.sym("u_prev", dims["m"])
    outs = trace_step(Ops("casadi"), lay, P, dt, [y[i] for i in range(dims["p"])], t,
                      [X[i] for i in range(lay.nX)], [up[j] for j in range(dims["m"])])
    t_trace = time.perf_counter() - t0
    vec = [ca.vertcat(*[ca.SX(v) if _c(v) else v for v in o]) for o in outs]
    f = ca.Function("ftc_step", [y, t, X, up], vec, ["y", "t", "X", "u_prev"], list(OUT_NAMES), {"cse": True})
    t_build = time.perf_counter() - t0
    t1 = time.perf_counter()
    cg = ca.CodeGenerator("ftc_step_casadi.c", {"with_header": True})
    cg.add(f)
    cg.generate(str(workdir) + os.sep)
    t_gen = time.perf_counter() - t1
    defs = {"SZ_ARG": f.sz_arg(), "SZ_RES": f.sz_res(), "SZ_IW": f.sz_iw(), "SZ_W": f.sz_w()}
    return {"name": "CasADi SX", "c": workdir / "ftc_step_casadi.c", "trace_s": t_trace, "build_s": t_build,
            "gen_s": t_gen, "define": "BACKEND_CASADI", "defs": defs, "n_nodes": f.n_nodes(),
            "n_instructions": f.n_instructions()}


def _se_function_c(lay, reps, reduced, printer, names, sizes) -> str:
    """The C text of ``ftc_step_se``: the inputs it uses bound to names, the common subexpressions,
    the outputs."""
    lines = ["#include <math.h>", "#include <stdbool.h>", "", "/* the real-time step of forklift-ftc (runtime.kernel.rt_step), traced into SymEngine */",
             "void ftc_step_se(const double *y, double t, const double *X, const double *u_prev,",
             "                 double *X_next, double *u, double *f_hat, double *flags, double *J)", "{"]
    used = set()
    for e in [v for _, v in reps] + list(reduced):
        if not _c(e):
            used |= {str(s) for s in e.free_symbols}
    for name, src in names:
        if name in used:
            lines.append(f"    const double {name} = {src};")
    for sym, e in reps:
        lines.append(f"    const double {sym} = {printer(e)};")
    k = 0
    for oname, size in zip(OUT_NAMES, sizes):
        for i in range(size):
            e = reduced[k]
            k += 1
            lines.append(f"    {oname}[{i}] = {repr(float(e)) if _c(e) else printer(e)};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def build_symengine(lay, P, dt, workdir: Path) -> list:
    import symengine as se
    import sympy
    from sympy.printing.c import C99CodePrinter

    dims = lay.dims
    p, m = dims["p"], dims["m"]
    xn = state_names(lay)
    t0 = time.perf_counter()
    y = [se.Symbol(f"y_{i}") for i in range(p)]
    t = se.Symbol("t")
    X = [se.Symbol(nm) for nm in xn]
    up = [se.Symbol(f"u_prev_{j}") for j in range(m)]
    outs = trace_step(Ops("symengine"), lay, P, dt, y, t, X, up)
    t_trace = time.perf_counter() - t0
    flat = [se.sympify(v) if _c(v) else v for o in outs for v in o]
    t1 = time.perf_counter()
    reps, reduced = se.cse(flat)
    t_cse = time.perf_counter() - t1
    sizes = [len(o) for o in outs]
    names = [(f"y_{i}", f"y[{i}]") for i in range(p)] + [(nm, f"X[{k}]") for k, nm in enumerate(xn)] + \
            [(f"u_prev_{j}", f"u_prev[{j}]") for j in range(m)]
    res = []
    # (b1) symengine.ccode
    t1 = time.perf_counter()
    txt = _se_function_c(lay, reps, reduced, se.ccode, names, sizes)
    t_gen = time.perf_counter() - t1
    path = workdir / "ftc_step_symengine.c"
    path.write_text(txt)
    base = {"trace_s": t_trace, "cse_s": t_cse, "build_s": t_trace + t_cse, "define": "BACKEND_SE", "defs": {},
            "n_cse": len(reps)}
    res.append({**base, "name": "SymEngine + symengine.ccode", "c": path, "gen_s": t_gen})
    # (b2) SymPy's C99 printer on the sympified expressions (17 significant digits)
    t1 = time.perf_counter()
    pr = C99CodePrinter({"user_functions": {"isnan": "isnan"}})

    def sp_print(e):
        return pr.doprint(sympy.sympify(e))

    txt = _se_function_c(lay, reps, reduced, sp_print, names, sizes)
    t_gen = time.perf_counter() - t1
    path = workdir / "ftc_step_sympy.c"
    path.write_text(txt)
    res.append({**base, "name": "SymEngine + SymPy C99CodePrinter", "c": path, "gen_s": t_gen})
    return res



# ---------------------------------------------------------------------------------------------
# (c) a small IR of our own, for comparison: a hash-consed DAG (common subexpressions by
# construction), the traced order of every sum kept, names of the signals carried to the C
# ---------------------------------------------------------------------------------------------


class Node:
    """One operation of the graph: ``op`` on ``args`` (``val``: a constant's value or a symbol's name)."""

    __slots__ = ("g", "op", "args", "val", "id", "name")

    def __init__(self, g, op, args, val, id_):
        self.g, self.op, self.args, self.val, self.id, self.name = g, op, args, val, id_, None

    __hash__ = object.__hash__

    def _b(self, op, other, rev=False):
        o = other if isinstance(other, Node) else self.g.const(other)
        return self.g.node(op, (o, self) if rev else (self, o))

    def __add__(self, o): return self._b("+", o)
    def __radd__(self, o): return self._b("+", o, True)
    def __sub__(self, o): return self._b("-", o)
    def __rsub__(self, o): return self._b("-", o, True)
    def __mul__(self, o): return self._b("*", o)
    def __rmul__(self, o): return self._b("*", o, True)
    def __truediv__(self, o): return self._b("/", o)
    def __rtruediv__(self, o): return self._b("/", o, True)
    def __neg__(self): return self.g.node("neg", (self,))
    def __lt__(self, o): return self._b("<", o)
    def __le__(self, o): return self._b("<=", o)
    def __gt__(self, o): return self._b(">", o)
    def __ge__(self, o): return self._b(">=", o)


class Graph:
    """The node store: equal (op, args, value) give the same node."""

    def __init__(self):
        self.nodes, self.memo = [], {}

    def node(self, op, args, val=None):
        key = (op, tuple(a.id for a in args), val)
        n = self.memo.get(key)
        if n is None:
            n = Node(self, op, tuple(args), val, len(self.nodes))
            self.memo[key] = n
            self.nodes.append(n)
        return n

    def const(self, v):
        return self.node("const", (), repr(float(v)))

    def sym(self, name):
        return self.node("sym", (), name)


_INFIX = {"+": "+", "-": "-", "*": "*", "/": "/", "<": "<", "<=": "<=", ">": ">", ">=": ">=", "!=": "!=",
          "and": "&&", "or": "||"}


def _lit(v: str) -> str:
    f = float(v)
    if math.isnan(f):
        return "NAN"
    if math.isinf(f):
        return "HUGE_VAL" if f > 0 else "(-HUGE_VAL)"
    return v if ("." in v or "e" in v) else v + ".0"


def own_c(outs, sym_src) -> str:
    """C99 of the graph's outputs: one ``const double`` per named or shared node, the rest inline,
    every binary operation parenthesised in the traced order."""
    flat = [(oname, i, v) for oname, vals in zip(OUT_NAMES, outs) for i, v in enumerate(vals)]
    uses, seen, stack = {}, set(), [v for _, _, v in flat if isinstance(v, Node)]
    while stack:
        n = stack.pop()
        if n.id in seen:
            continue
        seen.add(n.id)
        for a in n.args:
            uses[a.id] = uses.get(a.id, 0) + 1
            stack.append(a)
    g = next(v for _, _, v in flat if isinstance(v, Node)).g
    text, body, taken = {}, [], {}

    def ref(n):
        return text[n.id]

    for n in g.nodes:
        if n.id not in seen:
            continue
        if n.op == "sym":
            text[n.id] = n.val
            continue
        if n.op == "const":
            text[n.id] = _lit(n.val)
            continue
        a = [ref(x) for x in n.args]
        if n.op in _INFIX:
            e = f"({a[0]} {_INFIX[n.op]} {a[1]})"
        elif n.op == "neg":
            e = f"(-{a[0]})"
        elif n.op == "not":
            e = f"(!{a[0]})"
        elif n.op == "select":
            e = f"({a[0]} ? {a[1]} : {a[2]})"
        else:
            e = f"{n.op}({', '.join(a)})"
        if n.name is not None or uses.get(n.id, 0) > 1:
            base = n.name or f"t{n.id}"
            k = taken.get(base, 0)
            taken[base] = k + 1
            nm = base if k == 0 else f"{base}_{k}"
            body.append(f"    const double {nm} = {e[1:-1] if e.startswith('(') and e.endswith(')') else e};")
            text[n.id] = nm
        else:
            text[n.id] = e
    used = {n.val for n in g.nodes if n.op == "sym" and n.id in seen}
    lines = ["#include <math.h>", "", "/* the real-time step of forklift-ftc (runtime.kernel.rt_step), traced into a small IR */",
             "void ftc_step_se(const double *y, double t, const double *X, const double *u_prev,",
             "                 double *X_next, double *u, double *f_hat, double *flags, double *J)", "{"]
    lines += [f"    const double {nm} = {src};" for nm, src in sym_src if nm in used and nm != "t"]
    lines += body
    for oname, i, v in flat:
        lines.append(f"    {oname}[{i}] = {ref(v) if isinstance(v, Node) else _lit(repr(float(v)))};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def build_own(lay, P, dt, workdir: Path) -> dict:
    dims = lay.dims
    p, m = dims["p"], dims["m"]
    xn = state_names(lay)
    t0 = time.perf_counter()
    g = Graph()
    ops = Ops("own")
    ops.g = g
    y = [g.sym(f"y_{i}") for i in range(p)]
    X = [g.sym(nm) for nm in xn]
    up = [g.sym(f"u_prev_{j}") for j in range(m)]
    outs = trace_step(ops, lay, P, dt, y, g.sym("t"), X, up)
    t_trace = time.perf_counter() - t0
    names = [(f"y_{i}", f"y[{i}]") for i in range(p)] + [(nm, f"X[{k}]") for k, nm in enumerate(xn)] + \
            [(f"u_prev_{j}", f"u_prev[{j}]") for j in range(m)]
    t1 = time.perf_counter()
    txt = own_c(outs, names)
    t_gen = time.perf_counter() - t1
    path = workdir / "ftc_step_own.c"
    path.write_text(txt)
    return {"name": "own IR (hash-consed DAG) + own C printer", "c": path, "trace_s": t_trace, "build_s": t_trace,
            "gen_s": t_gen, "define": "BACKEND_SE", "defs": {}, "n_nodes_own": len(g.nodes)}


# ---------------------------------------------------------------------------------------------
# the C driver: a check run writing every step's outputs, and a timed loop
# ---------------------------------------------------------------------------------------------

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "dims.h"

#ifdef BACKEND_CASADI
int ftc_step(const double **arg, double **res, long long *iw, double *w, int mem);
static double wbuf[SZ_W + 1];
static long long iwbuf[SZ_IW + 1];
static void step(const double *y, double t, const double *X, const double *up,
                 double *Xn, double *u, double *fh, double *fl, double *J)
{
    const double *arg[SZ_ARG + 1];
    double *res[SZ_RES + 1];
    arg[0] = y; arg[1] = &t; arg[2] = X; arg[3] = up;
    res[0] = Xn; res[1] = u; res[2] = fh; res[3] = fl; res[4] = J;
    ftc_step(arg, res, iwbuf, wbuf, 0);
}
#else
void ftc_step_se(const double *y, double t, const double *X, const double *u_prev,
                 double *X_next, double *u, double *f_hat, double *flags, double *J);
#define step ftc_step_se
#endif

static double *load(const char *path, long *count)
{
    FILE *f = fopen(path, "rb");
    if (!f) { perror(path); exit(2); }
    fseek(f, 0, SEEK_END);
    long bytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    double *v = malloc(bytes);
    if (fread(v, 1, bytes, f) != (size_t)bytes) { perror(path); exit(2); }
    fclose(f);
    *count = bytes / (long)sizeof(double);
    return v;
}

int main(int argc, char **argv)
{
    long ny, nx0;
    double *Y = load(argv[2], &ny);
    double *X0 = load(argv[3], &nx0);
    long K = ny / NP;
    static double Xa[NX], Xb[NX], u[NM + 1], up[NM + 1], fh[NQ], fl[NQ], J[NQ];
    double *X = Xa, *Xn = Xb, *tmp;
    memcpy(X, X0, sizeof(double) * NX);
    memset(up, 0, sizeof up);
    if (strcmp(argv[1], "check") == 0) {
        FILE *out = fopen(argv[4], "wb");
        for (long k = 0; k < K; k++) {
            step(Y + k * NP, (double)k * DT, X, up, Xn, u, fh, fl, J);
            fwrite(Xn, sizeof(double), NX, out);
            fwrite(u, sizeof(double), NM, out);
            fwrite(fh, sizeof(double), NQ, out);
            fwrite(fl, sizeof(double), NQ, out);
            fwrite(J, sizeof(double), NQ, out);
            tmp = X; X = Xn; Xn = tmp;
            memcpy(up, u, sizeof(double) * NM);
        }
        fclose(out);
        return 0;
    }
    long N = atol(argv[4]);
    double sum = 0.0;
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long it = 0; it < N; it++) {
        long k = it % K;
        if (k == 0) { memcpy(X, X0, sizeof(double) * NX); memset(up, 0, sizeof up); }
        step(Y + k * NP, (double)k * DT, X, up, Xn, u, fh, fl, J);
        tmp = X; X = Xn; Xn = tmp;
        memcpy(up, u, sizeof(double) * NM);
        sum += u[0];
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    double ns = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / (double)N;
    printf("%.3f %.17g\n", ns, sum);
    return 0;
}
"""


def compile_build(b: dict, lay, dt: float, workdir: Path, cc: str = "gcc") -> None:
    flags = b.get("cflags", ["-O2"])
    dims = lay.dims
    tag = b["c"].stem + b.get("tag", "")
    hdr = workdir / f"dims_{tag}"
    hdr.mkdir(exist_ok=True)
    defs = {"NP": dims["p"], "NX": lay.nX, "NM": dims["m"], "NQ": dims["q"], "DT": repr(float(dt)), **b["defs"]}
    (hdr / "dims.h").write_text("".join(f"#define {k} {v}\n" for k, v in defs.items()))
    (workdir / "driver.c").write_text(DRIVER)
    obj = workdir / f"{tag}.o"
    t0 = time.perf_counter()
    subprocess.run([cc, *flags, "-c", str(b["c"]), "-o", str(obj)], check=True)
    b["compile_s"] = time.perf_counter() - t0
    exe = workdir / f"{tag}.exe"
    subprocess.run([cc, *flags, f"-D{b['define']}", f"-I{hdr}", str(workdir / "driver.c"), str(obj), "-o", str(exe),
                    "-lm"], check=True)
    b["exe"] = exe
    txt = b["c"].read_text()
    b["lines"], b["bytes"] = txt.count("\n"), len(txt.encode())
    b["obj_bytes"] = obj.stat().st_size


def run_check(b: dict, lay, Y: np.ndarray, X0: np.ndarray, workdir: Path) -> np.ndarray:
    yf, xf, of = workdir / "y.bin", workdir / "x0.bin", workdir / f"{b['c'].stem}{b.get('tag', '')}.out"
    Y.astype(np.float64).tofile(yf)
    X0.astype(np.float64).tofile(xf)
    subprocess.run([str(b["exe"]), "check", str(yf), str(xf), str(of)], check=True)
    d = lay.dims
    w = lay.nX + d["m"] + 3 * d["q"]
    return np.fromfile(of).reshape(-1, w)


def run_bench(b: dict, workdir: Path, n_steps: int, repeats: int) -> list:
    out = []
    for _ in range(repeats):
        r = subprocess.run([str(b["exe"]), "bench", str(workdir / "y.bin"), str(workdir / "x0.bin"), str(n_steps)],
                           check=True, capture_output=True, text=True)
        out.append(float(r.stdout.split()[0]))
    return out


# ---------------------------------------------------------------------------------------------
# the reference: RealtimeFTC step by step; numba rt_step in a numba loop
# ---------------------------------------------------------------------------------------------


def reference_run(rt, Y: np.ndarray) -> np.ndarray:
    lay = rt._layout
    d = lay.dims
    w = lay.nX + d["m"] + 3 * d["q"]
    out = np.empty((Y.shape[0], w))
    rt.reset()
    for k in range(Y.shape[0]):
        rt.step(Y[k], k * rt.dt)
        out[k, :lay.nX] = rt._X
        c = lay.nX
        out[k, c:c + d["m"]] = rt.u
        c += d["m"]
        out[k, c:c + d["q"]] = rt.f_hat
        out[k, c + d["q"]:c + 2 * d["q"]] = rt.flags
        out[k, c + 2 * d["q"]:] = rt.J
    rt.reset()
    return out


def time_python_step(rt, Y: np.ndarray, n: int) -> float:
    rt.reset()
    t0 = time.perf_counter()
    for k in range(n):
        rt.step(Y[k % Y.shape[0]], k * rt.dt)
    dt_ = time.perf_counter() - t0
    rt.reset()
    return dt_ / n * 1e9


_NB_LOOP = None


def time_numba_loop(rt, Y: np.ndarray, n: int, repeats: int) -> list:
    global _NB_LOOP
    from numba import njit

    from forklift_ftc.runtime.kernel import FASTMATH, rt_step

    if _NB_LOOP is None:
        @njit(fastmath=FASTMATH)
        def loop(Y, dt, X0, P, I, W, N):
            X = X0.copy()
            K = Y.shape[0]
            s = 0.0
            for it in range(N):
                k = it % K
                if k == 0:
                    X[:] = X0
                    W[:] = 0.0
                rt_step(Y[k], k * dt, dt, X, P, I, W)
                s += W[I[S.OFF_W + S.W_U]]
            return s

        _NB_LOOP = loop
    lay = rt._layout
    from forklift_ftc.runtime.layout import initial_state

    X0 = initial_state(lay, rt.observer.rho0)
    W = np.zeros(lay.nW)
    _NB_LOOP(Y, rt.dt, X0, rt._P, lay.I, W, 10)            # compile
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _NB_LOOP(Y, rt.dt, X0, rt._P, lay.I, W, n)
        out.append((time.perf_counter() - t0) / n * 1e9)
    return out


# ---------------------------------------------------------------------------------------------
# the cases
# ---------------------------------------------------------------------------------------------


def case_s1(n_check: int):
    from forklift_ftc.paper import paper_scenario
    from forklift_ftc.realtime import RealtimeFTC
    from forklift_ftc.sim.simulate import designs_for_scenario, simulate

    sc = paper_scenario("S1")
    obs, ctrl = designs_for_scenario(sc)
    res = simulate(sc, observer=obs, controller=ctrl, t_end=(n_check - 1) * sc.dt)
    rt = RealtimeFTC.from_scenario(sc, obs, ctrl)
    return "S1 (paper forklift, n=6, p=6, q=3, m=1, dt=1e-4)", rt, np.array(res.y[:n_check]), "delta"


def case_mass_chain(n_check: int):
    from forklift_ftc.faults import Bias
    from forklift_ftc.models.literature import mass_chain
    from forklift_ftc.realtime import RealtimeFTC
    from forklift_ftc.sim.scenario import Scenario, Step
    from forklift_ftc.sim.simulate import designs_for_scenario, simulate

    plant = mass_chain(4)
    mon = ("q1", "q4", "v2")
    dt = 1e-3
    opts = dict(uncertainty={"dA_radius": 0.02, "dA_rows": ("v1", "v2", "v3", "v4")}, parity=True)
    horizon = n_check * dt
    sc = Scenario(plant=plant, faults=(Bias("q4", 0.05, start=0.4 * horizon),), monitored=mon, dt=dt,
                  horizon=horizon, theta=None, T_r=0.7 * horizon, reference=(Step(0.0, math.inf, 0.5),),
                  observer_options=opts)
    obs, ctrl = designs_for_scenario(sc)
    res = simulate(sc, observer=obs, controller=ctrl, t_end=(n_check - 1) * dt)
    rt = RealtimeFTC.from_scenario(sc, obs, ctrl)
    return ("mass-chain-4 (n=8, p=8, q=3, m=1, dt=1e-3; adaptive threshold, 3 parity relations)", rt,
            np.array(res.y[:n_check]), "v2")


def rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / max(|b|) over a block (NaN in both: equal)."""
    both = np.isnan(a) & np.isnan(b)
    scale = np.nanmax(np.abs(b)) if np.isfinite(b).any() else 1.0
    d = np.where(both, 0.0, np.abs(a - b))
    return float(np.nanmax(d) / max(scale, 1e-300)) if d.size else 0.0


def compare(lay, got: np.ndarray, ref: np.ndarray) -> dict:
    d = lay.dims
    nX, m, q = lay.nX, d["m"], d["q"]
    c = nX
    out = {"state": rel_diff(got[:, :nX], ref[:, :nX]), "u": rel_diff(got[:, c:c + m], ref[:, c:c + m])}
    c += m
    out["f_hat"] = rel_diff(got[:, c:c + q], ref[:, c:c + q])
    out["flags_equal"] = bool(np.array_equal(got[:, c + q:c + 2 * q], ref[:, c + q:c + 2 * q]))
    raised = ref[-1, c + q:c + 2 * q] > 0.5
    out["flags_raised"] = int(raised.sum())
    first = [int(np.argmax(ref[:, c + q + i] > 0.5)) for i in range(q) if raised[i]]
    out["first_flag_step"] = min(first) if first else None
    out["J"] = rel_diff(got[:, c + 2 * q:], ref[:, c + 2 * q:])
    out["nan_mismatch"] = int((np.isnan(got) != np.isnan(ref)).sum())
    return out


def excerpt(path: Path, n: int = 15) -> str:
    """n representative lines from the middle of the step's function body (the C as printed)."""
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    head = next(i for i, ln in enumerate(lines) if ln.startswith(("static int casadi_f0", "void ftc_step_se")))
    end = next(i for i in range(head, len(lines)) if lines[i] == "}")
    seg = lines[head:end]
    mid = max(0, len(seg) // 2 - n // 2)
    return "\n".join(ln[:150] + (" ..." if len(ln) > 150 else "") for ln in seg[mid:mid + n])


def versions() -> dict:
    import casadi
    import numba
    import symengine
    import sympy

    gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    cpu = "?"
    try:
        for ln in open("/proc/cpuinfo"):
            if ln.startswith("model name"):
                cpu = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"python": platform.python_version(), "casadi": casadi.__version__, "symengine": symengine.__version__,
            "sympy": sympy.__version__, "numpy": np.__version__, "numba": numba.__version__, "gcc": gcc, "cpu": cpu,
            "cores": os.cpu_count()}


def run_case(builder, n_check: int, n_bench: int, repeats: int, workdir: Path, log) -> dict:
    t0 = time.perf_counter()
    title, rt, Y, drop = builder(n_check)
    lay = rt._layout
    Y = Y.copy()
    j = list(rt.observer.plant.sensor_names).index(drop)
    k0 = int(0.3 * Y.shape[0])                         # before the fault and T_r: the replay stays near its loop
    Y[k0:k0 + max(10, Y.shape[0] // 1000), j] = np.nan     # a short dropout: the hold and the flag
    log(f"[{title}] designs and measurements in {time.perf_counter() - t0:.1f} s; {Y.shape[0]} steps")
    from forklift_ftc.runtime.layout import initial_state

    X0 = initial_state(lay, rt.observer.rho0)
    ref = reference_run(rt, Y)
    # the replay feeds recorded y: from T_r on the corrected loop's u no longer reaches that plant, the loop is
    # open and rounding differences grow (see the FMA row); the figures before T_r are the IR's own
    k_tr = min(Y.shape[0], int(rt.controller.T_r / rt.dt)) if rt.controller is not None else Y.shape[0]
    builds = []
    for mk in (build_casadi, build_symengine, build_own):
        t1 = time.perf_counter()
        try:
            got = mk(lay, rt._P, rt.dt, workdir)
        except Exception as exc:                           # report, do not hide
            log(f"  {mk.__name__} failed: {type(exc).__name__}: {exc}")
            continue
        builds += got if isinstance(got, list) else [got]
        if mk is build_own:                                # the rounding floor: the same C with FMA contraction
            builds.append({**got, "name": "own IR, gcc -O2 -march=native -ffp-contract=fast (FMA)", "tag": "_fma",
                           "cflags": ["-O2", "-march=native", "-ffp-contract=fast"]})
        log(f"  {mk.__name__}: {time.perf_counter() - t1:.1f} s")
    for b in builds:
        compile_build(b, lay, rt.dt, workdir)
        got = run_check(b, lay, Y, X0, workdir)
        b["check"] = compare(lay, got, ref)
        b["check_pre"] = compare(lay, got[:k_tr], ref[:k_tr])
        b["ns"] = run_bench(b, workdir, n_bench, repeats)
        b["excerpt"] = excerpt(b["c"])
        log(f"  {b['name']}: {b['lines']} lines, compile {b['compile_s']:.2f} s, "
            f"{statistics.median(b['ns']):.1f} ns/step, check {b['check']}")
    nb = time_numba_loop(rt, Y, n_bench, repeats)
    py = time_python_step(rt, Y, min(n_bench, 200_000))
    log(f"  numba rt_step loop {statistics.median(nb):.1f} ns/step, RealtimeFTC.step from Python {py:.0f} ns/step")
    for b in builds:
        shutil.copy(b["c"], workdir / f"{Path(title.split()[0]).name}_{b['c'].name}")
    return {"title": title, "builds": builds, "numba_ns": nb, "python_ns": py, "n_check": Y.shape[0], "k_tr": k_tr,
            "nX": lay.nX, "dims": lay.dims}


def fmt_md(results: list, ver: dict, cmd: str, n_bench: int, repeats: int) -> str:
    L = ["# The IR of the run-time step: CasADi SX or SymEngine (issue #24, item 1)", "",
         f"Made by `{cmd}` (`scripts/ir_compare.py`, not part of the package or of `make test`).", "",
         f"Machine: {ver['cpu']}, {ver['cores']} cores shared with other jobs (timings are medians of "
         f"{repeats} runs, indicative to some 10-20 %). Python {ver['python']}, CasADi {ver['casadi']}, "
         f"SymEngine {ver['symengine']}, SymPy {ver['sympy']}, NumPy {ver['numpy']}, numba {ver['numba']}, "
         f"{ver['gcc']}.", "",
         "Each build is one C function `(y, t, X, u_prev) -> (X_next, u, f_hat, flags, J)`: the whole "
         "`runtime.kernel.rt_step` of the case's `RealtimeFTC` (theta, dropout hold, e_y, s, nu, f_hat, parity "
         "relations, J_i(t), latched flags, ISMC u, ||u||, reference model, surface integral, threshold filters, "
         "observer, rho, output filter), traced once by `trace_step` with every gain a constant from the packed P, "
         "the parameter branches taken at trace time and the structural zeros and ones folded; "
         "the state and time branches are `if_else` (CasADi) or `Piecewise` (SymEngine). "
         f"ns/step: the generated C called {n_bench:,} times in a C loop (the recorded y cycled), `gcc -O2`. "
         "Check: the C build against `RealtimeFTC.step` at every step of the case's simulated measurements "
         "(with a short dropout added at 30 % of the run, before the fault): the largest difference relative to the largest magnitude "
         "of each block.", ""]
    for r in results:
        L += [f"## {r['title']}", "",
              f"{r['n_check']:,} checked steps, X has {r['nX']} entries. Reference timings on this machine: numba "
              f"`rt_step` in a numba loop **{statistics.median(r['numba_ns']):.0f} ns/step**; `RealtimeFTC.step` "
              f"called from Python {r['python_ns']:.0f} ns/step. Flags RealtimeFTC raised over the checked steps: "
              f"{r['builds'][0]['check']['flags_raised'] if r['builds'] else '?'} (the first at step "
              f"{r['builds'][0]['check']['first_flag_step'] if r['builds'] else '?'}).", "",
              "| IR / printer | trace [s] | CSE / Function [s] | C generation [s] | C lines | C bytes | gcc [s] "
              f"| object [bytes] | ns/step (C loop) | max rel. diff u, f_hat, state, J: steps < {r['k_tr']:,} (t < T_r) "
              "| u, f_hat, state: all steps | flags equal (all steps) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for b in r["builds"]:
            c, cp = b["check"], b["check_pre"]
            L.append(f"| {b['name']} | {b['trace_s']:.3f} | {b['build_s'] - b['trace_s']:.3f} | {b['gen_s']:.3f} | "
                     f"{b['lines']:,} | {b['bytes']:,} | {b['compile_s']:.2f} | {b['obj_bytes']:,} | "
                     f"{statistics.median(b['ns']):.1f} | {cp['u']:.1e}, {cp['f_hat']:.1e}, {cp['state']:.1e}, "
                     f"{cp['J']:.1e} | {c['u']:.1e}, {c['f_hat']:.1e}, {c['state']:.1e} | "
                     f"{'yes' if c['flags_equal'] else 'NO'} |")
        L.append("")
        for b in r["builds"]:
            if "tag" in b:
                continue
            extra = (f"{b['n_nodes']} SX nodes, {b['n_instructions']} instructions" if "n_nodes" in b
                     else f"{b['n_nodes_own']} nodes" if "n_nodes_own" in b else f"{b['n_cse']} common subexpressions")
            L += [f"{b['name']} ({extra}), 15 lines from the middle of the step:", "", "```c", b["excerpt"], "```", ""]
    return "\n".join(L)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="write the raw Markdown tables here")
    ap.add_argument("--steps", type=int, default=100_000, help="checked steps per case (>= 2000)")
    ap.add_argument("--bench", type=int, default=1_000_000, help="steps of each timed C loop")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--keep", type=Path, default=None, help="keep the generated C in this folder")
    ap.add_argument("--cases", default="s1,chain")
    args = ap.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="ircmp_")) if args.keep is None else args.keep
    workdir.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(msg, flush=True)

    cases = {"s1": case_s1, "chain": case_mass_chain}
    results = []
    for name in args.cases.split(","):
        sub_ = workdir / name
        sub_.mkdir(exist_ok=True)
        results.append(run_case(cases[name], args.steps, args.bench, args.repeats, sub_, log))
    cmd = "PYTHONPATH=src /work/irvenv/bin/python scripts/ir_compare.py " + " ".join(sys.argv[1:])
    md = fmt_md(results, versions(), cmd.strip(), args.bench, args.repeats)
    if args.out:
        args.out.write_text(md)
    print(md)
    if args.keep is None:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
