"""Forklift lateral / yaw / roll models from physical parameters (theory §1).

Two builders (the paper's printed matrices are in :mod:`forklift_ftc.paper.plant`):

* :func:`lateral_model` — the 4-state physical model ``M1 x' = M2 x + M3 delta`` (§1.1),
  states ``[gamma, beta, psi, p]``, input the steered-wheel angle ``delta`` [rad].
* :func:`forklift_plant` — the 6-state steer-by-wire model (§1.3) that adds the steering
  actuator, states ``[gamma, beta, psi, p, delta, delta_dot]``, input the normalised
  steering-motor current command.  The aligning-torque sign ``aligning_sign`` is +1 as printed
  (destabilising, open-loop eigenvalue +0.625) or -1 (physical, Hurwitz).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .._validate import as_float
from ..errors import ParameterError
from ..design.defaults import register_design_preset
from ..models.plant import LinearPlant

#: The forklift's tuned observer poles Lambda_o (theory §4.3): {-8, ..., -13}, with a_f = 10, kappa = 50.
DEFAULT_OBSERVER_POLES = (-8.0, -9.0, -10.0, -11.0, -12.0, -13.0)
#: Its controller poles (theory §5.5): reference model eig(A - B K0) and error eig(A_s - B K).
DEFAULT_REFERENCE_POLES = (-2.5, -3.0, -3.5, -3 + 4j, -3 - 4j, -25.0)
DEFAULT_ERROR_POLES = (-6.0, -7.0, -8.0, -6 + 4j, -6 - 4j, -40.0)
#: Its sliding surface (theory §5.3): S_s = [0 0 0 1 1 1], the sum of p, delta and delta_dot; and the tracked state.
DEFAULT_SURFACE = ((0.0, 0.0, 0.0, 1.0, 1.0, 1.0),)
register_design_preset("forklift", observer={"a_f": 10.0, "poles": DEFAULT_OBSERVER_POLES, "kappa": 50.0},
                       controller={"reference_poles": DEFAULT_REFERENCE_POLES, "error_poles": DEFAULT_ERROR_POLES,
                                   "Ss": DEFAULT_SURFACE, "tracked": ("delta",)})

#: State names of the 6-state steer-by-wire model.
SBW_STATES = ("gamma", "beta", "psi", "p", "delta", "delta_dot")
#: Units of the 6 states (and of the sensors measuring them, C = I).
SBW_UNITS = {"gamma": "rad/s", "beta": "rad", "psi": "rad", "p": "rad/s", "delta": "rad",
             "delta_dot": "rad/s", "u": "1 (normalised motor current)"}

#: Output-disturbance matrix of the truck (6x1): where theta enters the sensors (theory §1.4).
DEFAULT_H = np.array([[0.2], [0.02], [0.0], [0.04], [0.3], [0.0]])
DEFAULT_H.setflags(write=False)


@dataclass(frozen=True)
class ForkliftParams:
    """Physical parameters of the forklift (theory §1.2).

    Defaults are identified from the printed A by ``scripts/identify_forklift_params.py``
    (least squares, residual 5.1e-5 = the rounding of the printed digits) with M, Ms and v
    assumed; they reproduce the printed 6x6 A to < 1e-4.

    Attributes
    ----------
    M : float            total mass [kg] (assumed; no effect on A)
    Ms : float           sprung mass [kg] (assumed; only Ms*h is identifiable)
    h : float            roll-centre to CG height [m]
    a, b : float         CG to steered axle / to other axle [m]
    v : float            forward speed [m/s] (assumed 10 km/h)
    Ix, Iz, Ixz : float  roll / yaw inertia and product of inertia [kg m^2]
    k1, k2 : float       cornering stiffness of steered / other axle [N/rad] (positive)
    K_psi, C_psi : float roll stiffness [N m/rad] and roll damping [N m s/rad]
    R_f, R_r : float     roll-steer coefficients [rad/rad]
    g : float            gravity [m/s^2]
    steer_damping : float       B_st/J, steering-column damping over inertia [1/s]
    aligning_gain : float       t*k1/J, self-aligning torque gain over inertia [1/s^2]
    motor_gain : float          G_m/J, motor torque gain over inertia [rad/s^2 per unit u]
    """

    M: float = 5000.0
    Ms: float = 4500.0
    h: float = 0.286738447
    a: float = 1.20033683
    b: float = 0.600174496
    v: float = 10.0 / 3.6
    Ix: float = 1032.54757
    Iz: float = 2094.24174
    Ixz: float = 286.81761
    k1: float = 48757.9582
    k2: float = 31546.8697
    K_psi: float = 37678.8517
    C_psi: float = 1204.7466
    R_f: float = 0.0699293893
    R_r: float = 0.0499126319
    g: float = 9.81
    steer_damping: float = 1.8041
    aligning_gain: float = 7.6675
    motor_gain: float = 98.8506

    def __post_init__(self):
        positive = {"M", "Ms", "h", "a", "b", "v", "Ix", "Iz", "k1", "k2", "g", "motor_gain"}
        for f in fields(self):
            val = getattr(self, f.name)
            as_float(f.name, val, low=0.0 if f.name in positive else None,
                     low_open=f.name in positive)
        if self.Ms > self.M:
            raise ParameterError(f"Ms (sprung mass) must be <= M (total mass), got Ms = {self.Ms} > M = {self.M}")

    def replace(self, **changes) -> "ForkliftParams":
        """A copy with some parameters changed (validated again)."""
        vals = {f.name: getattr(self, f.name) for f in fields(self)}
        unknown = set(changes) - set(vals)
        if unknown:
            raise ParameterError(f"unknown forklift parameter(s) {sorted(unknown)}; known: {sorted(vals)}")
        vals.update(changes)
        return ForkliftParams(**vals)


def lateral_matrices(params: ForkliftParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The matrices ``M1, M2, M3`` of ``M1 x' = M2 x + M3 delta`` (theory §1.1, corrected M2(2,1)).

    Returns
    -------
    M1 : ndarray, shape (4, 4)
    M2 : ndarray, shape (4, 4)
    M3 : ndarray, shape (4, 1)
    """
    P = params
    Msh = P.Ms * P.h
    M1 = np.array([[0.0, P.M * P.v, 0.0, -Msh],
                   [P.Iz, 0.0, 0.0, -P.Ixz],
                   [-P.Ixz, -Msh * P.v, 0.0, P.Ix],
                   [0.0, 0.0, 1.0, 0.0]])
    M2 = np.array([[(P.b * P.k2 - P.a * P.k1) / P.v - P.M * P.v, -(P.k1 + P.k2), P.k1 * P.R_f + P.k2 * P.R_r, 0.0],
                   [-(P.a ** 2 * P.k1 + P.b ** 2 * P.k2) / P.v, P.b * P.k2 - P.a * P.k1,
                    P.a * P.k1 * P.R_f - P.b * P.k2 * P.R_r, 0.0],
                   [Msh * P.v, 0.0, Msh * P.g - P.K_psi, -P.C_psi],
                   [0.0, 0.0, 0.0, 1.0]])
    M3 = np.array([[P.k1], [P.a * P.k1], [0.0], [0.0]])
    return M1, M2, M3


