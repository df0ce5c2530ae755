"""Canonical multi-input pole placement: the same gain for the same inputs on any machine.

With m > 1 inputs (or, for an observer, more than one healthy sensor) the eigenvalues do not fix
the gain: the closed-loop eigenvectors can be chosen in an m-dimensional subspace per pole.
Iterative methods such as scipy's ``place_poles(method="YT")`` start from a basis of these
subspaces that LAPACK picks; that basis differs between CPU kernels (AMD, Intel AVX-512), and
the iteration then ends at a different gain (cross gains of a dedicated observer moved by 25 %).

:func:`place` makes each choice unique:

1. **Input space.**  Only the column space of ``B`` matters: ``B = U S V^T`` (thin SVD, rank r),
   ``Pi = U_r U_r^T`` its orthogonal projector.  Redundant inputs (or sensors) are allowed; the
   gain returned is the minimum-norm one, ``K = B^+ (A - M)``.
2. **Eigenvector subspaces.**  For each requested pole ``l_j`` the admissible closed-loop
   eigenvectors form ``S_j = ker((I - Pi)(A - l_j I))``; it is represented by its orthogonal
   projector ``P_j`` (unique, unlike a basis).
3. **Start.**  Poles are sorted (real part, then imaginary part); pole j starts from
   ``x_j = P_j e_k``, the projection of the state axis ``e_k`` nearest to ``S_j`` (largest
   ``(P_j)_kk``, ties to the lowest k; each axis used once; where the input reaches every state
   this keeps the modes on the state axes, the decoupled gain), and a second time from
   ``x_j = P_j w_j``, ``w_j`` column j of the orthonormal DCT-II matrix (a fixed dense basis).
   The better conditioned result is kept (the axis start on a tie to 1e-6).
4. **Iteration** (Kautsky-Nichols-Van Dooren "method 0", the update that maximises
   ``|det X|`` over one column at a time): ``x_j <- P_j y_j / ||P_j y_j||`` with ``y_j`` the unit
   normal of the span of the other columns; a complex pair ``(x_j, conj(x_j))`` is updated as one,
   by the exact maximiser over ``S_j`` with the other columns fixed (a 2 x 2 determinant, a
   Hermitian eigenproblem: :func:`_pair_update`).
   Sweeps run until no column moves by more than ``tol`` (default 1e-12) or by more than the
   rounding of the update itself (``16 eps cond(X)``: an ill-conditioned X stalls there), or
   ``maxiter``.
   The iteration runs from two fixed starts (below) and keeps the better conditioned X.
5. **Gain.**  ``M = X diag(l) X^-1`` (real for a conjugate-closed set), ``K = B^+ (A - M)``, so
   ``eig(A - B K) = {l_j}`` with eigenvectors ``X`` as well conditioned as the iteration reached.

Every step is a continuous function of the data (projectors, a fixed start, the normal of a
hyperplane up to its sign, which cancels in ``M``), so rounding differences between machines
stay rounding differences in the gain (tested to 1e-9 relative).  With one input the
eigenvectors are unique and the gain equals the classical (Ackermann / YT) gain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DesignError, ParameterError


@dataclass(frozen=True)
class Placement:
    """Result of :func:`place`.

    Attributes
    ----------
    K : ndarray (m, n)      gain, ``eig(A - B K) = poles``
    X : ndarray (n, n)      closed-loop eigenvectors (unit columns, complex for complex poles)
    poles : ndarray (n,)    the requested poles in the canonical (sorted) order
    cond_X : float          2-norm condition number of X (robustness of the placement)
    sweeps : int            iteration sweeps used
    converged : bool        the last sweep turned no column by more than ``tol``
    """

    K: np.ndarray
    X: np.ndarray
    poles: np.ndarray
    cond_X: float
    sweeps: int
    converged: bool


def _canonical_poles(poles: np.ndarray) -> np.ndarray:
    """Sort by (real, imag) and pair each complex pole with its conjugate (upper first)."""
    out = sorted(poles.tolist(), key=lambda z: (complex(z).real, -abs(complex(z).imag), -complex(z).imag))
    return np.asarray(out, dtype=complex)


def place(A, B, poles, *, name: str = "pole placement", tol: float = 1e-12, maxiter: int = 5000) -> Placement:
    """Place ``eig(A - B K)`` at ``poles`` with a gain unique for the data (see module text).

    Parameters
    ----------
    A : array_like (n, n)
    B : array_like (n, m)
        Input matrix; columns may be linearly dependent (rank r >= 1 used).
    poles : array_like (n,)
        Requested eigenvalues, real or complex in conjugate pairs; a pole may repeat at most
        r times.
    name : str
        What is being placed, for error messages.
    tol, maxiter : float, int
        Stop when no eigenvector turns by more than ``tol`` (or ``16 eps cond(X)``) in a sweep, or
        after ``maxiter`` sweeps.

    Returns
    -------
    Placement

    Raises
    ------
    ParameterError
        Shapes, non-finite entries, poles not closed under conjugation, a pole repeated more than
        rank(B) times.
    DesignError
        ``(A, B)`` cannot place a requested pole (uncontrollable mode or empty eigenvector
        subspace), or the eigenvectors found are numerically dependent.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    lam = np.asarray(poles, dtype=complex).ravel()
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ParameterError(f"{name}: A must be square, got shape {A.shape}")
    n = A.shape[0]
    if B.ndim != 2 or B.shape[0] != n:
        raise ParameterError(f"{name}: B must have {n} rows, got shape {B.shape}")
    if lam.size != n:
        raise ParameterError(f"{name}: need n = {n} poles, got {lam.size}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(lam))):
        raise ParameterError(f"{name}: A, B and the poles must be finite")
    if not np.allclose(np.sort_complex(lam), np.sort_complex(lam.conj()), rtol=1e-12, atol=1e-12):
        raise ParameterError(f"{name}: complex poles must come in conjugate pairs, got {lam.tolist()}")
    U, s, Vt = np.linalg.svd(B, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        raise DesignError(f"{name}: B is zero, no pole can be moved", condition=name)
    r = int(np.sum(s > max(B.shape) * np.finfo(float).eps * s[0]))
    Ur = U[:, :r]
    Bpinv = (Vt[:r].T / s[:r]) @ Ur.T                          # B^+ (m, n)
    Qperp = np.eye(n) - Ur @ Ur.T                               # projector off range(B)
    lam = _canonical_poles(lam)
    is_real = np.abs(lam.imag) <= 1e-12 * np.maximum(1.0, np.abs(lam))
    lam = np.where(is_real, lam.real + 0j, lam)
    for z in np.unique(np.round(lam, 12)):
        mult = int(np.sum(np.abs(lam - z) <= 1e-9 * max(1.0, abs(z))))
        if mult > r:
            raise ParameterError(f"{name}: pole {z} repeats {mult} times but rank(B) = {r} allows at most {r}")
    dtype = float if np.all(is_real) else complex

    # eigenvector subspaces S_j as orthogonal projectors
    scale = max(np.linalg.norm(A, 2), 1.0)
    Ps = []
    for z, zr in zip(lam, is_real):
        Mj = Qperp @ (A - (z.real if zr else z) * np.eye(n))
        _, sv, Wh = np.linalg.svd(Mj)
        k = int(np.sum(sv > 1e-10 * max(scale, abs(z))))
        N = Wh[k:].conj().T                                     # null space basis (n, n-k)
        if N.shape[1] == 0:
            raise DesignError(f"{name}: pole {z} cannot be placed (no admissible eigenvector: an uncontrollable "
                              "mode or a rank-deficient input)", condition=name)
        Pj = N @ N.conj().T
        Ps.append(Pj.real if dtype is float else Pj)

    partner = _partners(lam, is_real)
    runs = [_knv(Ps, _start_axes(Ps, n, dtype), partner, tol, maxiter),
            _knv(Ps, _start_dense(Ps, n, dtype), partner, tol, maxiter)]
    X, sweeps, converged = min(runs, key=lambda r: float(np.linalg.cond(r[0])) * (1 + 1e-6 * (r is not runs[0])))
    cond = float(np.linalg.cond(X))
    if not np.isfinite(cond) or cond > 1e12:
        raise DesignError(f"{name}: the poles cannot be placed with independent eigenvectors (cond {cond:.3g}): "
                          "an uncontrollable mode, or poles too close for the inputs; choose poles further "
                          "apart or check controllability", condition=name)
    lam_x = lam.real if dtype is float else lam
    M = np.linalg.solve(X.T, (X * lam_x[None, :]).T).T          # X diag(l) X^-1, real for conjugate pairs
    M = np.real(M)
    K = Bpinv @ (A - M)
    return Placement(K=K, X=X, poles=lam, cond_X=cond, sweeps=sweeps, converged=converged)


def _partners(lam: np.ndarray, is_real: np.ndarray) -> list:
    """Index of each complex pole's conjugate (None for real poles)."""
    out: list = [None] * lam.size
    used = set()
    for j in range(lam.size):
        if is_real[j] or j in used:
            continue
        best = None
        for k in range(lam.size):
            if k != j and k not in used and not is_real[k] and abs(lam[k] - lam[j].conj()) <= 1e-9 * max(1.0, abs(lam[j])):
                best = k
                break
        if best is None:
            raise ParameterError(f"complex pole {lam[j]} has no conjugate partner")
        out[j], out[best] = best, j
        used.update((j, best))
    return out


def _start_axes(Ps, n, dtype) -> np.ndarray:
    """x_j = P_j e_k with e_k the unused state axis nearest S_j (ties to the lowest k)."""
    X = np.zeros((n, n), dtype=dtype)
    free = list(range(n))
    for j in range(n):
        d = np.real(np.diag(Ps[j]))[free]                       # ||P_j e_k||^2 over unused axes
        k = free[int(np.flatnonzero(d >= d.max() * (1 - 1e-8))[0])]
        free.remove(k)
        if d.max() < 1e-16:                                     # S_j orthogonal to the unused axes
            k = int(np.argmax(np.real(np.diag(Ps[j]))))
        X[:, j] = Ps[j][:, k] / np.linalg.norm(Ps[j][:, k])
    return X


def _start_dense(Ps, n, dtype) -> np.ndarray:
    """x_j = P_j w_j with w_j column j of the orthonormal DCT-II matrix (a fixed dense basis)."""
    k = np.arange(n)[:, None]
    W = np.cos(np.pi * (k + 0.5) * np.arange(n)[None, :] / n) * np.sqrt(2.0 / n)
    W[:, 0] /= np.sqrt(2.0)
    X = np.zeros((n, n), dtype=dtype)
    for j in range(n):
        x = Ps[j] @ W[:, j]
        if np.linalg.norm(x) < 1e-8:
            x = Ps[j][:, int(np.argmax(np.real(np.diag(Ps[j]))))]
        X[:, j] = x / np.linalg.norm(x)
    return X


def _complexify(Pj, x):
    """A start for a complex pole that is not real: a real start ``x`` would equal its partner
    ``conj(x)`` and the sweeps would keep them equal (this happens where the admissible subspace
    is spanned by real vectors, e.g. an input of full rank).  ``x + j v``, with ``v`` the
    projection of the state axis farthest from ``x`` onto the subspace, then normalised."""
    nx = np.linalg.norm(x)
    if nx == 0 or np.linalg.norm(x.imag) > 1e-8 * nx:
        return x
    xr = x.real / nx
    best, vbest = 0.0, None
    for k in range(Pj.shape[0]):
        v = np.real(Pj[:, k]) - xr * np.dot(xr, np.real(Pj[:, k]))
        nv = np.linalg.norm(v)
        if nv > best * (1 + 1e-12):
            best, vbest = nv, v
    if vbest is None or best < 1e-8:
        return x
    z = xr + 1j * vbest / best
    return z / np.linalg.norm(z)


def _basis(Pj):
    """An orthonormal basis of the range of the orthogonal projector ``Pj``."""
    w, V = np.linalg.eigh(0.5 * (Pj + Pj.conj().T))
    return V[:, w > 0.5]


def _pair_update(Nj, others):
    """The eigenvector ``x`` in ``S_j`` (projector ``Pj``) of a complex pole that maximises
    ``|det [others, x, conj(x)]|`` with the other columns fixed (they are conjugate-closed).

    With ``q1, q2`` a real orthonormal basis of the complement of ``span(others)`` (real: that span
    is conjugate-closed), the determinant is ``det(others' block) * (a conj(b) - conj(a) b)`` with
    ``a = q1^T x``, ``b = q2^T x``, i.e. ``2 |Im(a conj(b))|``.  For ``x = N c`` (``N`` an
    orthonormal basis ``Nj`` of ``S_j``, ``||c|| = 1``) this is ``2 |c^H H c|`` with the Hermitian
    ``H = (G - G^H) / 2j``, ``G = g2^H g1``, ``g_k = q_k^T N``: the optimum is the eigenvector of ``H``
    of the largest ``|eigenvalue|`` (unique up to a phase, which cancels in ``X diag(l) X^-1``).
    A rank-one update of one column at a time (the real-pole step) cannot do this: the normal of
    the other columns includes ``conj(x)`` itself and a real-spanned ``S_j`` (an input of full rank)
    then keeps the pair nearly parallel (cond 1e11 - 1e13 where any orthonormal pair would do)."""
    n = Nj.shape[0]
    if others.shape[1]:
        Qc = np.linalg.qr(others, mode="complete")[0][:, -2:]    # complement of span(others)
        q = np.linalg.svd(np.hstack([Qc.real, Qc.imag]), full_matrices=False)[0][:, :2]   # its real basis
    else:
        q = np.eye(n)
    g1, g2 = q[:, 0] @ Nj, q[:, 1] @ Nj
    G = np.outer(g2.conj(), g1)
    H = (G - G.conj().T) / 2j
    h, Vh = np.linalg.eigh(0.5 * (H + H.conj().T))
    k = int(np.argmax(np.abs(h)))
    return Nj @ Vh[:, k]


def _knv(Ps, X, partner, tol, maxiter):
    """KNV method 0 sweeps from X; returns (X, sweeps, converged)."""
    n = X.shape[0]
    for j in range(n):
        if partner[j] is not None and partner[j] > j:
            X[:, j] = _complexify(Ps[j], X[:, j])
    for j in range(n):
        if partner[j] is not None and partner[j] < j:
            X[:, j] = X[:, partner[j]].conj()
    Ns = [None if partner[j] is None else _basis(Ps[j]) for j in range(n)]
    for sweep in range(1, maxiter + 1):
        turn = 0.0
        for j in range(n):
            if partner[j] is not None and partner[j] < j:
                continue
            if partner[j] is None:
                Q, _ = np.linalg.qr(np.delete(X, j, axis=1), mode="complete")
                x = Ps[j] @ Q[:, -1]
            else:
                x = _pair_update(Ns[j], np.delete(X, [j, partner[j]], axis=1))
            nx = np.linalg.norm(x)
            if nx <= 1e-12:
                continue
            x = x / nx
            ph = np.vdot(x, X[:, j])
            x = x * (ph / abs(ph)) if abs(ph) > 0 else x          # same phase as before: measure the turn
            turn = max(turn, float(np.linalg.norm(x - X[:, j])))
            X[:, j] = x
            if partner[j] is not None:
                X[:, partner[j]] = x.conj()
        # the turn cannot fall below the rounding of the normals, about eps cond(X)
        if turn <= tol or turn <= 16 * np.finfo(float).eps * np.linalg.cond(X):
            return X, sweep, True
    return X, maxiter, False


#: a placement whose eigenvector matrix is worse conditioned than this (the refusal of :func:`place`),
#: or whose achieved poles miss the requested ones by more than ``rtol`` relative, is replaced by the
#: decay-rate Riccati gain where the poles are a default (:func:`place_default`)
PLACE_COND_LIMIT = 1e12
#: how many times :func:`place_default` halves the Riccati decay rate before it gives up
RICCATI_HALVINGS = 8


@dataclass(frozen=True)
class DefaultPlacement:
    """Result of :func:`place_default`.

    Attributes
    ----------
    K : ndarray (m, n)       the gain
    poles : ndarray (n,)     ``eig(A - B K)`` (the requested poles, or where the Riccati gain was
                             taken, the poles it gives)
    method : str             "pole placement" or "decay-rate Riccati"
    why : str                why the Riccati gain was taken ("" for pole placement)
    cond_X : float           the placement's eigenvector condition number (inf where it refused)
    """

    K: np.ndarray
    poles: np.ndarray
    method: str
    why: str
    cond_X: float


def _pole_error(A, B, K, poles) -> float:
    """Largest distance of ``eig(A - B K)`` from ``poles`` (optimal matching), relative to ``max |pole|``."""
    from scipy.optimize import linear_sum_assignment

    got = np.linalg.eigvals(A - B @ K)
    want = np.asarray(poles, dtype=complex)
    cost = np.abs(got[:, None] - want[None, :])
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].max()) / max(1.0, float(np.abs(want).max()))


