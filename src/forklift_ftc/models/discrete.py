"""Sampled-data discretisation of a linear model: zero-order hold, exact at the samples (theory §6).

The simulated truth and the observer's model of the plant advance once per sample time ``T``
with the input held over the sample (the actuator's zero-order hold):

    x_{k+1} = Phi x_k + Gamma u_k,    Phi = e^{A T},    Gamma = Psi B,    Psi = int_0^T e^{A s} ds.

The kernels write every state update as ``x += T * (A_e x + B_e u)``; :func:`increment_form`
gives the matrices that make that update the exact ZOH step, ``A_e = A Psi / T`` (so that
``I + T A_e = Phi``) and ``B_e = Psi B / T``.  ``Psi`` comes from one matrix exponential of
``[[A, I], [0, 0]] T`` (Van Loan), so ``Phi - I`` is never formed by cancellation.

With ``discretisation="euler"`` the increments are ``A``, ``B`` themselves: forward Euler, the
earlier behaviour, exact only as ``T -> 0``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.linalg as sla

from .._validate import as_float
from ..errors import ParameterError

#: Discretisations of the plant and of the observer's plant model.
DISCRETISATIONS = ("zoh", "euler")


def check_discretisation(value) -> str:
    """``value`` if it is one of :data:`DISCRETISATIONS`, else a ParameterError."""
    if value not in DISCRETISATIONS:
        raise ParameterError(f"discretisation must be one of {DISCRETISATIONS} ('zoh': exact at the samples with "
                             f"the input held; 'euler': forward Euler), got {value!r}")
    return value


def zoh(A, B, T: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)`` of the zero-order-hold discretisation over ``T`` [s].

    Parameters
    ----------
    A : array_like (n, n)
    B : array_like (n, m)
    T : float
        Sample time [s], > 0.

    Returns
    -------
    Phi : ndarray (n, n)
    Gamma : ndarray (n, m)
    """
    A_e, B_e = increment_form(A, B, T)
    return np.eye(A_e.shape[0]) + T * A_e, T * B_e


