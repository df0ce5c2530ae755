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


# -------------------------------------------------------------------------------------------------
# the search (theory §5.9): local optimisation of K_tot on the loops' eigenvalues
# -------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class FaultyLoopSearch:
    """A simultaneous-stabilisation gain found by the search of theory §5.9, verified by eigenvalues.

    Attributes
    ----------
    K_tot : ndarray (m, n)     the gain on the measured state before T_r
    alpha : float              requested decay rate [1/s]
    loops : dict               per loop label the max Re eig of ``A - B K_tot Gamma_i`` [1/s]
    start : str                the start the accepted answer came from
    iterations : int           optimiser iterations of that start
    tried : tuple              ``(start, worst max Re eig reached)`` for every start tried
    wall_time : float          [s]
    """

    K_tot: np.ndarray
    alpha: float
    loops: dict
    start: str
    iterations: int
    tried: tuple
    wall_time: float


#: margin of the search's target over the decay rate it must verify (``-SEARCH_MARGIN alpha``)
SEARCH_MARGIN = 1.25
#: no nominal closed-loop pole faster than this times the first start's fastest (bounded gains)
SEARCH_RADIUS = 2.0
#: weight of the pull toward the start, relative to ``||K_start||^2``
SEARCH_PULL = 1e-4


def _search_objective(A, B, gammas, K_start, target, radius, m, n):
    """``sum over loops and eigenvalues of max(0, Re lambda + target)^2``, plus ``max(0, |lambda| -
    radius)^2`` on the nominal loop (``gammas[0]``; no pole made faster than ``radius``), plus
    ``pull ||K - K_start||^2``, and the gradient (the derivative of a simple eigenvalue,
    ``d lambda = w^H dM v`` with ``w^H`` the left eigenvector, ``w^H v = 1``)."""
    w0 = SEARCH_PULL / max(float(np.sum(K_start ** 2)), 1e-300)

    def f(k):
        K = k.reshape(m, n)
        val = w0 * float(np.sum((K - K_start) ** 2))
        grad = 2.0 * w0 * (K - K_start)
        for idx, G in enumerate(gammas):
            lam, V = np.linalg.eig(A - B @ K @ G)
            h = lam.real + target
            r = np.abs(lam) - radius if idx == 0 else np.full(n, -1.0)
            act = np.flatnonzero((h > 0) | (r > 0))
            if act.size == 0:
                continue
            try:
                W = np.linalg.inv(V)                     # row j: left eigenvector, W V = I
            except np.linalg.LinAlgError:
                return np.inf, np.zeros(m * n)
            for j in act:
                X = G @ np.outer(V[:, j], W[j, :]) @ B    # (n, m): d lambda_j = -tr(X dK)
                if h[j] > 0:
                    val += h[j] ** 2
                    grad -= 2.0 * h[j] * np.real(X).T
                if r[j] > 0:                              # d|lambda| = Re(conj(lambda) d lambda) / |lambda|
                    val += r[j] ** 2
                    grad -= 2.0 * r[j] * np.real(np.conj(lam[j]) * X).T / abs(lam[j])
        return val, grad.ravel()

    return f


def sampled_loop_radius(plant, K_tot, gammas, dt: float) -> float:
    """The largest spectral radius of the corrected-measurement loops sampled at ``dt`` (ZOH,
    the increment form of theory §6): ``I + dt (A_e - B_e K_tot Gamma_i)`` over ``gammas``."""
    from ..models.discrete import increment_form

    Ae, Be = increment_form(plant.A, plant.B, dt)
    n = Ae.shape[0]
    return float(max(np.abs(np.linalg.eigvals(np.eye(n) + dt * (Ae - Be @ K_tot @ G))).max() for G in gammas))


