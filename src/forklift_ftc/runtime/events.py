"""The event timeline of a diagnosis (theory §4.6.1): every event of every monitored sensor, with
its onset, its end and its cause, decided sample by sample.

The kernel's flags (theory §4.6) latch: once a channel is flagged nothing more is decided for it,
which is what the FTC needs (a sensor it has stopped trusting stays corrected).  The timeline runs
beside the latch on what the kernel logs per sample, the statistic the flags test (``f_hat``, a
channel's parity relation where it has one, §4.12), its threshold ``J_i(t)`` (or ``h_i``) and which
sensors were missing, and keeps watching after an event:

* **onset** -- the persistence rule of the kernel: ``|stat_i| > J_i`` without interruption for
  ``T_d`` (cause ``"threshold"``), or, on a channel with a sequential decision (theory §4.13),
  the CUSUM of the observer's own reconstruction ``g_i = max(0, g_i + |f_obs_i| / J_i - 1)``
  above ``h_i`` (``g_i`` restarts from 0 after every event); or a missing sample of the
  channel's sensor (cause ``"dropout"``, at once); so the first event of a channel starts when
  its flag latches;
* **end** of a dropout -- the first sample at which the sensor's record is back; the channel's
  threshold test then waits ``settle`` (the observer's slowest time constant) while the
  reconstruction re-converges from the held samples;
* **end** of a threshold event -- the release rule: ``|stat_i| < release J_i`` without
  interruption for ``hold`` (hysteresis and hold time); a dropout also ends it;
* a later onset on the same sensor is a new event.

``onset_s`` and ``end_s`` are the times the decisions are taken, so an event is active at the
samples ``onset_s <= t < end_s`` (``end_s`` None: still active at the last sample): the live state
of a monitor is the same timeline read at its last tick.  :class:`EventTracker` is fed one sample
at a time (:meth:`EventTracker.update`), by :func:`timeline` over a recorded log and by the live
monitor at each tick, so both give the same events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ArgumentTypeError, DimensionError, ParameterError

__all__ = ["TimelineRule", "TimelineEvent", "EventTracker", "timeline_rule", "timeline", "active_mask",
           "untested_mask", "sensor_verdict", "RELEASE_RATIO", "HOLD_PER_TD", "CAUSES"]

#: every value an event's ``cause`` can take
CAUSES = ("threshold", "dropout")
#: default hysteresis of the release rule: ``|stat| < RELEASE_RATIO * J`` (theory §4.6.1)
RELEASE_RATIO = 0.5
#: default hold time of the release rule, in units of the persistence ``T_d`` (theory §4.6.1)
HOLD_PER_TD = 25.0

_IDLE, _THRESHOLD, _DROPOUT, _SETTLE = 0, 1, 2, 3


@dataclass(frozen=True, eq=False)
class TimelineRule:
    """Frozen parameters of the event timeline of one observer (theory §4.6.1).

    Attributes
    ----------
    sensors : tuple[str]      the monitored sensors (channel order)
    columns : tuple[int]      each channel's sensor index in the sample (``missing``)
    dt : float                sample time [s]
    T_d : float               persistence of the onset [s] (the kernel's)
    release : float           release hysteresis: the event ends below ``release * J``, in (0, 1]
    hold : float              the release holds for this long [s]
    settle : float            after a dropout, the threshold test waits this long [s]
    warm : tuple[int]         per channel, the warm-up [samples] of its parity relation (0: none):
                              its test waits until ``warm`` + 1 samples in a row had all of
                              ``uses`` present, as the kernel's flags do (theory §4.12)
    uses : tuple[tuple[int]]  per channel, the sensors its parity relation reads (empty: none)
    cusum : tuple[float]      per channel, the threshold ``h`` of its sequential decision [J x
                              samples], on the observer's own reconstruction (0: none; empty: 0 for
                              every channel)
    """

    sensors: tuple
    columns: tuple
    dt: float
    T_d: float
    release: float = RELEASE_RATIO
    hold: float = 0.5
    settle: float = 0.0
    warm: tuple = ()
    uses: tuple = ()
    cusum: tuple = ()

    def __post_init__(self):
        q = len(self.sensors)
        if len(self.columns) != q:
            raise DimensionError(f"columns has {len(self.columns)} entries, expected one per sensor ({q})")
        for name in ("dt", "T_d", "hold", "settle"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"timeline {name} must be a finite number >= 0 s, got {v!r}")
        if not (isinstance(self.release, (int, float)) and 0.0 < self.release <= 1.0):
            raise ParameterError(f"timeline release must be in (0, 1] (a fraction of J), got {self.release!r}")
        if not self.warm:
            object.__setattr__(self, "warm", (0,) * q)
        if not self.uses:
            object.__setattr__(self, "uses", ((),) * q)
        if not self.cusum:
            object.__setattr__(self, "cusum", (0.0,) * q)
        if len(self.cusum) != q or not all(isinstance(h, (int, float)) and math.isfinite(h) and h >= 0
                                           for h in self.cusum):
            raise ParameterError(f"timeline cusum must be {q} finite thresholds >= 0 (one per sensor), got "
                                 f"{self.cusum!r}")

        if len(self.warm) != q or len(self.uses) != q:
            raise DimensionError(f"warm and uses need one entry per sensor ({q}), got {len(self.warm)} and "
                                 f"{len(self.uses)}")

    def to_dict(self) -> dict:
        return {"release": self.release, "hold_s": self.hold, "settle_s": self.settle, "T_d_s": self.T_d,
                "dt_s": self.dt}


@dataclass(eq=False)
class TimelineEvent:
    """One event of one sensor.

    Attributes
    ----------
    sensor : str
    onset_s : float           when the event was decided [s]
    end_s : float or None     when it ended [s] (None: still active)
    cause : str               ``"threshold"`` or ``"dropout"``
    quiet_s : float or None   a threshold event that ended: the first sample of the release hold,
                              the end of the span the reconstruction describes the fault over [s]
    index : int               position in the tracker's :attr:`EventTracker.events`
    """

    sensor: str
    onset_s: float
    end_s: float | None
    cause: str
    quiet_s: float | None = None
    index: int = field(default=-1, repr=False)

    @property
    def active(self) -> bool:
        return self.end_s is None

    def to_dict(self) -> dict:
        """``{"sensor", "onset_s", "end_s", "cause"}`` (JSON-ready; ``end_s`` None = still active)."""
        return {"sensor": self.sensor, "onset_s": self.onset_s, "end_s": self.end_s, "cause": self.cause}


def _slowest_time_constant(observer) -> float:
    """``1 / min |Re eig(Ab - L Cb)|`` of the observer's error system [s] (0 if it has none)."""
    aug, L = getattr(observer, "aug", None), getattr(observer, "L", None)
    if aug is None or L is None:
        return 0.0
    Ab, Cb = np.asarray(aug.Ab, dtype=float), np.asarray(aug.Cb, dtype=float)
    ev = np.linalg.eigvals(Ab - np.asarray(L, dtype=float) @ Cb)
    rate = float(np.min(np.abs(ev.real))) if ev.size else math.inf
    return 1.0 / rate if rate > 0 and math.isfinite(rate) else 0.0


