"""The baseline a user would otherwise pick: a Kalman filter with sensor-bias states and a test on
the bias estimates (theory §4.10).

The plant is discretised exactly for the sample time ``dt`` (input held, as the observer's model of
§6) and augmented with one random-walk bias per monitored sensor::

    x_{k+1} = Ad x_k + Bd u_k + w_k,      b_{k+1} = b_k + w_b,k
    y_k - H theta_k = C x_k + F_S b_k + v_k

with ``cov(w) = sigma_xi^2 dt I`` on the rows the model error may occupy (the model error
``xi = dA x + dB u`` taken as white process noise of level ``sigma_xi = r_A x_ref + r_B u_ref``
from the uncertainty set's radii), ``cov(w_b) = bias_rate^2 dt I`` and ``cov(v) = max(noise_sd,
noise_floor)^2 I``.  The steady-state gain comes from the discrete Riccati equation; the filter
runs in its update form (``x_{k|k} = x_{k|k-1} + K (y_k - Ca x_{k|k-1})``).  The decision: sensor
i is flagged when ``|b_i|`` (the bias estimate) stays above ``h_i = max(J, n_sigma sigma_b,i)`` for
``T_d`` (``sigma_b,i``: the steady-state standard deviation of its estimate under the model), the
same persistence and latching as the observer's (§4.6); a NaN sample of a sensor skips that row's
update and counts as above the threshold (a dropout, as the observer flags it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validate import as_float
from ..errors import ArgumentTypeError, DesignError
from ..models.discrete import zoh
from ..models.plant import LinearPlant
from .augment import resolve_monitored
from .report import Check, DesignReport


@dataclass(frozen=True, eq=False)
class KalmanDiagnoser:
    """A designed Kalman bias diagnoser (theory §4.10); frozen.

    Attributes
    ----------
    plant : LinearPlant
    monitored : tuple[int]     monitored sensor indices (one bias state each)
    dt : float                 sample time [s]
    Aa : ndarray (n+q, n+q)    augmented transition ``[[Ad, 0], [0, I]]``
    Ba : ndarray (n+q, m)      ``[Bd; 0]``
    Ca : ndarray (p, n+q)      ``[C, F_S]``
    K : ndarray (n+q, p)       steady-state Kalman gain (update form)
    Q, R : ndarray             process and measurement covariances the gain was designed for
    sigma_b : ndarray (q,)     steady-state standard deviation of the bias estimates [sensor unit]
    h : ndarray (q,)           decision thresholds ``max(J, n_sigma sigma_b)`` [sensor unit]
    J, T_d, n_sigma : float
    report : DesignReport
    """

    plant: LinearPlant
    monitored: tuple
    dt: float
    Aa: np.ndarray
    Ba: np.ndarray
    Ca: np.ndarray
    K: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    sigma_b: np.ndarray
    h: np.ndarray
    J: float
    T_d: float
    n_sigma: float
    report: DesignReport

    @property
    def monitored_names(self) -> tuple:
        return tuple(self.plant.sensor_names[i] for i in self.monitored)


def design_kalman_diagnoser(plant: LinearPlant, monitored, *, dt: float, uncertainty=None, J: float = 0.02,
                            T_d: float = 0.02, n_sigma: float = 4.0, x_ref: float = 1.0, u_ref: float = 1.0,
                            bias_rate: float = 1.0, noise_floor: float = 1e-3) -> KalmanDiagnoser:
    """Design the Kalman bias diagnoser of theory §4.10.

    Parameters
    ----------
    plant : LinearPlant
    monitored : sequence of sensor names/indices
        Sensors that get a bias state (the others are trusted, as the observer's healthy set).
    dt : float
        Sample time [s] the filter runs at.
    uncertainty : UncertaintySet, dict or None
        Radii and rows of the model error and the noise bound (as the observer's threshold, §4.8);
        None: no model error, noise at ``noise_floor``.
    J, T_d : float
        Floor of the thresholds [sensor unit] and the persistence [s].
    n_sigma : float
        Thresholds in standard deviations of the bias estimates.
    x_ref, u_ref : float
        Typical ``||x||`` and ``||u||`` that turn the radii into a process-noise level.
    bias_rate : float
        Random-walk intensity of the bias states [sensor unit / sqrt(s)]: how fast a bias may move.
    noise_floor : float
        Smallest sensor-noise standard deviation assumed [sensor unit] (a noise-free model makes
        the Riccati equation singular).
    """
    from .observer import _uncertainty_option
    from .thresholds import UncertaintySet

    if not isinstance(plant, LinearPlant):
        raise ArgumentTypeError(f"plant must be a LinearPlant, got {type(plant).__name__}")
    S = resolve_monitored(plant, monitored)
    dt = as_float("dt", dt, low=0.0, low_open=True)
    J = as_float("J", J, low=0.0)
    T_d = as_float("T_d", T_d, low=0.0)
    n_sigma = as_float("n_sigma", n_sigma, low=0.0)
    x_ref = as_float("x_ref", x_ref, low=0.0)
    u_ref = as_float("u_ref", u_ref, low=0.0)
    bias_rate = as_float("bias_rate", bias_rate, low=0.0, low_open=True)
    noise_floor = as_float("noise_floor", noise_floor, low=0.0, low_open=True)
    unc = (_uncertainty_option(uncertainty) or UncertaintySet()).as_ball()   # sampled plants: their ball
    n, m, p, q = plant.n_states, plant.n_inputs, plant.n_sensors, len(S)
    Ad, Bd = zoh(plant.A, plant.B, dt)
    FS = np.zeros((p, q))
    FS[list(S), np.arange(q)] = 1.0
    Aa = np.block([[Ad, np.zeros((n, q))], [np.zeros((q, n)), np.eye(q)]])
    Ba = np.vstack([Bd, np.zeros((q, m))])
    Ca = np.hstack([plant.C, FS])
    sig_xi = unc.dA_radius * x_ref + unc.dB_radius * u_ref
    rows = sorted(set(unc.rows(plant, "A")) | set(unc.rows(plant, "B")))
    qx = np.zeros(n)
    qx[rows] = sig_xi ** 2 * dt
    qx = np.maximum(qx, 1e-12 * max(1.0, float(np.abs(Bd).max()) ** 2))   # keeps the Riccati equation regular
    Q = np.diag(np.concatenate([qx, np.full(q, bias_rate ** 2 * dt)]))
    sd = np.maximum(unc.noise_vector(plant), noise_floor)
    R = np.diag(sd ** 2)
    import scipy.linalg as sla

    try:
        Pp = sla.solve_discrete_are(Aa.T, Ca.T, Q, R)                  # prior covariance
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"Kalman diagnoser: the discrete Riccati equation has no stabilising solution ({exc}); "
                          "the biases of the monitored sensors must be observable from all sensors "
                          "(check_existence)", condition="Kalman Riccati") from None
    Sinn = Ca @ Pp @ Ca.T + R
    K = np.linalg.solve(Sinn, Ca @ Pp).T                              # (n+q, p)
    Pu = (np.eye(n + q) - K @ Ca) @ Pp                                # posterior covariance
    Pu = 0.5 * (Pu + Pu.T)
    sigma_b = np.sqrt(np.maximum(np.diag(Pu)[n:], 0.0))
    h = np.maximum(J, n_sigma * sigma_b)
    # contract: the Riccati residual and a stable filter
    res = Aa @ (Pp - Pp @ Ca.T @ np.linalg.solve(Sinn, Ca @ Pp)) @ Aa.T + Q - Pp
    rel = float(np.linalg.norm(res) / max(1.0, np.linalg.norm(Pp)))
    rho = float(np.abs(np.linalg.eigvals((np.eye(n + q) - K @ Ca) @ Aa)).max())
    checks = (Check("discrete Riccati equation", rel <= 1e-8, rel, "||residual|| <= 1e-8 ||P||", "§4.10"),
              Check("filter stable: rho((I - K Ca) Aa) < 1", rho < 1.0, rho, "< 1", "§4.10"))
    if not all(c.passed for c in checks):
        raise DesignError(f"Kalman diagnoser: {'; '.join(f'{c.name}: {c.value:.3g}' for c in checks if not c.passed)}",
                          condition="Kalman contract")
    report = DesignReport(title=f"Kalman bias diagnoser for {plant.name}, monitored "
                                f"{[plant.sensor_names[i] for i in S]}", checks=checks,
                          quantities={"dt": dt, "sigma_xi": sig_xi, "model_error_rows": rows,
                                      "bias_rate": bias_rate, "noise_sd": sd, "sigma_b": sigma_b, "h": h,
                                      "spectral_radius": rho, "norm_K": float(np.linalg.norm(K, 2))})
    for arr in (Aa, Ba, Ca, K, Q, R, sigma_b, h):
        arr.setflags(write=False)
    return KalmanDiagnoser(plant=plant, monitored=S, dt=dt, Aa=Aa, Ba=Ba, Ca=Ca, K=K, Q=Q, R=R, sigma_b=sigma_b,
                           h=h, J=J, T_d=T_d, n_sigma=n_sigma, report=report)


def kalman_persistence(T_d: float, dt: float) -> int:
    """Persistence in samples (``round(T_d / dt)``)."""
    return int(math.floor(T_d / dt + 0.5))


from .._deprecated import renamed as _renamed  # noqa: E402  (the run over a log moved to the run-time side)

__getattr__ = _renamed(__name__, {k: "forklift_ftc.sim.diagnosers" for k in (
    "KalmanRun", "run_kalman", "log_arrays")})
