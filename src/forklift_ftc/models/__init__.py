"""Plant models: the generic :class:`LinearPlant` and the forklift builders (theory §1)."""

from .forklift import (PAPER_A, PAPER_B, PAPER_H, SBW_STATES, ForkliftParams, forklift_plant,
                       lateral_matrices, lateral_model, paper_plant, paper_uncertainty)
from .family import (LoadGeometry, UnstableOperatingPointWarning, axle_loads, critical_speed, family_plant,
                     forklift_family, forklift_params, understeer_gradient)
from .plant import LinearPlant, Uncertainty

__all__ = ["LinearPlant", "Uncertainty", "ForkliftParams", "forklift_plant", "lateral_model",
           "lateral_matrices", "paper_plant", "paper_uncertainty", "PAPER_A", "PAPER_B", "PAPER_H",
           "SBW_STATES", "LoadGeometry", "UnstableOperatingPointWarning", "axle_loads", "critical_speed",
           "family_plant", "forklift_family", "forklift_params", "understeer_gradient"]