def timeline_rule(observer, *, dt: float | None = None, release: float = RELEASE_RATIO, hold: float | None = None,
                  settle: float | None = None) -> TimelineRule:
    """The timeline of ``observer`` (an :class:`~forklift_ftc.design.observer.ObserverDesign`):
    its monitored sensors, ``T_d`` and parity warm-ups, with the release and settling rules of
    theory §4.6.1.

    Parameters
    ----------
    observer : ObserverDesign
    dt : float, optional
        The sample time of the run [s] (default ``observer.dt``).
    release : float
        Release hysteresis, a fraction of J in (0, 1] (default 0.5).
    hold : float, optional
        Release hold time [s] (default ``HOLD_PER_TD * T_d``, 25 T_d; at least one sample).
    settle : float, optional
        Wait after a dropout [s] (default: the observer's slowest time constant,
        ``1 / min |Re eig(Ab - L Cb)|``).
    """
    for a in ("monitored", "monitored_names", "T_d", "dt"):
        if not hasattr(observer, a):
            raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    dt = float(observer.dt if dt is None else dt)
    T_d = float(observer.T_d)
    hold = max(HOLD_PER_TD * T_d, dt) if hold is None else float(hold)
    settle = _slowest_time_constant(observer) if settle is None else float(settle)
    q = len(observer.monitored)
    warm, uses = [0] * q, [()] * q
    par = getattr(observer, "parity", None)
    if par is not None:
        for r in par.relations:
            if r is None:
                continue
            used = np.flatnonzero((np.asarray(r.F0) != 0) | (np.asarray(r.F1) != 0))
            warm[r.channel], uses[r.channel] = int(r.warm), tuple(int(j) for j in used)
    cus = getattr(observer, "decision_cusum", None)
    cus = (0.0,) * q if cus is None else tuple(float(h) for h in cus)

    return TimelineRule(sensors=tuple(observer.monitored_names), columns=tuple(int(i) for i in observer.monitored),
                        dt=dt, T_d=T_d, release=float(release), hold=hold, settle=settle, warm=tuple(warm),
                        uses=tuple(uses), cusum=cus)


