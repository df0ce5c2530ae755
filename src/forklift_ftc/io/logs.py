"""Readers of recorded field logs behind one interface: :func:`read_log` -> :class:`RawLog`.

A :class:`RawLog` holds, per channel, the timestamps and values exactly as the file has them (no
resampling, no unit conversion; :mod:`forklift_ftc.io.resample` and :mod:`forklift_ftc.io.signals`
do that), and the channel's unit where the file states one.

Formats (chosen from the file's suffix, or ``format=``):

========== ====================== ==========================================================
format     suffix                 read with
========== ====================== ==========================================================
csv        .csv .txt .tsv         pandas; any separator (sniffed, or ``sep=``); a time column in
                                  s or ms (``time_column=``, ``time_unit=``; found by name
                                  otherwise: t, time, timestamp, time_s, time_ms, ... ) or the
                                  row index and ``rate=`` [Hz]; a unit in the header as
                                  ``name [unit]`` or ``name (unit)``; an empty cell is no sample
parquet    .parquet .pq           pyarrow; the same columns as a CSV; a unit in a field's
                                  metadata key ``unit``
mf4        .mf4 .mdf .mf3 .dat    asammdf; every channel with its own time base and unit
asc        .asc                   python-can + a DBC (cantools); channels ``MESSAGE.SIGNAL``, also
blf        .blf                   the bare ``SIGNAL`` where one message of the DBC defines it
candump    .log                   (Linux candump -l)
trc        .trc                   (PEAK)
========== ====================== ==========================================================

Every problem is a :class:`~forklift_ftc.errors.ConfigError` whose one-line message names the
file and, where it applies, the line, the channel or the CAN frame.  A CAN log whose frames the
DBC does not define, frames whose length does not match their message, a line of a text CAN log
that is no record of its format, a truncated or corrupt MF4: all are errors, not silently
skipped data.  So are, in a CSV / Parquet / MF4 log: two columns of one name, a CSV row with
fewer fields than the header (a truncated line; :func:`forklift_ftc.io.config.read_csv_table`), a
time below 0 (the times are the log's own, from 0; absolute clock times are large and positive),
an Inf value, a text cell (pandas' NA strings ``NA``, ``null``, ``N/A``, ... included).  An empty
cell (or ``nan`` / ``NaN``) is no record of that channel: not an error, counted per channel in
``info["empty_cells"]`` (the resampling report repeats it).  A sensor value of magnitude
:data:`VALUE_LIMIT` or more in the plant's unit (an input: :data:`INPUT_LIMIT`) is refused where the
signal map converts it
(:meth:`forklift_ftc.io.signals.SignalMap.resolve`).  Library warnings (asammdf, python-can) are
captured, never printed.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import re
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._validate import MAGNITUDE_LIMIT
from ..errors import ConfigError
from ..runtime.schema import DIVERGENCE_LIMIT

__all__ = ["FORMATS", "CAN_FORMATS", "RawChannel", "RawLog", "read_log", "format_of", "load_dbc", "dbc_channels",
           "VALUE_LIMIT", "INPUT_LIMIT", "beyond_limit"]

#: a logged sensor value must be below this in magnitude, in the plant's unit: the engine's state
#: limit (the observer's estimate of a larger measurement is a diverged run); a larger value is an
#: error naming the file and the column
VALUE_LIMIT = DIVERGENCE_LIMIT
#: a logged input must be below this in magnitude (an input enters only through B: any size a plant's
#: units give is valid, but beyond this the products of the step overflow double)
INPUT_LIMIT = MAGNITUDE_LIMIT


def beyond_limit(values, limit: float = VALUE_LIMIT) -> int:
    """The index of the first of ``values`` whose magnitude is ``limit`` or more (Inf included; NaN,
    a missing sample, is not), -1 where there is none."""
    v = np.asarray(values, dtype=float)
    with np.errstate(invalid="ignore"):
        bad = np.abs(v) >= limit
    return int(np.argmax(bad)) if bad.any() else -1

#: format name -> file suffixes
FORMATS = {"csv": (".csv", ".txt", ".tsv"), "parquet": (".parquet", ".pq"), "mf4": (".mf4", ".mdf", ".mf3", ".dat"),
           "asc": (".asc",), "blf": (".blf",), "candump": (".log",), "trc": (".trc",)}
CAN_FORMATS = ("asc", "blf", "candump", "trc")
#: time-column names looked for (case-insensitive) when ``time_column`` is not given, with their unit
TIME_COLUMNS = {"t": "s", "time": "s", "timestamp": "s", "time_s": "s", "t_s": "s", "timestamps": "s",
                "time_ms": "ms", "t_ms": "ms", "timestamp_ms": "ms", "time_us": "us", "t_us": "us"}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_UNIT_IN_NAME = re.compile(r"^(?P<name>.*?)\s*(\[(?P<u1>[^\]]*)\]|\((?P<u2>[^)]*)\))\s*$")


@dataclass(frozen=True, eq=False)
class RawChannel:
    """One channel as read: ``t`` (N,) [s] and ``v`` (N,) in file order; ``unit`` or None."""

    name: str
    t: np.ndarray
    v: np.ndarray
    unit: str | None = None


@dataclass(frozen=True, eq=False)
class RawLog:
    """The channels of one log file (:func:`read_log`).

    ``info`` holds what the reader counted: for CAN logs ``frames``, ``frames_decoded``,
    ``frames_unknown_id`` (ids the DBC does not define, ignored) and ``unknown_ids``; for CSV,
    Parquet and MF4 logs ``empty_cells``, channel -> its number of empty cells (NaN: no record),
    for the channels that have any.
    """

    path: Path
    format: str
    channels: dict
    info: dict = field(default_factory=dict)

    def names(self) -> list[str]:
        return list(self.channels)

    def __contains__(self, name) -> bool:
        return name in self.channels

    def __getitem__(self, name) -> RawChannel:
        try:
            return self.channels[name]
        except KeyError:
            raise ConfigError(f"{self.path}: no channel {name!r}; {self.describe_names()}") from None

    def describe_names(self, near: str | None = None, limit: int = 12) -> str:
        """'it has: a, b, ...' (and the closest names to ``near``) for messages."""
        import difflib

        names = list(self.info.get("available", self.names()))
        s = f"it has {len(names)} channel(s): " + ", ".join(names[:limit]) + (", ..." if len(names) > limit else "")
        if near:
            close = difflib.get_close_matches(near, names, n=3, cutoff=0.6)
            if close:
                s = f"did you mean {', '.join(close)}? " + s
        return s


def format_of(path, format: str | None = None) -> str:
    """The format name of ``path`` (from its suffix) or the checked ``format``."""
    if format is not None:
        if format not in FORMATS:
            raise ConfigError(f"{path}: unknown log format {format!r}; known: {', '.join(FORMATS)}")
        return format
    suffix = Path(path).suffix.lower()
    for name, suffixes in FORMATS.items():
        if suffix in suffixes:
            return name
    known = ", ".join(f"{s} ({n})" for n, ss in FORMATS.items() for s in ss)
    raise ConfigError(f"{path}: cannot tell the log format from the suffix {suffix!r}; give the format "
                      f"(--format); known suffixes: {known}")


def read_log(path, *, format: str | None = None, dbc=None, channels=None, sep: str | None = None,
             time_column: str | None = None, time_unit: str | None = None, rate: float | None = None) -> RawLog:
    """Read a log file into per-channel timestamps and values.

    Parameters
    ----------
    path : path of the log.
    format : one of :data:`FORMATS` (default: from the suffix).
    dbc : path of a DBC file (or a loaded ``cantools`` database); required for CAN logs.
    channels : iterable of str, optional
        Only these channels (the others are not decoded); all when None.  Names that the file does
        not have are not an error here (the signal map reports them, naming its own entry).
    sep, time_column, time_unit, rate : CSV / Parquet options (module docstring).
    """
    path = Path(path)
    fmt = format_of(path, format)
    if not path.is_file():
        raise ConfigError(f"{path}: cannot read log: no such file")
    if fmt not in CAN_FORMATS and dbc is not None:
        raise ConfigError(f"{path}: a DBC is only for CAN logs ({', '.join(CAN_FORMATS)}), this is a {fmt} file")
    want = None if channels is None else set(channels)
    if fmt in ("csv", "parquet"):
        return _read_table(path, fmt, want, sep=sep, time_column=time_column, time_unit=time_unit, rate=rate)
    if fmt == "mf4":
        return _read_mf4(path, want)
    if dbc is None:
        raise ConfigError(f"{path}: a {fmt} CAN log needs a DBC to decode its frames (--dbc, or dbc = ... in the "
                          f"signal map's [log] table)")
    return _read_can(path, fmt, dbc, want)


# ----------------------------------------------------------------------------------------------
# captured library logging
# ----------------------------------------------------------------------------------------------

class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.records: list[str] = []

    def emit(self, record):
        try:
            self.records.append(" ".join(record.getMessage().split()))
        except Exception:  # noqa: BLE001 - a broken log record is not our error
            self.records.append(str(record.msg))


@contextlib.contextmanager
def _captured(*loggers):
    """Collect WARNING+ records of ``loggers`` (not printed) and silence Python warnings."""
    h = _Collect()
    saved = []
    for name in loggers:
        lg = logging.getLogger(name)
        saved.append((lg, lg.propagate, lg.level))
        lg.addHandler(h)
        lg.propagate = False
        if lg.level == logging.NOTSET or lg.level > logging.WARNING:
            lg.setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield h.records
    finally:
        for lg, prop, level in saved:
            lg.removeHandler(h)
            lg.propagate = prop
            lg.setLevel(level)


@contextlib.contextmanager
def _quiet_unraisable():
    """Exceptions in ``__del__`` of library objects are not printed (they are not the user's error)."""
    saved = sys.unraisablehook
    sys.unraisablehook = lambda _info: None
    try:
        yield
    finally:
        sys.unraisablehook = saved


def _short(exc: BaseException) -> str:
    s = " ".join(str(exc).split()) or type(exc).__name__
    return s if len(s) <= 200 else s[:197] + "..."


# ----------------------------------------------------------------------------------------------
# CSV / Parquet
# ----------------------------------------------------------------------------------------------

def _split_unit(col: str) -> tuple[str, str | None]:
    m = _UNIT_IN_NAME.match(col)
    if m and m.group("name"):
        return m.group("name").strip(), (m.group("u1") if m.group("u1") is not None else m.group("u2")).strip()
    return col.strip(), None


def _read_table(path, fmt, want, *, sep, time_column, time_unit, rate) -> RawLog:
    import pandas as pd

    units: dict = {}
    if fmt == "csv":
        from .config import read_csv_table, read_text

        df = read_csv_table(path, read_text(path, "log"), sep=sep)
    else:
        try:
            import pyarrow.parquet as pq

            table = pq.read_table(path)
        except Exception as exc:  # noqa: BLE001 - pyarrow raises its own ArrowInvalid, OSError, ...
            raise ConfigError(f"{path}: not a Parquet file: {_short(exc)}") from None
        for f in table.schema:
            md = f.metadata or {}
            u = md.get(b"unit") or md.get(b"units")
            if u:
                units[f.name] = u.decode("utf-8", "replace")
        df = table.to_pandas()
        if not isinstance(df.index, pd.RangeIndex) and df.index.name is not None:
            df = df.reset_index()
    if df.shape[1] == 0 or len(df) == 0:
        raise ConfigError(f"{path}: the log has no data rows")
    names = {}
    for c in df.columns:
        name, unit = _split_unit(str(c))
        if name in names.values():
            raise ConfigError(f"{path}: two columns are named {name!r}")
        names[c] = name
        if unit is not None:
            units.setdefault(c, unit)
    # the time column
    if time_column is not None:
        hits = [c for c in df.columns if names[c] == time_column or str(c) == time_column]
        if not hits:
            raise ConfigError(f"{path}: no time column {time_column!r}; the columns are "
                              f"{[names[c] for c in df.columns]}")
        tcol = hits[0]
    else:
        hits = [c for c in df.columns if names[c].lower() in TIME_COLUMNS]
        tcol = hits[0] if hits else None
    if tcol is not None and rate is not None:
        raise ConfigError(f"{path}: give either a time column or a rate, not both (the log has time column "
                          f"{names[tcol]!r})")
    if tcol is None:
        if rate is None:
            raise ConfigError(f"{path}: no time column (looked for {sorted(TIME_COLUMNS)}); name it (time_column) "
                              f"or give the sample rate [Hz] of the rows (rate)")
        if not (isinstance(rate, (int, float)) and np.isfinite(rate) and rate > 0):
            raise ConfigError(f"{path}: rate must be a positive number of Hz, got {rate!r}")
        t = np.arange(len(df), dtype=float) / float(rate)
    else:
        tu = time_unit or units.get(tcol) or TIME_COLUMNS.get(names[tcol].lower(), "s")
        if tu not in TIME_UNITS:
            raise ConfigError(f"{path}: column {names[tcol]!r}: unknown time unit {tu!r}; known: {list(TIME_UNITS)}")
        t = _numeric(path, df[tcol], names[tcol])
        if not np.isfinite(t).all():
            r = int(np.argmax(~np.isfinite(t)))
            raise ConfigError(f"{path}: column {names[tcol]!r}, row {r + 1}: expected a finite time, got "
                              f"{t[r]}")
        if (t < 0).any():
            r = int(np.argmax(t < 0))
            raise ConfigError(f"{path}: column {names[tcol]!r}, row {r + 1}: expected times >= 0, got "
                              f"{t[r]:g} {tu}")
        t = t * TIME_UNITS[tu]
    chans, empty = {}, {}
    for c in df.columns:
        if c == tcol or (want is not None and names[c] not in want):
            continue
        v = _numeric(path, df[c], names[c])
        if np.isinf(v).any():
            r = int(np.argmax(np.isinf(v)))
            raise ConfigError(f"{path}: column {names[c]!r}, row {r + 1}: expected a number or an empty cell (no "
                              f"record), got {v[r]}")
        keep = ~np.isnan(v)                        # an empty cell: no sample of this channel
        if not keep.all():
            empty[names[c]] = int(np.count_nonzero(~keep))
        chans[names[c]] = RawChannel(names[c], t[keep], v[keep], units.get(c))
    avail = [names[c] for c in df.columns if c != tcol]
    return RawLog(path=path, format=fmt, channels=chans,
                  info={"rows": int(len(df)), "available": avail, "empty_cells": empty})


def _numeric(path, col, name) -> np.ndarray:
    import pandas as pd

    if pd.api.types.is_bool_dtype(col):
        return col.to_numpy(dtype=float)
    if not pd.api.types.is_numeric_dtype(col):
        num = pd.to_numeric(col, errors="coerce")
        bad = col.index[num.isna() & col.notna() & (col.astype(str).str.strip() != "")]
        if len(bad):
            r = int(np.flatnonzero(col.index == bad[0])[0])
            raise ConfigError(f"{path}: column {name!r}, row {r + 1}: expected a number, got {str(col.iloc[r])!r}")
        col = num
    return col.to_numpy(dtype=float, na_value=np.nan)


# ----------------------------------------------------------------------------------------------
# MF4
# ----------------------------------------------------------------------------------------------

def _read_mf4(path, want) -> RawLog:
    try:
        from asammdf import MDF
    except ImportError as exc:  # pragma: no cover - a pinned dependency
        raise ConfigError(f"{path}: reading MF4 needs asammdf ({exc})") from None
    head = path.read_bytes()[:64]
    if not head.startswith(b"MDF     "):
        raise ConfigError(f"{path}: not an MDF file (it does not start with the 'MDF' identification block)")
    chans, empty = {}, {}
    with _captured("asammdf", "canmatrix") as logged:
        failed = None
        with _quiet_unraisable():    # asammdf's __del__ of a half-opened file raises in the collector
            try:
                mdf = MDF(path)
            except Exception as exc:  # noqa: BLE001 - asammdf raises many kinds on a corrupt file
                failed = _short(exc)
            gc.collect()
        if failed is not None:
            raise ConfigError(f"{path}: cannot read MF4 (truncated or corrupt?): {failed}")
        avail = []
        try:
            for gi, group in enumerate(mdf.groups):
                master = mdf.masters_db.get(gi)
                for ci, ch in enumerate(group.channels):
                    if ci == master or ch.name in ("t", "time", ""):
                        continue
                    avail.append(ch.name)
                    if want is not None and ch.name not in want:
                        continue
                    sig = mdf.get(ch.name, group=gi, index=ci, raw=False)
                    v = np.asarray(sig.samples)
                    if v.dtype.kind not in "fiub":
                        continue                          # text / byte-array channels: not signals
                    t = np.asarray(sig.timestamps, dtype=float)
                    if t.shape != v.shape:
                        raise ConfigError(f"{path}: channel {ch.name!r}: {v.size} samples but {t.size} timestamps")
                    name = ch.name if ch.name not in chans else f"{ch.name}@{gi}"
                    v = v.astype(float)
                    with np.errstate(invalid="ignore"):
                        checks = ((~np.isfinite(t), "a finite time", t), (t < 0, "times >= 0", t),
                                  (np.isinf(v), "a number or NaN (no sample), not Inf", v))
                    for bad, expect, arr in checks:
                        if bad.any():
                            i = int(np.argmax(bad))
                            raise ConfigError(f"{path}: channel {ch.name!r}, sample {i + 1}: expected {expect}, "
                                              f"got {arr[i]:g}")
                    keep = ~np.isnan(v)                   # NaN: no sample
                    if not keep.all():
                        empty[name] = int(np.count_nonzero(~keep))
                    chans[name] = RawChannel(name, t[keep], v[keep], sig.unit or None)
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001 - a block that points past the end of the file
            raise ConfigError(f"{path}: cannot read MF4 data (truncated or corrupt?): {_short(exc)}") from None
        finally:
            with contextlib.suppress(Exception):
                mdf.close()
    bad = [r for r in logged if "error" in r.lower() or "truncat" in r.lower() or "corrupt" in r.lower()]
    if bad:
        raise ConfigError(f"{path}: cannot read MF4 (truncated or corrupt?): {bad[0]}")
    size = path.stat().st_size
    if want is None and not chans:
        raise ConfigError(f"{path}: the MF4 file ({size} bytes) holds no numeric channel")
    return RawLog(path=path, format="mf4", channels=chans, info={"bytes": size, "available": avail,
                                                                 "empty_cells": empty})


# ----------------------------------------------------------------------------------------------
# CAN logs + DBC
# ----------------------------------------------------------------------------------------------

def load_dbc(dbc):
    """A cantools database from a path (or the database itself); ConfigError naming the file."""
    try:
        import cantools
    except ImportError as exc:  # pragma: no cover - a pinned dependency
        raise ConfigError(f"decoding CAN logs needs cantools ({exc})") from None
    if isinstance(dbc, cantools.database.can.Database):
        return dbc
    p = Path(dbc)
    if not p.is_file():
        raise ConfigError(f"{p}: cannot read DBC: no such file")
    from .config import read_text

    text = read_text(p, "DBC file")
    with _captured("cantools"):
        try:
            db = cantools.database.load_string(text, database_format="dbc", strict=True)
        except Exception as exc:  # noqa: BLE001 - cantools' parse errors
            raise ConfigError(f"{p}: not a valid DBC file: {_short(exc)}") from None
    if not db.messages:
        raise ConfigError(f"{p}: the DBC defines no message")
    return db


def dbc_channels(db) -> dict:
    """The channel names a DBC gives: ``MESSAGE.SIGNAL`` for every signal, and the bare ``SIGNAL``
    where one message defines it; name -> (message, signal) of the cantools database ``db``."""
    count: dict = {}
    for m in db.messages:
        for s in m.signals:
            count[s.name] = count.get(s.name, 0) + 1
    out = {}
    for m in db.messages:
        for s in m.signals:
            out[f"{m.name}.{s.name}"] = (m, s)
    for m in db.messages:
        for s in m.signals:
            if count[s.name] == 1:
                out[s.name] = (m, s)
    return out


#: lines of an ASC file that are not events (compared after strip, lowercase)
_ASC_HEADER = ("date ", "base ", "internal events logged", "no internal events logged", "//", "begin triggerblock",
               "end triggerblock", "version ")
_ASC_EVENT = re.compile(r"^\d+(\.\d+)?\s")
_CANDUMP = re.compile(r"^\(\s*\d+(\.\d*)?\)\s+\S+\s+[0-9A-Fa-f]{1,8}#{1,2}[0-9A-Fa-f.R]*(\s+[RT])?$")


def _check_text_lines(path, fmt) -> None:
    """A text CAN log: every line must be a record of its format (python-can would skip or stop)."""
    from .config import read_text

    text = read_text(path, f"{fmt} CAN log")
    for i, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if fmt == "asc":
            ok = line.lower().startswith(_ASC_HEADER) or bool(_ASC_EVENT.match(line))
            what = "an ASC header or event line ('<time> <channel> <id> Rx d <dlc> <bytes>')"
        elif fmt == "candump":
            ok = bool(_CANDUMP.match(line))
            what = "a candump record '(<time>) <interface> <id>#<data>'"
        else:  # trc: python-can reports the lines it cannot parse; only the gross ones here
            ok = line.startswith(";") or line[0].isdigit()
            what = "a TRC comment (';') or message line"
        if not ok:
            shown = line if len(line) <= 60 else line[:57] + "..."
            raise ConfigError(f"{path}: line {i}: expected {what}, got {shown!r}")


def _read_can(path, fmt, dbc, want) -> RawLog:
    import can

    db = load_dbc(dbc)
    dbc_name = str(dbc) if not hasattr(dbc, "messages") else "the DBC"
    if fmt != "blf":
        _check_text_lines(path, fmt)
    readers = {"asc": can.ASCReader, "blf": can.BLFReader, "candump": can.CanutilsLogReader, "trc": can.TRCReader}
    by_id = {m.frame_id: m for m in db.messages}
    # which signals to decode, per message
    wanted = {}
    for m in db.messages:
        sigs = [s.name for s in m.signals]
        if want is not None:
            sigs = [s for s in sigs if f"{m.name}.{s}" in want or s in want]
        if sigs:
            wanted[m.frame_id] = sigs
    data: dict = {}
    n_frames = n_dec = n_unknown = 0
    unknown, errors = set(), {}
    with _captured("can", "cantools") as logged:
        try:
            for msg in readers[fmt](str(path)):
                if msg.is_error_frame or msg.is_remote_frame:
                    continue
                n_frames += 1
                m = by_id.get(msg.arbitration_id)
                if m is None:
                    n_unknown += 1
                    unknown.add(msg.arbitration_id)
                    continue
                sigs = wanted.get(m.frame_id)
                if sigs is None:
                    n_dec += 1
                    continue
                try:
                    vals = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
                except Exception as exc:  # noqa: BLE001 - cantools DecodeError, struct errors
                    errors.setdefault(m.frame_id, (msg.timestamp, len(msg.data), _short(exc)))
                    continue
                n_dec += 1
                for s in sigs:
                    if s in vals:
                        data.setdefault((m.name, s), []).append((msg.timestamp, float(vals[s])))
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001 - python-can's readers raise ValueError, struct.error, ...
            raise ConfigError(f"{path}: python-can cannot read it as a {fmt} CAN log (after {n_frames} frame(s)): "
                              f"{_short(exc)}") from None
    bad = [r for r in logged if "fail" in r.lower() or "error" in r.lower() or "invalid" in r.lower()]
    if bad:
        raise ConfigError(f"{path}: not a valid {fmt} CAN log: {bad[0]}")
    if n_frames == 0:
        raise ConfigError(f"{path}: the {fmt} CAN log holds no data frame")
    if errors:
        fid, (ts, dlc, why) = next(iter(errors.items()))
        m = by_id[fid]
        raise ConfigError(f"{path}: frame 0x{fid:X} at t = {ts:.6g} s does not decode as {m.name} of {dbc_name} "
                          f"(it has {dlc} data byte(s), the DBC expects {m.length}): {why}")
    if n_dec == 0:
        ids = ", ".join(f"0x{i:X}" for i in sorted(unknown)[:6]) + (", ..." if len(unknown) > 6 else "")
        defined = ", ".join(f"0x{m.frame_id:X} {m.name}" for m in db.messages[:6])
        raise ConfigError(f"{path}: the DBC {dbc_name} decodes none of its {n_frames} frame(s) (ids {ids}); "
                          f"expected ids it defines: {defined}")
    # channel names: MESSAGE.SIGNAL, and the bare SIGNAL where it is unique in the DBC
    names = dbc_channels(db)
    chans = {}
    arrays = {key: np.asarray(rows, dtype=float) for key, rows in data.items()}
    for name, (m, s) in names.items():
        arr = arrays.get((m.name, s.name))
        if arr is not None and (want is None or name in want):
            chans[name] = RawChannel(name, arr[:, 0].copy(), arr[:, 1].copy(), s.unit or None)
    info = {"frames": n_frames, "frames_decoded": n_dec, "frames_unknown_id": n_unknown,
            "unknown_ids": [f"0x{i:X}" for i in sorted(unknown)], "dbc": dbc_name,
            "available": [f"{m.name}.{s.name}" for m in db.messages for s in m.signals],
            "messages": {name: (m.name, m.frame_id) for name, (m, s) in names.items()}}
    return RawLog(path=path, format=fmt, channels=chans, info=info)
