"""Linear plants from the control literature, each with its source: to try the library on a plant
of one's own kind, and the plants the any-plant tests and ``scripts/anyplant_sweep.py`` check the
design defaults on (theory §4.7, §5.7-§5.9).

Every builder returns a :class:`~forklift_ftc.models.plant.LinearPlant` in the source's units
(time in s), without a design preset, so every design option left unset is derived from the
plant.  ``LITERATURE_PLANTS`` maps a short name to its builder.
"""

from __future__ import annotations

import math

import numpy as np

from .._validate import as_float, as_int
from .plant import LinearPlant


def ctms_dc_motor() -> LinearPlant:
    """DC motor speed: University of Michigan "Control Tutorials for MATLAB and Simulink" (CTMS),
    DC Motor Speed: System Modeling (J = 0.01 kg m^2, b = 0.1 N m s, K = 0.01, R = 1 Ohm, L = 0.5 H).
    States speed [rad/s] and current [A], both measured; input voltage [V]."""
    J, b, K, R, L = 0.01, 0.1, 0.01, 1.0, 0.5
    return LinearPlant(A=[[-b / J, K / J], [-K / L, -R / L]], B=[[0.0], [1.0 / L]], C=np.eye(2),
                       state_names=("omega", "i"), input_names=("V",), sensor_names=("omega", "i"),
                       name="ctms-dc-motor")


def ctms_pitch() -> LinearPlant:
    """Longitudinal pitch dynamics of a Boeing commercial aircraft in cruise, CTMS "Aircraft Pitch:
    System Modeling": angle of attack alpha [rad], pitch rate q [rad/s], pitch angle theta [rad],
    all measured; elevator deflection [rad]."""
    return LinearPlant(A=[[-0.313, 56.7, 0.0], [-0.0139, -0.426, 0.0], [0.0, 56.7, 0.0]],
                       B=[[0.232], [0.0203], [0.0]], C=np.eye(3), state_names=("alpha", "q", "theta"),
                       input_names=("elevator",), sensor_names=("alpha", "q", "theta"), name="ctms-pitch")


def b747_lateral() -> LinearPlant:
    """Lateral dynamics of a Boeing 747 in cruise (Mach 0.8, 40 000 ft): G. F. Franklin, J. D. Powell
    and A. Emami-Naeini, "Feedback Control of Dynamic Systems", yaw-damper example (also MATLAB's
    "Yaw Damper Design for a 747 Jet Aircraft").  States sideslip beta, yaw rate r, roll rate p,
    bank angle phi (rad, rad/s), all measured; inputs rudder and aileron [rad]."""
    A = [[-0.0558, -0.9968, 0.0802, 0.0415], [0.5980, -0.1150, -0.0318, 0.0], [-3.0500, 0.3880, -0.4650, 0.0],
         [0.0, 0.0805, 1.0, 0.0]]
    B = [[0.0073, 0.0], [-0.4750, 0.0077], [0.1530, 0.1430], [0.0, 0.0]]
    return LinearPlant(A=A, B=B, C=np.eye(4), state_names=("beta", "r", "p", "phi"),
                       input_names=("rudder", "aileron"), sensor_names=("beta", "r", "p", "phi"),
                       name="b747-lateral")


def b747_lateral_heading() -> LinearPlant:
    """:func:`b747_lateral` with its heading psi [rad] as a fifth state (``psi' = r`` in level
    cruise, the kinematic relation of the same lateral equations); all five measured.  The heading
    integrator makes the yaw rate's steady state zero."""
    p = b747_lateral()
    A = np.zeros((5, 5))
    A[:4, :4] = p.A
    A[4, 1] = 1.0
    B = np.vstack([p.B, np.zeros((1, 2))])
    names = ("beta", "r", "p", "phi", "psi")
    return LinearPlant(A=A, B=B, C=np.eye(5), state_names=names, input_names=("rudder", "aileron"),
                       sensor_names=names, name="b747-lateral-heading")


def quadruple_tank(*, kc: float = 0.5) -> LinearPlant:
    """The quadruple-tank process of K. H. Johansson, "The quadruple-tank process: a multivariable
    laboratory process with an adjustable zero", IEEE Trans. Control Syst. Technol. 8(3), 2000,
    linearised at its minimum-phase operating point P- (A_i, a_i, k_c, h_i0, k_1,2, gamma_1,2 of
    Tables I-II).  Levels h1..h4 [cm], all four measured as ``y = kc h`` [V] (the paper measures
    two, with kc = 0.5 V/cm); pump voltages v1, v2 [V]."""
    kc = as_float("kc", kc, low=0.0, low_open=True)
    Ar, ar = (28.0, 32.0, 28.0, 32.0), (0.071, 0.057, 0.071, 0.057)
    h0, g = (12.4, 12.7, 1.8, 1.4), 981.0
    k1, k2, g1, g2 = 3.33, 3.35, 0.70, 0.60
    T = [Ar[i] / ar[i] * math.sqrt(2 * h0[i] / g) for i in range(4)]
    A = np.array([[-1 / T[0], 0, Ar[2] / (Ar[0] * T[2]), 0], [0, -1 / T[1], 0, Ar[3] / (Ar[1] * T[3])],
                  [0, 0, -1 / T[2], 0], [0, 0, 0, -1 / T[3]]])
    B = np.array([[g1 * k1 / Ar[0], 0], [0, g2 * k2 / Ar[1]], [0, (1 - g2) * k2 / Ar[2]], [(1 - g1) * k1 / Ar[3], 0]])
    return LinearPlant(A=A, B=B, C=kc * np.eye(4), state_names=("h1", "h2", "h3", "h4"), input_names=("v1", "v2"),
                       sensor_names=("y1", "y2", "y3", "y4"), name="quadruple-tank")


