"""Time handling of field logs: non-uniform, jittered, gapped, reordered records onto the
observer's uniform grid.

The rule (:func:`resample`), per channel:

1. **Order.**  Records whose timestamp is below the one before them in the file are counted
   (``reordered``).  By default the channel is then sorted by time (stable: of records with the
   same timestamp, ``duplicates``, the later one in the file wins).  With ``strict_order=True`` a
   step back by more than ``order_tolerance`` [s] is an error naming the channel and the record;
   smaller steps back are sorted and counted.
2. **Time origin.**  Times are used as the file gives them (after the map's ``delay`` is
   subtracted), unless they look like absolute clock times (the earliest above 1e6 s): then the
   earliest record of all mapped channels becomes t = 0 (``time_origin`` in the report).
3. **Grid.**  ``t_k = k dt`` for the k >= 0 from the first grid time at which every mapped
   channel has a record to the last grid time at or before the last record of any channel.
   A channel whose last record is older than the timeout at the first grid time (no grid time
   would hold its data: a delay that moves it off the log) is an error naming it.  So is, before
   the grid is built, a grid that does not fit the records: one of more than
   :data:`MAX_RATE_RATIO` samples per record of the channel with the most records, one over more
   than :data:`MAX_EMPTY_FRACTION` of whose span every channel is without a record (the time from
   the timeout after a record to the next one, or to the grid's end; the message names the largest
   gap between two records: channel, record, times), or one with more than :data:`MAX_RATE_RATIO`
   records of a channel per sample in its span (all but one superseded): one bad timestamp far
   from the others, a time unit wrong by 1000, a dt or timeout that does not fit the record
   interval.  Where the log is right (decimated further on purpose, or paused over most of its
   span), ``max_rate_ratio`` and ``max_empty_fraction`` (a signal map's ``[resample]`` keys)
   raise the two bounds; the grid times without a record are dropouts either way, counted.
4. **Hold.**  The value at ``t_k`` is the record nearest to ``t_k``: the last record at or
   before ``t_k``, unless the first record after ``t_k`` is nearer and less than ``dt / 2`` after
   it (of two equally near, the earlier; times to 1e-6 dt, or to the float64 resolution of
   absolute clock times where that is coarser).  A channel at the grid's rate whose timestamps
   jitter by less than ``dt / 2`` thus gives each grid time its own record (a frame stamped
   0.3 ms after its sample time is that sample's, not the next one's), a faster channel its
   record nearest to ``t_k``, and a slower one its last record, held until the next one is
   nearer.  A grid time that reuses the record of the grid time before is ``held``; records that
   no grid time picks (several within one step: a log faster than ``dt``) are ``superseded``,
   those before the first grid time's record or after the last one's ``outside_grid`` (a
   channel that starts before the others, or a record less the map's delay before t = 0): every
   record is held at some grid time, ``superseded`` or ``outside_grid``.
5. **Timeout.**  A record older than ``timeout`` (default ``2.5 dt``) at ``t_k`` is a dropout: NaN
   for a sensor (``dropped``; the observer holds the last good sample and flags the sensor,
   theory §4.6), for an input the record is still held (the observer needs a finite u) and counted
   as ``stale``.

Only the inputs of the resampling are reported, never changed in place.  The log reader's
empty cells (no record of that channel, held as rule 4 says) are counted per channel as
``empty_cells`` by :func:`forklift_ftc.io.field.diagnose_log` and named in :meth:`ResampleReport.summary`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError

__all__ = ["ResampleReport", "HoldRule", "resample", "default_dt", "time_origin", "DEFAULT_TIMEOUT_STEPS"]

#: default timeout, in grid steps
DEFAULT_TIMEOUT_STEPS = 2.5
#: clock times above this [s] are taken as absolute (epoch) and moved to start at 0
ABSOLUTE_TIME_S = 1e6
_EPS = 1e-6      # of dt: "at or before" tolerance for rounding of delays and time units
#: rule 3: the grid's rate and the records' may differ by at most this factor: samples per record of the
#: channel with the most records, records of a channel per sample in the grid's span
MAX_RATE_RATIO = 100
#: rule 3: every channel without a record (older than the timeout) over more than this fraction of the
#: grid's span is an error
MAX_EMPTY_FRACTION = 0.5


def time_origin(first: float) -> float:
    """Rule 2: the time [s] that becomes t = 0, given the earliest record: that record's time when
    it looks like an absolute clock time (above :data:`ABSOLUTE_TIME_S`), else 0."""
    return float(first) if first > ABSOLUTE_TIME_S else 0.0


@dataclass(frozen=True)
class HoldRule:
    """Rules 3-5 for one grid step: which record a grid time holds and when it is too old.

    One rule for :func:`resample` (a whole log, vectorised) and the live monitor
    (:mod:`forklift_ftc.io.live`, one grid time at a time); the methods take scalars or arrays.

    Attributes
    ----------
    dt : grid step [s]
    timeout : a record older than this at a grid time is a dropout [s]
    eps : the "at or before" tolerance [s]: 1e-6 dt, or 4 float64 spacings of the clock times'
        magnitude where that is coarser (absolute clock times)
    """

    dt: float
    timeout: float
    eps: float

    @classmethod
    def make(cls, dt, timeout=None, *, magnitude: float = 0.0, source: str = "log") -> "HoldRule":
        """The rule for step ``dt`` (> 0), ``timeout`` (default ``DEFAULT_TIMEOUT_STEPS * dt``, > 0) and
        clock times up to ``magnitude`` [s] (their float64 resolution widens ``eps``)."""
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ConfigError(f"{source}: dt must be > 0, got {dt!r}")
        timeout = DEFAULT_TIMEOUT_STEPS * dt if timeout is None else float(timeout)
        if not (np.isfinite(timeout) and timeout > 0):
            raise ConfigError(f"{source}: timeout must be > 0 s, got {timeout!r}")
        eps = max(_EPS * dt, 4.0 * float(np.spacing(abs(float(magnitude)))))
        return cls(dt=dt, timeout=timeout, eps=eps)

    def first_tick(self, start):
        """Rule 3: the index k >= 0 of the first grid time at or after ``start`` (to ``eps``)."""
        return max(0, int(np.ceil((start - self.eps) / self.dt)))

    def last_tick(self, end):
        """Rule 3: the index of the last grid time at or before ``end`` (to ``eps``)."""
        return int(np.floor((end + self.eps) / self.dt))

    def search_key(self, t_grid):
        """Rule 4: a record at ``t`` is at or before grid time ``t_grid`` when ``t <= search_key(t_grid)``
        (the last such record: ``searchsorted(times, search_key(t_grid), side="right") - 1``)."""
        return t_grid + self.eps

    def at_or_before(self, t_record, t_grid):
        """Rule 4: the record at ``t_record`` is at or before ``t_grid``."""
        return t_record <= self.search_key(t_grid)

    def ahead_limit(self, t_grid):
        """Rule 4: a record after ``t_grid`` can be held there only when it is before this time
        (less than ``dt / 2`` after ``t_grid``, to ``eps``)."""
        return t_grid + 0.5 * self.dt - self.eps

    def ahead(self, t_next, t_prev, t_grid):
        """Rule 4: the first record after ``t_grid``, at ``t_next``, is held at ``t_grid`` instead of
        the last record at or before it, at ``t_prev`` (``-inf``: none): it is less than ``dt / 2``
        after ``t_grid`` and nearer to it (an equally near one loses: the earlier wins)."""
        return (t_next < self.ahead_limit(t_grid)) & (t_next - t_grid + self.eps < t_grid - t_prev)

    def pick(self, times, t_grid):
        """Rule 4 on a sorted array of record times: the index of the record held at each ``t_grid``
        (the later of equal times), ``-1`` where no record is at or before ``t_grid`` and none after
        it counts."""
        times = np.asarray(times, dtype=float)
        n = times.size
        idx = np.searchsorted(times, self.search_key(t_grid), side="right") - 1
        nxt = np.minimum(idx + 1, n - 1)
        prev = np.where(idx >= 0, times[np.maximum(idx, 0)], -np.inf)
        use = (idx + 1 < n) & self.ahead(times[nxt], prev, t_grid)
        if np.any(use):
            last_equal = np.searchsorted(times, times[nxt], side="right") - 1
            idx = np.where(use, last_equal, idx)
        return idx

    def stale(self, t_record, t_grid):
        """Rule 5: the record held at ``t_grid`` is older than the timeout (a dropout for a sensor)."""
        return (t_grid - t_record) > self.timeout + self.eps


@dataclass
class ResampleReport:
    """What :func:`resample` did: grid and, per channel, counts (see the module docstring)."""

    dt: float
    t0: float
    samples: int
    timeout: float
    time_origin: float
    strict_order: bool
    order_tolerance: float
    channels: dict = field(default_factory=dict)

    def totals(self) -> dict:
        keys = ("records", "held", "dropped", "stale", "reordered", "duplicates", "superseded", "outside_grid",
                "empty_cells")
        return {k: int(sum(c.get(k, 0) for c in self.channels.values())) for k in keys}

    def to_dict(self) -> dict:
        return {"dt": self.dt, "t0": self.t0, "t_end": self.t0 + (self.samples - 1) * self.dt,
                "samples": self.samples, "timeout_s": self.timeout, "time_origin": self.time_origin,
                "strict_order": self.strict_order, "order_tolerance_s": self.order_tolerance,
                "totals": self.totals(), "channels": self.channels}

    def summary(self) -> str:
        tot = self.totals()
        return (f"resampled {len(self.channels)} channel(s) onto {self.samples} samples of dt = {self.dt:g} s "
                f"from t = {self.t0:g} s: {tot['held']} held, {tot['dropped']} dropped (older than "
                f"{self.timeout:g} s), {tot['stale']} stale inputs held, {tot['reordered']} reordered, "
                f"{tot['duplicates']} duplicate timestamps, {tot['superseded']} superseded records, "
                f"{tot['outside_grid']} records outside the grid" + self._empty_cells())

    def _empty_cells(self) -> str:
        """'; empty cells ...' per channel that had any (none: "")."""
        per = [(f"{c['channel']} ({k})" if c.get("channel") else k) + f" {c['empty_cells']}"
               for k, c in self.channels.items() if c.get("empty_cells")]
        return ("; empty cells (no record: the record before is held, a dropout past the timeout): "
                + ", ".join(per)) if per else ""


def _median_interval(ts) -> float:
    """The median interval between the distinct times of the sorted array ``ts`` (inf: fewer than two)."""
    d = np.diff(ts)
    d = d[d > 0]
    return float(np.median(d)) if d.size else np.inf


def default_dt(times) -> float:
    """The median record interval of the fastest channel, rounded to 3 significant digits."""
    best = min((_median_interval(np.sort(np.asarray(t, dtype=float))) for t in times), default=np.inf)
    if not np.isfinite(best):
        raise ConfigError("cannot tell the sample time: no channel has two records at different times; give dt")
    return float(f"{best:.3g}")


def resample(channels, dt: float, *, sensors=(), timeout: float | None = None, strict_order: bool = False,
             order_tolerance: float = 0.0, source: str = "log", labels=None, max_rate_ratio: float = MAX_RATE_RATIO,
             max_empty_fraction: float = MAX_EMPTY_FRACTION):
    """Put channels on the uniform grid of step ``dt`` (rule in the module docstring).

    Parameters
    ----------
    channels : dict name -> (t, v)
        Timestamps [s] and values in file order.
    sensors : collection of names
        The channels that become NaN when their record is older than ``timeout``; the others
        (inputs) are held.
    source : the file, for messages.
    labels : dict name -> how messages name the channel (default ``channel 'name'``).
    max_rate_ratio : float >= 1
        Rule 3's bound on grid samples per record of the busiest channel and on records of a
        channel per grid sample (default :data:`MAX_RATE_RATIO`); raise it for a log decimated
        further on purpose.
    max_empty_fraction : float in [0, 1]
        Rule 3's bound on the share of the grid over which every channel is without a record
        (default :data:`MAX_EMPTY_FRACTION`; 1: no bound); raise it for a log that pauses on
        purpose.  The grid times without a record are dropouts either way, counted per channel.

    Returns
    -------
    (t (K,), values dict name -> (K,), ResampleReport)

    Raises
    ------
    ConfigError
        A bad ``dt``, ``timeout`` or ``order_tolerance``, a channel without records, a step back
        under ``strict_order``, fewer than 2 grid samples, a channel off the grid, records that do
        not fill the grid (rule 3); the message names ``source`` and the channel.
    """
    rule = HoldRule.make(dt, timeout, source=source)          # validates dt and timeout
    dt, timeout = rule.dt, rule.timeout
    if order_tolerance < 0:
        raise ConfigError(f"{source}: order_tolerance must be >= 0 s, got {order_tolerance!r}")
    if isinstance(max_rate_ratio, bool) or not (isinstance(max_rate_ratio, (int, float)) and max_rate_ratio >= 1):
        raise ConfigError(f"{source}: max_rate_ratio must be a number >= 1, got {max_rate_ratio!r}")
    if isinstance(max_empty_fraction, bool) or not (isinstance(max_empty_fraction, (int, float))
                                                    and 0 <= max_empty_fraction <= 1):
        raise ConfigError(f"{source}: max_empty_fraction must be a fraction in [0, 1], got {max_empty_fraction!r}")
    sorted_ch, stats, orders = {}, {}, {}
    for name, (t, v) in channels.items():
        t = np.asarray(t, dtype=float)
        v = np.asarray(v, dtype=float)
        if t.size == 0:
            raise ConfigError(f"{source}: channel {name!r} holds no record")
        back = np.diff(t) < 0
        if strict_order and back.any():
            steps = t[:-1] - t[1:]
            over = np.flatnonzero(steps > order_tolerance)
            if over.size:
                i = int(over[0]) + 1
                what = (labels or {}).get(name, f"channel {name!r}")
                raise ConfigError(f"{source}: {what}, record {i + 1}: the timestamp goes back from "
                                  f"{t[i - 1]:.6f} to {t[i]:.6f} s ({steps[i - 1]:.3g} s, more than the tolerance "
                                  f"{order_tolerance:g} s); expected increasing times (strict order)")
        order = np.argsort(t, kind="stable")
        ts, vs = t[order], v[order]
        dup = int(np.count_nonzero(np.diff(ts) == 0))
        sorted_ch[name], orders[name] = (ts, vs), order
        stats[name] = {"records": int(t.size), "reordered": int(np.count_nonzero(back)), "duplicates": dup}
    first = min(ts[0] for ts, _ in sorted_ch.values())
    big = max(max(abs(ts[0]), abs(ts[-1])) for ts, _ in sorted_ch.values())
    rule = HoldRule.make(dt, timeout, magnitude=big, source=source)   # clock times: their float64 resolution
    origin = time_origin(first)
    if origin:
        sorted_ch = {k: (ts - origin, vs) for k, (ts, vs) in sorted_ch.items()}
    start = max(ts[0] for ts, _ in sorted_ch.values())
    end = max(ts[-1] for ts, _ in sorted_ch.values())
    k0 = rule.first_tick(start)      # records before t = 0 only give the first held value
    k1 = rule.last_tick(end)
    K = k1 - k0 + 1
    if K < 2:
        raise ConfigError(f"{source}: the mapped channels overlap for {max(0.0, end - start):.3g} s only "
                          f"(from {start:.6g} to {end:.6g} s), fewer than 2 samples of dt = {dt:g} s")
    t_first = k0 * dt
    for name, (ts, _) in sorted_ch.items():
        if rule.stale(ts[-1], t_first):
            what = (labels or {}).get(name, f"channel {name!r}")
            late = max(sorted_ch, key=lambda k: sorted_ch[k][0][0])
            who = (labels or {}).get(late, f"channel {late!r}")
            raise ConfigError(f"{source}: {what}: its records (t = {ts[0]:.12g} to {ts[-1]:.12g} s) all lie more "
                              f"than the timeout {timeout:g} s before the first grid time t = {t_first:.6g} s (the "
                              f"first at which every channel has a record; {who} starts at "
                              f"{sorted_ch[late][0][0]:.6g} s): no grid time would hold its data; expected channels "
                              f"that overlap in time (does a delay move it off the log?)")
    _check_grid_fits(sorted_ch, orders, rule, k0, k1, source=source, labels=labels, max_rate_ratio=max_rate_ratio,
                     max_empty_fraction=max_empty_fraction)
    tg = (k0 + np.arange(K)) * dt
    sens = set(sensors)
    out = {}
    for name, (ts, vs) in sorted_ch.items():
        idx = rule.pick(ts, tg)                 # >= 0: every channel has started
        age = tg - ts[idx]
        stale = rule.stale(ts[idx], tg)
        val = vs[idx].copy()
        held = np.zeros(K, dtype=bool)
        held[1:] = idx[1:] == idx[:-1]
        held &= ~stale
        before = int(np.searchsorted(ts, ts[idx[0]], side="left"))
        in_range = int(idx[-1] + 1 - before)
        used = int(np.unique(idx).size)
        st = stats[name]
        if name in sens:
            val[stale] = np.nan
            st.update(dropped=int(np.count_nonzero(stale)), stale=0)
        else:
            st.update(dropped=0, stale=int(np.count_nonzero(stale)))
        st.update(held=int(np.count_nonzero(held)), superseded=max(0, in_range - used),
                  outside_grid=before + int(ts.size - 1 - idx[-1]),
                  first=float(ts[0]), last=float(ts[-1]), max_age_s=float(age.max()))
        out[name] = val
    rep = ResampleReport(dt=dt, t0=float(tg[0]), samples=int(K), timeout=timeout, time_origin=origin,
                         strict_order=bool(strict_order), order_tolerance=float(order_tolerance), channels=stats)
    return tg, out, rep


def _check_grid_fits(sorted_ch, orders, rule: HoldRule, k0: int, k1: int, *, source: str, labels=None,
                     max_rate_ratio: float = MAX_RATE_RATIO, max_empty_fraction: float = MAX_EMPTY_FRACTION) -> None:
    """Rule 3: the grid ``t_k = k dt``, ``k0 <= k <= k1``, fits the records; checked before it is built.

    Parameters
    ----------
    sorted_ch : dict name -> (t, v), each channel sorted by time (after the time origin)
    orders : dict name -> the file order of each sorted record (``argsort`` of the file's times)
    rule : the grid's HoldRule (dt, timeout)
    k0, k1 : the first and last grid index
    source, labels, max_rate_ratio, max_empty_fraction : as :func:`resample`

    Raises
    ------
    ConfigError
        The grid holds more than ``max_rate_ratio`` samples per record of the channel with the
        most records, or every channel is without a record over more than
        ``max_empty_fraction`` of its span (the message names the largest gap between two
        records of a channel), or a channel has more than ``max_rate_ratio`` records per grid
        sample in the grid's span.
    """
    def what(name):
        return (labels or {}).get(name, f"channel {name!r}")

    def interval(name):
        return f"median record interval {_median_interval(sorted_ch[name][0]):.3g} s"

    dt, timeout = rule.dt, rule.timeout
    t0, t1, K = k0 * dt, k1 * dt, k1 - k0 + 1
    count, inside, empty = {}, {}, {}
    for name, (ts, _) in sorted_ch.items():
        count[name] = ts.size
        inside[name] = int(np.count_nonzero((ts >= t0 - rule.eps) & (ts <= t1 + rule.eps)))
        gaps = np.minimum(ts[1:], t1) - np.maximum(ts[:-1] + timeout, t0)     # more than the timeout after a record
        empty[name] = (float(np.sum(gaps[gaps > 0])) + max(0.0, t1 - ts[-1] - timeout)) / (t1 - t0)
    most, busiest, best = max(count, key=count.get), max(inside, key=inside.get), min(empty, key=empty.get)
    gap = True
    if K > max_rate_ratio * count[most]:
        why = (f", more than {max_rate_ratio:g} per record of the channel with the most records ({what(most)}: "
               f"{count[most]} records, {interval(most)})")
    elif empty[best] > max_empty_fraction:
        why = (f" for {sum(count.values())} records, and every channel is without a record (one within the timeout "
               f"{timeout:g} s) over most of it: the most complete, {what(best)}, over {100 * empty[best]:.3g} % (its "
               f"{interval(best)})")
    elif inside[busiest] > max_rate_ratio * K:
        why, gap = (f" for {inside[busiest]} records of {what(busiest)} in its span, more than {max_rate_ratio:g} per "
                    f"sample ({interval(busiest)}): all but one per sample would be superseded"), False
    else:
        return
    steps = {k: np.diff(ts) for k, (ts, _) in sorted_ch.items() if ts.size > 1}
    if gap and steps:
        g = max(steps, key=lambda k: steps[k].max())
        j = int(np.argmax(steps[g]))
        ts = sorted_ch[g][0]
        med = _median_interval(ts)
        why += (f"; the largest gap between two records: {what(g)}, record {int(orders[g][j + 1]) + 1} at t = "
                f"{ts[j + 1]:.12g} s, {ts[j + 1] - ts[j]:.3g} s after the record before"
                + (f" ({(ts[j + 1] - ts[j]) / med:.3g} times its median record interval {med:.3g} s)"
                   if np.isfinite(med) else ""))
    raise ConfigError(f"{source}: the grid of dt = {dt:g} s from t = {t0:.6g} to {t1:.6g} s would hold {K} "
                      f"samples{why}; expected a grid that fits the records (a bad timestamp? a time unit wrong by "
                      f"1000? a dt or timeout that does not fit the record interval? where the log is right, a "
                      f"signal map's [resample] max_rate_ratio / max_empty_fraction relax the check)")
