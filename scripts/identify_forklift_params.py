"""Identify the ForkliftParams defaults from the paper's printed A (theory §1.2).

M = 5000 kg, Ms = 4500 kg and v = 10 km/h are assumed (A depends only on per-mass ratios, Ms*h and
one length scale); the other 12 parameters are fitted by least squares to rows gamma, beta, p
(columns 1-5) of the printed 6x6 A, starting from the rounded values of theory §1.2.

Run: ``.venv/bin/python scripts/identify_forklift_params.py`` -> prints the fitted values and the
max residual (5.1e-5, the rounding of the printed 4-decimal digits).
"""

import numpy as np
from scipy.optimize import least_squares

from forklift_ftc.forklift import ForkliftParams, lateral_model
from forklift_ftc.paper import PAPER_A

NAMES = ("h", "a", "b", "Ix", "Iz", "Ixz", "k1", "k2", "K_psi", "C_psi", "R_f", "R_r")
START = (0.2867, 1.2, 0.6, 1032, 2093, 286.7, 48744, 31538, 37661, 1204, 0.0699, 0.0499)  # theory §1.2


def residual(scale):
    p = ForkliftParams(**dict(zip(NAMES, np.multiply(scale, START))))
    lat = lateral_model(p)
    rows = [0, 1, 3]
    return np.concatenate([(lat.A - PAPER_A[:4, :4])[rows].ravel(), (lat.B[:, 0] - PAPER_A[:4, 4])[rows]])


def main():
    sol = least_squares(residual, np.ones(len(NAMES)), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    for name, val in zip(NAMES, sol.x * np.array(START)):
        print(f"{name} = {val:.9g}")
    print(f"max residual = {np.abs(sol.fun).max():.3g}")


if __name__ == "__main__":
    main()
