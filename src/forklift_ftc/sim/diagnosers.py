"""The other diagnosers over a recorded log: the Kalman bias filter (theory §4.10), the CUSUM
decision (§4.11) and the exact parity relations (§4.12).

Their designs are frozen objects of :mod:`forklift_ftc.design` (:func:`~forklift_ftc.design.kalman.design_kalman_diagnoser`,
:func:`~forklift_ftc.design.decisions.design_cusum`, :func:`~forklift_ftc.design.parity.design_parity`);
here they run, as :func:`forklift_ftc.sim.diagnose.diagnose` runs an observer: the log is checked,
the known output disturbance ``H theta(t)`` removed (:func:`~forklift_ftc.sim.scenario.known_disturbance`)
and the compiled loop of :mod:`forklift_ftc.runtime` (``kalman_loop``, ``cusum_loop``,
``parity_loop``) called once over the whole log.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..design.decisions import CusumDecision
from ..design.kalman import KalmanDiagnoser, kalman_persistence
from ..design.parity import ParityDiagnoser
from ..errors import ArgumentTypeError, ParameterError
from ..models.plant import LinearPlant
from .scenario import known_disturbance

__all__ = ["KalmanRun", "run_kalman", "CusumRun", "run_cusum", "ParityRun", "run_parity", "log_arrays"]


def log_arrays(plant: LinearPlant, y, u, *, dt: float, t0: float, theta) -> tuple:
    """``(t (K,), Y (K, p), U (K, m))`` of a log sampled every ``dt`` [s] from ``t0`` [s], checked
    against ``plant``, with the known output disturbance ``H theta(t)`` removed from ``y`` (a
    :class:`~forklift_ftc.sim.scenario.Theta` or None); C-contiguous float arrays."""
    Y = np.array(y, dtype=float)
    U = np.array(u, dtype=float)
    if U.ndim == 1:
        U = U[:, None]
    if Y.ndim != 2 or Y.shape[1] != plant.n_sensors or U.shape != (Y.shape[0], plant.n_inputs):
        raise ArgumentTypeError(f"y must be (K, {plant.n_sensors}) and u (K, {plant.n_inputs}), got {Y.shape} and "
                                f"{U.shape}")
    t = t0 + dt * np.arange(Y.shape[0])
    Y = Y - known_disturbance(plant, theta, t)
    return t, np.ascontiguousarray(Y), np.ascontiguousarray(U)


# ----------------------------------------------------------------------------------------------
# Kalman bias diagnoser (theory §4.10)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class KalmanRun:
    """What :func:`run_kalman` gives: ``b_hat`` (K, q) bias estimates [sensor unit], ``flag_times``
    (q,) latched flag times [s] (NaN: never), ``t`` (K,) sample times [s]."""

    t: np.ndarray
    b_hat: np.ndarray
    flag_times: np.ndarray


def run_kalman(diag: KalmanDiagnoser, y, u, *, t0: float = 0.0, theta=None) -> KalmanRun:
    """Run the diagnoser over measurements ``y`` (K, p) and inputs ``u`` (K, m) sampled every
    ``diag.dt`` from ``t0`` [s]; ``theta``: the known output disturbance (a :class:`~forklift_ftc.sim.scenario.Theta`
    or None), removed as ``H theta`` from ``y``.  NaN in ``y`` marks a dropout."""
    from ..runtime.kalman import kalman_loop

    if not isinstance(diag, KalmanDiagnoser):
        raise ArgumentTypeError(f"diag must be a KalmanDiagnoser, got {type(diag).__name__}")
    plant = diag.plant
    t, Y, U = log_arrays(plant, y, u, dt=diag.dt, t0=t0, theta=theta)
    w = kalman_persistence(diag.T_d, diag.dt)
    B = np.empty((Y.shape[0], len(diag.monitored)))
    ft = np.full(len(diag.monitored), np.nan)
    kalman_loop(diag.Aa, diag.Ba, diag.Ca, diag.K, Y, U, np.asarray(diag.monitored, dtype=np.int64), diag.h, w, t,
                B, ft)
    return KalmanRun(t=t, b_hat=B, flag_times=ft)


# ----------------------------------------------------------------------------------------------
# CUSUM decision (theory §4.11)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class CusumRun:
    """The decision over a log: ``t`` (N,) [s], ``g`` (N, q) the statistic, ``alarm_time`` [s]
    (NaN: none), ``isolated`` (the channel index, -1: none) and ``flag_times`` (q,): the alarm
    time on the isolated channel, NaN elsewhere."""

    t: np.ndarray
    g: np.ndarray
    alarm_time: float
    isolated: int
    flag_times: np.ndarray


def run_cusum(decision: CusumDecision, f_hat, J, *, t0: float = 0.0, missing=None) -> CusumRun:
    """Run the decision over a log: ``f_hat`` and ``J`` (N, q) sampled every ``decision.dt`` from
    ``t0`` [s] (an observer's reconstruction and its threshold).  A dropout is a NaN in ``f_hat``
    or True in ``missing`` (N, q) bool, where the monitored sensor's sample is missing (an
    observer's log holds its reconstruction over a dropout: pass the log's NaN readings here)."""
    from ..runtime.decisions import cusum_loop

    if not isinstance(decision, CusumDecision):
        raise ArgumentTypeError(f"decision must be a CusumDecision, got {type(decision).__name__}")
    F = np.ascontiguousarray(np.array(f_hat, dtype=float))
    Jv = np.ascontiguousarray(np.array(J, dtype=float))
    q = len(decision.monitored)
    if F.ndim != 2 or F.shape[1] != q or Jv.shape != F.shape:
        raise ParameterError(f"f_hat and J must both be (N, {q}), got {F.shape} and {Jv.shape}")
    if np.any(~(Jv > 0)):
        raise ParameterError("J must be > 0 everywhere (the residual is normalised by it)")
    if missing is not None:
        miss = np.asarray(missing)
        if miss.shape != F.shape or miss.dtype != bool:
            raise ParameterError(f"missing must be a bool array of shape {F.shape}, got {miss.dtype} {miss.shape}")
        F = np.where(miss, np.nan, F)
    t = float(t0) + decision.dt * np.arange(F.shape[0])
    G = np.empty_like(F)
    out = np.array([np.nan, -1.0])
    cusum_loop(F, Jv, decision.kappa, decision.h, kalman_persistence(decision.T_d, decision.dt), t,
               np.zeros(q), np.zeros(q, dtype=np.int64), G, out)
    iso = int(out[1])
    ft = np.full(q, np.nan)
    if iso >= 0:
        ft[iso] = out[0]
    return CusumRun(t=t, g=G, alarm_time=float(out[0]), isolated=iso, flag_times=ft)


# ----------------------------------------------------------------------------------------------
# exact parity relations (theory §4.12)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ParityRun:
    """What :func:`run_parity` gives: ``f_hat`` (K, q) reconstructions [sensor unit] (NaN in the
    channels without a relation), ``flag_times`` (q,) latched flag times [s] (NaN: never or no
    relation), ``t`` (K,) sample times [s]."""

    t: np.ndarray
    f_hat: np.ndarray
    flag_times: np.ndarray


def run_parity(diag: ParityDiagnoser, y, u, *, t0: float = 0.0, theta=None) -> ParityRun:
    """Run the relations over measurements ``y`` (K, p) and inputs ``u`` (K, m) sampled every
    ``diag.dt`` from ``t0`` [s]; ``theta``: the known output disturbance (a
    :class:`~forklift_ftc.sim.scenario.Theta` or None), removed as ``H theta`` from ``y``.  NaN in
    ``y`` marks a dropout."""
    from types import SimpleNamespace

    from ..runtime.layout import initial_state, make_layout, parity_block
    from ..runtime.parity import parity_replay

    if not isinstance(diag, ParityDiagnoser):
        raise ArgumentTypeError(f"diag must be a ParityDiagnoser, got {type(diag).__name__}")
    plant = diag.plant
    t, Y, U = log_arrays(plant, y, u, dt=diag.dt, t0=t0, theta=theta)
    n, m, p, q = plant.n_states, plant.n_inputs, plant.n_sensors, len(diag.monitored)
    lay = make_layout(n=n, m=m, p=p, q=q, d=0, nf=0, ns=0, nn=0, monitored=list(diag.monitored))
    P = np.zeros(lay.nP)         # only the relations' block: the step's parity part reads nothing else
    P[lay.P_slices["par"]] = parity_block(SimpleNamespace(decision_eps=None, parity=diag), q, p, m, diag.dt)
    X = initial_state(lay, 0.0)
    W = np.zeros(lay.nW)
    sens = np.array(diag.monitored, dtype=np.int64)
    out = np.full((Y.shape[0], q), np.nan)
    flags = np.full(q, np.nan)
    parity_replay(Y, U, X, P, lay.I, W, sens, kalman_persistence(diag.T_d, diag.dt), t, out, flags)
    f_hat = out
    return ParityRun(t=t, f_hat=f_hat, flag_times=flags)
