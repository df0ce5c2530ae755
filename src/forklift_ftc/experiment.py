"""Moved to :mod:`forklift_ftc.paper.reproduce` (this path forwards, with a DeprecationWarning)."""

from ._deprecated import moved

__getattr__ = moved("forklift_ftc.experiment", "forklift_ftc.paper.reproduce")
