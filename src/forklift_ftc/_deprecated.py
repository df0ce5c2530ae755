"""Old import paths kept for one release: they forward to the new module with a DeprecationWarning."""

from __future__ import annotations

import importlib
import warnings


def moved(old: str, new: str):
    """A module ``__getattr__`` for ``old`` that forwards every name to module ``new``."""

    def __getattr__(name):
        if name.startswith("__"):
            raise AttributeError(name)
        mod = importlib.import_module(new)
        try:
            value = getattr(mod, name)
        except AttributeError:
            raise AttributeError(f"module {old!r} has no attribute {name!r}") from None
        warnings.warn(f"{old}.{name} moved to {new}.{name}; the old path goes in the next release",
                      DeprecationWarning, stacklevel=2)
        return value

    return __getattr__


def renamed(old: str, table: dict):
    """A module ``__getattr__`` for ``old`` that forwards the names in ``table`` (name -> new module)."""

    def __getattr__(name):
        if name not in table:
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        new = table[name]
        warnings.warn(f"{old}.{name} moved to {new}.{name}; the old name goes in the next release",
                      DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(new), name)

    return __getattr__
