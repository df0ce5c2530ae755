"""Exact parity relations: sensor-fault reconstructions that no model error in the set reaches
(theory §4.12).

A state row ``i`` that the uncertainty set leaves exact (no sampled plant and no ball touches row
``i`` of ``dA`` or ``dB``) is a relation between measured signals when every state it involves is
measured directly by a sensor (a row of ``C`` with a single non-zero entry)::

    x_i' = sum_l A_il x_l + B_i u        (the same for every plant of the set)

Integrated over one sample with the trapezoidal rule (the input held over the sample, as the
simulation and the ZOH model hold it), with ``y_l`` the reading of the sensor of ``x_l`` less its
known output disturbance ``(H theta)_l``::

    e_k = y_i[k] - y_i[k-1] - dt/2 sum_l A_il (y_l[k] + y_l[k-1]) - dt B_i u[k-1]

is zero for every plant of the set up to the rule's error (``dt^3/12`` times the second
derivative of the row's right-hand side) and the sensor noise.  A fault ``f_j`` on one of the
relation's sensors enters ``e`` as

* ``-A_ij dt f_j`` when ``j`` is a regressor of the row (``j != i``): the channel's
  reconstruction is ``g_k = -e_k / (A_ij dt)``;
* ``f_i[k] - f_i[k-1]`` (to first order in ``dt``) when ``j = i``, the differentiated state: the
  reconstruction is the leaky sum ``g_k = lam g_{k-1} + e_k``, ``lam = exp(-b dt)``, which is
  ``f_i`` for changes faster than ``b`` (a bias decays as ``exp(-b t)``, a drift's reconstruction
  tends to ``rate / b``).

``g`` is then smoothed by two first-order low-pass stages of bandwidth ``a`` (discretised
exactly for a held input): ``f_hat_j``, with unit gain at DC from ``f_j`` in the first case.  A
relation serves a monitored sensor ``j`` when all its other sensors are healthy (not monitored), so
that its residual is the structure of a single fault.  The threshold is ``J_j = floor + n_sigma
std_j`` with ``std_j`` the exact standard deviation of ``f_hat_j`` under white noise of the set's
``noise_sd`` on every sensor (from the impulse responses of this very recursion).  The bandwidth
is the widest in ``[a_min, a_max]`` whose noise level ``n_sigma std_j`` stays below the floor:
what the floor allows, no more.

The decision is the observer's (theory §4.6): ``|f_hat_j| > J_j`` held for ``T_d``, latched; a
NaN reading of the relation's monitored sensor counts as above the threshold (a dropout), and a
sample with a NaN in any of its sensors leaves the recursion as it is.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._validate import as_float, as_int
from ..errors import ArgumentTypeError, DesignError, ParameterError
from ..models.plant import LinearPlant
from .augment import resolve_monitored
from .report import Check, DesignReport

#: bandwidth range of the smoothing stages [rad/s] as multiples of 1/dt (upper) and absolute (lower)
A_MAX_DT = 0.25
A_MIN = 1.0
#: impulse responses are summed until the slowest pole has decayed to this fraction
DECAY = 1e-10


@dataclass(frozen=True, eq=False)
class ParityRelation:
    """One exact relation and the channel it reconstructs.

    Attributes
    ----------
    row : int                  the exact state row ``i``
    channel : int              index in ``monitored`` of the sensor it reconstructs
    sensor : int               that sensor's index
    own : bool                 True when that sensor measures ``x_i`` itself (leaky sum)
    F0, F1 : ndarray (p,)      ``e_k = F0 . y[k] + F1 . y[k-1] + G . u[k-1]``
    G : ndarray (m,)
    gain : float               ``g`` per unit of ``e``: ``-1 / (A_ij dt)``, or 1 for the own row
    lam : float                leak of the sum (0 for a regressor channel)
    a : float                  bandwidth of the smoothing stages [rad/s]
    eps : float                ``exp(-a dt)``
    std : float                standard deviation of ``f_hat`` from the noise [sensor unit]
    sensors : tuple[int]       the relation's sensors
    warm : int                 warm-up [samples] after a (re)start before the relation decides
    """

    row: int
    channel: int
    sensor: int
    own: bool
    F0: np.ndarray
    F1: np.ndarray
    G: np.ndarray
    gain: float
    lam: float
    a: float
    eps: float
    std: float
    sensors: tuple
    warm: int = 0


@dataclass(frozen=True, eq=False)
class ParityDiagnoser:
    """Exact parity relations for the monitored sensors that have one (theory §4.12); frozen.

    Attributes
    ----------
    plant : LinearPlant
    monitored : tuple[int]          monitored sensor indices
    dt : float                      sample time [s]
    relations : tuple               per monitored channel a :class:`ParityRelation` or None
    h : ndarray (q,)                thresholds ``floor + n_sigma std`` [sensor unit] (NaN: no relation)
    J, T_d, n_sigma, leak : float
    report : DesignReport
    """

    plant: LinearPlant
    monitored: tuple
    dt: float
    relations: tuple
    h: np.ndarray
    J: float
    T_d: float
    n_sigma: float
    leak: float
    report: DesignReport

    @property
    def channels(self) -> tuple:
        """Indices (in ``monitored``) of the channels that have a relation."""
        return tuple(c for c, r in enumerate(self.relations) if r is not None)

    def fault_response(self, channel: int, f, every: int = 1) -> np.ndarray:
        """(K,) the noise-free ``f_hat`` of ``channel`` for a fault signal ``f`` (K,) on its sensor
        sampled every ``every * dt`` (the reconstruction's own dynamics, for what the design calls
        detectable); with ``every > 1`` the fault is held between its samples and the response
        is read at them (a log decimated from the relations' rate)."""
        rel = self.relations[channel]
        if rel is None:
            raise ParameterError(f"channel {channel} ({self.plant.sensor_names[self.monitored[channel]]}) has no "
                                 "parity relation")
        every = as_int("every", every, low=1)
        f = np.repeat(np.nan_to_num(np.asarray(f, dtype=float)), every)
        Y = np.zeros((f.size, self.plant.n_sensors))
        Y[:, rel.sensor] = f
        return _recursion(rel, Y, np.zeros((f.size, self.plant.n_inputs)))[::every]


def _direct_sensors(plant: LinearPlant) -> dict:
    """{state index: sensor index} for the states a sensor measures alone (unit row of C)."""
    out = {}
    for s in range(plant.n_sensors):
        nz = np.flatnonzero(plant.C[s] != 0.0)
        if nz.size == 1 and plant.C[s, nz[0]] == 1.0 and int(nz[0]) not in out:
            out[int(nz[0])] = s
    return out


def exact_rows(plant: LinearPlant, uncertainty) -> list[int]:
    """State rows the set leaves exact: no sampled plant's ``dA``/``dB`` and no ball row touches them."""
    n = plant.n_states
    touched = np.zeros(n, bool)
    if uncertainty is not None:
        if uncertainty.dA_radius > 0:
            touched[uncertainty.rows(plant, "A")] = True
        if uncertainty.dB_radius > 0:
            touched[uncertainty.rows(plant, "B")] = True
        for dA, dB in uncertainty.plant_errors():
            touched |= np.any(dA != 0.0, axis=1) | np.any(dB != 0.0, axis=1)
    return [i for i in range(n) if not touched[i]]


def _smooth(e: np.ndarray, gain: float, lam: float, eps: float) -> np.ndarray:
    """``f_hat`` (K,) from the residual ``e`` (K,): the sum (or gain) and the two low-pass stages."""
    from scipy.signal import lfilter

    g = lfilter([gain], [1.0, -lam], e) if lam > 0 else gain * e
    v = lfilter([1.0 - eps], [1.0, -eps], g)
    return lfilter([1.0 - eps], [1.0, -eps], v)


def _recursion(rel: ParityRelation, Y: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The relation's ``f_hat`` (K,) over ``Y`` (K, p), ``U`` (K, m) without NaN (NumPy, for design)."""
    e = np.zeros(Y.shape[0])
    e[1:] = Y[1:] @ rel.F0 + Y[:-1] @ rel.F1 + U[:-1] @ rel.G
    return _smooth(e, rel.gain, rel.lam, rel.eps)


def _horizon(lam: float, eps: float) -> int:
    """Samples of an impulse response until the slowest pole (``lam`` or ``eps``) has decayed to
    ``DECAY`` (100 .. 2,000,000)."""
    slow = max(lam, eps)
    return int(min(2_000_000, max(100, math.ceil(math.log(DECAY) / math.log(slow)) if slow > 0 else 100)))


def _std(F0, F1, gain: float, lam: float, eps: float, sensors, sd: np.ndarray) -> float:
    """Standard deviation of a relation's ``f_hat`` under white noise ``sd`` (p,) per sample: the
    sum of squares of its impulse response from each sensor (``e`` sees a sample at k as
    ``F0`` and at k + 1 as ``F1``), until the slowest pole has decayed to ``DECAY``."""
    K = _horizon(lam, eps)
    var = 0.0
    for s in sensors:
        if sd[s] <= 0:
            continue
        e = np.zeros(K)
        e[:2] = F0[s], F1[s]
        h = _smooth(e, gain, lam, eps)
        var += sd[s] ** 2 * float(h @ h)
    return math.sqrt(var)


def _warmup(F1, gain: float, lam: float, eps: float, sensors, sd: np.ndarray, n_sigma: float, J: float) -> int:
    """Warm-up of a relation [samples]: the recursion starts at the second sample, so the noise of
    the first reading enters once (through ``F1``) instead of twice as a difference; the
    response to that reading at ``n_sigma`` times each sensor's noise, summed in absolute value,
    must have fallen to ``J / 2`` before the relation decides (then ``|f_hat| <= J / 2 + n_sigma
    std < h`` without a fault).  The last sample where it exceeds ``J / 2``, plus one."""
    K = _horizon(lam, eps)
    tot = np.zeros(K)
    for s in sensors:
        if sd[s] <= 0 or F1[s] == 0.0:
            continue
        e = np.zeros(K)
        e[1] = F1[s]
        tot += n_sigma * sd[s] * np.abs(_smooth(e, gain, lam, eps))
    over = np.flatnonzero(tot > 0.5 * J)
    return int(over[-1] + 1) if over.size else 0


def design_parity(plant: LinearPlant, monitored, *, dt: float, uncertainty=None, J: float = 0.02,
                  T_d: float = 0.02, n_sigma: float = 4.0, leak: float = 0.1,
                  bandwidth: float | None = None) -> ParityDiagnoser:
    """Find and design the exact parity relations of theory §4.12.

    Parameters
    ----------
    plant : LinearPlant
        The design model (its exact rows are the same for every plant of the set).
    monitored : sequence of sensor names/indices
        The sensors that may fault; the others are trusted (the observer's healthy set).
    dt : float
        Sample time the relations run at [s].
    uncertainty : UncertaintySet, dict or None
        The set (its rows decide which state rows are exact, its ``noise_sd`` the noise level);
        None: every row exact, no noise.
    J : float
        Floor of the thresholds [sensor unit] (covers the trapezoidal rule's error).
    T_d : float
        Persistence [s].
    n_sigma : float
        Noise level in standard deviations.
    leak : float
        ``b`` of the leaky sum of an own-row channel [rad/s] (its memory ``1/b`` s).
    bandwidth : float, optional
        Bandwidth ``a`` of the smoothing stages [rad/s]; default: the widest in
        ``[A_MIN, A_MAX_DT / dt]`` whose noise level stays below ``J``.

    Raises
    ------
    DesignError
        No monitored sensor has an exact relation (``condition = "parity relations"``).
    """
    from .observer import _uncertainty_option

    if not isinstance(plant, LinearPlant):
        raise ArgumentTypeError(f"plant must be a LinearPlant, got {type(plant).__name__}")
    S = resolve_monitored(plant, monitored)
    dt = as_float("dt", dt, low=0.0, low_open=True)
    J = as_float("J", J, low=0.0, low_open=True)
    T_d = as_float("T_d", T_d, low=0.0)
    n_sigma = as_float("n_sigma", n_sigma, low=0.0)
    leak = as_float("leak", leak, low=0.0, low_open=True)
    a_max = A_MAX_DT / dt
    if bandwidth is not None:
        bandwidth = as_float("bandwidth", bandwidth, low=0.0, low_open=True)
    unc = _uncertainty_option(uncertainty)
    sd = unc.noise_vector(plant) if unc is not None else np.zeros(plant.n_sensors)
    rows = exact_rows(plant, unc)
    direct = _direct_sensors(plant)
    healthy = set(range(plant.n_sensors)) - set(S)
    candidates: list[list[ParityRelation]] = [[] for _ in S]
    for i in rows:
        states = sorted(set(np.flatnonzero(plant.A[i] != 0.0).tolist()) | {i})
        if not all(l in direct for l in states):
            continue                                     # a state of the row is not measured directly
        sensors = tuple(direct[l] for l in states)
        suspects = [s for s in sensors if s not in healthy]
        if len(suspects) != 1:
            continue                                     # no monitored sensor, or several: no structure
        j = suspects[0]
        c = S.index(j)
        own = direct.get(i) == j
        p = plant.n_sensors
        F0, F1 = np.zeros(p), np.zeros(p)
        F0[direct[i]] += 1.0
        F1[direct[i]] -= 1.0
        for l in states:
            F0[direct[l]] -= 0.5 * dt * plant.A[i, l]
            F1[direct[l]] -= 0.5 * dt * plant.A[i, l]
        G = -dt * plant.B[i].astype(float)
        if own:
            gain, lam = 1.0, math.exp(-leak * dt)
        else:
            l_j = next(l for l in states if direct[l] == j)
            gain, lam = -1.0 / (plant.A[i, l_j] * dt), 0.0
        proto = dict(row=i, channel=c, sensor=j, own=own, F0=F0, F1=F1, G=G, gain=gain, lam=lam, sensors=sensors)

        def make(a, proto=proto):
            eps = math.exp(-a * dt)
            std = _std(proto["F0"], proto["F1"], proto["gain"], proto["lam"], eps, proto["sensors"], sd)
            return ParityRelation(a=a, eps=eps, std=std, **proto)

        if bandwidth is not None:
            rel = make(bandwidth)
        else:
            rel = make(a_max)
            if n_sigma * rel.std > J:                    # bisection on log a: noise level = floor
                lo, hi = math.log(A_MIN), math.log(a_max)
                lo_rel = make(A_MIN)
                if n_sigma * lo_rel.std > J:
                    rel = lo_rel
                else:
                    for _ in range(30):
                        mid = 0.5 * (lo + hi)
                        if n_sigma * make(math.exp(mid)).std > J:
                            hi = mid
                        else:
                            lo = mid
                    rel = make(math.exp(lo))
        candidates[c].append(rel)
    relations = tuple(None if not cs else min(cs, key=lambda r: r.std) for cs in candidates)
    relations = tuple(None if r is None else dataclasses.replace(
        r, warm=_warmup(r.F1, r.gain, r.lam, r.eps, r.sensors, sd, n_sigma, J)) for r in relations)
    if all(r is None for r in relations):
        raise DesignError("parity relations (theory §4.12): no monitored sensor has an exact relation (a state "
                          "row the uncertainty set leaves exact, whose states are all measured directly and "
                          "whose only monitored sensor is that one)", condition="parity relations")
    h = np.array([J + n_sigma * r.std if r is not None else np.nan for r in relations])
    names = plant.sensor_names
    checks = []
    for r in relations:
        if r is None:
            continue
        checks.append(Check(f"relation of {names[r.sensor]} (row {plant.state_names[r.row]}) noise within floor",
                            n_sigma * r.std <= J * (1 + 1e-9) or r.a <= A_MIN * (1 + 1e-9), n_sigma * r.std,
                            f"n_sigma std <= J = {J:g} (or the narrowest bandwidth)", "§4.12"))
    quantities = {
        "dt": dt, "exact_rows": [plant.state_names[i] for i in rows],
        "relations": {names[r.sensor]: {"row": plant.state_names[r.row], "own_row": r.own,
                                        "sensors": [names[s] for s in r.sensors], "bandwidth [rad/s]": r.a,
                                        "std": r.std, "h": float(h[r.channel]), "leak [rad/s]": leak if r.own else None,
                                        "warm-up [s]": r.warm * dt}
                      for r in relations if r is not None},
        "without a relation": [names[S[c]] for c, r in enumerate(relations) if r is None],
        "noise_sd": sd,
    }
    report = DesignReport(title=f"Exact parity relations for {plant.name}, monitored {[names[i] for i in S]}",
                          checks=tuple(checks), quantities=quantities)
    h.setflags(write=False)
    return ParityDiagnoser(plant=plant, monitored=S, dt=dt, relations=relations, h=h, J=J, T_d=T_d,
                           n_sigma=n_sigma, leak=leak, report=report)


from .._deprecated import renamed as _renamed  # noqa: E402  (the run over a log moved to the run-time side)

__getattr__ = _renamed(__name__, {k: "forklift_ftc.sim.diagnosers" for k in (
    "ParityRun", "run_parity")})
