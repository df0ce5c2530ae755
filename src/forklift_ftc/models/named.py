"""Named plants: the presets a scenario file may name (``plant = "paper"``) instead of writing a
``[plant]`` table, registered by the packages that build them.

The core (and the file reader :mod:`forklift_ftc.io.config`) knows no plant by name: a package on
top registers its presets with :func:`register_named_plant` when it is imported (the paper's
``"paper"``, ``"paper-phys"`` and ``"forklift"``: :mod:`forklift_ftc.paper.plant`), and the reader
looks them up with :func:`named_plant`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ..errors import ArgumentTypeError, ParameterError, UnknownNameError

__all__ = ["NamedPlant", "register_named_plant", "named_plant", "named_plants", "default_named_plant"]


@dataclass(frozen=True)
class NamedPlant:
    """A registered plant preset.

    Attributes
    ----------
    name : str
        What a scenario file writes (``plant = "<name>"``).
    build : callable
        ``build(**options) -> LinearPlant``; ``options`` the file's ``[<options_key>]`` table
        (none without an ``options_key``).
    options_key : str or None
        The top-level table of a scenario file that holds the build options (e.g. ``"forklift"``);
        a file gives it only with this plant.
    uncertainty : callable or None
        ``uncertainty(scale) -> Uncertainty``: the preset's model-error realisation for a file's
        ``uncertainty = <scale>``; None: the preset takes no scale.
    default_scale : float
        The scale a file that writes no ``uncertainty`` gets (0: no model error).
    monitored : tuple[str]
        The monitored sensors a file that writes no ``monitored`` gets.
    """

    name: str
    build: Callable
    options_key: str | None = None
    uncertainty: Callable | None = None
    default_scale: float = 0.0
    monitored: tuple = ()


#: name -> NamedPlant, in registration order
NAMED_PLANTS: dict = {}
_DEFAULT: list = []


def register_named_plant(name: str, build: Callable, *, options_key: str | None = None,
                         uncertainty: Callable | None = None, default_scale: float = 0.0, monitored=(),
                         default: bool = False) -> NamedPlant:
    """Register the plant preset ``name`` (see :class:`NamedPlant` for the fields); ``default``:
    the preset of a scenario file that names no plant.  Registering a name again replaces it."""
    if not isinstance(name, str) or not name:
        raise ArgumentTypeError(f"name must be a non-empty string, got {name!r}")
    if not callable(build):
        raise ArgumentTypeError(f"build must be callable, got {type(build).__name__}")
    if uncertainty is not None and not callable(uncertainty):
        raise ArgumentTypeError(f"uncertainty must be callable or None, got {type(uncertainty).__name__}")
    if default_scale and uncertainty is None:
        raise ParameterError(f"default_scale = {default_scale!r} needs an uncertainty realisation")
    entry = NamedPlant(name=name, build=build, options_key=options_key, uncertainty=uncertainty,
                       default_scale=float(default_scale), monitored=tuple(monitored))
    NAMED_PLANTS[name] = entry
    if default:
        _DEFAULT[:] = [name]
    return entry


def named_plants() -> tuple:
    """The registered names, in registration order."""
    return tuple(NAMED_PLANTS)


def named_plant(name: str) -> NamedPlant:
    """The registered preset ``name``; UnknownNameError naming the registered ones otherwise."""
    try:
        return NAMED_PLANTS[name]
    except (KeyError, TypeError):
        raise UnknownNameError(f"no named plant {name!r}; registered: {list(NAMED_PLANTS)}") from None


def default_named_plant() -> NamedPlant | None:
    """The preset registered with ``default=True`` (None when there is none)."""
    return NAMED_PLANTS.get(_DEFAULT[0]) if _DEFAULT else None
