"""TOML configuration of user scenarios (``forklift-ftc simulate --config FILE.toml``).

Layout (every key optional except where noted; see ``examples/*.toml``)::

    name = "my-case"
    plant = "paper"          # a named plant (the paper registers "paper" (the default), "paper-phys",
                             # "forklift" (from [forklift])) or a [plant] table
    dt = 1e-4                # sample time of the sensors, observer and controller [s]
    discretisation = "zoh"   # truth and observer model over a sample: "zoh" (exact) or "euler"
    horizon = 20.0           # [s]
    T_r = 8.0                # FTC switch-on [s]; given, it must lie before the horizon (inf: never)
    controller = "ismc"      # "ismc", "smc", "noftc" or "none" (open loop: [[reference]] is u)
    monitored = ["gamma", "p", "delta"]
    uncertainty = 0.1        # scale of the named plant's dA/dB realisation (theory §1.4), 0/false: off
    recovery_end = 20.0

    [theta]                  # output disturbance theta = bias + amplitude sin(omega t + phase)
    enabled = true
    amplitude = 1.0
    omega = 2.0

    [[reference]]            # piecewise-constant r (or u in open loop)
    start = 2.0
    end = 16.0
    value = 0.1

    [[faults]]               # one table per fault; type = gain|stuck|bias|drift|noise|dropout|saturation,
                             # with its magnitude key (gain, value, rate, sd, limit; a bias: value or windows)
    type = "gain"
    sensor = "gamma"
    gain = 0.3
    start = 4.0

    [detection]
    calibration = "cal.json" # a threshold calibrated on healthy data (forklift-ftc calibrate, theory
                             # §4.14), relative to this file: simulate and diagnose decide with it

    [observer]               # keyword options of design_observer (poles, kappa, delta, theta_mode, ...)
                             # and preset = "default" | "fhat-nu" | "paper-literal" | "low-gain"
    [controller_design]      # keyword options of design_controller (reference_poles, error_poles, tau, ...)
    [forklift]               # a named plant's build options: ForkliftParams overrides and aligning_sign,
                             # for plant = "forklift"
    [plant]                  # A, B, C, H (nested lists), state_names, input_names, sensor_names, name

The defaults above are the forklift's.  A file on a ``[plant]`` table with a closed loop gets the
``dt``, ``horizon``, ``T_r`` and ``[[reference]]`` it leaves out sized to its plant and default
designs instead (:mod:`forklift_ftc.sizing`: the sample time from the plant's fastest mode, the times
from the designed loop's time constant, the horizon past the file's latest fault or reference time,
a reference step from 0 s scaled so that the monitored sensors peak at 1); ``Scenario.sized`` and
``forklift-ftc simulate`` say what was sized.

Files are UTF-8 (:func:`read_text`).  Every malformed value is a :class:`ConfigError` naming the
file and the key, e.g. ``case.toml: [faults] must be an array of tables ([[faults]] sections), got
a number (3)``.  A fault that starts after the horizon is accepted (it never acts); so is the
default ``T_r`` of 8 s with a shorter horizon, but a ``T_r`` written at or beyond the horizon is
an error for the "ismc" and "smc" controllers (:func:`~forklift_ftc.sim.scenario.check_switch_time`).
A file names sensors by name (``monitored``: each once; the Python API also takes 0-based
indices), a number is a TOML number (not a string, not true/false), and what would do nothing is
an error: a ``[theta]`` table on a plant without H, an ``[observer]`` option of the other design
method (``alpha``: method B; ``poles``, ``kappa``: method A) or ``n_sigma`` without ``uncertainty``.

The named plants come from :mod:`forklift_ftc.models.named`, where the packages that build them
register them when they are imported (this module imports none of them); a file that names no
plant gets the one registered as the default, and its monitored set when it names none.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np


from .._validate import as_float
from ..errors import ConfigError, ForkliftFTCError
from ..design.observer import observer_options
from ..design.options import ControllerOptions, ObserverOptions
from ..faults import fault_from_dict
from ..models.named import NAMED_PLANTS, default_named_plant
from ..models.plant import LinearPlant
from ..sim.scenario import Scenario, Step, Theta, check_switch_time

#: the top-level keys of a scenario file; besides them, the options table of each named plant
#: (``[forklift]``: :func:`top_keys`)
TOP_KEYS = {"name", "description", "plant", "dt", "discretisation", "horizon", "T_r", "controller", "monitored",
            "uncertainty", "recovery_end", "theta", "reference", "faults", "observer", "controller_design", "detection"}
DETECTION_KEYS = {"calibration"}
THETA_KEYS = {"enabled", "amplitude", "omega", "phase", "bias"}
PLANT_KEYS = {"A", "B", "C", "H", "state_names", "input_names", "sensor_names", "name"}
STEP_KEYS = {"start", "end", "value", "channel"}


def read_text(path, what: str = "file") -> str:
    """The text of an input file, read as UTF-8 (a UTF-8 byte-order mark is dropped).

    The one place the file readers (scenario and plant files, logs, campaign specs) open a file.

    Raises
    ------
    ConfigError
        The file cannot be read, or is not UTF-8 text (the message names the file, the offset
        of the first bad byte and, for a UTF-16 file, says so).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        bom = data[:2] in (b"\xff\xfe", b"\xfe\xff")
        given = "UTF-16 text (it starts with a UTF-16 byte-order mark)" if bom else \
            f"the byte 0x{data[exc.start]:02x} at offset {exc.start}, which is not UTF-8 (Latin-1 text or binary?)"
        raise ConfigError(f"{path}: cannot read {what}: expected UTF-8 text, got {given}; save it as UTF-8") from None