def ctms_pendulum() -> LinearPlant:
    """Inverted pendulum on a cart, CTMS "Inverted Pendulum: System Modeling" (M = 0.5 kg, m = 0.2 kg,
    b = 0.1 N s/m, I = 0.006 kg m^2, l = 0.3 m), linearised upright: unstable (+5.57 1/s).  Sensors
    cart position, angle and cart velocity (C is 3 x 4: the angular rate is not measured); force [N]."""
    M, m, b, I, g, l = 0.5, 0.2, 0.1, 0.006, 9.8, 0.3
    p = I * (M + m) + M * m * l ** 2
    A = [[0, 1, 0, 0], [0, -(I + m * l ** 2) * b / p, m ** 2 * g * l ** 2 / p, 0], [0, 0, 0, 1],
         [0, -m * l * b / p, m * g * l * (M + m) / p, 0]]
    B = [[0], [(I + m * l ** 2) / p], [0], [m * l / p]]
    C = [[1, 0, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0]]
    return LinearPlant(A=A, B=B, C=C, state_names=("x", "x_dot", "phi", "phi_dot"), input_names=("F",),
                       sensor_names=("x", "phi", "x_dot"), name="ctms-pendulum")


def helicopter() -> LinearPlant:
    """Longitudinal dynamics of a helicopter in forward flight (135 knots): K. S. Narendra and
    S. S. Tripathi, "Identification and optimization of aircraft dynamics", J. Aircraft 10(4), 1973;
    as used by L. H. Keel, S. P. Bhattacharyya and J. W. Howze, "Robust control with structured
    perturbations", IEEE Trans. Autom. Control 33(1), 1988.  Four states, all measured; two inputs."""
    A = [[-0.0366, 0.0271, 0.0188, -0.4555], [0.0482, -1.01, 0.0024, -4.0208], [0.1002, 0.3681, -0.707, 1.42],
         [0.0, 0.0, 1.0, 0.0]]
    B = [[0.4422, 0.1761], [3.5446, -7.5922], [-5.52, 4.49], [0.0, 0.0]]
    return LinearPlant(A=A, B=B, C=np.eye(4), state_names=("vx", "vz", "q", "theta"), input_names=("u1", "u2"),
                       sensor_names=("vx", "vz", "q", "theta"), name="helicopter")


def mass_chain(n_masses: int = 4, *, damping: float = 0.05) -> LinearPlant:
    """A chain of ``n_masses`` unit masses joined by unit springs, the first tied to the wall, each
    mass damped (``damping`` N s/m), the force on the last: the multi-mass generalisation of the
    two-mass benchmark of B. Wie and D. S. Bernstein, "Benchmark problems for robust control
    design", J. Guidance Control Dyn. 15(5), 1992.  States the positions q_i then the velocities
    v_i, all measured (2 n_masses states)."""
    n = as_int("n_masses", n_masses, low=1)
    c = as_float("damping", damping, low=0.0)
    Kmat = np.zeros((n, n))
    for i in range(n):
        Kmat[i, i] += 1.0
        if i + 1 < n:
            Kmat[i, i] += 1.0
            Kmat[i, i + 1] -= 1.0
            Kmat[i + 1, i] -= 1.0
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Kmat, -c * np.eye(n)]])
    B = np.zeros((2 * n, 1))
    B[2 * n - 1, 0] = 1.0
    names = tuple(f"q{i + 1}" for i in range(n)) + tuple(f"v{i + 1}" for i in range(n))
    return LinearPlant(A=A, B=B, C=np.eye(2 * n), state_names=names, input_names=("F",), sensor_names=names,
                       name=f"mass-chain-{n}")


#: short name -> builder (no arguments needed)
LITERATURE_PLANTS = {
    "dc-motor": ctms_dc_motor, "pitch": ctms_pitch, "b747": b747_lateral, "b747-heading": b747_lateral_heading,
    "quadruple-tank": quadruple_tank, "pendulum": ctms_pendulum, "helicopter": helicopter, "mass-chain": mass_chain,
}