class EventTracker:
    """The event timeline, one sample at a time (module docstring; theory §4.6.1).

    Parameters
    ----------
    rule : TimelineRule

    Attributes
    ----------
    events : list[TimelineEvent]   every event so far, by onset (then channel order)
    """

    def __init__(self, rule: TimelineRule):
        if not isinstance(rule, TimelineRule):
            raise ArgumentTypeError(f"rule must be a TimelineRule, got {type(rule).__name__}")
        self.rule = rule
        q = len(rule.sensors)
        self._eps = 1e-9 * rule.dt
        self._state = [_IDLE] * q
        self._since = [None] * q             # first sample of the run above J (onset) or below r J (release)
        self._settle_until = [0.0] * q
        self._ok = [0] * q                   # samples in a row with every sensor of the parity relation present
        self._g = [0.0] * q                  # the sequential decision's statistic (theory §4.13)
        self._current: list = [None] * q     # the active event of each channel
        self.events: list[TimelineEvent] = []

    @property
    def active(self) -> list[bool]:
        """Per channel: an event is active (the current state; the latch is the kernel's flag)."""
        return [e is not None for e in self._current]

    def _open(self, i, t, cause):
        ev = TimelineEvent(self.rule.sensors[i], float(t), None, cause, index=len(self.events))
        self.events.append(ev)
        self._current[i] = ev
        return ev

    def _close(self, i, t):
        ev = self._current[i]
        ev.end_s = float(t)
        self._current[i] = None
        return ev

    def update(self, t: float, stat, J, missing, f_obs=None) -> list:
        """Take the sample at time ``t`` [s].

        Parameters
        ----------
        t : float
            The sample's time [s] (increasing by ``rule.dt``).
        stat : sequence of q floats
            The statistic the flags test per channel (the kernel's logged ``f_hat``).
        J : sequence of q floats
            Its threshold per channel (the kernel's logged ``J``).
        missing : sequence of p bools
            Per sensor of the sample (``rule.columns`` index it): its record is missing (NaN).
        f_obs : sequence of q floats, optional
            The observer's own reconstruction (the kernel's logged ``f_obs``), which a channel's
            sequential decision accumulates (``rule.cusum``); None: ``stat``.

        Returns
        -------
        list[TimelineEvent]
            The events that opened or ended at this sample (usually empty).
        """
        r = self.rule
        eps = self._eps
        state, since, ok, warm = self._state, self._since, self._ok, r.warm
        changed = []
        for i, col in enumerate(r.columns):
            uses = r.uses[i]
            if uses:
                ok[i] = 0 if any(missing[j] for j in uses) else ok[i] + 1
            st = state[i]
            if missing[col]:
                self._g[i] = 0.0
                if st != _DROPOUT:
                    if st == _THRESHOLD:
                        changed.append(self._close(i, t))
                    changed.append(self._open(i, t, "dropout"))
                    state[i], since[i] = _DROPOUT, None
                continue
            if st == _DROPOUT:
                changed.append(self._close(i, t))
                state[i], self._settle_until[i] = _SETTLE, t + r.settle
                st = _SETTLE
            if st == _SETTLE:
                if t < self._settle_until[i] - eps:
                    continue
                state[i] = st = _IDLE
            if warm[i] > 0 and ok[i] <= warm[i]:     # the parity relation is still warming up (theory §4.12)
                since[i], self._g[i] = None, 0.0
                continue
            s = stat[i]
            if st == _IDLE:
                fire = False
                if r.cusum[i] > 0:                 # the sequential decision (theory §4.13), as the kernel's
                    g = self._g[i] + abs(s if f_obs is None else f_obs[i]) / J[i] - 1.0
                    self._g[i] = g = g if g > 0.0 else 0.0
                    fire = g > r.cusum[i]
                if abs(s) > J[i]:
                    if since[i] is None:
                        since[i] = t
                    if t - since[i] >= r.T_d - eps:
                        fire = True
                elif since[i] is not None:
                    since[i] = None
                if fire:
                    changed.append(self._open(i, t, "threshold"))
                    state[i], since[i], self._g[i] = _THRESHOLD, None, 0.0
            elif abs(s) < r.release * J[i]:
                if since[i] is None:
                    since[i] = t
                if t - since[i] >= r.hold - eps:
                    ev = self._close(i, t)
                    ev.quiet_s = float(since[i])
                    changed.append(ev)
                    state[i], since[i] = _IDLE, None
            elif since[i] is not None:
                since[i] = None
        return changed


