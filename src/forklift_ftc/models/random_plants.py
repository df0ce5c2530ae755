"""Seeded random linear plants: the plants the any-plant sweep checks the design defaults on
(theory §4.7, §5.7-§5.9; ``forklift_ftc.anyplant``, ``scripts/anyplant_sweep.py``).

:func:`random_plant` draws one plant from a ``numpy.random.Generator``:

* **states** n = 2..10 and **inputs** m = 1..min(3, n), ``B`` dense normal;
* **modes** (the eigenvalues of A): the fastest natural frequency ``omega_f`` log-uniform in
  0.1..30 rad/s, the others log-uniform between ``omega_f / R`` and ``omega_f`` with the spread
  ``R`` log-uniform in 1..1000; each mode is, by draw, a stable real pole, an unstable real pole
  (growth up to ``omega_f / 2``), a well-damped pair (damping 0.3-0.9), a lightly damped pair
  (damping 0.005-0.05), an unstable oscillation (damping -0.05..-0.005) or an integrator;
  ``A = V Lambda V^-1`` with ``Lambda`` their real block form and ``V`` a random basis of
  condition number below 100 (redrawn until it is);
* **sensors** p = n (a square C: the corrected-measurement FTC of theory §5.1) a third of the
  time, else p uniform in 1..n + 2: each row a state measured directly or a dense combination of
  states (half each), and where p >= 3, with probability one half, one or two rows replaced by a
  combination of two other rows (redundant sensors); rows beyond n are redundant anyway;
* **state units**: with probability 3/4 a diagonal scaling ``x -> S x`` with ``log10 S_i``
  uniform in -4..4 (``A -> S A S^-1``, ``B -> S B``, ``C -> C S^-1``: the outputs keep their
  units, the state units span up to eight decades);
* **sample time** ``dt = clip(r / omega_f, 1e-4, 1e-2)`` with ``r`` log-uniform in 0.001..0.02:
  between 300 and 6000 samples per radian of the fastest mode, as a digital loop for that plant
  would be sampled; the clip to 1e-4..1e-2 s then gives slow plants oversampling and fast
  plants a sample time near the observer's cap (``omega_cap = 0.04 / dt``, theory §4.7), so both
  regimes of the rule occur.

Each plant's ``name`` records its seed and index; the draw depends only on the generator, so a
seed reproduces the same plants on every machine (NumPy's PCG64 stream and its documented
normal / uniform transforms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import as_int
from .plant import LinearPlant

#: mode kinds and their draw probabilities (module text)
MODE_KINDS = {"stable real": 0.25, "unstable real": 0.12, "damped pair": 0.25, "lightly damped pair": 0.2,
              "unstable oscillation": 0.06, "integrator": 0.12}


@dataclass(frozen=True)
class RandomPlant:
    """One drawn plant and what was drawn.

    Attributes
    ----------
    plant : LinearPlant
    dt : float                 sample time [s] (module text)
    scaling : ndarray (n,)     the state scaling ``S`` applied (ones where none)
    modes : tuple of str       the kind of each mode (one entry per real pole or pair)
    redundant : tuple of int   0-based sensor rows drawn as combinations of other rows
    """

    plant: LinearPlant
    dt: float
    scaling: np.ndarray
    modes: tuple
    redundant: tuple


def _modes(rng, n: int):
    """Eigenvalues (conjugate-closed, n of them) and the kinds drawn."""
    w_fast = 10.0 ** rng.uniform(-1.0, np.log10(30.0))
    spread = 10.0 ** rng.uniform(0.0, 3.0)
    kinds = list(MODE_KINDS)
    prob = np.array([MODE_KINDS[k] for k in kinds])
    ev, names = [], []
    first = True
    while len(ev) < n:
        w = w_fast if first else w_fast / spread ** rng.uniform(0.0, 1.0)
        kind = kinds[int(rng.choice(len(kinds), p=prob / prob.sum()))]
        if n - len(ev) == 1 and kind.endswith(("pair", "oscillation")):
            kind = "stable real"
        if first and kind == "integrator":                  # the fastest mode sets the time scale
            kind = "stable real"
        first = False
        if kind == "stable real":
            ev.append(-w)
        elif kind == "unstable real":
            ev.append(min(w, 0.5 * w_fast))
        elif kind == "integrator":
            ev.append(0.0)
        else:
            z = {"damped pair": rng.uniform(0.3, 0.9), "lightly damped pair": rng.uniform(0.005, 0.05),
                 "unstable oscillation": -rng.uniform(0.005, 0.05)}[kind]
            ev += [complex(-z * w, w * np.sqrt(1 - z * z)), complex(-z * w, -w * np.sqrt(1 - z * z))]
        names.append(kind)
    return ev, tuple(names)


def _real_block(ev) -> np.ndarray:
    """The real block-diagonal form of a conjugate-closed list (pairs adjacent, upper first)."""
    n = len(ev)
    Lam = np.zeros((n, n))
    i = 0
    while i < n:
        z = complex(ev[i])
        if z.imag == 0.0:
            Lam[i, i] = z.real
            i += 1
        else:
            Lam[i:i + 2, i:i + 2] = [[z.real, z.imag], [-z.imag, z.real]]
            i += 2
    return Lam


def random_plant(rng: np.random.Generator, *, name: str = "random") -> RandomPlant:
    """Draw one plant (module text).

    Parameters
    ----------
    rng : numpy.random.Generator
    name : str
        The plant's name.

    Returns
    -------
    RandomPlant
    """
    n = int(rng.integers(2, 11))
    m = int(rng.integers(1, min(3, n) + 1))
    ev, kinds = _modes(rng, n)
    Lam = _real_block(ev)
    while True:
        V = rng.standard_normal((n, n))
        if np.linalg.cond(V) < 100.0:
            break
    A = V @ Lam @ np.linalg.inv(V)
    B = rng.standard_normal((n, m))
    # p = n (every state measured, C square: the corrected-measurement FTC of theory §5.1) a third
    # of the time, else uniform in 1..n + 2
    p = n if rng.uniform() < 1 / 3 else int(rng.integers(1, n + 3))
    rows = []
    for _ in range(p):
        if rng.uniform() < 0.5:
            rows.append(np.eye(n)[int(rng.integers(n))])
        else:
            rows.append(rng.standard_normal(n))
    C = np.array(rows)
    redundant = []
    if p >= 3 and rng.uniform() < 0.5:
        for r in rng.choice(p, size=int(rng.integers(1, min(2, p - 2) + 1)), replace=False):
            others = [k for k in range(p) if k != r and k not in redundant]
            i, j = rng.choice(others, size=2, replace=False)
            C[r] = rng.uniform(0.3, 2.0) * C[i] + rng.uniform(-2.0, 2.0) * C[j]
            redundant.append(int(r))
    S = 10.0 ** rng.uniform(-4.0, 4.0, n) if rng.uniform() < 0.75 else np.ones(n)
    A = A * S[:, None] / S[None, :]
    B = B * S[:, None]
    C = C / S[None, :]
    w_fast = float(np.abs(np.asarray(ev)).max())
    dt = float(np.clip(10.0 ** rng.uniform(-3.0, np.log10(0.02)) / w_fast, 1e-4, 1e-2))
    plant = LinearPlant(A=A, B=B, C=C, state_names=tuple(f"x{i + 1}" for i in range(n)),
                        input_names=tuple(f"u{j + 1}" for j in range(m)),
                        sensor_names=tuple(f"y{k + 1}" for k in range(p)), name=name)
    return RandomPlant(plant=plant, dt=dt, scaling=S, modes=kinds, redundant=tuple(sorted(redundant)))


def random_plants(seed: int, count: int) -> list[RandomPlant]:
    """``count`` plants drawn from ``numpy.random.default_rng(seed)``, named ``random-<seed>-<k>``."""
    seed = as_int("seed", seed, low=0)
    count = as_int("count", count, low=0)
    rng = np.random.default_rng(seed)
    return [random_plant(rng, name=f"random-{seed}-{k}") for k in range(count)]
