"""Moved to :mod:`forklift_ftc.forklift.schedule` (this path forwards, with a DeprecationWarning)."""

from .._deprecated import moved

__getattr__ = moved("forklift_ftc.design.schedule", "forklift_ftc.forklift.schedule")
