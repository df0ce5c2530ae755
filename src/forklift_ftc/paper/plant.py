"""The paper's printed 6-state steer-by-wire model and its ΔA, ΔB realisation (theory §1.3, §1.4).

:func:`paper_plant` gives the printed matrices exactly (``physical=True``: with the restoring
aligning-torque sign); :func:`paper_uncertainty` the ΔA, ΔB of §1.4.
"""

from __future__ import annotations

import numpy as np

from .._validate import as_float
from ..forklift.model import DEFAULT_H, SBW_STATES, SBW_UNITS, ForkliftParams, forklift_plant
from ..models.named import register_named_plant
from ..models.plant import LinearPlant, Uncertainty

#: Printed 6x6 state matrix of the paper (its Section V), states SBW_STATES.
PAPER_A = np.array([
    [-15.6271, -24.3286, -3.3306, -0.2499, 32.2186, 0.0],
    [-3.1099, -9.4608, -2.9200, -0.1695, 6.4088, 0.0],
    [0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
    [-11.6650, -39.5987, -35.2933, -1.8246, 31.1961, 0.0],
    [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    [-3.3133, -7.6675, 0.0, 0.0, 7.6675, -1.8041],
])
PAPER_A.setflags(write=False)
#: Printed input matrix, 98.8506 e6.
PAPER_B = np.array([[0.0], [0.0], [0.0], [0.0], [0.0], [98.8506]])
PAPER_B.setflags(write=False)
#: Output-disturbance matrix of §1.4 (6x1), the truck's (``forklift.model.DEFAULT_H``).
PAPER_H = DEFAULT_H


def paper_plant(*, physical: bool = False, H=PAPER_H) -> LinearPlant:
    """The paper's printed 6-state model exactly (theory §1.3), with H of §1.4.

    Parameters
    ----------
    physical : bool
        If True, return ``A_phys``: the printed A with the restoring aligning-torque sign in row 6
        (row 6 columns gamma, beta, delta negated), which is Hurwitz.
    H : array_like, shape (6, d), optional
        Output disturbance matrix (default the paper's).
    """
    A = PAPER_A.copy()
    if physical:
        A[5, [0, 1, 4]] *= -1.0
    return LinearPlant(A=A, B=PAPER_B, C=np.eye(6), H=H, state_names=SBW_STATES, input_names=("u",),
                       sensor_names=SBW_STATES, name="paper-phys" if physical else "paper",
                       units=SBW_UNITS, design_preset="forklift")


def paper_uncertainty(scale: float = 0.1) -> Uncertainty:
    """ΔA = scale diag(1,-1,0,1,0,0), ΔB = scale e6 (theory §1.4; ||ΔA|| = ||ΔB|| = scale)."""
    scale = as_float("scale", scale)
    return Uncertainty(dA=scale * np.diag([1.0, -1.0, 0.0, 1.0, 0.0, 0.0]),
                       dB=scale * np.array([[0.0], [0.0], [0.0], [0.0], [0.0], [1.0]]))


def _forklift_preset(**options) -> LinearPlant:
    """The forklift of a scenario file's ``plant = "forklift"``: ``ForkliftParams`` overrides and
    ``aligning_sign`` from its ``[forklift]`` table."""
    sign = options.pop("aligning_sign", 1)
    return forklift_plant(ForkliftParams().replace(**options), aligning_sign=sign)


# The named plants of a scenario file (io.config), each with the ΔA, ΔB realisation of §1.4 for its
# ``uncertainty = <scale>`` (default 0.1) and the monitored set S = {gamma, p, delta} of §2.  The
# forklift preset is registered here, not in forklift_ftc.forklift, because its model error is this
# realisation.
for _name, _build, _key in (("paper", paper_plant, None), ("paper-phys", lambda: paper_plant(physical=True), None),
                            ("forklift", _forklift_preset, "forklift")):
    register_named_plant(_name, _build, options_key=_key, uncertainty=paper_uncertainty, default_scale=0.1,
                         monitored=("gamma", "p", "delta"), default=_name == "paper")
del _name, _build, _key
