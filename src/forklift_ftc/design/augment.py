"""Low-pass filter augmentation: sensor faults become pseudo-actuator faults (theory §3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import as_float
from ..errors import ParameterError
from ..models.plant import LinearPlant


@dataclass(frozen=True, eq=False)
class AugmentedSystem:
    """``xb' = Ab xb + Bb u + Hb theta + Fb f_S``, ``yb = Cb xb = z`` (theory §3).

    Attributes
    ----------
    Ab : ndarray (n+p, n+p)   ``[[A, 0], [a_f C, -a_f I]]``
    Bb : ndarray (n+p, m)     ``[B; 0]``
    Hb : ndarray (n+p, d)     ``[0; a_f H]``
    Fb : ndarray (n+p, q)     ``[0; a_f F_S]``
    Cb : ndarray (p, n+p)     ``[0 I]``
    FS : ndarray (p, q)       columns e_S(i) of the monitored sensors
    a_f : float               filter bandwidth [rad/s]
    monitored : tuple[int]    0-based monitored sensor indices S
    healthy : tuple[int]      the complement Hs (sensors assumed healthy)
    """

    Ab: np.ndarray
    Bb: np.ndarray
    Hb: np.ndarray
    Fb: np.ndarray
    Cb: np.ndarray
    FS: np.ndarray
    a_f: float
    monitored: tuple[int, ...]
    healthy: tuple[int, ...]


def resolve_monitored(plant: LinearPlant, monitored) -> tuple[int, ...]:
    """0-based indices of the monitored sensors (names or indices), validated."""
    if monitored is None:
        raise ParameterError("monitored must name at least one sensor")
    if isinstance(monitored, (str, int)):
        monitored = [monitored]
    idx = tuple(plant.sensor_index(s) for s in monitored)
    if not idx:
        raise ParameterError("monitored is empty: name at least one sensor to monitor")
    if len(set(idx)) != len(idx):
        raise ParameterError(f"monitored names a sensor twice: {list(monitored)}")
    return idx


def augment(plant: LinearPlant, monitored, *, a_f: float = 10.0) -> AugmentedSystem:
    """Filter all p outputs, ``z' = -a_f z + a_f y``, and build the augmented system (§3).

    Parameters
    ----------
    plant : LinearPlant
    monitored : sequence of str or int
        Sensors that get a fault channel (S); the others (Hs) are assumed healthy.
    a_f : float
        Filter bandwidth [rad/s], > 0.
    """
    a_f = as_float("a_f", a_f, low=0.0, low_open=True)
    S = resolve_monitored(plant, monitored)
    n, p, m, d = plant.n_states, plant.n_sensors, plant.n_inputs, plant.n_disturbances
    Hs = tuple(i for i in range(p) if i not in S)
    FS = np.zeros((p, len(S)))
    for j, i in enumerate(S):
        FS[i, j] = 1.0
    Ab = np.block([[plant.A, np.zeros((n, p))], [a_f * plant.C, -a_f * np.eye(p)]])
    Bb = np.vstack([plant.B, np.zeros((p, m))])
    Hb = np.vstack([np.zeros((n, d)), a_f * plant.H])
    Fb = np.vstack([np.zeros((n, len(S))), a_f * FS])
    Cb = np.hstack([np.zeros((p, n)), np.eye(p)])
    for arr in (Ab, Bb, Hb, Fb, Cb, FS):
        arr.setflags(write=False)
    return AugmentedSystem(Ab, Bb, Hb, Fb, Cb, FS, a_f, S, Hs)
