"""The campaign file parser: TOML text or a parsed dict -> a validated :class:`.spec.CampaignSpec`.

:func:`load_campaign_spec` (a file), :func:`campaign_from_toml` (text), :func:`campaign_from_dict`
(a parsed table); the layout of the file is documented in :mod:`forklift_ftc.campaign.spec`.
Sensor and state names are checked against the campaign plant's own (:func:`.designs.spec_plant`).
Every error is a :class:`~forklift_ftc.errors.ConfigError` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from pathlib import Path

from ..errors import ConfigError, ForkliftFTCError, ParameterError
from .distributions import Fixed, _Ctx, _fmt, _num, parse_distribution
from .spec import (
    CAMPAIGN_FAULT_TYPES,
    DEFAULT_MAGNITUDES,
    LINEAR_PLANT_KEYS,
    PLANT_MODELS,
    SBW_KINEMATIC_ROWS,
    UNCERTAINTY_MODELS,
    CampaignSpec,
    DIAGNOSERS,
    POST_DIAGNOSERS,
    DetectionSpec,
    ExecutionSpec,
    FaultSpec,
    NoiseSpec,
    PlantSpec,
    ReferenceSpec,
    ReportSpec,
    ThetaSpec,
    UncertaintySpec,
)

ENGINES = ("auto", "simd", "scalar", "c")
#: simulated steps (runs x (controllers + baseline) x horizon / dt) from which "auto" picks the lane
#: engine for a noisy campaign: the batch engine's threshold (its compile time at the scalar
#: engine's rate; the lane engine runs a noisy run in about half the scalar time, docs/campaigns.md)
from ..sim.batch import AUTO_SIMD_STEPS  # noqa: E402
THRESHOLD_MODES = ("calibrated", "adaptive", "fixed")
TOP_KEYS = {"name", "description", "runs", "seed", "fault_free_share", "dt", "sample_time", "discretisation",
            "horizon", "T_r", "log_dt", "engine",
            "controllers", "monitored", "plant", "uncertainty", "theta", "noise", "reference", "detection",
            "faults", "observer", "controller_design", "execution", "report", "calibration"}
SECTION_KEYS = {
    "plant": {"model", "speed", "load", "aligning_sign", "design", "design_speed", "design_load", *LINEAR_PLANT_KEYS},
    "uncertainty": {"model", "scale", "dA_radius", "dB_radius", "norm", "fill", "dA_rows", "dB_rows"},
    "theta": {"enabled", "amplitude", "omega", "phase"},
    "noise": {"sd", "sensors"},
    "reference": {"value", "start", "end", "input"},
    "detection": {"J", "T_d", "roc", "threshold", "n_sigma", "diagnosers", "kalman"},
    "faults": {"type", "sensor", "onset", "duration", "sign", "magnitude"},
    "execution": {"chunk_size", "max_log_mb"},
    "calibration": {"runs", "seed", "alpha", "mode", "delta", "file"},
    "report": {"magnitude_bins", "size_bins"},
}


def load_campaign_spec(path, *, base_dir=None) -> CampaignSpec:
    """Read and validate a campaign TOML file.

    ``base_dir``: the folder the spec's relative paths (``[plant] file``, ``[calibration] file``)
    are read from; default the spec file's own folder (a campaign directory's stored
    ``campaign.toml`` is read with the folder of the spec it was run from, kept in its manifest).

    Raises
    ------
    ConfigError
        File unreadable or not TOML, unknown key, invalid value or distribution (the message
        names the file and the key).
    """
    from ..io.config import read_text

    path = Path(path)
    return campaign_from_toml(read_text(path, "campaign spec"), source=str(path), base_dir=base_dir)


def campaign_from_toml(text: str, *, source: str = "campaign", base_dir=None) -> CampaignSpec:
    """Parse TOML text into a validated :class:`CampaignSpec` (errors name ``source``; relative
    paths as in :func:`load_campaign_spec`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    return campaign_from_dict(data, source=source, base_dir=base_dir)


def _path(ctx: _Ctx, file: str) -> Path:
    """A path of the spec, relative ones read from ``ctx.base_dir`` or else the spec's folder
    (the working directory for a spec that is no file)."""
    p = Path(file)
    if p.is_absolute():
        return p
    if ctx.base_dir is not None:
        return Path(ctx.base_dir) / p
    return Path(ctx.source).parent / p if ctx.source not in ("campaign", "") else p


def _table(d: dict, key: str, ctx: _Ctx) -> dict:
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ctx.err(key, f"must be a table, got {type(v).__name__}")
    bad = sorted(set(v) - SECTION_KEYS[key]) if key in SECTION_KEYS else []
    if bad:
        raise ctx.err(key, f"unknown key(s) {bad}; known: {sorted(SECTION_KEYS[key])}")
    return v


def _number(d: dict, key: str, default, ctx: _Ctx, full: str, *, low=None, high=None, low_open=False,
            integer=False, allow_inf=False):
    v = d.get(key, default)
    if isinstance(v, bool) or not _num(v) or (integer and not isinstance(v, int)):
        raise ctx.err(full, f"must be {'an integer' if integer else 'a number'}, got {v!r}")
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ctx.err(full, f"must be finite, got {v}")
    if low is not None and (v < low or (low_open and v == low)):
        raise ctx.err(full, f"must be {'>' if low_open else '>='} {_fmt(low)}, got {_fmt(v)}")
    if high is not None and v > high:
        raise ctx.err(full, f"must be <= {_fmt(high)}, got {_fmt(v)}")
    return int(v) if integer else float(v)


def _names(v, key: str, ctx: _Ctx, known: tuple, *, what: str = "sensor") -> tuple:
    if isinstance(v, str):
        v = list(known) if v == "all" else [v]
    if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
        raise ctx.err(key, f"must be a {what} name or a list of names, got {v!r}")
    for s in v:
        if s not in known:
            raise ctx.err(key, f"unknown {what} {s!r}; known: {', '.join(known)}")
    if len(set(v)) != len(v):
        raise ctx.err(key, f"duplicated {what}(s) in {v!r}")
    return tuple(v)


def _plant_section(d: dict, ctx: _Ctx):
    """``[plant]`` -> (PlantSpec, a plant of the model for the names and dimensions, the plant
    file's monitored sensors or None).

    A forklift model (``model`` = "paper", "paper-phys", "family") or the user's own linear plant
    (``model = "linear"``, implied by ``file`` or the matrices): a plant file
    (:func:`~forklift_ftc.io.config.load_plant_file`, a relative path read from the campaign file's
    folder) or the matrices inline (:func:`~forklift_ftc.io.config.plant_from_dict`, as a scenario
    file's ``[plant]``).  The linear plant is kept in the spec as a table (:attr:`PlantSpec.linear`),
    so the runs, the designs and the hash read the plant, not the file.
    """
    from ..io.config import PLANT_KEYS, load_plant_file, plant_from_dict
    from .designs import linear_table, plant_of

    pt = _table(d, "plant", ctx)
    given = sorted(set(pt) & set(LINEAR_PLANT_KEYS))
    model = pt.get("model", "linear" if given else "paper")
    if model not in PLANT_MODELS:
        raise ctx.err("plant.model", f"unknown plant model {model!r}; known: {', '.join(PLANT_MODELS)}")
    if model != "linear":
        if given:
            raise ctx.err(f"plant.{given[0]}", f"gives a linear plant (model = \"linear\"), got model = {model!r}: "
                                               "leave model out or choose the forklift model or your plant")
        from ..forklift.family import BASE_SPEED, LOAD_MAX, V_MAX

        if model == "family":
            speed = parse_distribution(pt.get("speed", BASE_SPEED), ctx=ctx, key="plant.speed", low=0.0,
                                       low_open=True, high=V_MAX, what=f"a speed must lie in (0, {V_MAX:g}] m/s")
            load = parse_distribution(pt.get("load", 0.0), ctx=ctx, key="plant.load", low=0.0, high=LOAD_MAX,
                                      what=f"a cargo load must lie in [0, {LOAD_MAX:g}] kg")
            sign = pt.get("aligning_sign", 1)
            if sign not in (1, -1) or isinstance(sign, bool):
                raise ctx.err("plant.aligning_sign", f"must be 1 (printed) or -1 (physical), got {sign!r}")
            design = pt.get("design", "nominal")
            if design not in ("nominal", "operating-point"):
                raise ctx.err("plant.design", f"must be 'nominal' or 'operating-point', got {design!r}")
            dsp = _number(pt, "design_speed", BASE_SPEED, ctx, "plant.design_speed", low=0.0, low_open=True,
                          high=V_MAX)
            dld = _number(pt, "design_load", 0.0, ctx, "plant.design_load", low=0.0, high=LOAD_MAX)
            ps = PlantSpec(model, speed, load, int(sign), design, dsp, dld)
        else:
            bad = sorted(set(pt) - {"model"})
            if bad:
                raise ctx.err(f"plant.{bad[0]}", f"applies only to model = 'family' (speed and load need the "
                                                 f"forklift family), got model = {model!r}")
            ps = PlantSpec(model)
        return ps, plant_of(ps), None
    bad = sorted(set(pt) - set(LINEAR_PLANT_KEYS) - {"model"})
    if bad:
        raise ctx.err(f"plant.{bad[0]}", "applies only to the forklift family (model = 'family'), got a linear plant")
    mats = sorted(set(pt) & PLANT_KEYS)
    monitored = None
    if "file" in pt:
        if mats:
            raise ctx.err(f"plant.{mats[0]}", "give the plant either as a file or as matrices, not both")
        f = pt["file"]
        if not isinstance(f, str) or not f:
            raise ctx.err("plant.file", f"must be the path of a plant file (a string), got {f!r}")
        path = _path(ctx, f)
        try:
            plant, monitored = load_plant_file(path)
        except ForkliftFTCError as exc:
            raise ctx.err("plant.file", " ".join(str(exc).split())) from None
    else:
        if not mats:
            raise ctx.err("plant", "model = 'linear' needs the plant: file = \"plant.toml\" or the matrices A, B, C")
        try:
            plant = plant_from_dict({k: pt[k] for k in mats}, source=ctx.source)
        except ForkliftFTCError as exc:
            raise ConfigError(" ".join(str(exc).split())) from None        # names the file and [plant]
    ps = PlantSpec("linear", linear=linear_table(plant))
    return ps, plant_of(ps), monitored


def campaign_from_dict(d: dict, *, source: str = "campaign", base_dir=None) -> CampaignSpec:
    """Validate a parsed campaign dict (layout in the module docstring) into a :class:`CampaignSpec`
    (relative paths as in :func:`load_campaign_spec`).

    On a linear plant the keys of :data:`~forklift_ftc.sizing.SIZED_KEYS` the dict leaves
    out are sized to the plant (:func:`~forklift_ftc.sizing.size_to_plant`) and
    listed in :attr:`CampaignSpec.sized`."""
    ctx = _Ctx(source, base_dir)
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: a campaign spec must be a table")
    unknown = sorted(set(d) - TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown}; known: {sorted(TOP_KEYS)}")
    sized = _linear_sizing(d, ctx)
    if sized is None:
        return _campaign_from_dict(d, ctx)
    d2, values, notes = sized
    spec = _campaign_from_dict(d2, ctx)
    return dataclasses.replace(spec, sized=values, sizing_notes=notes)


#: ``[faults] type`` where the spec leaves it out
DEFAULT_FAULT_TYPES = {"dist": "choice", "values": ["gain", "stuck", "bias", "drift"]}


def _slot(d: dict, key: str, *, create: bool = False):
    """``(table, name)`` of a dotted key (``"faults.magnitude.bias"``) in ``d``; the tables on the
    way are made where ``create``, else ``(None, name)`` where one is missing or not a table."""
    tab, _, name = key.rpartition(".")
    t = d
    for part in tab.split(".") if tab else ():
        t = t.setdefault(part, {}) if create else t.get(part) if isinstance(t, dict) else None
    return (t if isinstance(t, dict) else None), name


def _linear_sizing(d: dict, ctx: _Ctx):
    """``(d with the plant-sized defaults filled in, {key: value}, notes)`` for a linear plant that
    leaves a key of ``SIZED_KEYS`` out; None otherwise, or where the keys the sizing reads are
    malformed (the validation of the spec itself then says what is wrong)."""
    import copy

    from ..sizing import SIZED_KEYS, size_to_plant

    def has(key):
        t, name = _slot(d, key)
        return t is not None and name in t

    missing = [k for k in SIZED_KEYS if not (has(k) or (k == "dt" and "sample_time" in d))]
    pt = d.get("plant", {})
    if not missing or not isinstance(pt, dict) or pt.get("model", "linear" if set(pt) & set(LINEAR_PLANT_KEYS)
                                                              else "paper") != "linear":
        return None
    try:
        _, plant, file_monitored = _plant_section(d, ctx)
        sensors = tuple(plant.sensor_names)
        monitored = _names(d["monitored"], "monitored", ctx, sensors) if "monitored" in d else file_monitored
        if not monitored:
            return None
        given = {}
        dt_key = "sample_time" if "sample_time" in d else "dt"
        if dt_key in d:
            given["dt"] = _number(d, dt_key, None, ctx, dt_key, low=0.0, low_open=True)
        for k in ("horizon", "T_r", "log_dt"):
            if k in d:
                given[k] = _number(d, k, None, ctx, k, low=0.0, allow_inf=k == "T_r")
        rt = _table(d, "reference", ctx)
        for k in ("start", "end"):
            if k in rt:
                given[f"reference.{k}"] = _number(rt, k, None, ctx, f"reference.{k}", allow_inf=k == "end")
        if "value" in rt:
            given["reference.value"] = parse_distribution(rt["value"], ctx=ctx, key="reference.value")
        ch = rt.get("input", 0)
        inputs = tuple(plant.input_names)
        ch = inputs.index(ch) if isinstance(ch, str) and ch in inputs else ch
        if isinstance(ch, bool) or not isinstance(ch, int) or not 0 <= ch < len(inputs):
            return None
        ft = _table(d, "faults", ctx)
        if "onset" in ft:
            given["faults.onset"] = parse_distribution(ft["onset"], ctx=ctx, key="faults.onset", low=0.0)
        drawn = parse_distribution(ft.get("type", DEFAULT_FAULT_TYPES),
                                   ctx=ctx, key="faults.type", kind="str", allowed=CAMPAIGN_FAULT_TYPES).outcomes()
        for k in SIZED_KEYS:
            kind = k.rpartition(".")[2] if k.startswith("faults.magnitude.") else None
            if (has(k) or (kind is not None and kind not in drawn)) and k not in given:
                given[k] = True                      # given (or a type not drawn): not sized
        obs = d.get("observer", {})
        cdes = d.get("controller_design", {})
        if not isinstance(obs, dict) or not isinstance(cdes, dict):
            return None
        sizing = size_to_plant(plant, monitored, given=given, channel=ch,
                               observer_options=_observer_options(obs, ctx),
                               controller_options=_controller_options(cdes, ctx))
    except ConfigError:
        raise
    except ForkliftFTCError as exc:
        keys = ", ".join(k for k in missing if k not in given)
        raise ConfigError(f"{ctx.source}: the defaults of {keys} are sized to a linear plant, and here they cannot "
                          f"be: {' '.join(str(exc).split())}; give them in the spec") from None
    d2 = copy.deepcopy(d)
    for k, v in sizing.values.items():
        t, name = _slot(d2, k, create=True)
        t[name] = v
    return d2, dict(sizing.values), sizing.notes


def _campaign_from_dict(d: dict, ctx: _Ctx) -> CampaignSpec:
    from ..design.controller import VARIANTS

    source = ctx.source
    for k in ("runs", "seed"):
        if k not in d:
            raise ctx.err(k, "is required")
    runs = d["runs"]
    if isinstance(runs, bool) or not isinstance(runs, int):
        raise ctx.err("runs", f"must be an integer number of runs, got {runs!r}")
    if runs < 1:
        raise ctx.err("runs", f"must be >= 1 (the number of Monte Carlo runs N), got {runs}")
    seed = _number(d, "seed", 0, ctx, "seed", low=0, integer=True)
    share = _number(d, "fault_free_share", 0.2, ctx, "fault_free_share", low=0.0, high=1.0)
    if "dt" in d and "sample_time" in d:
        raise ctx.err("sample_time", "give the sample time once: dt or sample_time, not both")
    dt_key = "sample_time" if "sample_time" in d else "dt"
    dt = _number(d, dt_key, 1e-4, ctx, dt_key, low=0.0, low_open=True)
    disc = d.get("discretisation", "zoh")
    if disc not in ("zoh", "euler"):
        raise ctx.err("discretisation", f"must be \"zoh\" (exact over a sample) or \"euler\", got {disc!r}")
    horizon = _number(d, "horizon", 20.0, ctx, "horizon", low=0.0, low_open=True)
    if dt > horizon:
        raise ctx.err("dt", f"dt = {dt:g} must not exceed the horizon = {horizon:g}")
    T_r = _number(d, "T_r", 8.0, ctx, "T_r", low=0.0, allow_inf=True)
    log_dt = _number(d, "log_dt", max(dt, 1e-3), ctx, "log_dt", low=0.0, low_open=True)
    ratio = log_dt / dt
    if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise ctx.err("log_dt", f"must be a whole multiple of dt = {dt:g}, got {log_dt:g}")
    name = d.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ctx.err("name", f"must be a string, got {name!r}")
    desc = d.get("description", "")
    if not isinstance(desc, str):
        raise ctx.err("description", f"must be a string, got {desc!r}")
    ctrls = d.get("controllers", ["ismc", "smc", "noftc"])
    if isinstance(ctrls, str):
        ctrls = [ctrls]
    if not isinstance(ctrls, list) or not ctrls:
        raise ctx.err("controllers", f"must be a non-empty list of {', '.join(VARIANTS)}, got {ctrls!r}")
    for c in ctrls:
        if not isinstance(c, str) or c not in VARIANTS:
            raise ctx.err("controllers", f"unknown controller {c!r}; known: {', '.join(VARIANTS)}")
    if len(set(ctrls)) != len(ctrls):
        raise ctx.err("controllers", f"duplicated controller(s) in {ctrls!r}")
    if "T_r" in d:             # as in scenario files: the default 8 s is left alone
        from ..sim.scenario import check_switch_time

        try:
            for c in ctrls:
                check_switch_time(T_r, horizon, c)
        except ForkliftFTCError as exc:
            raise ctx.err("T_r", str(exc)) from None
    plant, model_pl, file_monitored = _plant_section(d, ctx)
    linear = plant.model == "linear"
    states, sensors = tuple(model_pl.state_names), tuple(model_pl.sensor_names)
    if "monitored" in d:
        monitored = _names(d["monitored"], "monitored", ctx, sensors)
    elif file_monitored is not None:
        monitored = tuple(file_monitored)
    elif linear:
        raise ctx.err("monitored", f"is required with a linear plant whose file names none: the sensors to "
                                   f"monitor, of {', '.join(sensors)}")
    else:
        monitored = ("gamma", "p", "delta")
    if not monitored:
        raise ctx.err("monitored", "must name at least one sensor")

    # uncertainty ----------------------------------------------------------------------------
    ut = _table(d, "uncertainty", ctx)
    um = ut.get("model", "none" if linear else "paper")
    if um not in UNCERTAINTY_MODELS:
        raise ctx.err("uncertainty.model", f"unknown uncertainty model {um!r}; known: {', '.join(UNCERTAINTY_MODELS)}")
    if um == "paper" and linear:
        raise ctx.err("uncertainty.model", "'paper' is the forklift's structured model error (theory §1.4); for a "
                                           "linear plant choose 'ball' (a bound on ||dA||, ||dB||) or 'none'")
    scale = parse_distribution(ut.get("scale", 0.1), ctx=ctx, key="uncertainty.scale", low=0.0,
                               what="a scale must be >= 0")
    rA = _number(ut, "dA_radius", 0.1, ctx, "uncertainty.dA_radius", low=0.0)
    rB = _number(ut, "dB_radius", 0.1, ctx, "uncertainty.dB_radius", low=0.0)
    norm = ut.get("norm", "spectral")
    if norm not in ("spectral", "frobenius"):
        raise ctx.err("uncertainty.norm", f"must be 'spectral' or 'frobenius', got {norm!r}")
    fill = ut.get("fill", "volume")
    if fill not in ("volume", "surface"):
        raise ctx.err("uncertainty.fill", f"must be 'volume' or 'surface', got {fill!r}")
    dA_rows = _names(ut.get("dA_rows", list(states) if linear else [s for s in states if s not in SBW_KINEMATIC_ROWS]),
                     "uncertainty.dA_rows", ctx, states, what="state")
    dB_rows = _names(ut.get("dB_rows", list(states) if linear else ["delta_dot"]), "uncertainty.dB_rows", ctx, states,
                     what="state")
    if um != "ball":
        for k in ("dA_radius", "dB_radius", "norm", "fill", "dA_rows", "dB_rows"):
            if k in ut:
                raise ctx.err(f"uncertainty.{k}", f"applies only to model = 'ball', got model = {um!r}")
    if um != "paper" and "scale" in ut:
        raise ctx.err("uncertainty.scale", f"applies only to model = 'paper', got model = {um!r}")
    uncertainty = UncertaintySpec(um, scale, rA, rB, norm, fill, dA_rows, dB_rows)

    # theta, noise, reference -------------------------------------------------------------------
    tt = _table(d, "theta", ctx)
    if not model_pl.n_disturbances:
        on = [k for k, v in tt.items() if not (k == "enabled" and v is False)]
        if on:
            raise ctx.err(f"theta.{on[0]}", "has no effect: theta enters the sensors through H (y = C x + H theta) "
                                            "and the plant has no H; give the plant an H or leave [theta] out")
        tt = {"enabled": False}
    theta = ThetaSpec(
        enabled=parse_distribution(tt.get("enabled", True), ctx=ctx, key="theta.enabled", kind="bool"),
        amplitude=parse_distribution(tt.get("amplitude", 1.0), ctx=ctx, key="theta.amplitude"),
        omega=parse_distribution(tt.get("omega", 2.0), ctx=ctx, key="theta.omega", low=0.0,
                                 what="a frequency must be >= 0"),
        phase=parse_distribution(tt.get("phase", 0.0), ctx=ctx, key="theta.phase"))
    nt = _table(d, "noise", ctx)
    noise = NoiseSpec(parse_distribution(nt.get("sd", 0.0), ctx=ctx, key="noise.sd", low=0.0,
                                         what="a noise level must be >= 0"),
                      _names(nt.get("sensors", "all"), "noise.sensors", ctx, sensors))
    rt = _table(d, "reference", ctx)
    r0 = _number(rt, "start", 2.0, ctx, "reference.start", low=0.0)
    r1 = _number(rt, "end", 16.0, ctx, "reference.end", allow_inf=True)
    if not r1 > r0:
        raise ctx.err("reference.end", f"must be > start = {r0:g}, got {r1:g}")
    ch = rt.get("input", 0)
    inputs = tuple(model_pl.input_names)
    if isinstance(ch, str) and ch in inputs:
        ch = inputs.index(ch)
    elif isinstance(ch, bool) or not isinstance(ch, int) or not 0 <= ch < len(inputs):
        raise ctx.err("reference.input", f"must be an input name ({', '.join(inputs)}) or an index 0..{len(inputs) - 1}, "
                                         f"got {ch!r}")
    reference = ReferenceSpec(parse_distribution(rt.get("value", 0.1), ctx=ctx, key="reference.value"), r0, r1, ch)

    # detection ----------------------------------------------------------------------------
    dtab = _table(d, "detection", ctx)
    J = parse_distribution(dtab.get("J", 0.02), ctx=ctx, key="detection.J", low=0.0, low_open=True,
                           what="a detection threshold must be > 0")
    T_d = _number(dtab, "T_d", 0.02, ctx, "detection.T_d", low=0.0)
    roc = dtab.get("roc", {})
    if not isinstance(roc, dict) or set(roc) - {"min", "max", "count"}:
        raise ctx.err("detection.roc", f"must be a table with keys min, max, count, got {roc!r}")
    rmin = _number(roc, "min", 1e-3, ctx, "detection.roc.min", low=0.0, low_open=True)
    rmax = _number(roc, "max", 1.0, ctx, "detection.roc.max", low=rmin, low_open=True)
    rcount = _number(roc, "count", 37, ctx, "detection.roc.count", low=2, integer=True)
    if rcount > 1000:
        raise ctx.err("detection.roc.count", f"must be <= 1000, got {rcount}")
    # the default: calibrated on healthy runs where the spec states an uncertainty set (theory §4.14)
    thr = dtab.get("threshold", "adaptive" if um == "none" else "calibrated")
    if thr not in THRESHOLD_MODES:
        raise ctx.err("detection.threshold", f"must be one of {', '.join(THRESHOLD_MODES)}, got {thr!r}")
    n_sigma = _number(dtab, "n_sigma", 4.0, ctx, "detection.n_sigma", low=0.0)
    diags = dtab.get("diagnosers", ())
    if "diagnosers" in dtab:
        if "threshold" in dtab:
            raise ctx.err("detection.diagnosers", "give either threshold (one diagnoser) or diagnosers, not both")
        if isinstance(diags, str) or not isinstance(diags, (list, tuple)) or not diags:
            raise ctx.err("detection.diagnosers", f"must be a non-empty list of {', '.join(DIAGNOSERS)}, got {diags!r}")
        bad = [x for x in diags if x not in DIAGNOSERS]
        if bad:
            raise ctx.err("detection.diagnosers", f"unknown diagnoser(s) {bad}; known: {', '.join(DIAGNOSERS)}")
        if len(set(diags)) != len(diags):
            raise ctx.err("detection.diagnosers", f"names a diagnoser twice: {list(diags)}")
        if diags[0] in POST_DIAGNOSERS:
            raise ctx.err("detection.diagnosers", "the first (primary) diagnoser must be an observer (calibrated, "
                                                  "adaptive, fixed or robust): the Kalman baseline, the CUSUM and the parity "
                                                  "relations run on its trajectories")
        if "cusum" in diags and diags[0] in ("fixed", "calibrated"):
            raise ctx.err("detection.diagnosers", "cusum needs a primary with the uncertainty-aware threshold "
                                                  "(adaptive or robust): its false-alarm model rests on that bound")
        diags = tuple(diags)
    kal = dtab.get("kalman", {})
    if not isinstance(kal, dict):
        raise ctx.err("detection.kalman", f"must be a table, got {kal!r}")
    kal_keys = {"x_ref", "u_ref", "bias_rate", "noise_floor", "n_sigma"}
    if set(kal) - kal_keys:
        raise ctx.err("detection.kalman", f"unknown key(s) {sorted(set(kal) - kal_keys)}; known: {sorted(kal_keys)}")
    kal = {k: _number(kal, k, None, ctx, f"detection.kalman.{k}", low=0.0, low_open=k != "n_sigma") for k in kal}
    if kal and "kalman" not in diags:
        raise ctx.err("detection.kalman", "tunes the Kalman baseline: list \"kalman\" in diagnosers")
    detection = DetectionSpec(J, T_d, rmin, rmax, rcount, thr, n_sigma, diags, kal)
    calibration = _calibration(_table(d, "calibration", ctx), detection, ctx)

    # faults -------------------------------------------------------------------------------
    ft = _table(d, "faults", ctx)
    ftype = parse_distribution(ft.get("type", DEFAULT_FAULT_TYPES),
                               ctx=ctx, key="faults.type", kind="str", allowed=CAMPAIGN_FAULT_TYPES)
    fsensor = ft.get("sensor", {"dist": "choice", "values": list(monitored)})
    named = fsensor.get("values", [fsensor.get("value")]) if isinstance(fsensor, dict) else [fsensor]
    for v in (named if isinstance(named, list) else []):      # a non-array: parse_distribution says so
        if isinstance(v, str) and v not in sensors:
            raise ctx.err("faults.sensor", f"unknown sensor {v!r}; known: {', '.join(sensors)}")
        if isinstance(v, str) and v not in monitored:
            raise ctx.err("faults.sensor", f"sensor {v!r} is not monitored; campaign faults act on the "
                                           f"monitored sensors {', '.join(monitored)}")
    fsensor = parse_distribution(fsensor, ctx=ctx, key="faults.sensor", kind="str", allowed=monitored)
    onset = parse_distribution(ft.get("onset", {"dist": "uniform", "low": 3.0, "high": 6.0}), ctx=ctx,
                               key="faults.onset", low=0.0, high=horizon, high_open=True,
                               what=f"an onset must lie in [0, horizon = {horizon:g}) s")
    duration = parse_distribution(ft.get("duration", math.inf), ctx=ctx, key="faults.duration", low=0.0,
                                  low_open=True, allow_inf=True, what="a duration must be > 0")
    fsign = ft.get("sign", "random")
    if fsign not in ("random", "positive", "negative"):
        raise ctx.err("faults.sign", f"must be 'random', 'positive' or 'negative', got {fsign!r}")
    mt = ft.get("magnitude", {})
    if not isinstance(mt, dict):
        raise ctx.err("faults.magnitude", f"must be a table keyed by fault type, got {type(mt).__name__}")
    bad = sorted(set(mt) - set(CAMPAIGN_FAULT_TYPES))
    if bad:
        raise ctx.err("faults.magnitude", f"unknown fault type(s) {bad}; known: {', '.join(CAMPAIGN_FAULT_TYPES)}")
    mags = {}
    for t in ftype.outcomes():
        spec_m = mt.get(t, DEFAULT_MAGNITUDES[t])
        hi = 1.0 if t == "gain" else None
        mags[t] = parse_distribution(spec_m, ctx=ctx, key=f"faults.magnitude.{t}", low=0.0, high=hi,
                                     low_open=(t == "saturation"),
                                     what=("a saturation limit must be > 0" if t == "saturation" else
                                           "a gain-fault magnitude (loss fraction) must lie in [0, 1]"
                                           if t == "gain" else "a fault magnitude must be >= 0"))
    faults = FaultSpec(ftype, fsensor, onset, duration, fsign, mags)

    # designs ------------------------------------------------------------------------------
    obs = d.get("observer", {})
    cdes = d.get("controller_design", {})
    for key, tab in (("observer", obs), ("controller_design", cdes)):
        if not isinstance(tab, dict):
            raise ctx.err(key, f"must be a table, got {type(tab).__name__}")
    obs = _observer_options(obs, ctx)
    cdes = _controller_options(cdes, ctx)

    et = _table(d, "execution", ctx)
    engine = d.get("engine", "auto")
    if engine not in ENGINES:
        raise ctx.err("engine", f"unknown engine {engine!r}; known: {', '.join(ENGINES)}")
    if engine == "auto":
        # the lane engine gives the scalar one's bits, noise included, and is faster per run; a
        # noisy campaign too small to pay for its kernel compiles (about 4 s each) stays on the
        # scalar engine
        noisy = (bool(noise.sensors) and not (isinstance(noise.sd, Fixed) and not noise.sd.value > 0)) \
            or "noise" in ftype.outcomes()
        steps = runs * (len(ctrls) + 1) * horizon / dt
        engine = "scalar" if noisy and steps < AUTO_SIMD_STEPS else "simd"
    execution = ExecutionSpec(_number(et, "chunk_size", 50, ctx, "execution.chunk_size", low=1, integer=True),
                              _number(et, "max_log_mb", 512.0, ctx, "execution.max_log_mb", low=1.0))
    rpt = _table(d, "report", ctx)
    report = ReportSpec(_number(rpt, "magnitude_bins", 4, ctx, "report.magnitude_bins", low=1, integer=True),
                        _number(rpt, "size_bins", 6, ctx, "report.size_bins", low=1, integer=True))
    return CampaignSpec(name=name, description=desc, runs=runs, seed=seed, fault_free_share=share, dt=dt,
                        horizon=horizon, T_r=T_r, log_dt=log_dt, discretisation=disc, engine=engine,
                        controllers=tuple(ctrls),
                        monitored=monitored,
                        plant=plant, uncertainty=uncertainty, theta=theta, noise=noise, reference=reference,
                        detection=detection, calibration=calibration, faults=faults, observer=obs, controller_design=cdes,
                        execution=execution, report=report, source=source)


def _calibration(ct: dict, detection, ctx: _Ctx):
    """``[calibration]`` (theory §4.14); only with the calibrated diagnoser."""
    from ..design.calibration import MODES, conformal_rank
    from ..errors import DesignError
    from .spec import CalibrationSpec

    if ct and "calibrated" not in detection.diagnoser_list:
        raise ctx.err("calibration", "applies to the calibrated threshold: [detection] threshold = \"calibrated\" "
                                     "or \"calibrated\" in diagnosers")
    runs = _number(ct, "runs", 1000, ctx, "calibration.runs", low=1, integer=True)
    seed = ct.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ctx.err("calibration.seed", f"must be an integer >= 0, got {seed!r}")
    alpha = _number(ct, "alpha", 0.01, ctx, "calibration.alpha", low=0.0, low_open=True)
    if not alpha < 1:
        raise ctx.err("calibration.alpha", f"must lie in (0, 1), got {alpha!r}")
    mode = ct.get("mode", "pac")
    if mode not in MODES:
        raise ctx.err("calibration.mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    delta = _number(ct, "delta", 0.05, ctx, "calibration.delta", low=0.0, low_open=True)
    if not delta < 1:
        raise ctx.err("calibration.delta", f"must lie in (0, 1), got {delta!r}")
    file = ct.get("file")
    if file is not None:
        if not isinstance(file, str) or not file:
            raise ctx.err("calibration.file", f"must be a path, got {file!r}")
        if ctx.source not in ("campaign", "") or ctx.base_dir is not None:
            # absolute: the same string (and spec hash) whether the spec is read from its folder or a
            # campaign directory's copy is resumed from elsewhere
            file = os.path.abspath(_path(ctx, file))
    elif "calibrated" in detection.diagnoser_list:
        try:
            conformal_rank(runs, alpha, mode=mode, delta=delta)
        except DesignError as exc:
            raise ctx.err("calibration.runs", str(exc)) from None
    return CalibrationSpec(runs, seed, alpha, mode, delta, file)


def _observer_options(obs: dict, ctx: _Ctx) -> dict:
    from ..design.observer import observer_options
    from ..design.options import ObserverOptions

    obs = dict(obs)
    for k in ("J", "T_d", "n_sigma"):
        if k in obs:
            raise ctx.err(f"observer.{k}", f"give {k} in [detection], not in [observer]")
    if "uncertainty" in obs:
        raise ctx.err("observer.uncertainty", "a campaign designs its threshold from its own [uncertainty], "
                                              "[plant] and [noise] tables ([detection] threshold = \"adaptive\"); "
                                              "remove it from [observer]")
    preset = obs.pop("preset", "default")
    if not isinstance(preset, str):
        raise ctx.err("observer.preset", f"must be a preset name (a string), got {preset!r}")
    try:
        opts = observer_options(preset, **obs)
    except ForkliftFTCError as exc:
        raise ctx.err("observer.preset", str(exc)) from None
    bad = sorted(set(opts) - (ObserverOptions.names() - {"J", "T_d"}))
    if bad:
        try:
            ObserverOptions.check_keys(opts, what="observer options", reserved=("J", "T_d"), reserved_by="[detection]")
        except ForkliftFTCError as exc:
            raise ctx.err(f"observer.{bad[0]}", str(exc)) from None
    _check_poles(ObserverOptions, opts, "observer", ctx)
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in opts.items()}


def _controller_options(cd: dict, ctx: _Ctx) -> dict:
    from ..design.options import ControllerOptions

    bad = sorted(set(cd) - ControllerOptions.names())
    if bad:
        try:
            ControllerOptions.check_keys(cd, what="controller options", reserved_by="the campaign's T_r and controllers")
        except ForkliftFTCError as exc:
            raise ctx.err(f"controller_design.{bad[0]}", str(exc)) from None
    _check_poles(ControllerOptions, cd, "controller_design", ctx)
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in cd.items()}


def _check_poles(cls, opts: dict, table: str, ctx: _Ctx) -> None:
    """The form of the pole options of a design table (a list of numbers), named by key."""
    from .._validate import as_poles

    for name in cls._POLE_OPTIONS:
        if opts.get(name) is not None:
            try:
                as_poles(name, opts[name])
            except ForkliftFTCError as exc:
                raise ctx.err(f"{table}.{name}", str(exc)) from None
