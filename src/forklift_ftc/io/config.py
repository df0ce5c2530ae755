"""TOML configuration of user scenarios (``forklift-ftc simulate --config FILE.toml``).

Layout (every key optional except where noted; see ``examples/*.toml``)::

    name = "my-case"
    plant = "paper"          # "paper", "paper-phys", "forklift" (from [forklift]) or a [plant] table
    dt = 1e-4                # [s]
    horizon = 20.0           # [s]
    T_r = 8.0                # FTC switch-on [s]
    controller = "ismc"      # "ismc", "smc", "noftc" or "none" (open loop: [[reference]] is u)
    monitored = ["gamma", "p", "delta"]
    uncertainty = 0.1        # scale of the theory §1.4 dA/dB realisation (paper plants), 0/false: off
    recovery_end = 20.0

    [theta]                  # output disturbance theta = bias + amplitude sin(omega t + phase)
    enabled = true
    amplitude = 1.0
    omega = 2.0

    [[reference]]            # piecewise-constant r (or u in open loop)
    start = 2.0
    end = 16.0
    value = 0.1

    [[faults]]               # one table per fault; type = gain|stuck|bias|drift|noise|dropout|saturation
    type = "gain"
    sensor = "gamma"
    gain = 0.3
    start = 4.0

    [observer]               # keyword options of design_observer (poles, kappa, delta, theta_mode, ...)
                             # and preset = "default" | "fhat-nu" | "paper-literal" | "low-gain"
    [controller_design]      # keyword options of design_controller (reference_poles, error_poles, tau, ...)
    [forklift]               # ForkliftParams overrides and aligning_sign, for plant = "forklift"
    [plant]                  # A, B, C, H (nested lists), state_names, input_names, sensor_names, name
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np


from ..errors import ConfigError, ForkliftFTCError
from ..design.observer import observer_options
from ..faults import fault_from_dict
from ..models.forklift import ForkliftParams, forklift_plant, paper_plant, paper_uncertainty
from ..models.plant import LinearPlant
from ..sim.scenario import Scenario, Step, Theta

TOP_KEYS = {"name", "description", "plant", "dt", "horizon", "T_r", "controller", "monitored", "uncertainty",
            "recovery_end", "theta", "reference", "faults", "observer", "controller_design", "forklift"}
THETA_KEYS = {"enabled", "amplitude", "omega", "phase", "bias"}
PLANT_KEYS = {"A", "B", "C", "H", "state_names", "input_names", "sensor_names", "name"}


def load_config(path) -> Scenario:
    """Read a TOML scenario file and return the validated :class:`Scenario`.

    Raises
    ------
    ConfigError
        File missing or not valid TOML, unknown key, or any invalid value (the message names the
        file and the key).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return scenario_from_dict(data, source=str(path))


