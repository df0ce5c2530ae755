"""Live operation on a CAN bus: the diagnoser (and, with ``ftc=True``, the FTC) on frames as they
arrive (:class:`Monitor`; the command line's ``forklift-ftc monitor``).

bus (python-can) --DBC + signal map--> records per channel (plant units, own timestamps)
--sample clock at dt: hold / timeout (the rule of :mod:`forklift_ftc.io.resample`)--> y, u
--RealtimeFTC--> f_hat, flags (, u) --> a diagnostic frame per sample (and a JSON line)

**Time.**  A frame's time is its bus timestamp (``msg.timestamp``: the kernel's receive time on
socketcan) less the map's ``delay`` of the channel.  Times are moved as :func:`resample` moves
them (rule 2: absolute clock times, above 1e6 s, start at 0 with the first mapped frame; smaller
ones, a replayed log's, are used as they are), so the grid ``t_k = k dt`` is that of an offline
diagnosis of the same frames.

**Sample clock.**  The first tick is the first grid time at which every mapped channel has a record
(rule 3; if a channel has none ``start_timeout`` s after the first frame, the ticks start without
it and it is a dropout).  At tick ``k`` each channel holds the record that rule 4 of
:mod:`~forklift_ftc.io.resample` gives ``t_k`` offline: the one nearest to ``t_k`` of its last
record at or before ``t_k`` and its first one after (when that is less than ``dt / 2`` after
``t_k``); a record older than the timeout is a dropout: NaN for a sensor (the observer holds the
last good sample and flags a monitored sensor at once, theory §4.6), the last value for an input
(counted ``stale``) — :class:`~forklift_ftc.io.resample.HoldRule`, the offline rule itself.  Tick
``k`` runs as soon as that choice is settled for every channel (an *event* tick): a channel is
settled once a record after ``t_k`` has arrived (frames of one message arrive in timestamp order),
or once its next record cannot change the choice: each message's period ``P`` is learned from its
bus timestamps (the median of its last 64 intervals, so a lost frame does not move it) with a
jitter tolerance ``J`` (1.5 times the largest deviation of those intervals from ``P``, at least
0.05 ``P``, 0.1 ``P`` over its first 16 intervals); its next record is due at ``newest + P - J`` at
the earliest, and if that is ``dt / 2`` or more after ``t_k``, or no nearer to ``t_k`` than the
newest record, the newest record is the choice.  So a message slower than dt (an IMU at 100 Hz on a
5 ms grid) is held at the ticks between its frames without waiting for its next one, and a message
at the grid's rate settles the tick with the frame of the sample, whether its jitter stamps it just
before or just after ``t_k``.  Until a message has 2 intervals (its first 3 frames) its ticks wait
for a record after ``t_k``.  A tick whose channels are not settled when the bus clock passes
``t_k + lag`` runs then (a *deadline* tick: a frame is missing, e.g. a lost or late frame, a silent
channel).  The bus clock is the monitor's ``clock`` less the smallest (receive time - frame
timestamp) seen so far.

**Defects never stop the loop.**  A frame of an id the DBC does not define is counted
(``unknown_id``); a frame of a mapped message whose length is not the DBC's, or that does not
decode, is counted (``malformed``) and is a record without a value: a dropout of its sensors at the
tick that holds it (its inputs keep their last good value); a decoded value that a log would be
refused for (:meth:`~forklift_ftc.io.signals.SignalMap.resolve`: a sensor value at the state limit,
an input at its limit or NaN) is counted ``beyond_limit``, a dropout of that sensor or the input's
last good value kept; a missing frame is a held sample and,
past the timeout, a dropout; a frame that arrives after its tick ran and that rule 4 gives to that
tick or an earlier one (at or before it, or after it and nearer than the record it held) is
counted ``late`` (there the live sample can differ from the offline one; the record is held
from the next tick on if it is the newest).  All counts are in :meth:`Monitor.summary`.

**Two decisions.**  The kernel's flags latch (theory §4.6): the FTC keeps its own latched
decision, a sensor it stopped trusting stays corrected.  Beside it each tick feeds the event
timeline (theory §4.6.1, :class:`~forklift_ftc.runtime.events.EventTracker`, the tracker the
offline diagnosis runs over its samples): the current state, an event active per sensor, with
its onset, end and cause (``threshold`` / ``dropout``); :attr:`Monitor.events` are its events (a
dict each, ``end_s`` updated when the event ends), those of :func:`~forklift_ftc.io.field.diagnose_log`
of the same frames.

**Outputs per tick.**  One frame of the DBC's diagnostic message (default ``FTC_DIAG``: signals
``fhat_<sensor>``, ``flag_<sensor>`` (the latch), optional ``dropout_<sensor>`` and
``diag_counter``), where the DBC defines it one frame of the state message (default
``FTC_STATE``: ``active_<sensor>``, an event of the timeline active, optional ``state_counter``),
with ``ftc=True`` one frame of the command message (default ``FTC_CMD``: ``cmd_<input>``, optional
``cmd_counter``), then one JSON line (every ``every``-th tick and every tick at which an event
starts or ends: ``flags`` the latch, ``active`` the timeline's state) to ``lines``.
The latency (:meth:`Monitor.latency`) is from the receipt of the newest
frame a tick looked at (the records it held or compared) to its diagnostic frame sent.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..runtime.events import EventTracker, sensor_verdict, timeline_rule
from .field import apply_calibration, load_calibration, resolve_design_inputs
from .logs import INPUT_LIMIT, VALUE_LIMIT, RawChannel, RawLog, dbc_channels, load_dbc
from .resample import HoldRule, time_origin
from .signals import SignalMap, load_signal_map

__all__ = ["Monitor", "open_bus", "DIAG_MESSAGE", "STATE_MESSAGE", "CMD_MESSAGE"]

#: the diagnostic message the monitor publishes (examples/logs/forklift.dbc defines it)
DIAG_MESSAGE = "FTC_DIAG"
#: the timeline's state, published where the DBC defines it (examples/logs/forklift.dbc does)
STATE_MESSAGE = "FTC_STATE"
#: the corrected command (with ftc=True)
CMD_MESSAGE = "FTC_CMD"
_COUNTS = ("records", "held", "dropped", "stale", "missing", "superseded", "reordered", "late", "malformed",
           "beyond_limit")


def open_bus(interface: str, channel, **kwargs):
    """A python-can bus (``can.Bus(interface=..., channel=...)``); ConfigError naming the interface
    and channel when it cannot be opened (no such interface, no such device, no permission)."""
    import can

    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # noqa: BLE001 - python-can raises CanError, OSError, ValueError, ImportError
        why = " ".join(str(exc).split()) or type(exc).__name__
        raise ConfigError(f"cannot open CAN interface {interface!r} channel {channel!r}: {why}") from None


@dataclass
class _Channel:
    key: str
    role: str
    target: str
    index: int            # into y or u
    signal: str
    sign: float
    factor: float
    scale: float
    offset: float
    delay: float
    sensor: bool
    frame_id: int


class _Rate:
    """The record period of one message, learned from its bus timestamps: the median of the last
    :attr:`WINDOW` intervals between successive frames (a lost frame, a double interval, does not
    move it) and the jitter tolerance, 1.5 times the largest deviation from it of the intervals
    within a factor 1.5 of it, at least :attr:`FLOOR` of the period (:attr:`EARLY_FLOOR` while
    fewer than :attr:`EARLY` intervals are known).  Known after :attr:`MIN` intervals."""

    WINDOW = 64
    MIN = 2
    EVERY = 4
    FLOOR = 0.05
    EARLY = 16
    EARLY_FLOOR = 0.1

    __slots__ = ("last", "intervals", "n", "period", "tolerance")

    def __init__(self):
        self.last = None
        self.intervals = deque(maxlen=self.WINDOW)
        self.n = 0
        self.period = None
        self.tolerance = None

    def add(self, ts: float) -> None:
        last = self.last
        if last is not None and ts <= last:
            return                                   # out of order or a repeat: no interval
        self.last = ts
        if last is None:
            return
        self.intervals.append(ts - last)
        self.n += 1
        if self.n >= self.MIN and (self.n <= self.EARLY or self.n % self.EVERY == 0):
            iv = sorted(self.intervals)
            mid = len(iv) // 2
            p = iv[mid] if len(iv) % 2 else 0.5 * (iv[mid - 1] + iv[mid])
            dev = max((abs(d - p) for d in iv if 0.5 * p < d < 1.5 * p), default=0.0)
            self.period = p
            self.tolerance = max(1.5 * dev, (self.FLOOR if self.n > self.EARLY else self.EARLY_FLOOR) * p)


class Monitor:
    """The diagnoser (and FTC) live on a CAN bus; module docstring for the rules.

    Parameters
    ----------
    bus : a python-can bus (``recv(timeout)``; also ``send`` unless ``out_bus`` is given), or any
        object with the same ``recv`` (tests inject one that runs faster than real time).
    signals : signal-map TOML path or :class:`SignalMap` (the ``[inputs]`` channels feed the
        observer the applied input; with ``ftc=True`` the controller computes it instead).
    dbc : DBC path or cantools database (default: the map's ``[log] dbc``).
    dt : sample time [s] (default: the map's ``[resample] dt``, else the ``scenario``'s).
    scenario, plant, monitored, observer_options, theta, discretisation : as
        :func:`forklift_ftc.io.field.diagnose_log` (default: the paper's S1 design).
    calibration : ThresholdCalibration or the path of its file, optional: decide with the
        threshold calibrated on healthy logs (theory §4.14; default: the scenario's); checked
        against the ranges it covered for ``dt`` and the map's noise (:attr:`calibration`).
    ftc : run the scenario's controller (ISMC) and publish its command.
    timeout : a held record older than this is a dropout [s] (default the map's, else 2.5 dt).
    lag : a tick whose records are not all settled (a frame missing) runs at ``t_k + lag`` on the
        bus clock [s] (default: the timeout).
    start_timeout : bus seconds after the first frame after which the ticks start without the
        channels that have sent nothing (default 1 s).
    out_bus : where the diagnostic frames go (default ``bus``); ``publish=False``: nowhere.
    diag_dbc : the DBC defining ``diag_message`` / ``state_message`` / ``cmd_message`` (default ``dbc``);
        ``state_message`` is published only where that DBC defines it.
    clock : the monitor's clock [s] (default ``time.time``, the base of python-can timestamps).
    lines : a text stream for the JSON lines (None: none); ``every``: a line every K ticks.
    """

    def __init__(self, bus, signals, *, dbc=None, dt=None, scenario=None, plant=None, monitored=None,
                 observer_options=None, theta=None, discretisation=None, ftc: bool = False, timeout=None,
                 lag=None, start_timeout: float = 1.0, out_bus=None, publish: bool = True, diag_dbc=None,
                 diag_message: str = DIAG_MESSAGE, cmd_message: str = CMD_MESSAGE, clock=time.time, lines=None,
                 every: int = 1, max_drain: int = 256, state_message: str = STATE_MESSAGE, calibration=None):
        from ..realtime import RealtimeFTC
        from ..sim.diagnose import design_for_log

        smap = signals if isinstance(signals, SignalMap) else load_signal_map(signals)
        self.signals = smap
        if calibration is None and scenario is not None:
            calibration = getattr(scenario, "calibration", None)
        calibration = load_calibration(calibration)       # a bad file fails before anything is designed
        scn, plant, monitored, theta, observer_options, discretisation = resolve_design_inputs(
            scenario=scenario, plant=plant, monitored=monitored, theta=theta, observer_options=observer_options,
            discretisation=discretisation)
        if dt is None:
            dt = smap.resample.get("dt")
        if dt is None:
            if scenario is None:
                raise ConfigError(f"{smap.source}: give the sample time (dt, --dt), or dt in the map's [resample] "
                                  f"table, or a scenario whose dt is the loop's")
            dt = scenario.dt
        every = int(every)
        if every < 1:
            raise ConfigError(f"every must be >= 1, got {every}")
        smap.check_plant(plant)
        self.plant = plant
        # --- the DBC, bound to the map through the offline code (units, scale, sign, delay) ---
        dbc = dbc if dbc is not None else smap.dbc_path()
        if dbc is None:
            raise ConfigError(f"{smap.source}: no DBC to decode the frames (dbc, --dbc, or dbc = ... in the map's "
                              f"[log] table)")
        self.db = load_dbc(dbc)
        names = dbc_channels(self.db)
        one = np.zeros(1)
        skeleton = RawLog(path=Path(str(dbc)), format="can",
                          channels={k: RawChannel(k, one, one, s.unit or None) for k, (_, s) in names.items()},
                          info={"available": [f"{m.name}.{s.name}" for m in self.db.messages for s in m.signals],
                                "messages": {k: (m.name, m.frame_id) for k, (m, _) in names.items()}})
        resolved = smap.resolve(plant, skeleton)
        self._ch: list[_Channel] = []
        self._by_id: dict = {}
        for r in resolved:
            m, s = names[r.spec.channel]
            sensor = r.spec.role == "sensors"
            names_of = plant.sensor_names if sensor else plant.input_names
            ch = _Channel(key=r.spec.key, role=r.spec.role, target=r.spec.target,
                          index=list(names_of).index(r.spec.target), signal=s.name, sign=r.spec.sign,
                          factor=r.factor, scale=r.spec.scale, offset=r.spec.offset, delay=r.spec.delay, sensor=sensor,
                          frame_id=m.frame_id)
            self._by_id.setdefault(m.frame_id, (m, []))[1].append(len(self._ch))
            self._ch.append(ch)
        self._known_ids = {m.frame_id for m in self.db.messages}
        self._units = {r.spec.target: r.plant_unit for r in resolved}
        # --- the design and the stepper ---
        self.monitored = tuple(monitored)
        # the default design of a log (theory §4.13), the map's noise (nothing is recorded yet)
        obs, self.design_info = design_for_log(plant, self.monitored, dt=float(dt), observer_options=observer_options,
                                               noise_sd=smap.noise_sd(plant),
                                               loop_dt=None if scenario is None else scenario.dt)
        desc = {"dt": [float(dt)]}
        if self.design_info["noise_source"] == "given":
            desc.update({f"noise_sd.{s}": [float(v)] for s, v in zip(plant.sensor_names, self.design_info["noise_sd"])})
        obs, self.calibration = apply_calibration(obs, calibration, descriptors=desc)
        ctrl = None
        if ftc:
            from ..design.controller import controller_for_loop

            if scn is not None and scn.controller is not None:
                from ..sim.simulate import designs_for_scenario

                # the scenario's controller for the loop that runs here (its plant, sensors, dt and
                # discretisation), with the log's observer (the estimate's loop checked, theory §5.8)
                loop = scn.replace(plant=plant, monitored=self.monitored, dt=float(dt), faults=(),
                                   uncertainty=None, discretisation=discretisation)
                _, ctrl = designs_for_scenario(loop, observer=obs)
            else:
                ctrl = controller_for_loop(plant, observer=obs, monitored=self.monitored, dt=float(dt))
        self.ftc = bool(ftc)
        self.runtime = RealtimeFTC(obs, ctrl, theta=theta, reference=scn.reference if (ftc and scn is not None) else (),
                                   discretisation=discretisation)
        self.dt = float(obs.dt)
        self.sensors = tuple(obs.monitored_names)
        self._mon_col = [list(plant.sensor_names).index(s) for s in self.sensors]
        timeout = smap.resample.get("timeout") if timeout is None else timeout
        self.rule = HoldRule.make(self.dt, timeout, source=smap.source)
        self.lag = self.rule.timeout if lag is None else float(lag)
        if not (math.isfinite(self.lag) and self.lag >= 0):
            raise ConfigError(f"lag must be a finite number >= 0 s, got {lag!r}")
        self.start_timeout = float(start_timeout)
        # --- what is published ---
        self.bus = bus
        self.out_bus = (bus if out_bus is None else out_bus) if publish else None
        out_dbc = dbc if diag_dbc is None else diag_dbc
        ddb = self.db if diag_dbc is None else load_dbc(diag_dbc)
        where = "the DBC" if hasattr(out_dbc, "messages") else str(out_dbc)
        self._diag = self._out_message(ddb, where, diag_message,
                                       [f"fhat_{s}" for s in self.sensors] + [f"flag_{s}" for s in self.sensors],
                                       [f"dropout_{s}" for s in self.sensors] + ["diag_counter"])
        self._cmd = (self._out_message(ddb, where, cmd_message, [f"cmd_{u}" for u in plant.input_names],
                                       ["cmd_counter"]) if ftc else None)
        self._state_msg = (self._out_message(ddb, where, state_message, [f"active_{s}" for s in self.sensors],
                                             ["state_counter"])
                           if state_message in {m.name for m in ddb.messages} else None)
        self.clock = clock
        self.lines = lines
        self.every = every
        self.max_drain = int(max_drain)
        self._y = np.zeros(plant.n_sensors)
        self._u = np.zeros(plant.n_inputs)
        self._reset_state()
        # --- the event timeline (theory §4.6.1), the offline diagnosis' tracker ---
        self.timeline_rule = timeline_rule(obs, dt=self.dt)
        self._tracker = EventTracker(self.timeline_rule)
        # the raw reconstruction, for the timeline's sequential decisions only (§4.13)
        self._f_obs = self.runtime.f_obs if any(h > 0 for h in self.timeline_rule.cusum) else None
        self._missing = [False] * plant.n_sensors

    # ------------------------------------------------------------------------------------------
    @staticmethod
    def _out_message(db, where, name, required, optional):
        try:
            m = db.get_message_by_name(name)
        except KeyError:
            raise ConfigError(f"{where}: defines no message {name!r}, which the monitor publishes (the shipped "
                              f"examples/logs/forklift.dbc has it; or give the DBC that does)") from None
        have = {s.name: s for s in m.signals}
        missing = [s for s in required if s not in have]
        if missing:
            raise ConfigError(f"{where}: message {name} has no signal(s) {missing}; expected {required}")
        sigs = [(s, have[s].minimum, have[s].maximum) for s in required + [o for o in optional if o in have]]
        extra = {s.name: 0 for s in m.signals if s.name not in {n for n, _, _ in sigs}}
        return m, sigs, extra

    def _reset_state(self):
        C = len(self._ch)
        self._pending = [deque() for _ in range(C)]     # records [t, v, perf, used] after the current one
        self._cur = [None] * C                          # the last record at or before the last tick
        self._used_t = [None] * C                       # the time of the record the last tick held
        self._newest = [-math.inf] * C
        self._rates = {fid: _Rate() for fid in self._by_id}
        self._first = [None] * C
        self.counts = {ch.key: dict.fromkeys(_COUNTS, 0) for ch in self._ch}
        self.frames = {"received": 0, "decoded": 0, "unknown_id": 0, "malformed": 0, "other": 0, "error": 0,
                       "late": 0}
        self.unknown_ids: set = set()
        self.malformed_by_message: dict = {}
        self.origin = None
        self._offset = None
        self._t_first_any = None
        self._k = None
        self._k_first = None
        self._k_done = None
        self.ticks = 0
        self.ticks_by_deadline = 0
        self.sent = 0
        self.send_errors = 0
        self.bus_errors = 0
        self.line_errors = 0
        self.events: list = []
        self._lat: list = []
        self._stop = False
        self.stopped_by = None
        self.last = None

    # ------------------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Make :meth:`run` return after the current pass (a signal handler may call it)."""
        self._stop = True

    def bus_time(self):
        """The grid time [s] the bus clock is at now (None before the first frame)."""
        if self._offset is None or self.origin is None:
            return None
        return self.clock() - self._offset - self.origin

    def feed(self, msg, t_recv: float | None = None) -> None:
        """Take one received python-can frame (decoded, counted, queued for its tick)."""
        if t_recv is None:
            t_recv = self.clock()
        perf = time.perf_counter()
        fr = self.frames
        fr["received"] += 1
        if getattr(msg, "is_error_frame", False) or getattr(msg, "is_remote_frame", False):
            fr["error"] += 1
            return
        ts = float(msg.timestamp)
        off = t_recv - ts
        if self._offset is None or off < self._offset:
            self._offset = off
        entry = self._by_id.get(msg.arbitration_id)
        if entry is None:
            if msg.arbitration_id in self._known_ids:
                fr["other"] += 1
            else:
                fr["unknown_id"] += 1
                self.unknown_ids.add(int(msg.arbitration_id))
            return
        m, chans = entry
        self._rates[msg.arbitration_id].add(ts)
        data = bytes(msg.data)
        vals = None
        if len(data) == m.length:
            try:
                vals = m.decode(data, decode_choices=False, scaling=True)
            except Exception:  # noqa: BLE001 - cantools DecodeError, struct errors
                vals = None
        if vals is None:
            fr["malformed"] += 1
            self.malformed_by_message[m.name] = self.malformed_by_message.get(m.name, 0) + 1
        else:
            fr["decoded"] += 1
        for c in chans:
            ch = self._ch[c]
            cnt = self.counts[ch.key]
            t = ts - ch.delay
            if self.origin is None:
                self.origin = time_origin(t)
                self.rule = HoldRule.make(self.dt, self.rule.timeout, magnitude=abs(t), source=self.signals.source)
                self._t_first_any = t - self.origin
            t = t - self.origin
            if vals is None or ch.signal not in vals:
                cnt["malformed"] += 1
                if not ch.sensor:
                    continue                         # an input keeps its last good record
                v = math.nan
            else:
                v = ch.sign * ch.factor * (ch.scale * float(vals[ch.signal]) + ch.offset)
                # the offline rule of SignalMap.resolve, where a log is refused: a sensor value at
                # the engine's state limit or beyond is no measurement (a dropout), an input beyond
                # its limit (or NaN) keeps the last good record
                if ch.sensor and abs(v) >= VALUE_LIMIT or not ch.sensor and not abs(v) < INPUT_LIMIT:
                    cnt["beyond_limit"] += 1
                    if not ch.sensor:
                        continue
                    v = math.nan
            cnt["records"] += 1
            if self._k_done is not None and self._late(c, t):
                cnt["late"] += 1
                fr["late"] += 1
            pend = self._pending[c]
            rec = [t, v, perf, False]
            if pend and t < pend[-1][0]:
                cnt["reordered"] += 1
                i = len(pend)
                while i > 0 and pend[i - 1][0] > t:
                    i -= 1
                pend.insert(i, rec)
            else:
                pend.append(rec)
            if t > self._newest[c]:
                self._newest[c] = t
            if self._first[c] is None:
                self._first[c] = t

    # ------------------------------------------------------------------------------------------
    def _maybe_start(self):
        if self._k is not None or self.origin is None:
            return
        if all(f is not None for f in self._first):
            start = max(self._first)
        else:
            now = self.bus_time()
            if now is None or now < self._t_first_any + self.start_timeout:
                return
            start = max(f for f in self._first if f is not None)
        self._k = self._k_first = self.rule.first_tick(start)

    def _late(self, c, t) -> bool:
        """A record of channel ``c`` at ``t`` that rule 4 gives to the last tick run, or to one before
        it (it is at or before that tick, or after it and nearer than the record the tick held)."""
        t_k = self._k_done * self.dt
        if self.rule.at_or_before(t, t_k):
            return True
        used = self._used_t[c]
        if used is not None and used > t_k:        # the tick held the first record after t_k
            return t < used
        return bool(self.rule.ahead(t, -math.inf if used is None else used, t_k))

    def _complete(self, c, t_k) -> bool:
        """Whether no record of channel ``c`` that rule 4 could hold at ``t_k`` is still to come:
        one after ``t_k`` has arrived, or the channel's next record, due one period after its newest
        at the earliest (less the jitter tolerance), is ``dt / 2`` or more after ``t_k`` or no nearer
        to it than the newest (module docstring, *sample clock*)."""
        newest = self._newest[c]
        rule = self.rule
        if newest > t_k + rule.eps:
            return True
        rate = self._rates[self._ch[c].frame_id]
        if rate.period is None or newest == -math.inf:
            return False
        due = newest + rate.period - rate.tolerance
        return due >= rule.ahead_limit(t_k) or due - t_k + rule.eps >= t_k - newest

    def _ready(self, k):
        t_k = k * self.dt
        if all(self._complete(c, t_k) for c in range(len(self._ch))):
            return "event"
        now = self.bus_time()
        if now is not None and now >= t_k + self.lag:
            return "deadline"
        return None

    def _take(self, t_k) -> float:
        """Rule 4 at ``t_k`` for every channel: its held record's value into y / u, the counts;
        returns the receive time (perf_counter) of the newest record the tick looked at (-inf: none)."""
        rule = self.rule
        y, u = self._y, self._u
        key = rule.search_key(t_k)
        limit = rule.ahead_limit(t_k)
        newest_recv = -math.inf
        for c, ch in enumerate(self._ch):
            cnt = self.counts[ch.key]
            pend = self._pending[c]
            cur = self._cur[c]
            while pend and pend[0][0] <= key:
                r = pend.popleft()
                if r[2] > newest_recv:
                    newest_recv = r[2]
                if cur is None or r[0] >= cur[0]:
                    if cur is not None and not cur[3]:
                        cnt["superseded"] += 1
                    cur = r
                else:
                    cnt["superseded"] += 1           # older than the record held already
            self._cur[c] = cur
            rec = cur
            if pend and pend[0][0] < limit:          # the first record after t_k: held if nearer
                nxt = pend[0]
                if nxt[2] > newest_recv:
                    newest_recv = nxt[2]
                if rule.ahead(nxt[0], -math.inf if cur is None else cur[0], t_k):
                    i = 1
                    while i < len(pend) and pend[i][0] == nxt[0]:
                        i += 1                       # of equal times, the later record
                    rec = pend[i - 1]
            if rec is None:
                cnt["missing"] += 1
                val = math.nan if ch.sensor else 0.0
                self._used_t[c] = None
            else:
                if rule.stale(rec[0], t_k):
                    if ch.sensor:
                        val = math.nan
                    else:
                        val = rec[1]
                        cnt["stale"] += 1
                else:
                    val = rec[1]
                    if rec[3]:
                        cnt["held"] += 1
                rec[3] = True
                self._used_t[c] = rec[0]
            if ch.sensor:
                if val != val:
                    cnt["dropped"] += 1
                y[ch.index] = val
            else:
                u[ch.index] = val
        return newest_recv

    def _tick(self, k, cause):
        t_k = k * self.dt
        y = self._y
        u = self._u
        newest_recv = self._take(t_k)
        rt = self.runtime
        if not self.ftc:
            rt.set_input(u)
        rt.step(y, t_k)
        miss = self._missing
        for i, v in enumerate(y.tolist()):
            miss[i] = v != v
        changed = self._tracker.update(t_k, rt.f_hat.tolist(), rt.J.tolist(), miss,
                                       None if self._f_obs is None else self._f_obs.tolist())
        for ev in changed:
            if ev.index == len(self.events):
                self.events.append(ev.to_dict())
            else:
                self.events[ev.index]["end_s"] = ev.end_s
        self._publish()
        if cause == "deadline":
            self.ticks_by_deadline += 1
        elif newest_recv > -math.inf:
            self._lat.append(time.perf_counter() - newest_recv)
        self.ticks += 1
        self._k_done = k
        flags = rt.flags
        active = self._tracker.active
        rec = {"t": t_k, "tick": cause,
               "fhat": {s: float(rt.f_hat[j]) for j, s in enumerate(self.sensors)},
               "flags": {s: bool(flags[j] > 0.5) for j, s in enumerate(self.sensors)},
               "active": {s: active[j] for j, s in enumerate(self.sensors)},
               "dropouts": [s for i, s in enumerate(self.plant.sensor_names) if miss[i]]}
        if self.ftc:
            rec["u"] = {n: float(rt.u[j]) for j, n in enumerate(self.plant.input_names)}
        if changed:
            rec["events"] = [dict(self.events[ev.index]) for ev in changed]
        self.last = rec
        if self.lines is not None and (changed or (self.ticks - 1) % self.every == 0):
            try:
                self.lines.write(json.dumps(rec) + "\n")
                self.lines.flush()
            except (OSError, ValueError):          # a closed pipe or stream: no more lines, the loop goes on
                self.lines = None
                self.line_errors += 1
        return rec

    def _publish(self):
        if self.out_bus is None:
            return
        import can

        rt = self.runtime
        y = self._y
        m, sigs, extra = self._diag
        vals = dict(extra)
        for j, s in enumerate(self.sensors):
            vals[f"fhat_{s}"] = float(rt.f_hat[j])
            vals[f"flag_{s}"] = 1 if rt.flags[j] > 0.5 else 0
            col = self._mon_col[j]
            vals[f"dropout_{s}"] = 1 if y[col] != y[col] else 0
        vals["diag_counter"] = self.ticks % 256
        frames = [(m, sigs, vals)]
        if self._state_msg is not None:
            ms, ss, es = self._state_msg
            vs = dict(es)
            for s, a in zip(self.sensors, self._tracker.active):
                vs[f"active_{s}"] = 1 if a else 0
            vs["state_counter"] = self.ticks % 256
            frames.append((ms, ss, vs))
        if self._cmd is not None:
            mc, sc, ec = self._cmd
            vc = dict(ec)
            for j, n in enumerate(self.plant.input_names):
                vc[f"cmd_{n}"] = float(rt.u[j])
            vc["cmd_counter"] = self.ticks % 256
            frames.append((mc, sc, vc))
        for msg, sg, v in frames:
            for name, lo, hi in sg:
                x = v.get(name, 0)
                if lo is not None and x < lo:
                    x = lo
                elif hi is not None and x > hi:
                    x = hi
                v[name] = x
            try:
                data = msg.encode(v, scaling=True, strict=False)
                self.out_bus.send(can.Message(arbitration_id=msg.frame_id, data=data,
                                              is_extended_id=msg.is_extended_frame))
                self.sent += 1
            except Exception:  # noqa: BLE001 - a full tx queue or a bus error must not stop the loop
                self.send_errors += 1

    # ------------------------------------------------------------------------------------------
    def poll(self) -> list:
        """Run every tick that is due now (module docstring); returns their records."""
        out = []
        self._maybe_start()
        while self._k is not None:
            cause = self._ready(self._k)
            if cause is None:
                break
            out.append(self._tick(self._k, cause))
            self._k += 1
        return out

    def step(self, timeout: float = 0.0) -> list:
        """One pass: wait for a frame up to ``timeout`` s (less when a tick's deadline comes
        sooner), take it and every frame already queued (up to ``max_drain``), then run the ticks
        that are due; returns their records (dicts: t, tick, fhat, flags, dropouts[, u, events])."""
        import can

        wait = max(0.0, float(timeout))
        now = self.bus_time()
        if self._k is not None and now is not None:
            wait = max(0.0, min(wait, self._k * self.dt + self.lag - now))
        n = 0
        while n < self.max_drain:
            try:
                msg = self.bus.recv(timeout=wait if n == 0 else 0.0)
            except (can.CanError, OSError):
                self.bus_errors += 1
                break
            if msg is None:
                break
            self.feed(msg)
            n += 1
        return self.poll()

    def run(self, duration: float | None = None, *, poll_s: float = 0.05, freeze_gc: bool = True) -> dict:
        """Run until :meth:`request_stop`, a KeyboardInterrupt or ``duration`` seconds of the
        monitor's clock; returns :meth:`summary`.

        ``freeze_gc``: the objects that exist when the run starts are moved out of the garbage
        collector's reach (``gc.freeze``) for the run, so that a full collection does not scan the
        whole heap (tens of ms with a big one: a stall of the sample clock)."""
        import gc

        t_end = None if duration is None else self.clock() + float(duration)
        if freeze_gc:
            gc.freeze()
        try:
            while not self._stop:
                now = self.clock()
                if t_end is not None and now >= t_end:
                    self.stopped_by = "duration"
                    break
                self.step(timeout=poll_s if t_end is None else min(poll_s, t_end - now))
            else:
                self.stopped_by = self.stopped_by or "stop"
        except KeyboardInterrupt:
            self.stopped_by = "interrupt"
        finally:
            if freeze_gc:
                gc.unfreeze()
        return self.summary()

    # ------------------------------------------------------------------------------------------
    @property
    def flag_times(self) -> dict:
        ft = self.runtime.flag_times
        return {s: (None if not np.isfinite(ft[j]) else float(ft[j])) for j, s in enumerate(self.sensors)}

    def latency(self) -> dict:
        """Frame received -> diagnostic frame sent [us] over the event-driven ticks (from the newest
        frame the tick looked at): n, p50, p99, max."""
        if not self._lat:
            return {"n": 0, "p50_us": None, "p99_us": None, "max_us": None}
        a = np.asarray(self._lat) * 1e6
        return {"n": int(a.size), "p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
                "max_us": float(a.max())}

    @property
    def active(self) -> dict:
        """Per monitored sensor: an event of the timeline is active now (theory §4.6.1)."""
        return dict(zip(self.sensors, self._tracker.active))

    def summary(self) -> dict:
        """Counts of the run (JSON-ready): ticks, frames and their defects, per-channel hold counts,
        flags and faulty (the latch), events, active and verdicts (the timeline), latency."""
        tot = {k: int(sum(c[k] for c in self.counts.values())) for k in _COUNTS}
        chans = {ch.key: {"channel": self.signals.entries()[i].channel, **self.counts[ch.key]}
                 for i, ch in enumerate(self._ch)}
        first = None if self._k_first is None else self._k_first * self.dt
        last = None if self._k_done is None else self._k_done * self.dt
        return {"dt": self.dt, "timeout_s": self.rule.timeout, "lag_s": self.lag, "time_origin": self.origin,
                "ftc": self.ftc, "ticks": self.ticks, "ticks_by_deadline": self.ticks_by_deadline,
                "t_first": first, "t_last": last, "frames": dict(self.frames),
                "unknown_ids": [f"0x{i:X}" for i in sorted(self.unknown_ids)],
                "malformed_by_message": dict(self.malformed_by_message), "bus_errors": self.bus_errors,
                "line_errors": self.line_errors,
                "sent": self.sent, "send_errors": self.send_errors, "totals": tot, "channels": chans,
                "flags": self.flag_times, "faulty": [s for s, v in self.flag_times.items() if v is not None],
                "events": [dict(e) for e in self.events], "active": self.active,
                "verdicts": {s: sensor_verdict(s, self.events) for s in self.sensors},
                "timeline": self.timeline_rule.to_dict(), "latency": self.latency(), "stopped_by": self.stopped_by,
                "units": self._units, "calibration": self.calibration}

    def summary_text(self) -> str:
        """The summary as one line."""
        s = self.summary()
        fr, tot, lat = s["frames"], s["totals"], s["latency"]
        span = "" if s["t_first"] is None else f" from t = {s['t_first']:g} to {s['t_last']:g} s"
        flags = "; ".join(s["verdicts"].values()) + "; latched: " + (", ".join(s["faulty"]) or "none")
        lat_s = "" if not lat["n"] else f"; latency p50 {lat['p50_us']:.0f} us, p99 {lat['p99_us']:.0f} us"
        return (f"monitor: {s['ticks']} ticks of dt = {s['dt']:g} s{span} ({s['ticks_by_deadline']} by deadline); "
                f"frames: {fr['received']} received, {fr['decoded']} decoded, {fr['unknown_id']} unknown id, "
                f"{fr['malformed']} malformed, {fr['late']} late; samples: {tot['held']} held, {tot['dropped']} "
                f"dropped, {tot['stale']} stale inputs, {tot['missing']} missing"
                + (f", {tot['beyond_limit']} beyond the value limit" if tot["beyond_limit"] else "")
                + f"; sensors: {flags}; "
                f"{s['sent']} frames sent, {s['send_errors']} send errors{lat_s}")