def riccati_gain(A, B, sigma: float, *, name: str = "decay-rate Riccati") -> np.ndarray:
    """The minimum-energy gain with decay rate ``sigma``: ``K = B^T X`` with ``X`` the stabilising
    solution of ``(A + sigma I)^T X + X (A + sigma I) - X B B^T X + eps I = 0`` (``eps`` 1e-9 of the
    scale of ``A``).  Every eigenvalue of ``A - B K`` then has ``Re < -sigma``; a mode already
    faster than that keeps its place, a slower one is mirrored about ``-sigma`` (so it lands in
    ``[-2 sigma - Re, -sigma)``): no mode is moved further than the decay rate asks, which keeps
    the gain and the eigenvector condition small where a prescribed pole set needs a large one.

    Raises
    ------
    DesignError
        The Riccati equation has no stabilising solution (``(A, B)`` not stabilisable at ``sigma``).
    """
    import scipy.linalg as sla

    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    As = A + float(sigma) * np.eye(n)
    eps = 1e-9 * max(1.0, float(np.linalg.norm(A, 2))) ** 2 / max(float(np.linalg.norm(B, 2)) ** 2, 1e-300)
    try:
        X = sla.solve_continuous_are(As, B, eps * np.eye(n), np.eye(B.shape[1]))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"{name}: no stabilising Riccati solution at decay rate {sigma:.4g}: {exc}",
                          condition=name) from None
    return B.T @ X


