"""Moved to :mod:`forklift_ftc.forklift.family` (this path forwards, with a DeprecationWarning)."""

from .._deprecated import moved

__getattr__ = moved("forklift_ftc.models.family", "forklift_ftc.forklift.family")
