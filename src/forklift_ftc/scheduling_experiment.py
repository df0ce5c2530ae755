"""Moved to :mod:`forklift_ftc.paper.scheduling` (this path forwards, with a DeprecationWarning)."""

from ._deprecated import moved

__getattr__ = moved("forklift_ftc.scheduling_experiment", "forklift_ftc.paper.scheduling")