def increment_form(A, B, T: float, *, discretisation: str = "zoh") -> tuple[np.ndarray, np.ndarray]:
    """Matrices ``(A_e, B_e)`` with ``x + T (A_e x + B_e u)`` equal to the chosen discrete step.

    Parameters
    ----------
    A : array_like (n, n)
    B : array_like (n, m)
    T : float
        Sample time [s], > 0.
    discretisation : {"zoh", "euler"}
        ``"zoh"``: ``A_e = A Psi / T``, ``B_e = Psi B / T`` (exact at the samples for an input
        held over the sample); ``"euler"``: ``A``, ``B``.

    Returns
    -------
    A_e : ndarray (n, n)
    B_e : ndarray (n, m)
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    T = as_float("T", T, low=0.0, low_open=True)
    check_discretisation(discretisation)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ParameterError(f"A must be (n, n) and B (n, m), got A {A.shape}, B {B.shape}")
    if discretisation == "euler":
        return A.copy(), B.copy()
    A_e, B_e = _zoh_increments(A.tobytes(), A.shape[0], B.tobytes(), B.shape[1], T)
    if not (np.isfinite(A_e).all() and np.isfinite(B_e).all()):
        w = float(np.abs(np.linalg.eigvals(A)).max()) if np.isfinite(A).all() else math.inf
        raise ParameterError(f"the zero-order hold of A over T = {T:g} s overflows double precision (max |eig(A)| = "
                             f"{w:.3g} 1/s, e^(|A| T) beyond 1e308): sample faster or check A")
    return A_e.copy(), B_e.copy()


@functools.lru_cache(maxsize=256)
def _zoh_increments(a: bytes, n: int, b: bytes, m: int, T: float) -> tuple[np.ndarray, np.ndarray]:
    """The ZOH ``(A_e, B_e)`` of the (n, n) ``A`` and (n, m) ``B`` given by their bytes: one matrix
    exponential per distinct (A, B, T), however many runs of a batch share the plant (pack_run
    asks for the truth's and the observer model's increments once per run)."""
    A = np.frombuffer(a, dtype=float).reshape(n, n)
    B = np.frombuffer(b, dtype=float).reshape(n, m)
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = A * T
    M[:n, n:] = np.eye(n) * T
    with np.errstate(over="ignore", invalid="ignore"):         # an overflow is refused by the caller
        Psi = sla.expm(M)[:n, n:]                               # int_0^T e^{A s} ds
        return A @ Psi / T, Psi @ B / T


#: How the input moves between samples in a log: held (the actuator's ZOH) or linear (FOH).
INPUT_HOLDS = ("zoh", "foh")


def input_increments(A, B, T: float, u, *, hold: str = "zoh") -> np.ndarray:
    """Per-sample input contribution ``w_k`` with ``x_{k+1} = Phi x_k + T w_k`` exactly.

    Parameters
    ----------
    A : array_like (n, n)
    B : array_like (n, m)
    T : float
        Sample time [s].
    u : array_like (K, m)
        Input samples ``u_k``.
    hold : {"zoh", "foh"}
        ``"zoh"``: u held over each sample (``T w_k = Gamma u_k``), the hold of an actuator
        commanded at the sample rate; ``"foh"``: u linear between samples (``T w_k = Gamma u_k +
        (Gamma_2 / T) (u_{k+1} - u_k)``, ``Gamma_2 = int_0^T e^{A s} (T - s) ds B``; the last sample
        is held), for a log recorded slower than the loop that produced the input.

    Returns
    -------
    ndarray (K, n)
    """
    if hold not in INPUT_HOLDS:
        raise ParameterError(f"input hold must be one of {INPUT_HOLDS} ('zoh': held over the sample; 'foh': "
                             f"linear between samples), got {hold!r}")
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    U = np.asarray(u, dtype=float)
    T = as_float("T", T, low=0.0, low_open=True)
    n, m = B.shape
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A * T
    M[:n, n:n + m] = B * T
    M[n:n + m, n + m:] = np.eye(m) * T
    E = sla.expm(M)
    Gamma, Gamma2 = E[:n, n:n + m], E[:n, n + m:]
    W = U @ Gamma.T
    if hold == "foh" and U.shape[0] > 1:
        W[:-1] += (U[1:] - U[:-1]) @ (Gamma2 / T).T
    return W / T


def lti_response(A, B, C, ts, *, step: bool = False) -> np.ndarray:
    """(T, rows of C, columns of B) the impulse response ``C exp(A t) B`` or, with ``step=True``,
    the step response ``C int_0^t exp(A s) ds B`` at the times ``ts`` [s].

    By the eigen-decomposition ``A = V diag(w) V^-1`` where ``V`` is well conditioned (cond < 1e8:
    ``exp(w t)``, or ``(exp(w t) - 1) / w``, and ``t`` where ``|w t| <= 1e-8``); else by the
    matrix exponential (of ``[[A, B], [0, 0]] t`` for the step), every time in one call.
    """
    ts = np.asarray(ts, dtype=float)
    w, V = np.linalg.eig(A)
    if np.linalg.cond(V) < 1e8:
        z = np.outer(ts, w)
        if step:
            k = np.where(np.abs(z) > 1e-8, np.expm1(z) / np.where(w == 0, 1.0, w)[None, :], ts[:, None])
        else:
            k = np.exp(z)
        return np.einsum("ik,tk,kj->tij", C @ V, k, np.linalg.solve(V, B)).real
    if not step:
        return np.array([C @ E @ B for E in sla.expm(A[None] * ts[:, None, None])])
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    return np.array([C @ E[:n, n:] for E in sla.expm(M[None] * ts[:, None, None])])


def lti_frequency_response(A, B, C, ws) -> np.ndarray:
    """(W, rows of C, columns of B) the frequency response ``C (j w I - A)^-1 B`` at the angular
    frequencies ``ws`` [rad/s].

    By the eigen-decomposition ``A = V diag(l) V^-1`` where ``V`` is well conditioned (cond < 1e8:
    ``sum_k (C V)_k (V^-1 B)_k / (j w - l_k)``, every frequency at once), else by one solve per
    frequency.
    """
    ws = np.asarray(ws, dtype=float)
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) < 1e8:
        k = 1.0 / (1j * ws[:, None] - lam[None, :])
        return np.einsum("ik,wk,kj->wij", C @ V, k, np.linalg.solve(V, B))
    n = A.shape[0]
    return np.array([C @ np.linalg.solve(1j * w * np.eye(n) - A, B) for w in ws])