def timeline(rule: TimelineRule, t, stat, J, missing, f_obs=None) -> list[TimelineEvent]:
    """The events of a recorded run: :meth:`EventTracker.update` over its samples in order.

    Parameters
    ----------
    rule : TimelineRule
    t : (K,) sample times [s]
    stat, J : (K, q) the statistic the flags test and its threshold (a Diagnosis' ``f_hat``, ``J``)
    missing : (K, p) bool, per sample and sensor: missing (NaN)
    f_obs : (K, q), optional, the observer's own reconstruction (a Diagnosis' ``f_obs``), which the
        sequential decisions of ``rule.cusum`` accumulate; None: ``stat``
    """
    t = np.asarray(t, dtype=float)
    S = np.asarray(stat, dtype=float)
    Jv = np.asarray(J, dtype=float)
    M = np.asarray(missing, dtype=bool)
    q = len(rule.sensors)
    K = t.size
    if S.shape != (K, q) or Jv.shape != (K, q) or M.ndim != 2 or M.shape[0] != K \
            or (q and M.shape[1] <= max(rule.columns)):
        raise DimensionError(f"stat and J must be ({K}, {q}) and missing ({K}, p), got {S.shape}, {Jv.shape} "
                             f"and {M.shape}")
    R = None
    if f_obs is not None and any(h > 0 for h in rule.cusum):
        R = np.asarray(f_obs, dtype=float)
        if R.shape != (K, q):
            raise DimensionError(f"f_obs must be ({K}, {q}), got {R.shape}")
    tr = EventTracker(rule)
    none = [False] * M.shape[1]
    gaps = set(np.flatnonzero(M.any(axis=1)).tolist())
    rows = R.tolist() if R is not None else [None] * K
    for k, (tk, sk, jk, rk) in enumerate(zip(t.tolist(), S.tolist(), Jv.tolist(), rows)):
        tr.update(tk, sk, jk, M[k].tolist() if k in gaps else none, rk)
    return tr.events


