"""Robust observer gains: Algorithm A with the healthy-sensor gain ``Lo`` that minimises the gain
from the model error to the fault reconstruction (theory §4.9).

In Algorithm A (§4.3) the plant-state error in the new coordinates obeys ``e_w' = A11 e_w + xi``
with ``A11 = A + a_f Lo C_h`` and ``xi = dA x + dB u`` the model error on its rows; under ideal
sliding the reconstruction error of the monitored channels is close to ``C_S e_w`` (the exact
ideal-sliding map, :func:`~forklift_ftc.design.thresholds.sliding_error_system`, adds the filter
block's fast modes at ``-kappa``).  With ``E`` the columns of the identity on the rows the model
error may occupy, the bounded-real lemma for ``(A11, E, C_S)`` with ``Y = P a_f Lo`` is an LMI:

    [[He(P A + Y C_h),  P E,     C_S^T ],
     [E^T P,           -gamma I, 0     ],
     [C_S,              0,      -gamma I]] <= -eps I          (H-infinity gain <= gamma)
    He(P A + Y C_h) + 2 alpha P <= 0                           (decay rate alpha)
    [[-R P, P A + Y C_h], [(P A + Y C_h)^T, -R P]] <= 0       (every eigenvalue in |s| <= R)
    P >= eps I,   minimise gamma

in ``(P, Y, gamma)``; ``Lo = P^-1 Y / a_f``.  The region keeps the observer in the speed class of
the poles it replaces (``alpha = 0.5 min |Re Lambda_o|``, ``R = 1.5 max |Lambda_o|``: without the
disk the optimum runs away to infinite gain where the healthy sensors see the error's directions).
Steps 3-7 of Algorithm A are unchanged, so ``P Fb = Cb^T D^T`` and the sliding-mode conditions hold
by construction.  Solved by the project's one solver path (Clarabel, SCS fallback); the answer is
verified by its eigenvalues (decay and disk, 1 % tolerance).

Sampled plants (min-max over sampled models): ``plants`` adds one bounded-real inequality per
plant, with the same ``(P, Y, gamma)``, on ``(A + dA_k + a_f Lo C_h, E_k, C_S)``; every plant's
error dynamics is then Hurwitz by the same certificate (checked on the answer).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from .lmi import DECAY_RTOL, LMI_SOLVERS, solve_verified

#: the region of the robust gain relative to the poles it replaces: decay 0.5 min|Re|, disk 1.5 max|.|
ROBUST_DECAY = 0.5
ROBUST_RADIUS = 1.5


@dataclass(frozen=True, eq=False)
class RobustGain:
    """The robust ``Lo`` of theory §4.9 and how it was found.

    Attributes
    ----------
    Lo : ndarray (n, |Hs|)     healthy-sensor gain (``A11 = A + a_f Lo C_h``)
    gamma : float              the LMI's bound on the H-infinity gain of ``(A11, E, C_S)``
    alpha, radius : float      the region: ``Re eig(A11) <= -alpha``, ``|eig(A11)| <= radius`` [1/s]
    eigenvalues : ndarray      ``eig(A11)``
    solver, status : str
    solve_time, wall_time : float   [s]
    attempts : tuple
    """

    Lo: np.ndarray
    gamma: float
    alpha: float
    radius: float
    eigenvalues: np.ndarray
    solver: str
    status: str
    solve_time: float
    wall_time: float
    attempts: tuple


def robust_healthy_gain(A, C_h, C_S, E, *, a_f: float, alpha: float, radius: float, plants=(), eps: float = 1e-7,
                        solvers=LMI_SOLVERS) -> RobustGain:
    """Solve the LMI of the module text for ``Lo``.

    Parameters
    ----------
    A : ndarray (n, n)         plant state matrix
    C_h : ndarray (h, n)       rows of C of the healthy sensors
    C_S : ndarray (q, n)       rows of C of the monitored sensors
    E : ndarray (n, r)         directions of the model error ``xi``
    a_f : float                filter bandwidth [rad/s]
    alpha, radius : float      the eigenvalue region [1/s], ``0 < alpha < radius``
    plants : sequence of (dA_k (n, n), E_k (n, r_k))
        Sampled plants (min-max design): one bounded-real inequality per plant with the same
        ``P``, ``Y`` and ``gamma``, on ``(A + dA_k + a_f Lo C_h, E_k, C_S)``; the region stays on
        the nominal ``A``.  Empty: the ball design alone.

    Raises
    ------
    DesignError
        ``condition = "robust gain LMI"``: infeasible, or no answer passed the eigenvalue check.
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    A, C_h, C_S, E = (np.asarray(v, dtype=float) for v in (A, C_h, C_S, E))
    n, h, q, r = A.shape[0], C_h.shape[0], C_S.shape[0], E.shape[1]
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((n, h))
    g = cp.Variable()
    M = P @ A + Y @ C_h
    He = M + M.T
    disk = cp.bmat([[-radius * P, M], [M.T, -radius * P]])
    cons = [P >> eps * np.eye(n), He + 2 * alpha * P << 0, 0.5 * (disk + disk.T) << 0]
    # one bounded-real inequality per case: the ball around the model (where there is one) and
    # each sampled plant with its own inputs
    cases = ([(np.zeros((n, n)), E)] if r else []) + [(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
                                                      for a, b in plants]
    for dA_k, E_k in cases:
        r_k = E_k.shape[1]
        M_k = P @ (A + dA_k) + Y @ C_h
        brl = cp.bmat([[M_k + M_k.T, P @ E_k, C_S.T], [E_k.T @ P, -g * np.eye(r_k), np.zeros((r_k, q))],
                       [C_S, np.zeros((q, r_k)), -g * np.eye(q)]])
        cons.append(0.5 * (brl + brl.T) << -eps * np.eye(n + r_k + q))
    problem = cp.Problem(cp.Minimize(g), cons)

    def accept(status):
        if P.value is None or Y.value is None or g.value is None:
            return None, f"{status}: no usable solution", False
        try:
            Lp = np.linalg.solve(np.asarray(P.value, dtype=float), np.asarray(Y.value, dtype=float))
        except np.linalg.LinAlgError:
            return None, f"{status} but P is singular", False
        ev = np.linalg.eigvals(A + Lp @ C_h)
        miss = []
        if not ev.real.max() <= -alpha * (1.0 - DECAY_RTOL):
            miss.append(f"max Re eig {ev.real.max():+.4g} > -alpha = {-alpha:.4g}")
        if not np.abs(ev).max() <= radius * (1.0 + DECAY_RTOL):
            miss.append(f"max |eig| {np.abs(ev).max():.4g} > R = {radius:.4g}")
        for k, (dA_k, _) in enumerate(plants):
            ev_k = np.linalg.eigvals(A + np.asarray(dA_k, dtype=float) + Lp @ C_h)
            if not ev_k.real.max() < 0:
                miss.append(f"sampled plant {k} unstable (max Re eig {ev_k.real.max():+.4g})")
                break
        if miss:
            return None, f"{status} but the answer fails the contract: {'; '.join(miss)}", True
        return (Lp / a_f, float(g.value), ev), "", False

    out = solve_verified(problem, accept, solvers)
    if out.result is None:
        raise DesignError(f"robust observer gain (theory §4.9): no gain with every eigenvalue of A + a_f Lo C_h in "
                          f"Re <= -{alpha:.4g}, |s| <= {radius:.4g} was accepted (solver verdicts -- "
                          f"{'; '.join(f'{s}: {o}' for s, o in out.attempts)})",
                          condition="robust gain LMI", details={"attempts": list(out.attempts)})
    Lo, gamma, ev = out.result
    Lo.setflags(write=False)
    return RobustGain(Lo=Lo, gamma=gamma, alpha=alpha, radius=radius, eigenvalues=np.sort_complex(ev),
                      solver=out.solver, status=out.status, solve_time=out.solve_time,
                      wall_time=time.perf_counter() - t0, attempts=out.attempts)


def hinf_norm(As, Bs, Cs, Ds, *, points: int = 600) -> tuple[float, float]:
    """Peak gain ``max_w sigma_max(Cs (jw I - As)^-1 Bs + Ds)`` and its frequency [rad/s]: a log
    grid spanning the system's eigenvalue magnitudes (two decades beyond each end), refined by
    golden-section search around the best point.  ``As`` must be Hurwitz."""
    ev = np.linalg.eigvals(As)
    mags = np.abs(ev[np.abs(ev) > 0])
    lo = (mags.min() if mags.size else 1.0) / 100.0
    hi = (mags.max() if mags.size else 1.0) * 100.0
    n = As.shape[0]

    def sig(w):
        G = Cs @ np.linalg.solve(1j * w * np.eye(n) - As, Bs) + Ds
        return float(np.linalg.svd(G, compute_uv=False)[0])

    ws = np.concatenate([[0.0], np.logspace(np.log10(lo), np.log10(hi), points), np.abs(ev.imag)])
    vals = np.array([sig(w) for w in ws])
    k = int(np.argmax(vals))
    a, b = (ws[k] / 1.2, ws[k] * 1.2) if ws[k] > 0 else (0.0, lo)
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(60):
        c, d = b - phi * (b - a), a + phi * (b - a)
        if sig(c) >= sig(d):
            b = d
        else:
            a = c
    w = 0.5 * (a + b)
    sw = sig(w)
    return (sw, float(w)) if sw >= vals[k] else (float(vals[k]), float(ws[k]))