def _err(source: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{source}: [{key}] {msg}")


def plant_from_dict(d: dict, *, source: str = "config") -> LinearPlant:
    """A :class:`LinearPlant` from a ``[plant]`` table (A, B, C, H as nested lists, names)."""
    if not isinstance(d, dict):
        raise _err(source, "plant", f"must be a table or a preset name, got {type(d).__name__}")
    unknown = set(d) - PLANT_KEYS
    if unknown:
        raise _err(source, "plant", f"unknown key(s) {sorted(unknown)}; known: {sorted(PLANT_KEYS)}")
    for k in ("A", "B", "C"):
        if k not in d:
            raise _err(source, "plant", f"missing matrix {k}")
    try:
        return LinearPlant(A=d["A"], B=d["B"], C=d["C"], H=d.get("H"), state_names=d.get("state_names"),
                           input_names=d.get("input_names"), sensor_names=d.get("sensor_names"),
                           name=d.get("name", "plant"))
    except ForkliftFTCError as exc:
        raise _err(source, "plant", str(exc)) from None


def scenario_from_dict(d: dict, *, source: str = "config") -> Scenario:
    """Build a :class:`Scenario` from a parsed config dict (layout in the module docstring)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: the config must be a table")
    unknown = set(d) - TOP_KEYS
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)}; known: {sorted(TOP_KEYS)}")
    key = "plant"
    try:
        spec = d.get("plant", "paper")
        fk = dict(d.get("forklift", {}))
        if isinstance(spec, str):
            if spec == "paper":
                plant = paper_plant()
            elif spec == "paper-phys":
                plant = paper_plant(physical=True)
            elif spec == "forklift":
                sign = fk.pop("aligning_sign", 1)
                plant = forklift_plant(ForkliftParams().replace(**fk), aligning_sign=sign)
            else:
                raise ConfigError(f"must be 'paper', 'paper-phys', 'forklift' or a [plant] table, got {spec!r}")
        else:
            plant = plant_from_dict(spec, source=source)
        key = "uncertainty"
        unc = d.get("uncertainty", 0.1 if plant.n_states == 6 and isinstance(spec, str) else 0)
        if isinstance(unc, bool):
            unc = 0.1 if unc else 0
        if not isinstance(unc, (int, float)):
            raise ConfigError(f"must be a number (scale) or true/false, got {unc!r}")
        if unc and not isinstance(spec, str):
            raise ConfigError("a scale applies only to the forklift presets (the dA/dB realisation of theory §1.4)")
        uncertainty = paper_uncertainty(unc) if unc else None
        key = "theta"
        th = d.get("theta", {})
        if not isinstance(th, dict):
            raise ConfigError(f"must be a table, got {type(th).__name__}")
        bad = set(th) - THETA_KEYS
        if bad:
            raise ConfigError(f"unknown key(s) {sorted(bad)}; known: {sorted(THETA_KEYS)}")
        theta = Theta(**{k: v for k, v in th.items() if k != "enabled"}) if th.get("enabled", True) else None
        key = "reference"
        ref = d.get("reference", [{"start": 2.0, "end": 16.0, "value": 0.1}] if "reference" not in d else [])
        if not isinstance(ref, list):
            raise ConfigError("must be an array of tables [[reference]] with start, end, value")
        steps = tuple(Step(start=r.get("start", 0.0), end=r.get("end", math.inf), value=r["value"],
                           channel=r.get("channel", 0)) for r in ref)
        key = "faults"
        fl = d.get("faults", [])
        if not isinstance(fl, list):
            raise ConfigError("must be an array of tables [[faults]]")
        faults = tuple(fault_from_dict(f) for f in fl)
        for f in faults:
            plant.sensor_index(f.sensor)
        key = "monitored"
        monitored = d.get("monitored", ("gamma", "p", "delta"))
        if isinstance(monitored, str):
            monitored = (monitored,)
        if not isinstance(monitored, (list, tuple)):
            raise ConfigError(f"must be a sensor name or a list of sensor names, got {monitored!r}")
        for sname in monitored:
            plant.sensor_index(sname)
        key = "controller"
        ctrl = d.get("controller", "ismc")
        ctrl = None if ctrl in ("none", "off", "open-loop") else ctrl
        key = "observer"
        obs = dict(d.get("observer", {}))
        obs = observer_options(obs.pop("preset", "default"), **obs)
        key = "controller_design"
        cd = dict(d.get("controller_design", {}))
        key = "scenario"
        return Scenario(plant=plant, faults=faults, monitored=tuple(monitored),
                        horizon=d.get("horizon", 20.0), dt=d.get("dt", 1e-4), uncertainty=uncertainty, theta=theta,
                        reference=steps, controller=ctrl, T_r=d.get("T_r", 8.0), observer_options=obs,
                        controller_options=cd, name=str(d.get("name", Path(source).stem)),
                        description=str(d.get("description", "")), recovery_end=d.get("recovery_end"))
    except ConfigError as exc:
        if str(exc).startswith(source):
            raise
        raise _err(source, key, str(exc)) from None
    except (ForkliftFTCError, KeyError, TypeError, ValueError, AttributeError) as exc:
        msg = f"missing key {exc}" if isinstance(exc, KeyError) and not isinstance(exc, ForkliftFTCError) else str(exc)
        raise _err(source, key, msg) from None


PLANT_FILE_KEYS = PLANT_KEYS | {"monitored", "plant"}


def load_plant_file(path) -> tuple[LinearPlant, tuple | None]:
    """Read a plant file: the matrices and names at top level (or under ``[plant]``) and an
    optional ``monitored`` list.  Returns ``(plant, monitored or None)``.

    Example::

        name = "dc-motor"
        A = [[-10.0, 1.0], [-0.02, -2.0]]
        B = [[0.0], [2.0]]
        C = [[1.0, 0.0], [0.0, 1.0]]
        sensor_names = ["speed", "current"]
        monitored = ["speed"]
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read plant file: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    unknown = set(data) - PLANT_FILE_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {sorted(unknown)}; known: {sorted(PLANT_FILE_KEYS)}")
    table = data.get("plant", {k: v for k, v in data.items() if k in PLANT_KEYS})
    plant = plant_from_dict(table, source=str(path))
    mon = data.get("monitored")
    if isinstance(mon, str):
        mon = (mon,)
    if mon is not None:
        if not isinstance(mon, list) or not mon:
            raise ConfigError(f"{path}: [monitored] must be a non-empty list of sensor names, got {mon!r}")
        try:
            for s in mon:
                plant.sensor_index(s)
        except ForkliftFTCError as exc:
            raise ConfigError(f"{path}: [monitored] {exc}") from None
        mon = tuple(mon)
    return plant, mon


def load_log_csv(path, plant: LinearPlant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a recorded log: CSV with a ``t`` column, ``y_<sensor>`` for every sensor and
    ``u_<input>`` for every input (the layout ``SimResult.to_dataframe().to_csv`` writes).

    Returns ``(t (K,), y (K, p), u (K, m))``; empty cells / NaN in y mark dropouts.
    """
    import pandas as pd

    path = Path(path)
    try:
        df = pd.read_csv(path)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read log: {exc.strerror or exc}") from None
    except (ValueError, pd.errors.ParserError) as exc:
        raise ConfigError(f"{path}: not a CSV log: {exc}") from None
    need = ["t"] + [f"y_{s}" for s in plant.sensor_names] + [f"u_{s}" for s in plant.input_names]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise ConfigError(f"{path}: missing column(s) {missing}; a log needs {need}")
    try:
        t = df["t"].to_numpy(dtype=float)
        y = df[need[1:1 + plant.n_sensors]].to_numpy(dtype=float)
        u = df[need[1 + plant.n_sensors:]].to_numpy(dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: non-numeric values: {exc}") from None
    if t.size < 2:
        raise ConfigError(f"{path}: a log needs at least 2 samples, got {t.size}")
    dts = np.diff(t)
    if not np.all(np.isfinite(t)) or dts.min() <= 0 or (dts.max() - dts.min()) > 1e-6 * dts.mean():
        raise ConfigError(f"{path}: column t must be uniformly sampled and increasing "
                          f"(steps from {dts.min():.6g} to {dts.max():.6g} s)")
    return t, y, u