def lateral_model(params: ForkliftParams | None = None) -> LinearPlant:
    """4-state lateral/yaw/roll model ``A4 = M1^-1 M2``, ``B4 = M1^-1 M3`` (theory §1.1).

    States ``[gamma, beta, psi, p]`` (rad/s, rad, rad, rad/s), input ``delta`` [rad], C = I4.
    """
    params = params or ForkliftParams()
    M1, M2, M3 = lateral_matrices(params)
    A4 = np.linalg.solve(M1, M2)
    B4 = np.linalg.solve(M1, M3)
    return LinearPlant(A=A4, B=B4, C=np.eye(4), state_names=SBW_STATES[:4], input_names=("delta",),
                       sensor_names=SBW_STATES[:4], name="forklift-lateral-4", units=SBW_UNITS)


def forklift_plant(params: ForkliftParams | None = None, *, aligning_sign: float = 1.0,
                   H=DEFAULT_H) -> LinearPlant:
    """6-state steer-by-wire model from physical parameters (theory §1.3).

    Rows 1-4 are ``[A4 | B4]``; row 5 is ``delta' = delta_dot``; row 6 the steering actuator
    ``delta'' = -steer_damping delta' + s aligning_gain (delta - beta - (a/v) gamma) + motor_gain u``.

    Parameters
    ----------
    params : ForkliftParams, optional
    aligning_sign : {+1, -1}
        ``s``: +1 reproduces the printed A (open-loop eigenvalue +0.625); -1 is the physical,
        restoring sign (Hurwitz ``A_phys``).
    H : array_like, shape (6, d), optional
        Output disturbance; default the paper's H (§1.4). ``None`` for no disturbance.

    Returns
    -------
    LinearPlant with n = 6, m = 1, p = 6 (C = I6), sensors named as the states.
    """
    if aligning_sign not in (1, -1, 1.0, -1.0):
        raise ParameterError(f"aligning_sign must be +1 (printed) or -1 (physical), got {aligning_sign!r}")
    params = params or ForkliftParams()
    lat = lateral_model(params)
    A = np.zeros((6, 6))
    A[:4, :4] = lat.A
    A[:4, 4] = lat.B[:, 0]
    A[4, 5] = 1.0
    s = float(aligning_sign)
    A[5, 0] = -s * params.aligning_gain * params.a / params.v
    A[5, 1] = -s * params.aligning_gain
    A[5, 4] = s * params.aligning_gain
    A[5, 5] = -params.steer_damping
    B = np.zeros((6, 1))
    B[5, 0] = params.motor_gain
    return LinearPlant(A=A, B=B, C=np.eye(6), H=H, state_names=SBW_STATES, input_names=("u",),
                       sensor_names=SBW_STATES, name="forklift-sbw" if s > 0 else "forklift-sbw-phys",
                       units=SBW_UNITS, design_preset="forklift")
