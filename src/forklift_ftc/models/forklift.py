"""Moved: the forklift models are in :mod:`forklift_ftc.forklift.model`, the paper's printed
model in :mod:`forklift_ftc.paper.plant` (this path forwards, with a DeprecationWarning)."""

from .._deprecated import renamed

__getattr__ = renamed("forklift_ftc.models.forklift", {
    **{k: "forklift_ftc.forklift.model" for k in ("SBW_STATES", "SBW_UNITS", "ForkliftParams", "lateral_matrices",
                                                 "lateral_model", "forklift_plant", "DEFAULT_H")},
    **{k: "forklift_ftc.paper.plant" for k in ("PAPER_A", "PAPER_B", "PAPER_H", "paper_plant", "paper_uncertainty")},
})