def place_default(A, B, poles, *, name: str = "pole placement", rtol: float = 1e-6) -> DefaultPlacement:
    """The gain for default (derived) poles: :func:`place` where it is well conditioned and
    accurate, else the decay-rate Riccati gain (:func:`riccati_gain`) at the slowest requested decay
    rate, ``sigma = min |Re(poles)|``.

    A prescribed pole set is a choice of convenience when it is a default: where one input (or one
    healthy sensor) must move many modes far, its eigenvectors become nearly dependent (cond 1e11
    and more) and the gain is lost to rounding (poles placed 10-40 rad/s off, or refused).  The
    Riccati gain asks only for the decay rate, moves no mode further than that needs, and is
    computed by a backward-stable solver.  It is taken where :func:`place` refuses, where
    ``cond(X) > PLACE_COND_LIMIT`` or where the achieved poles miss by more than ``rtol`` relative
    (the observer's contract asks 1e-6, the controller's 1e-3); its own result must reach the decay
    rate (to 1 %).  Where no stabilising Riccati solution reaches it (an input that reaches some
    mode only weakly: a gain of that speed is beyond double precision), the decay rate is halved,
    up to ``RICCATI_HALVINGS`` times, and the result says so; else the placement's refusal stands.
    """
    lam = np.asarray(poles, dtype=complex).ravel()
    why = ""
    cond = float("inf")
    try:
        res = place(A, B, lam, name=name)
        cond = res.cond_X
        err = _pole_error(A, B, res.K, lam)
        if cond <= PLACE_COND_LIMIT and err <= rtol:
            return DefaultPlacement(K=res.K, poles=res.poles, method="pole placement", why="", cond_X=cond)
        why = (f"the placement's eigenvectors have cond {cond:.3g} > {PLACE_COND_LIMIT:g}" if cond > PLACE_COND_LIMIT
               else f"the placed poles miss by {err:.3g} relative > {rtol:g}")
        refusal = None
    except DesignError as exc:
        refusal = exc
        why = str(exc)
    sigma0 = float(np.abs(lam.real).min())
    for k in range(RICCATI_HALVINGS + 1):
        sigma = sigma0 / 2 ** k
        try:
            K = riccati_gain(A, B, sigma, name=name)
            ev = np.linalg.eigvals(A - B @ K)
            ok = bool(np.all(np.isfinite(ev))) and float(ev.real.max()) <= -0.99 * sigma
        except DesignError:
            ok = False
        if ok:
            halved = f", halved {k} time(s): the input reaches some mode too weakly for more" if k else ""
            return DefaultPlacement(K=K, poles=ev, method="decay-rate Riccati", cond_X=cond,
                                    why=f"{why}: the decay-rate Riccati gain (decay {sigma:.4g} 1/s{halved}) was taken")
    if refusal is not None:
        raise refusal
    raise DesignError(f"{name}: {why}, and no decay-rate Riccati gain reaches even {sigma:.4g} 1/s: the input "
                      "reaches some mode too weakly", condition=name)
