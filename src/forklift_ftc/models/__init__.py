"""The generic plant: :class:`LinearPlant` and its model error :class:`Uncertainty` (theory §1).

The forklift models are in :mod:`forklift_ftc.forklift`, the paper's printed model in
:mod:`forklift_ftc.paper` (their old names here forward, with a DeprecationWarning).
"""

from .._deprecated import renamed
from .plant import LinearPlant, Uncertainty

__all__ = ["LinearPlant", "Uncertainty"]

__getattr__ = renamed(__name__, {
    **{k: "forklift_ftc.forklift" for k in ("ForkliftParams", "forklift_plant", "lateral_model", "lateral_matrices",
                                            "SBW_STATES", "LoadGeometry", "UnstableOperatingPointWarning",
                                            "axle_loads", "critical_speed", "family_plant", "forklift_family",
                                            "forklift_params", "understeer_gradient")},
    **{k: "forklift_ftc.paper" for k in ("PAPER_A", "PAPER_B", "PAPER_H", "paper_plant", "paper_uncertainty")},
})