def search_faulty_loop_gain(plant, monitored, fault_gains, *, alpha: float, starts, accept_alpha: float | None = None,
                            max_iter: int = 500, dt: float | None = None) -> FaultyLoopSearch:
    """A gain ``K_tot`` with every loop of :func:`loop_cases` at ``max Re eig <= -alpha``, found by
    local optimisation from each start in turn (theory §5.9).

    Each start ``K_s`` is improved by L-BFGS on the squared hinge of the loops' eigenvalues past
    ``-SEARCH_MARGIN alpha``, a hinge keeping the nominal loop's poles within ``SEARCH_RADIUS``
    times the first start's fastest (the gains stay bounded, the loop fits its sample rate), and
    a small pull toward ``K_s`` (the answer stays near the start, e.g. the pole-placed gain).
    The first answer reaching ``alpha`` is returned, else the best reaching ``accept_alpha``; where
    no start reaches it with the aim ``alpha``, the starts are run again aiming lower
    (``sqrt(alpha accept_alpha)``, then ``accept_alpha``): an unreachable aim spoils the local
    search.  Not a
    certificate of non-existence: where every start fails, :class:`DesignError` gives the best
    point reached per loop.

    Parameters
    ----------
    plant : LinearPlant        C square and invertible (the corrected-measurement path)
    monitored : sequence of int
    fault_gains : sequence of float
    alpha : float              decay rate [1/s] aimed at, >= 0
    starts : sequence of (str, ndarray (m, n))   named starting gains, tried in order
    accept_alpha : float, optional
        Decay rate [1/s] an answer must verify (default ``alpha``); a start whose answer reaches
        it but not ``alpha`` is kept only if no later start reaches ``alpha``.
    max_iter : int             optimiser iterations per start
    dt : float, optional
        The sample time [s]: an answer is taken only where every loop sampled at ``dt`` (ZOH,
        :func:`sampled_loop_radius`) is stable too (a lightly damped fast pole of the continuous
        answer can be unstable at the sample time).

    Raises
    ------
    DesignError
        ``condition = "faulty-loop search"``; ``details``: ``best`` (per loop max Re eig at the
        best point), ``tried``.
    """
    import scipy.optimize as so

    t0 = time.perf_counter()
    A, B, C = plant.A, plant.B, plant.C
    n, m = B.shape
    Cinv = np.linalg.inv(C)
    cases = loop_cases(plant, monitored, fault_gains)
    gammas = [Cinv @ M @ C for _, _, _, M in cases]
    accept = alpha if accept_alpha is None else float(accept_alpha)
    radius = SEARCH_RADIUS * float(np.abs(np.linalg.eigvals(A - B @ np.asarray(starts[0][1], dtype=float)
                                                             .reshape(m, n))).max())
    tried, best, kept = [], None, None
    # aim at alpha, then (continuation) lower: an unreachable aim spoils the local search
    aims = [alpha] if accept >= alpha else [alpha, float(np.sqrt(alpha * accept)), accept]
    for aim in aims:
        for name, K_s in starts:
            K_s = np.asarray(K_s, dtype=float).reshape(m, n)
            f = _search_objective(A, B, gammas, K_s, SEARCH_MARGIN * aim, radius, m, n)
            res = so.minimize(f, K_s.ravel(), jac=True, method="L-BFGS-B", options={"maxiter": max_iter})
            K = res.x.reshape(m, n)
            worst = {lab: float(np.linalg.eigvals(A - B @ K @ G).real.max())
                     for (lab, _, _, _), G in zip(cases, gammas)}
            top = max(worst.values())
            label = f"{name}, aim {aim:.3g}"
            ok_dt = True
            if dt is not None and np.isfinite(top) and top <= -accept * (1.0 - DECAY_RTOL):
                r_dt = sampled_loop_radius(plant, K, gammas, dt)
                ok_dt = r_dt < 1.0
                if not ok_dt:
                    label += f" (unstable sampled at dt = {dt:g} s: radius {r_dt:.6g})"
            tried.append((label, top))
            if best is None or top < best[0]:
                best = (top, worst)
            if not ok_dt:
                continue
            if np.isfinite(top) and top <= -accept * (1.0 - DECAY_RTOL) and (kept is None or top < kept[0]):
                kept = (top, K, worst, name, int(res.nit))
            if kept is not None and kept[0] <= -alpha * (1.0 - DECAY_RTOL):
                break
        if kept is not None:
            break
    if kept is not None:
        _, K, worst, name, nit = kept
        K.setflags(write=False)
        return FaultyLoopSearch(K_tot=K, alpha=alpha, loops=worst, start=name, iterations=nit,
                                tried=tuple(tried), wall_time=time.perf_counter() - t0)
    worst = best[1]
    bad = "; ".join(f"{lab}: {v:+.4g}" for lab, v in worst.items() if not v <= -accept * (1.0 - DECAY_RTOL))
    at_dt = sum("unstable sampled at dt" in t for t, _ in tried)
    bad = bad or f"every loop reached it, but unstable sampled at dt = {dt:g} s"
    raise DesignError(f"controller design: the search of theory §5.9 found no gain keeping every loop before T_r at "
                      f"max Re eig <= {-accept:.4g}" + (" and stable sampled at dt" if dt is not None else "") +
                      f" from {len(tried)} start(s)" +
                      (f" ({at_dt} answer(s) unstable sampled at dt = {dt:g} s)" if at_dt else "") +
                      f"; best point reached: {bad}",
                      condition="faulty-loop search", details={"best": worst, "tried": tried, "alpha": accept})
