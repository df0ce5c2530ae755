"""Existence checks for fault-reconstructing sliding mode observers (theory §4.2)."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .report import Check


def balanced_pair(A: np.ndarray, C: np.ndarray, F: np.ndarray | None = None):
    """``(S A S^-1, C S^-1 [, S F])`` with ``S`` the power-of-two state balancing of
    :func:`~forklift_ftc.design.defaults.balance`, the rows of C (and the columns of F) scaled to
    unit norm: the same modes, zeros, ranks and observability, in units where the relative
    tolerances of the rank tests mean what they say (theory §4.7)."""
    from .defaults import balance

    A = np.asarray(A, dtype=float)
    C = np.asarray(C, dtype=float)
    n = A.shape[0]
    Fm = np.zeros((n, 0)) if F is None else np.asarray(F, dtype=float)
    if n == 0:
        return (A, C) if F is None else (A, C, Fm)
    sc = balance(A, Fm, C)
    Ab = A * sc[:, None] / sc[None, :]
    Cb = C / sc[None, :]
    r = np.linalg.norm(Cb, axis=1)
    Cb = Cb / np.where(r > 0, r, 1.0)[:, None]
    if F is None:
        return Ab, Cb
    Fb = Fm * sc[:, None]
    c = np.linalg.norm(Fb, axis=0)
    return Ab, Cb, Fb / np.where(c > 0, c, 1.0)[None, :]


#: relative tolerance of the rank decisions (the staircase's steps, the PBH test's singular values)
_RANK_TOL = 1e-8


def obsv_rank(A: np.ndarray, C: np.ndarray) -> int:
    """Dimension of the observable subspace of ``(A, C)`` (n: observable), by the orthogonal
    staircase on the :func:`balanced_pair`.

    The observable subspace is the smallest A^T-invariant subspace holding the rows of C: its
    orthonormal basis grows by the directions of ``C^T`` (step 1), then of ``A^T`` applied to the
    directions found last, each step keeping what its SVD shows outside the basis found so far
    above ``1e-8`` times that step's own scale (``||C||``, then ``||A||``: the relative tolerance
    of the PBH test, :func:`unobservable_modes`).  The rank of the observability matrix
    ``[C; C A; ...; C A^(n-1)]`` instead compares ``C A^(n-1)`` with ``C``: on a 10-state plant with
    modes from 0.3 to 17 rad/s it read rank 6 where the PBH test and this staircase find every
    mode observed.  On the 430 seeded random plants of seeds 0, 5, 6 and 11-14 (2,127 sensor
    sets) the staircase agrees with the PBH test for every relative tolerance from 1e-10 to 1e-7,
    for observability and controllability; at ``n eps 1e3`` it called a plant with a double
    eigenvalue and one input controllable, which the PBH test does not."""
    n = A.shape[0]
    if C.shape[0] == 0:
        return 0
    A, C = balanced_pair(A, C)
    tol = _RANK_TOL * max(1.0, np.linalg.norm(C, 2))
    tol_a = _RANK_TOL * max(1.0, np.linalg.norm(A, 2))
    rest = np.eye(n)                     # orthonormal basis of what is not found yet
    V = C.T                              # the directions to test next
    k = 0
    while k < n:
        U, sv, _ = np.linalg.svd(rest.T @ V, full_matrices=True)
        r = int(np.sum(sv > tol))
        if r == 0:
            break
        new = rest @ U[:, :r]
        rest = rest @ U[:, r:]
        k += r
        V = A.T @ new
        tol = tol_a
    return k


def unobservable_modes(A: np.ndarray, C: np.ndarray, *, tol: float = _RANK_TOL) -> np.ndarray:
    """Eigenvalues ``s`` of A with ``rank [sI - A; C] < n`` (PBH test, on the :func:`balanced_pair`)."""
    n = A.shape[0]
    if C.shape[0]:
        A, C = balanced_pair(A, C)
    out = []
    scale = max(1.0, np.linalg.norm(A, 2))
    for s in np.linalg.eigvals(A):
        M = np.vstack([s * np.eye(n) - A, C]) if C.shape[0] else s * np.eye(n) - A
        sv = np.linalg.svd(M, compute_uv=False)
        if sv[-1] <= tol * scale:
            out.append(s)
    return np.array(out, dtype=complex)


def invariant_zeros(A: np.ndarray, F: np.ndarray, C: np.ndarray, *, seed: int = 0,
                    tol: float = 1e-7) -> np.ndarray:
    """Invariant zeros of ``(A, F, C)`` from the Rosenbrock pencil ``[[A - sI, F], [C, 0]]``.

    The candidates are the finite generalised eigenvalues of the square pencil obtained by
    compressing the outputs with a random orthonormal ``W`` (q x p); each candidate is then kept
    only if the full (non-square) pencil loses rank there (smallest singular value below
    ``tol * ||pencil||``).  For a square system the compression is the identity.  The triple is
    first balanced (:func:`balanced_pair`): a badly scaled plant gave a spurious zero at 0 (an
    integrator the healthy sensors do see) against the absolute size of the pencil.

    Parameters
    ----------
    A : (N, N), F : (N, q), C : (p, N) with p >= q.

    Returns
    -------
    ndarray of complex, the zeros (possibly empty).
    """
    N, q = F.shape
    p = C.shape[0]
    A, C, F = balanced_pair(A, C, F)          # zeros do not change; the tolerance becomes scale-free
    rng = np.random.default_rng(seed)
    if p == q:
        W = np.eye(p)
    else:
        W, _ = np.linalg.qr(rng.standard_normal((p, q)))
        W = W.T
    Cw = W @ C
    Mpen = np.block([[A, F], [Cw, np.zeros((q, q))]])
    Npen = np.block([[np.eye(N), np.zeros((N, q))], [np.zeros((q, N + q))]])
    w = sla.eigvals(Mpen, Npen)
    cands = w[np.isfinite(w) & (np.abs(w) < 1e8)]
    full = np.block([[A, F], [C, np.zeros((p, q))]])
    scale = max(1.0, np.linalg.norm(full, 2))
    zeros = []
    for s in cands:
        pen = full.astype(complex).copy()
        pen[:N, :N] -= s * np.eye(N)
        if np.linalg.svd(pen, compute_uv=False)[-1] <= tol * scale * max(1.0, abs(s)):
            zeros.append(s)
    return _conjugate_closed(np.array(zeros, dtype=complex))


def _conjugate_closed(z: np.ndarray) -> np.ndarray:
    """The zeros of a real system as exact conjugate pairs (each pair replaced by the mean of one
    member and the other's conjugate; real where the imaginary part is rounding)."""
    z = z.copy()
    used = np.zeros(z.size, dtype=bool)
    for i in range(z.size):
        if used[i]:
            continue
        used[i] = True
        if abs(z[i].imag) <= 1e-12 * max(1.0, abs(z[i])):
            z[i] = z[i].real
            continue
        d = np.abs(z - z[i].conjugate())
        d[used] = np.inf
        j = int(np.argmin(d)) if d.size else -1
        if j < 0 or not np.isfinite(d[j]) or d[j] > 1e-6 * max(1.0, abs(z[i])):
            continue
        m = 0.5 * (z[i] + z[j].conjugate())
        z[i], z[j] = m, m.conjugate()
        used[j] = True
    return z


def smo_existence_checks(Ab, Fb, Cb, *, A=None, C_healthy=None) -> list[Check]:
    """Edwards-Spurgeon conditions (§4.2): rank(Cb Fb) = rank(Fb) = q and stable invariant zeros.

    If ``A`` and ``C_healthy`` are given, observability of ``(A, C_healthy)`` is checked too
    (Algorithm A needs it to place all observer poles).
    """
    q = Fb.shape[1]
    checks = []
    rF = int(np.linalg.matrix_rank(Fb))
    rCF = int(np.linalg.matrix_rank(Cb @ Fb))
    ok_rank = rF == q and rCF == q
    checks.append(Check("rank(Cb Fb) = rank(Fb) = q", ok_rank, {"rank_CbFb": rCF, "rank_Fb": rF, "q": q},
                        "both equal q", "§4.2",
                        "the monitored fault channels are not independent at the outputs; monitor distinct sensors"))
    if ok_rank:
        z = invariant_zeros(Ab, Fb, Cb)
        unstable = z[z.real >= -1e-9]
        checks.append(Check("invariant zeros of (Ab, Fb, Cb) stable", unstable.size == 0, z,
                            "all Re < 0", "§4.2",
                            f"unstable invariant zero(s) {np.round(unstable, 4).tolist()}: the sliding motion "
                            "cannot be stable; these are the modes the healthy sensors do not see -- add a sensor "
                            "to the healthy set or monitor fewer sensors"))
    if A is not None and C_healthy is not None:
        n = A.shape[0]
        r = obsv_rank(A, C_healthy)
        um = unobservable_modes(A, C_healthy) if r < n else np.array([])
        checks.append(Check("(A, C_healthy) observable", r == n, {"rank": r, "n": n, "unobservable_modes": um},
                            f"rank = {n}", "§4.3 step 1",
                            f"the healthy sensors do not observe mode(s) {np.round(um, 4).tolist()}: "
                            "Algorithm A cannot place all observer poles"))
    return checks


def ctrb_rank(A: np.ndarray, B: np.ndarray) -> int:
    """Rank of the controllability matrix of ``(A, B)``."""
    return obsv_rank(A.T, B.T)


def uncontrollable_modes(A: np.ndarray, B: np.ndarray, *, tol: float = _RANK_TOL) -> np.ndarray:
    """Eigenvalues ``s`` of A with ``rank [sI - A, B] < n`` (PBH test)."""
    return unobservable_modes(A.T, B.T, tol=tol)


def check_existence(plant, monitored, *, a_f: float = 10.0):
    """Every existence condition of the fault-reconstructing SMO and its FTC, with verdicts.

    Conditions (theory §4.2, §4.3, §5): rank(Cb Fb) = rank(Fb) = q; invariant zeros of (Ab, Fb, Cb)
    stable (Rosenbrock pencil); (A, C_healthy) observable (Algorithm A); (A, B) controllable
    (pole placement of K0, K).  A badly scaled plant is checked on its balanced form
    (:func:`~forklift_ftc.design.defaults.balance`), so the verdicts do not depend on the state units.  Each check carries the numbers and, when it fails, the reason and
    a remedy.  Nothing is raised for a failed condition: the report says which fail.

    Parameters
    ----------
    plant : LinearPlant
    monitored : sequence of sensor names/indices (S)
    a_f : float
        Output filter bandwidth [rad/s].

    Returns
    -------
    DesignReport
    """
    from .augment import augment
    from .defaults import balance, needs_balancing
    from .report import DesignReport

    sc = balance(plant.A, plant.B, plant.C)
    if needs_balancing(sc):          # same verdicts whatever the state units (theory §4.7)
        plant = plant.replace(A=plant.A * sc[:, None] / sc[None, :], B=plant.B * sc[:, None],
                              C=plant.C / sc[None, :])
    aug = augment(plant, monitored, a_f=a_f)
    names = [plant.sensor_names[i] for i in aug.monitored]
    healthy = [plant.sensor_names[i] for i in aug.healthy]
    C_h = plant.C[list(aug.healthy), :]
    checks = smo_existence_checks(aug.Ab, aug.Fb, aug.Cb, A=plant.A, C_healthy=C_h)
    if not aug.healthy:
        checks[-1] = Check("(A, C_healthy) observable", False, {"healthy": []}, "at least one healthy sensor",
                           "§4.2", "every sensor is monitored: no healthy sensor is left, so the invariant zeros "
                           "are eig(A); leave at least one sensor out of the monitored set")
    n = plant.n_states
    rc = ctrb_rank(plant.A, plant.B)
    um = uncontrollable_modes(plant.A, plant.B) if rc < n else np.array([])
    checks.append(Check("(A, B) controllable", rc == n, {"rank": rc, "n": n, "uncontrollable_modes": um},
                        f"rank = {n}", "§5.5",
                        f"mode(s) {np.round(um, 4).tolist()} cannot be moved by the input: the reference model "
                        "and error poles cannot be placed; stable uncontrollable modes would need a design "
                        "that leaves them (not pole placement)"))
    return DesignReport(title=f"Existence checks for {plant.name}: monitored {names}, healthy {healthy}",
                        checks=tuple(checks), quantities={"monitored": names, "healthy": healthy, "a_f": a_f,
                                                          "eig_A": np.linalg.eigvals(plant.A)})


def check_per_sensor_module(plant, sensor, *, a_f: float = 10.0):
    """The paper-literal per-sensor module (eqs 9-10): observer i sees only its own filtered output.

    Augmented ``Ab = [[A, 0], [a_f C_i, -a_f]]``, ``Fb = [0; a_f]``, ``Cb = [0 1]``.  Its invariant
    zeros are eig(A) (theory §4.2): the module is infeasible whenever A has an eigenvalue with
    Re >= 0 (+0.625 on the printed model), and even for a Hurwitz A its sliding motion is open loop.

    Returns
    -------
    DesignReport with the verdict ``passed`` (False = infeasible) and the zeros.
    """
    from .report import DesignReport

    i = plant.sensor_index(sensor)
    n = plant.n_states
    Ab = np.block([[plant.A, np.zeros((n, 1))], [a_f * plant.C[i:i + 1, :], -a_f * np.ones((1, 1))]])
    Fb = np.vstack([np.zeros((n, 1)), [[a_f]]])
    Cb = np.hstack([np.zeros((1, n)), [[1.0]]])
    checks = smo_existence_checks(Ab, Fb, Cb)
    z = checks[1].value if len(checks) > 1 else np.array([])
    eigA = np.linalg.eigvals(plant.A)
    slow = float(np.max(np.real(z))) if np.size(z) else float("nan")
    checks.append(Check("sliding motion faster than open loop", bool(np.size(z)) and slow < float(np.max(eigA.real)) - 1e-9,
                        slow, "slowest zero faster than the slowest eig(A)", "§4.2",
                        "the zeros equal eig(A): the sliding motion is the open-loop plant, so the module adds "
                        "nothing a joint observer with healthy sensors would not do better"))
    return DesignReport(title=f"Paper-literal per-sensor module for sensor {plant.sensor_names[i]} (eqs 9-10)",
                        checks=tuple(checks), quantities={"invariant_zeros": z, "eig_A": eigA})