def read_toml(path, what: str = "file") -> dict:
    """The parsed TOML of a UTF-8 file (:func:`read_text`); ConfigError naming the file otherwise."""
    text = read_text(path, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


#: the cells a CSV log reader takes as NaN (no sample) besides an empty one: the literal NaN
NA_CELLS = ("", "nan", "NaN")


def read_csv_table(path, text: str, *, sep: str | None = ","):
    """The pandas DataFrame of the CSV ``text`` of the file ``path`` (``sep=None``: the separator
    sniffed from the first line), checked as a table.

    The one place the CSV log readers (:func:`load_log_csv`, :func:`forklift_ftc.io.logs.read_log`)
    parse a CSV: pandas would rename a repeated column name (``y.1``) and fill a row shorter than
    the header with empty cells; here both are errors.  Only an empty cell and :data:`NA_CELLS`
    are NaN (no sample), not pandas' other NA strings (``NA``, ``null``, ``N/A``, ``None``, ...:
    a non-numeric cell, which the readers refuse).  ``df.attrs["lines"]`` holds the file's line
    number of each row (the header and blank lines counted).

    Raises
    ------
    ConfigError
        Not a CSV table (pandas' reason), a row with more fields than the header, two columns of
        one name, a row with fewer fields than the header (a truncated line): the message names the
        file and the column or the line.
    """
    import csv
    import io
    import re
    import warnings

    import pandas as pd

    path = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", pd.errors.ParserWarning)   # a row longer than the header
            if sep is None:
                df = pd.read_csv(io.StringIO(text), sep=None, engine="python", index_col=False,
                                 keep_default_na=False, na_values=list(NA_CELLS))
            else:
                df = pd.read_csv(io.StringIO(text), sep=sep, index_col=False, keep_default_na=False,
                                 na_values=list(NA_CELLS))
    except Exception as exc:  # noqa: BLE001 - pandas' ParserError / ParserWarning / EmptyDataError, csv.Error
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise ConfigError(f"{path}: not a CSV log: {msg if len(msg) <= 200 else msg[:197] + '...'}") from None
    lines = (ln for ln in io.StringIO(text) if ln.strip())
    delim = csv.Sniffer().sniff(next(lines, ",")).delimiter if sep is None else sep   # as pandas sniffs
    if len(delim) == 1:
        reader = csv.reader(io.StringIO(text), delimiter=delim)
        rows = ((reader.line_num, rec) for rec in reader)
    else:                                  # a regular-expression separator (pandas' python engine)
        pat = re.compile(delim)
        rows = ((i, pat.split(ln.strip())) for i, ln in enumerate(io.StringIO(text), start=1))
    header, row_lines = None, []
    try:
        for line, rec in rows:
            if not rec or (len(rec) == 1 and not rec[0].strip()):
                continue                   # a blank line (pandas skips it)
            if header is None:
                header = [c.strip() for c in rec]
                seen: dict = {}
                for i, c in enumerate(header):
                    if c in seen:
                        raise ConfigError(f"{path}: two columns are named {c!r} (columns {seen[c] + 1} and {i + 1}); "
                                          f"expected unique column names")
                    seen[c] = i
                continue
            row_lines.append(line)
            if len(delim) == 1 and len(rec) < len(header):     # a regex split does not honour quotes
                raise ConfigError(f"{path}: line {line}: expected {len(header)} fields as in the header, got "
                                  f"{len(rec)} (a truncated row; an empty cell is nothing between two separators)")
    except csv.Error as exc:
        raise ConfigError(f"{path}: not a CSV log: {exc}") from None
    df.attrs["lines"] = row_lines if len(row_lines) == len(df) else list(range(2, len(df) + 2))
    return df


def _kind(v) -> str:
    """The TOML name of a parsed value's type (for messages)."""
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return f"a number ({v!r})"
    if isinstance(v, str):
        return f"a string ({v!r})"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


def top_keys() -> set:
    """The top-level keys a scenario file may hold: :data:`TOP_KEYS` and the options table of
    every registered named plant (:mod:`forklift_ftc.models.named`)."""
    return TOP_KEYS | {e.options_key for e in NAMED_PLANTS.values() if e.options_key}


def _plant_choices() -> str:
    """``'paper', 'paper-phys', 'forklift' or a [plant] table``: the registered names, for messages."""
    return ", ".join(repr(n) for n in NAMED_PLANTS) + (" or " if NAMED_PLANTS else "") + "a [plant] table"


def load_config(path) -> Scenario:
    """Read a TOML scenario file and return the validated :class:`Scenario`.

    Raises
    ------
    ConfigError
        File missing or not valid TOML, unknown key, or any invalid value (the message names the
        file and the key).
    """
    path = Path(path)
    return scenario_from_dict(read_toml(path, "config file"), source=str(path))


def _err(source: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{source}: [{key}] {msg}")


def plant_from_dict(d: dict, *, source: str = "config") -> LinearPlant:
    """A :class:`LinearPlant` from a ``[plant]`` table (A, B, C, H as nested lists, names)."""
    if not isinstance(d, dict):
        raise _err(source, "plant", f"must be a table of matrices (A, B, C, ...), got {_kind(d)}")
    unknown = set(d) - PLANT_KEYS
    if unknown:
        raise _err(source, "plant", f"unknown key(s) {sorted(unknown)}; known: {sorted(PLANT_KEYS)}")
    for k in ("A", "B", "C"):
        if k not in d:
            raise _err(source, "plant", f"missing matrix {k}")
    B = d["B"]
    if isinstance(B, list) and B and not any(isinstance(row, list) for row in B):
        raise _err(source, "plant", f"B must be a nested list of n rows, one per state (shape (n, m)), got a flat "
                                    f"list of {len(B)} numbers; one input: B = [[b1], [b2], ...]")
    try:
        return LinearPlant(A=d["A"], B=d["B"], C=d["C"], H=d.get("H"), state_names=d.get("state_names"),
                           input_names=d.get("input_names"), sensor_names=d.get("sensor_names"),
                           name=d.get("name", "plant"))
    except ForkliftFTCError as exc:
        raise _err(source, "plant", str(exc)) from None


def _sized_times(d: dict, plant, monitored, faults, steps, observer_options: dict, controller_options: dict) -> dict:
    """``{"dt", "horizon", "T_r", "reference": value}``: those a scenario file on a ``[plant]`` table
    leaves out, sized to the plant and its default designs (:func:`forklift_ftc.sizing.size_to_plant`;
    the horizon reaches past the file's latest fault or reference time; ``reference``, a step on
    input 0 from 0 s, only where the file has no ``[[reference]]``).  A refusal names the keys."""
    from ..errors import ForkliftFTCError
    from ..sizing import SIZED_KEYS, size_to_plant

    given = {k: True for k in SIZED_KEYS}
    for k in ("dt", "horizon", "T_r"):
        given.pop(k)
        if k in d:
            given[k] = as_float(k, d[k], low=0.0, low_open=k != "T_r", allow_inf=k == "T_r")
    if "reference" not in d:
        for k in ("reference.value", "reference.start", "reference.end"):
            given.pop(k)
    events = [t for f in faults for t in (f.start, f.end)]
    if "reference" in d:
        events += [t for s in steps for t in (s.start, s.end)]
    latest = max([t for t in events if math.isfinite(t)], default=0.0)
    try:
        v = size_to_plant(plant, monitored, given=given, observer_options=observer_options,
                          controller_options=controller_options, latest_event=latest).values
    except ForkliftFTCError as exc:
        missing = [k for k in ("dt", "horizon", "T_r", "reference") if k not in d]
        raise ConfigError(f"the defaults of {', '.join(missing)} are sized to a [plant] table, and here they cannot "
                          f"be: {' '.join(str(exc).split())}; give them in the file") from None
    out = {k: v[k] for k in ("dt", "horizon", "T_r") if k in v}
    if "reference.value" in v:
        out["reference"] = v["reference.value"]
    return out


def scenario_from_dict(d: dict, *, source: str = "config") -> Scenario:
    """Build a :class:`Scenario` from a parsed config dict (layout in the module docstring)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: the config must be a table")
    known = top_keys()
    unknown = set(d) - known
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)}; known: {sorted(known)}")
    option_tables = sorted(known - TOP_KEYS)
    key = "name"
    try:
        for key in ("name", "description"):
            if key in d and not isinstance(d[key], str):
                raise ConfigError(f"must be a string, got {_kind(d[key])}")
        for key in ("theta", "observer", "controller_design", *option_tables, "detection"):
            if not isinstance(d.get(key, {}), dict):
                raise ConfigError(f"must be a table, got {_kind(d[key])}")
        for key in ("reference", "faults"):
            v = d.get(key, [])
            if not isinstance(v, list):
                raise ConfigError(f"must be an array of tables ([[{key}]] sections), got {_kind(v)}")
            for i, e in enumerate(v):
                if not isinstance(e, dict):
                    raise ConfigError(f"entry {i + 1} must be a table (a [[{key}]] section), got {_kind(e)}")
        key = "plant"
        default = default_named_plant()
        if "plant" not in d and default is None:
            raise ConfigError("missing: give a [plant] table (no named plant is registered as the default)")
        spec = d.get("plant", default.name if default is not None else None)
        if not isinstance(spec, (str, dict)):
            raise ConfigError(f"must be {_plant_choices()}, got {_kind(spec)}")
        if isinstance(spec, str) and spec not in NAMED_PLANTS:
            raise ConfigError(f"must be {_plant_choices()}, got {spec!r}")
        entry = NAMED_PLANTS[spec] if isinstance(spec, str) else None
        for table in option_tables:
            if table in d and (entry is None or entry.options_key != table):
                key = table
                owners = [n for n, e in NAMED_PLANTS.items() if e.options_key == table]
                given = f"plant = {spec!r}" if isinstance(spec, str) else "a [plant] table"
                raise ConfigError(f"applies only to plant = {' or '.join(repr(n) for n in owners)}, got {given}")
        if entry is not None:
            plant = entry.build(**dict(d.get(entry.options_key, {}))) if entry.options_key else entry.build()
        else:
            plant = plant_from_dict(spec, source=source)
        key = "uncertainty"
        realised = entry is not None and entry.uncertainty is not None
        scale = entry.default_scale if entry is not None else 0.0
        unc = d.get("uncertainty", scale)
        if not isinstance(unc, (bool, int, float)):
            raise ConfigError(f"must be a number (scale) or true/false, got {unc!r}")
        if not isinstance(unc, bool):      # the size of the model error (||dA|| = scale, theory §1.4)
            unc = as_float("scale", unc, low=0.0)
        if unc is True and realised and not scale:
            raise ConfigError(f"true needs a default scale, which plant = {spec!r} has not: give the scale")
        if unc and not realised:
            with_scale = [repr(n) for n, e in NAMED_PLANTS.items() if e.uncertainty is not None]
            raise ConfigError("a scale applies only to the named plants with a dA/dB realisation "
                              f"({', '.join(with_scale) or 'none registered'}; theory §1.4)")
        if isinstance(unc, bool):
            unc = scale if unc else 0
        uncertainty = entry.uncertainty(unc) if unc else None
        key = "theta"
        th = d.get("theta", {})
        bad = set(th) - THETA_KEYS
        if bad:
            raise ConfigError(f"unknown key(s) {sorted(bad)}; known: {sorted(THETA_KEYS)}")
        if not isinstance(th.get("enabled", True), bool):
            raise ConfigError(f"enabled must be true or false, got {_kind(th['enabled'])}")
        theta = Theta(**{k: v for k, v in th.items() if k != "enabled"}) if th.get("enabled", True) else None
        _check_theta_has_effect(th, plant)
        key = "reference"
        ref = d.get("reference", [{"start": 2.0, "end": 16.0, "value": 0.1}] if "reference" not in d else [])
        for i, r in enumerate(ref):
            bad = set(r) - STEP_KEYS
            if bad:
                raise ConfigError(f"entry {i + 1}: unknown key(s) {sorted(bad)}; known: {sorted(STEP_KEYS)}")
        steps = tuple(Step(start=r.get("start", 0.0), end=r.get("end", math.inf), value=r["value"],
                           channel=r.get("channel", 0)) for r in ref)
        key = "faults"
        fl = d.get("faults", [])
        for i, f in enumerate(fl):         # a file names sensors (fault_from_dict also takes an index)
            if "sensor" in f and not isinstance(f["sensor"], str):
                known = ", ".join(repr(s) for s in plant.sensor_names)
                raise ConfigError(f"entry {i + 1}: sensor: expected a sensor name (a string: {known}), got "
                                  f"{_kind(f['sensor'])}")
        faults = tuple(fault_from_dict(f) for f in fl)
        for f in faults:
            plant.sensor_index(f.sensor)
        key = "monitored"
        preset = entry or default        # a [plant] table: the default preset's set, as before presets were registered
        monitored = d.get("monitored", preset.monitored if preset is not None else ())
        if isinstance(monitored, str):
            monitored = (monitored,)
        if not isinstance(monitored, (list, tuple)):
            raise ConfigError(f"must be a sensor name or a list of sensor names, got {monitored!r}")
        monitored = _monitored_names(plant, monitored)
        key = "controller"
        ctrl = d.get("controller", "ismc")
        if not isinstance(ctrl, str):
            raise ConfigError(f"must be 'ismc', 'smc', 'noftc' or 'none' (open loop), got {_kind(ctrl)}")
        ctrl = None if ctrl in ("none", "off", "open-loop") else ctrl
        key = "observer"
        obs = dict(d.get("observer", {}))
        preset = obs.pop("preset", "default")
        if not isinstance(preset, str):
            raise ConfigError(f"preset must be a preset name (a string), got {_kind(preset)}")
        given = dict(obs)
        obs = observer_options(preset, **obs)
        _check_option_values(ObserverOptions, obs)
        _check_observer_table(given, obs)
        key = "controller_design"
        cd = dict(d.get("controller_design", {}))
        _check_option_values(ControllerOptions, cd)
        sized = {}
        if entry is None and ctrl is not None and monitored and not {"dt", "horizon", "T_r", "reference"} <= set(d):
            key = "plant"           # times (and a reference) sized to this plant (forklift_ftc.sizing)
            sized = _sized_times(d, plant, monitored, faults, steps, obs, cd)
            if "reference" in sized:
                steps = (Step(start=0.0, end=math.inf, value=sized["reference"], channel=0),)
        key = "horizon"
        horizon = as_float("horizon", d.get("horizon", sized.get("horizon", 20.0)), low=0.0, low_open=True)
        key = "dt"
        dt = as_float("dt", d.get("dt", sized.get("dt", 1e-4)), low=0.0, low_open=True)
        key = "discretisation"
        disc = d.get("discretisation", "zoh")
        if disc not in ("zoh", "euler"):
            raise ConfigError(f"must be \"zoh\" (exact over a sample) or \"euler\", got {disc!r}")
        key = "recovery_end"
        rec_end = None if d.get("recovery_end") is None else as_float("recovery_end", d["recovery_end"], low=0.0)
        key = "T_r"
        T_r = as_float("T_r", d.get("T_r", sized.get("T_r", 8.0)), low=0.0, allow_inf=True)
        if "T_r" in d:         # the default 8 s is left alone with a shorter horizon (a quick look)
            check_switch_time(T_r, horizon, ctrl)
        key = "detection"
        calibration = _calibration_of(d.get("detection", {}), source, obs, monitored)
        key = "scenario"
        return Scenario(plant=plant, faults=faults, monitored=tuple(monitored),
                        horizon=horizon, dt=dt, uncertainty=uncertainty, theta=theta,
                        reference=steps, controller=ctrl, T_r=T_r, observer_options=obs,
                        controller_options=cd, name=d.get("name", Path(source).stem),
                        description=d.get("description", ""), recovery_end=rec_end, discretisation=disc,
                        calibration=calibration, sized=tuple(sized.items()))
    except ConfigError as exc:
        if str(exc).startswith(source):
            raise
        raise _err(source, key, str(exc)) from None
    except (ForkliftFTCError, KeyError, TypeError, ValueError, AttributeError) as exc:
        msg = f"missing key {exc}" if isinstance(exc, KeyError) and not isinstance(exc, ForkliftFTCError) else str(exc)
        raise _err(source, key, msg) from None


def _check_option_values(cls, opts: dict) -> None:
    """The values of a design-option table that the option class checks on construction (the
    form of the poles); its unknown keys are the Scenario's to name."""
    cls(**{k: v for k, v in opts.items() if k in cls.names()})


#: the [observer] options that one design method alone uses (theory §4.3), by option
_METHOD_ONLY = {"alpha": ("B", "the decay rate of Algorithm B's LMI"),
                "poles": ("A", "Algorithm A's observer poles"),
                "kappa": ("A", "Algorithm A's filtered-output decay rate")}


def _check_observer_table(given: dict, opts: dict) -> None:
    """What the design would take unchecked or ignore in the options ``given`` in an ``[observer]``
    table (``opts``: with the preset expanded): ``check_rate`` must be a boolean, ``n_sigma`` a
    number >= 0, and every option must act (:data:`_METHOD_ONLY`; ``n_sigma`` needs ``uncertainty``)."""
    if "check_rate" in given and not isinstance(given["check_rate"], bool):
        raise ConfigError(f"check_rate must be true or false, got {_kind(given['check_rate'])}")
    if "n_sigma" in given:
        as_float("n_sigma", given["n_sigma"], low=0.0)
        if opts.get("uncertainty") is None:
            raise ConfigError("n_sigma (the noise level of the uncertainty-aware threshold) does nothing without "
                              "uncertainty: give uncertainty = {...} or leave n_sigma out")
    method = opts.get("method", "A")
    method = method.upper() if isinstance(method, str) else method      # a bad method: the design names it
    for key, (only, what) in _METHOD_ONLY.items():
        if key in given and method in ("A", "B") and method != only:
            raise ConfigError(f"{key} ({what}) does nothing with method {method!r}: give method = \"{only}\" or "
                              f"leave {key} out")


def _check_theta_has_effect(th: dict, plant: LinearPlant) -> None:
    """A ``[theta]`` table on a plant without H (no disturbance channel: theta enters the sensors
    through H alone, theory §1.4) has no effect: refused, as are its values with ``enabled = false``."""
    if not th or plant.n_disturbances:
        return
    if th.get("enabled", True):
        raise ConfigError("has no effect: theta enters the sensors through H (y = C x + H theta) and the plant has "
                          "no H; give the plant an H or leave [theta] out")
    values = [f"{k} = {th[k]!r}" for k in sorted(set(th) - {"enabled"})]
    if values:
        raise ConfigError(f"{', '.join(values)} {'does' if len(values) == 1 else 'do'} nothing: theta is off "
                          f"(enabled = false) and the plant has no H; leave {'it' if len(values) == 1 else 'them'} out")


def _monitored_names(plant: LinearPlant, monitored) -> tuple:
    """The ``monitored`` list of a file as a tuple: names (strings; the 0-based index the Python
    API also takes is no name in a file) of sensors of ``plant``, each once."""
    known = ", ".join(repr(s) for s in plant.sensor_names)
    for s in monitored:
        if not isinstance(s, str):
            raise ConfigError(f"expected sensor names (strings: {known}), got {_kind(s)}")
        plant.sensor_index(s)                   # an unknown name: the known ones
    if len(set(monitored)) != len(monitored):
        raise ConfigError(f"names a sensor twice: {list(monitored)}; expected each sensor once")
    return tuple(monitored)


def _calibration_of(table: dict, source: str, observer_opts: dict, monitored):
    """The ``[detection]`` table's calibration (None without one): the file, relative to the
    scenario file, read and checked against the threshold the ``[observer]`` options design
    (adaptive with ``uncertainty``, else fixed) and the monitored sensors."""
    from ..design.calibration import ThresholdCalibration

    bad = set(table) - DETECTION_KEYS
    if bad:
        raise ConfigError(f"unknown key(s) {sorted(bad)}; known: {sorted(DETECTION_KEYS)}")
    if "calibration" not in table:
        return None
    v = table["calibration"]
    if not isinstance(v, str) or not v:
        raise ConfigError(f"calibration must be the path of a calibration file (a string), got {_kind(v)}")
    path = Path(v) if Path(v).is_absolute() else Path(source).parent / v
    try:
        cal = ThresholdCalibration.load(path)
    except ConfigError as exc:
        raise ConfigError(f"calibration: {exc}") from None
    shape = "adaptive" if observer_opts.get("uncertainty") is not None else "fixed"
    if cal.shape != shape:
        raise ConfigError(f"calibration: {path} scales {'an adaptive' if cal.shape == 'adaptive' else 'a fixed'} "
                          f"threshold, the [observer] options design {'an adaptive' if shape == 'adaptive' else 'a fixed'}"
                          " one" + (" (they give no uncertainty)" if shape == "fixed" else "") + ": calibrate with the "
                          "design that will decide")
    if cal.sensors and tuple(cal.sensors) != tuple(monitored):
        raise ConfigError(f"calibration: {path} is for the sensors {list(cal.sensors)}, the scenario monitors "
                          f"{list(monitored)}")
    return cal


PLANT_FILE_KEYS = PLANT_KEYS | {"monitored", "plant"}


def load_plant_file(path) -> tuple[LinearPlant, tuple | None]:
    """Read a plant file: the matrices (nested lists, one per row: a single input's B is
    ``[[b1], [b2], ...]``) and names at top level or under ``[plant]`` (not both), and an optional
    ``monitored`` sensor name or list.  Returns ``(plant, monitored or None)``.

    Example::

        name = "dc-motor"
        A = [[-10.0, 1.0], [-0.02, -2.0]]
        B = [[0.0], [2.0]]
        C = [[1.0, 0.0], [0.0, 1.0]]
        sensor_names = ["speed", "current"]
        monitored = ["speed"]
    """
    path = Path(path)
    data = read_toml(path, "plant file")
    unknown = set(data) - PLANT_FILE_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {sorted(unknown)}; known: {sorted(PLANT_FILE_KEYS)}")
    if "plant" in data and not isinstance(data["plant"], dict):
        names = ", ".join(repr(n) for n in NAMED_PLANTS) or "none registered"
        raise ConfigError(f"{path}: [plant] in a plant file must be a table of matrices (A, B, C, ...), got "
                          f"{_kind(data['plant'])}; a named plant ({names}) is chosen in a scenario file (--config) "
                          "as plant = \"<name>\"")
    top = sorted(set(data) & PLANT_KEYS)
    if "plant" in data and top:
        raise ConfigError(f"{path}: give the matrices and names either at top level or in a [plant] table, not "
                          f"both (top level: {top})")
    table = data.get("plant", {k: v for k, v in data.items() if k in PLANT_KEYS})
    plant = plant_from_dict(table, source=str(path))
    mon = data.get("monitored")
    if isinstance(mon, str):           # one sensor, as in a scenario file
        mon = [mon]
    if mon is not None:
        if not isinstance(mon, list) or not mon:
            raise ConfigError(f"{path}: [monitored] must be a sensor name or a non-empty list of sensor names, got "
                              f"{_kind(mon) if mon != [] else 'an empty array'}")
        try:
            mon = _monitored_names(plant, mon)
        except ForkliftFTCError as exc:
            raise ConfigError(f"{path}: [monitored] {exc}") from None
    return plant, mon


def load_log_csv(path, plant: LinearPlant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a recorded log: CSV with a ``t`` column, ``y_<sensor>`` for every sensor and
    ``u_<input>`` for every input (the layout ``SimResult.to_dataframe().to_csv`` writes).

    Returns ``(t (K,), y (K, p), u (K, m))``; empty cells / NaN in y mark dropouts.  Other
    columns (``simulate --csv`` writes ``x_*``, ``f_*``, ``fhat_*``, ...) are not read, but a
    ``y_`` / ``u_`` column of a sensor / input the plant does not have is an error.

    Raises
    ------
    ConfigError
        Unreadable or not UTF-8, not CSV (:func:`read_csv_table`: also two columns of one name, a
        truncated row), a missing column, a ``y_`` / ``u_`` column the plant does not have, a
        non-numeric cell (``NA``, ``null``: not a dropout), t not uniformly sampled, increasing
        and >= 0, an Inf in y or a missing/non-finite u, a value of y or u of magnitude
        :data:`~forklift_ftc.io.logs.VALUE_LIMIT` or more (the message names the file, the column
        and the row).
    """
    import pandas as pd

    path = Path(path)
    df = read_csv_table(path, read_text(path, "log"))
    need = ["t"] + [f"y_{s}" for s in plant.sensor_names] + [f"u_{s}" for s in plant.input_names]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise ConfigError(f"{path}: missing column(s) {missing}; a log needs {need}")
    signals = {"y_": ("sensor", plant.sensor_names), "u_": ("input", plant.input_names)}
    for c in df.columns:
        what, names = signals.get(str(c)[:2], (None, ()))
        if what is not None and c not in need:
            raise ConfigError(f"{path}: column {c}: the plant has no {what} {str(c)[2:]!r}; expected {what}s "
                              f"{list(names)} (the columns {need})")
    if len(df) < 2:
        raise ConfigError(f"{path}: a log needs at least 2 samples, got {len(df)}")
    line = df.attrs["lines"]   # the file's line of each row: the header and blank lines counted
    cols = {}
    for c in need:
        col = df[c]
        if pd.api.types.is_bool_dtype(col) or not pd.api.types.is_numeric_dtype(col):
            bad = col.index if pd.api.types.is_bool_dtype(col) else \
                col.index[pd.to_numeric(col, errors="coerce").isna() & col.notna()]
            r = int(bad[0]) if len(bad) else 0
            raise ConfigError(f"{path}: column {c}, line {line[r]}: expected a number, got {str(col.iloc[r])!r}")
        cols[c] = col.to_numpy(dtype=float)
    t = cols["t"]
    y = np.column_stack([cols[c] for c in need[1:1 + plant.n_sensors]])
    u = np.column_stack([cols[c] for c in need[1 + plant.n_sensors:]])
    if not np.all(np.isfinite(t)):
        r = int(np.argmax(~np.isfinite(t)))
        raise ConfigError(f"{path}: column t, line {line[r]}: expected a finite time, got {t[r]}")
    if t[0] < 0:
        raise ConfigError(f"{path}: column t, line {line[0]}: expected times >= 0, got {t[0]:g}")
    dts = np.diff(t)
    if dts.min() <= 0 or (dts.max() - dts.min()) > 1e-6 * dts.mean():
        med = float(np.median(dts))
        odd = (dts <= 0) if dts.min() <= 0 else (np.abs(dts - med) > 1e-6 * abs(med))
        r = int(np.argmax(odd)) + 1
        raise ConfigError(f"{path}: column t, line {line[r]}: expected uniformly sampled, increasing times, got "
                          f"t = {t[r]:.6g} after {t[r - 1]:.6g} (steps from {dts.min():.6g} to {dts.max():.6g} s)")
    for name, arr, ok, expect in (("y", y, ~np.isinf(y), "a number or an empty cell (dropout), not Inf"),
                                  ("u", u, np.isfinite(u), "a finite number")):
        if not ok.all():
            r, j = (int(v) for v in np.argwhere(~ok)[0])
            c = need[1 + j] if name == "y" else need[1 + plant.n_sensors + j]
            raise ConfigError(f"{path}: column {c}, line {line[r]}: expected {expect}, got {arr[r, j]}")
    from .logs import INPUT_LIMIT, VALUE_LIMIT, beyond_limit

    for j, c in enumerate(need[1:]):
        sensor = j < plant.n_sensors
        col = y[:, j] if sensor else u[:, j - plant.n_sensors]
        lim = VALUE_LIMIT if sensor else INPUT_LIMIT
        r = beyond_limit(col, lim)
        if r >= 0:
            why = ("the engine's state limit; a larger value is no usable measurement" if sensor
                   else "beyond it the step's products overflow")
            raise ConfigError(f"{path}: column {c}, line {line[r]}: expected |value| < {lim:g} ({why}), got {col[r]:g}")
    return t, y, u