def untested_mask(rule: TimelineRule, missing) -> np.ndarray:
    """(K, q) bool: the samples at which the timeline's threshold test does not run (the rules of
    :meth:`EventTracker.update`): the channel's sensor missing (a dropout), the ``settle`` after a
    dropout ends, and a parity relation's warm-up (until ``warm`` + 1 samples in a row have every
    sensor the relation reads).  What a calibration score leaves out (theory §4.14).

    Parameters
    ----------
    rule : TimelineRule
    missing : (K, p) bool, per sample and sensor: missing (NaN)
    """
    if not isinstance(rule, TimelineRule):
        raise ArgumentTypeError(f"rule must be a TimelineRule, got {type(rule).__name__}")
    M = np.asarray(missing, dtype=bool)
    q = len(rule.sensors)
    if M.ndim != 2 or (q and M.shape[1] <= max(rule.columns)):
        raise DimensionError(f"missing must be (K, p) with a column per sensor of the rule, got {M.shape}")
    K = M.shape[0]
    k = np.arange(K)
    n_settle = int(math.ceil(rule.settle / rule.dt - 1e-9)) if rule.settle > 0 else 0
    out = np.zeros((K, q), dtype=bool)
    for i, col in enumerate(rule.columns):
        gone = M[:, col]
        bad = gone.copy()
        if n_settle and gone.any():
            back = np.flatnonzero(gone[:-1] & ~gone[1:]) + 1           # the first sample of each return
            for b in back:
                bad[b:b + n_settle] = True
        if rule.warm[i] > 0:
            used = M[:, list(rule.uses[i])].any(axis=1) if rule.uses[i] else np.zeros(K, dtype=bool)
            last = np.maximum.accumulate(np.where(used, k, -1))          # the last sample missing one of them
            bad |= (k - last) <= rule.warm[i]
        out[:, i] = bad
    return out


def active_mask(events, sensors, t) -> np.ndarray:
    """(K, q) bool: at which of the samples ``t`` an event of each sensor is active
    (``onset_s <= t < end_s``); ``events``: TimelineEvent or their dicts."""
    t = np.asarray(t, dtype=float)
    col = {s: j for j, s in enumerate(sensors)}
    out = np.zeros((t.size, len(sensors)), dtype=bool)
    eps = 1e-9 * (float(np.median(np.diff(t))) if t.size > 1 else 1.0)
    for e in events:
        d = e.to_dict() if isinstance(e, TimelineEvent) else e
        if d["sensor"] not in col:
            continue
        end = math.inf if d["end_s"] is None else d["end_s"] - eps
        out[:, col[d["sensor"]]] |= (t >= d["onset_s"] - eps) & (t < end)
    return out


def _time(x: float) -> str:
    s = f"{x:.4f}".rstrip("0").rstrip(".")
    return s if s not in ("", "-0") else "0"


def sensor_verdict(sensor: str, events) -> str:
    """One line for one sensor, from its events (TimelineEvent or dicts, with ``type`` where a
    type guess was made): ``"gamma: healthy"``, ``"gamma: healthy, dropout 7.515-7.575 s"``,
    ``"p: stuck from 9.02 s"``, ``"delta: bias 4.021-10.23 s, bias from 12.02 s"``.  A threshold
    event is named by its type guess (``fault`` without one, or where it is ``unknown``); a
    sensor with dropouts only is healthy."""
    parts, faults = [], False
    for e in events:
        d = e.to_dict() if isinstance(e, TimelineEvent) else e
        if d["sensor"] != sensor:
            continue
        if d["cause"] == "dropout":
            name = "dropout"
        else:
            faults = True
            name = d.get("type") or "fault"
            name = "fault" if name in ("unknown", "dropout") else name
        span = f"from {_time(d['onset_s'])} s" if d["end_s"] is None else f"{_time(d['onset_s'])}-{_time(d['end_s'])} s"
        parts.append(f"{name} {span}")
    if not parts:
        return f"{sensor}: healthy"
    return f"{sensor}: " + ("" if faults else "healthy, ") + ", ".join(parts)
