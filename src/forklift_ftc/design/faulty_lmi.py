"""Simultaneous stabilisation of the nominal and the faulty loops by LMI (theory §5.9).

Before ``T_r`` the corrected-measurement loop (§5.1, §5.5) runs on ``x_c = C^-1 M C x``, so with
``Gamma_i = C^-1 M_i C`` (``M_i = I`` except sensor i's entry ``g``; ``Gamma_0 = I`` nominal) the
loops are ``x' = (A - B K_tot Gamma_i) x``.  With a Lyapunov matrix of the structure

    Q = C^-1 D C^-T,   D > 0,  D_ij = 0 for i != j where i or j is a monitored sensor

(D diagonal on the monitored sensors, a full block on the others) one has ``M_i D = D M_i``,
hence ``Gamma_i Q = Q Gamma_i^T``, and with ``Y = K_tot Q`` the conditions
``(A - B K_tot Gamma_i) Q + Q (A - B K_tot Gamma_i)^T + 2 alpha Q < 0`` for every loop become the LMIs

    A Q + Q A^T - B Y Gamma_i^T - Gamma_i Y^T B^T + 2 alpha Q <= -eps I      (every loop i)
    D >= I,   [[t I, Y], [Y^T, t I]] >= 0,   minimise t   (||Y|| <= t: well-conditioned gains)

in ``(D, Y, t)``; ``K_tot = Y Q^-1``.  Each LMI certifies ``max Re eig(A - B K_tot Gamma_i) <=
-alpha``.  The condition is sufficient, not necessary: it asks for one Lyapunov function of that
structure common to all loops.  Where it is infeasible, :func:`synthesise_faulty_loop_gain` names
the loop(s) that make it so: each loop alone (with the nominal one), then the loops dropped one at
a time; a lost sensor whose remaining sensors leave a mode with ``Re >= -alpha`` undetectable is
named as one for which *no* controller exists (a PBH test, exact).  The solve uses the project's
one solver path (:func:`~forklift_ftc.design.lmi.solve_verified`: Clarabel, SCS fallback) and
every answer is verified by eigenvalues.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from .lmi import DECAY_RTOL, LMI_SOLVERS, solve_verified


@dataclass(frozen=True, eq=False)
class FaultyLoopSolution:
    """A verified simultaneous-stabilisation gain (theory §5.9).

    Attributes
    ----------
    K_tot : ndarray (m, n)     the gain on the measured state before T_r
    Q : ndarray (n, n)         the common Lyapunov matrix ``C^-1 D C^-T``
    D : ndarray (p, p)         its structured factor
    Y : ndarray (m, n)         ``K_tot Q``
    t : float                  the bound ``||Y|| <= t`` reached
    alpha : float              requested decay rate [1/s]
    loops : dict               per loop label ("nominal", "y0 x0", ...) the max Re eig after
    solver, status : str       the solver whose answer was taken and its cvxpy status
    solve_time, wall_time : float   solver-reported time and wall time of all attempts [s]
    attempts : tuple           (solver, outcome) pairs
    """

    K_tot: np.ndarray
    Q: np.ndarray
    D: np.ndarray
    Y: np.ndarray
    t: float
    alpha: float
    loops: dict
    solver: str
    status: str
    solve_time: float
    wall_time: float
    attempts: tuple


def loop_cases(plant, monitored, fault_gains):
    """``[(label, sensor index or None, gain or None, M)]``: the nominal loop, then every monitored
    sensor at every fault gain (``M = I`` except ``M_ii = g``)."""
    p = plant.n_sensors
    cases = [("nominal", None, None, np.eye(p))]
    for i in monitored:
        for g in fault_gains:
            M = np.eye(p)
            M[i, i] = g
            cases.append((f"{plant.sensor_names[i]} x{g:g}", i, float(g), M))
    return cases


def _problem(A, B, C, Cinv, cases, monitored, alpha, eps):
    import cvxpy as cp

    n, m = B.shape
    p = C.shape[0]
    mon = sorted(set(monitored))
    free = [j for j in range(p) if j not in mon]
    d = cp.Variable(len(mon))
    D = 0
    for k, i in enumerate(mon):
        E = np.zeros((p, p))
        E[i, i] = 1.0
        D = D + d[k] * E
    if free:
        W = cp.Variable((len(free), len(free)), symmetric=True)
        S = np.zeros((len(free), p))
        S[np.arange(len(free)), free] = 1.0
        D = D + S.T @ W @ S
    Y = cp.Variable((m, n))
    t = cp.Variable()
    Q = Cinv @ D @ Cinv.T
    cons = [D >> np.eye(p), cp.bmat([[t * np.eye(m), Y], [Y.T, t * np.eye(n)]]) >> 0]
    for _, _, _, M in cases:
        G = Cinv @ M @ C
        L = A @ Q + Q @ A.T - B @ Y @ G.T - G @ Y.T @ B.T + 2 * alpha * Q
        cons.append(0.5 * (L + L.T) << -eps * np.eye(n))
    return cp.Problem(cp.Minimize(t), cons), D, Y, t


def _loop_eigs(A, B, C, Cinv, K_tot, cases):
    return {lab: np.linalg.eigvals(A - B @ K_tot @ Cinv @ M @ C) for lab, _, _, M in cases}


def _solve(A, B, C, Cinv, cases, monitored, alpha, eps, solvers):
    problem, D, Y, t = _problem(A, B, C, Cinv, cases, monitored, alpha, eps)

    def accept(status):
        if Y.value is None or t.value is None:
            return None, f"{status}: no usable solution", False
        Dv = np.array(D.value, dtype=float)
        Dv = 0.5 * (Dv + Dv.T)
        Qv = Cinv @ Dv @ Cinv.T
        Qv = 0.5 * (Qv + Qv.T)
        try:
            K_tot = np.linalg.solve(Qv.T, np.asarray(Y.value, dtype=float).T).T
        except np.linalg.LinAlgError:
            return None, f"{status} but Q is singular", False
        eigs = _loop_eigs(A, B, C, Cinv, K_tot, cases)
        worst = {lab: float(ev.real.max()) for lab, ev in eigs.items()}
        miss = [f"{lab}: max Re eig {w:+.4g} > -alpha = {-alpha:.4g}" for lab, w in worst.items()
                if not (np.isfinite(w) and w <= -alpha * (1.0 - DECAY_RTOL))]
        if np.linalg.eigvalsh(Dv).min() <= 0:
            miss.append("D is not positive definite")
        if miss:
            return None, f"{status} but the answer fails the contract: {'; '.join(miss)}", True
        return (K_tot, Qv, Dv, np.array(Y.value, dtype=float), float(t.value), worst), "", False

    return solve_verified(problem, accept, solvers)


def undetectable_modes(A, C_rows, alpha: float, rtol: float = 1e-9) -> list:
    """Eigenvalues of A with ``Re >= -alpha`` that the rows ``C_rows`` do not see (PBH test)."""
    n = A.shape[0]
    out = []
    for lam in np.linalg.eigvals(A):
        if lam.real < -alpha:
            continue
        Mpbh = np.vstack([A - lam * np.eye(n), C_rows]) if C_rows.size else A - lam * np.eye(n)
        sv = np.linalg.svd(Mpbh, compute_uv=False)
        if sv[-1] <= rtol * max(1.0, sv[0]):
            out.append(complex(lam))
    return out


def synthesise_faulty_loop_gain(plant, monitored, fault_gains, *, alpha: float, eps: float = 1e-6,
                                solvers=LMI_SOLVERS) -> FaultyLoopSolution:
    """The gain ``K_tot`` of theory §5.9 keeping the nominal and every faulty loop Hurwitz with
    decay rate ``alpha``, verified by eigenvalues.

    Parameters
    ----------
    plant : LinearPlant        C square and invertible (the corrected-measurement path)
    monitored : sequence of int   monitored sensor indices
    fault_gains : sequence of float
    alpha : float              decay rate [1/s], >= 0
    eps : float                strictness margin of the LMIs

    Raises
    ------
    DesignError
        ``condition = "faulty-loop LMI feasibility"``; the message names the loop(s) that make
        the LMI infeasible, and says where no controller can exist; ``details``: ``blocking``
        (loop labels), ``why`` ("alone" / "together" / "jointly"), ``no_controller`` (loops
        with an undetectable slow mode), ``attempts``, ``alpha``.
    """
    A, B, C = plant.A, plant.B, plant.C
    Cinv = np.linalg.inv(C)
    cases = loop_cases(plant, monitored, fault_gains)
    t0 = time.perf_counter()
    out = _solve(A, B, C, Cinv, cases, monitored, alpha, eps, solvers)
    if out.result is not None:
        K_tot, Qv, Dv, Yv, tv, worst = out.result
        for arr in (K_tot, Qv, Dv, Yv):
            arr.setflags(write=False)
        return FaultyLoopSolution(K_tot=K_tot, Q=Qv, D=Dv, Y=Yv, t=tv, alpha=alpha, loops=worst, solver=out.solver,
                                  status=out.status, solve_time=out.solve_time,
                                  wall_time=time.perf_counter() - t0, attempts=out.attempts)
    # diagnosis: which loop makes it infeasible
    nominal, faulty = cases[0], cases[1:]
    no_ctrl = {}
    for lab, i, g, M in faulty:
        if g == 0.0:
            rows = np.delete(C, i, axis=0)
            modes = undetectable_modes(A, rows, alpha)
            if modes:
                no_ctrl[lab] = modes
    alone = [c for c in faulty if _solve(A, B, C, Cinv, [nominal, c], monitored, alpha, eps, solvers).result is None]
    if _solve(A, B, C, Cinv, [nominal], monitored, alpha, eps, solvers).result is None:
        blocking, why = ["nominal"], "alone"
        text = (f"the nominal loop alone has no solution with this Lyapunov structure (Q = C^-1 D C^-T, D diagonal "
                f"on the monitored sensors) at decay rate alpha = {alpha:g}")
    elif alone:
        blocking, why = [c[0] for c in alone], "alone"
        text = "; ".join(f"the loop with sensor {plant.sensor_names[c[1]]} at gain {c[2]:g} together with the "
                         f"nominal loop has no solution" for c in alone)
    else:
        drop = [c for c in faulty
                if _solve(A, B, C, Cinv, [x for x in cases if x is not c], monitored, alpha, eps,
                          solvers).result is not None]
        if drop:
            blocking, why = [c[0] for c in drop], "together"
            text = ("every loop is feasible with the nominal one alone, but not all together; dropping any one of "
                    + ", ".join(f"sensor {plant.sensor_names[c[1]]} at gain {c[2]:g}" for c in drop)
                    + " makes the rest feasible")
        else:
            blocking, why = [c[0] for c in faulty], "jointly"
            text = ("every loop is feasible with the nominal one alone, and no single loop's removal makes the rest "
                    "feasible")
    msg = (f"controller design: no gain keeps every faulty loop before T_r Hurwitz with decay rate "
           f"alpha = {alpha:g} (the LMI of theory §5.9, a sufficient condition): {text}")
    named = [b for b in blocking if b in no_ctrl] or list(no_ctrl)
    if named:
        msg += ("; no controller of this form exists: " + "; ".join(
            f"with sensor {lab.split(' x')[0]} lost the other sensors do not see the mode(s) "
            f"{np.round(no_ctrl[lab], 4).tolist()} (Re >= -alpha)" for lab in named))
    else:
        msg += "; a controller may still exist (the LMI asks for one common Lyapunov function of a fixed structure)"
    msg += f" (solver verdicts -- {'; '.join(f'{s}: {o}' for s, o in out.attempts)})"
    raise DesignError(msg, condition="faulty-loop LMI feasibility",
                      details={"blocking": blocking, "why": why, "no_controller": no_ctrl,
                               "attempts": list(out.attempts), "status": out.status, "alpha": alpha})
