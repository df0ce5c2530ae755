"""Frozen linear plant description (theory §1, §2)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validate import as_matrix, as_names, check_magnitude, index_of
from ..errors import ArgumentTypeError, DimensionError


@dataclass(frozen=True, eq=False)
class LinearPlant:
    """A continuous-time LTI plant ``x' = A x + B u``, ``y = C x + H theta (+ f)``.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix [1/s].
    B : array_like, shape (n, m)
        Input matrix.
    C : array_like, shape (p, n)
        Sensor matrix (one row per sensor).
    H : array_like, shape (p, d), optional
        Output-disturbance matrix; ``theta`` (d,) enters the sensors through it. Default: no
        disturbance (d = 0).  A 1-D array of length p is taken as one column.
    state_names, input_names, sensor_names : sequence of str, optional
        Signal names (defaults ``x1..``, ``u1..``, ``y1..``).
    name : str
        A label for reports.
    units : dict, optional
        Signal units for figures.
    design_preset : str or None
        Named design preset (``forklift_ftc.design.defaults.DESIGN_PRESETS``, e.g. ``"forklift"``,
        which the forklift and paper builders set): the design options left ``None`` take its
        tuned values.  ``None`` (default): they are derived from the plant (theory §4.7, §5.7).

    All matrices are validated once (shape, finiteness) and stored read-only.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    H: np.ndarray | None = None
    state_names: tuple[str, ...] | None = None
    input_names: tuple[str, ...] | None = None
    sensor_names: tuple[str, ...] | None = None
    name: str = "plant"
    units: dict = field(default_factory=dict)
    design_preset: str | None = None

    def __post_init__(self):
        A = as_matrix("A", self.A)
        n = A.shape[0]
        if A.shape != (n, n):
            raise DimensionError(f"A has shape {A.shape}, expected a square (n, n) matrix")
        if n == 0:
            raise DimensionError("A is empty: the plant needs at least one state")
        B = as_matrix("B", self.B, shape=(n, None), allow_vector=True)
        C = as_matrix("C", self.C, shape=(None, n))
        p = C.shape[0]
        if p == 0:
            raise DimensionError("C has no rows: the plant needs at least one sensor")
        if B.shape[1] == 0:
            raise DimensionError("B has no columns: the plant needs at least one input")
        if self.H is None:
            H = np.zeros((p, 0))
            H.setflags(write=False)
        else:
            H = as_matrix("H", self.H, shape=(p, None), allow_vector=True)
        for nm, M in (("A", A), ("B", B), ("C", C), ("H", H)):
            check_magnitude(nm, M)
        if not isinstance(self.name, str):
            raise ArgumentTypeError(f"name must be a string, got {type(self.name).__name__}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "state_names", as_names("state_names", self.state_names, count=n, default_prefix="x"))
        object.__setattr__(self, "input_names", as_names("input_names", self.input_names, count=B.shape[1], default_prefix="u"))
        object.__setattr__(self, "sensor_names", as_names("sensor_names", self.sensor_names, count=p, default_prefix="y"))
        object.__setattr__(self, "units", dict(self.units))
        if self.design_preset is not None and not isinstance(self.design_preset, str):
            raise ArgumentTypeError(f"design_preset must be a string or None, got {type(self.design_preset).__name__}")

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        """n, the number of states."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """m, the number of inputs."""
        return self.B.shape[1]

    @property
    def n_sensors(self) -> int:
        """p, the number of sensors."""
        return self.C.shape[0]

    @property
    def n_disturbances(self) -> int:
        """d, the number of output-disturbance channels (columns of H)."""
        return self.H.shape[1]

    # -- names ------------------------------------------------------------------------------
    def sensor_index(self, sensor) -> int:
        """0-based index of a sensor given by name or index."""
        return index_of("sensor", self.sensor_names, sensor)

    def state_index(self, state) -> int:
        """0-based index of a state given by name or index."""
        return index_of("state", self.state_names, state)

    def input_index(self, inp) -> int:
        """0-based index of an input given by name or index."""
        return index_of("input", self.input_names, inp)

    def replace(self, **changes) -> "LinearPlant":
        """A copy with some fields changed (validated again)."""
        fields = dict(A=self.A, B=self.B, C=self.C, H=self.H, state_names=self.state_names,
                      input_names=self.input_names, sensor_names=self.sensor_names, name=self.name,
                      units=self.units, design_preset=self.design_preset)
        if "C" in changes and "H" not in changes and self.H.shape[1] == 0:
            fields["H"] = None          # no disturbance: nothing to keep in shape with the new C
        fields.update(changes)
        return LinearPlant(**fields)

    # -- interop ----------------------------------------------------------------------------
    @classmethod
    def from_statespace(cls, sys, *, H=None, state_names=None, input_names=None, sensor_names=None,
                        name: str | None = None) -> "LinearPlant":
        """Build from a continuous-time ``control.StateSpace`` (D must be zero).

        Names default to the system's own signal labels.
        """
        try:
            A, B, C, D = (np.asarray(getattr(sys, k), dtype=float) for k in "ABCD")
        except AttributeError:
            raise ArgumentTypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}") from None
        dt = getattr(sys, "dt", 0)
        if dt not in (0, None):
            raise ArgumentTypeError(f"sys must be continuous-time (dt = 0), got dt = {dt}")
        if D.size and np.any(D != 0):
            raise DimensionError("sys.D must be zero: sensors with direct feed-through are not supported")
        return cls(A=A, B=B, C=C, H=H,
                   state_names=state_names or list(getattr(sys, "state_labels", None) or []) or None,
                   input_names=input_names or list(getattr(sys, "input_labels", None) or []) or None,
                   sensor_names=sensor_names or list(getattr(sys, "output_labels", None) or []) or None,
                   name=name or getattr(sys, "name", None) or "plant")

    def to_statespace(self):
        """The plant (A, B, C, 0) as a ``control.StateSpace`` with its signal names."""
        import control

        return control.ss(self.A, self.B, self.C, np.zeros((self.n_sensors, self.n_inputs)),
                          states=list(self.state_names), inputs=list(self.input_names),
                          outputs=list(self.sensor_names), name=self.name)

    def __repr__(self) -> str:
        return (f"LinearPlant(name={self.name!r}, n={self.n_states}, m={self.n_inputs}, "
                f"p={self.n_sensors}, d={self.n_disturbances}, sensors={list(self.sensor_names)})")


@dataclass(frozen=True, eq=False)
class Uncertainty:
    """Model error of the simulated truth: the plant runs with ``A + dA``, ``B + dB`` (theory §1.4).

    Parameters
    ----------
    dA : array_like, shape (n, n)
    dB : array_like, shape (n, m)
    """

    dA: np.ndarray
    dB: np.ndarray

    def __post_init__(self):
        dA = as_matrix("dA", self.dA)
        if dA.shape[0] != dA.shape[1]:
            raise DimensionError(f"dA has shape {dA.shape}, expected a square (n, n) matrix")
        dB = as_matrix("dB", self.dB, shape=(dA.shape[0], None), allow_vector=True)
        object.__setattr__(self, "dA", dA)
        object.__setattr__(self, "dB", dB)

    @classmethod
    def none(cls, plant: LinearPlant) -> "Uncertainty":
        """Zero model error for ``plant``."""
        return cls(np.zeros_like(plant.A), np.zeros_like(plant.B))

    def check(self, plant: LinearPlant) -> None:
        """Raise :class:`DimensionError` unless the shapes fit ``plant``."""
        if self.dA.shape != plant.A.shape:
            raise DimensionError(f"dA has shape {self.dA.shape}, expected {plant.A.shape} to match A")
        if self.dB.shape != plant.B.shape:
            raise DimensionError(f"dB has shape {self.dB.shape}, expected {plant.B.shape} to match B")
