"""Campaign execution: per-run draws -> scenarios -> batch simulation -> one metrics row per run.

Reproducibility
---------------
Run ``i`` draws everything from ``SeedSequence(seed).spawn(N)[i]`` (built directly as
``SeedSequence(seed, spawn_key=(i,))``, which is the same sequence), split into one sub-stream
per group of quantities (:data:`STREAMS`), so a run's draws do not depend on N, on the chunk it
lands in, on the worker that runs it or on how often the campaign was resumed; changing one
group's distribution leaves the other groups' draws unchanged.  Whether run ``i`` is fault-free
is fixed by its index (``floor((i + 1) s) > floor(i s)`` for the share ``s``), which gives exactly
``floor(N s)`` fault-free runs spread evenly.

Per draw, the fault-free baseline (same plant, uncertainty, theta, reference and sensor noise;
no fault; FTC off, theory §6) and one run per compared controller.  The baselines of a batch of
draws run as one engine batch without the observer (with FTC off their plant trajectory does not
use it: ``simulate(observe=False)``), the controllers' runs as another; observers and
controllers are designed once per distinct design (plant, options, J) and cached per process.

Per-run metrics (:func:`reduce_run`; times in s, fault quantities in the sensor's unit)
--------------------------------------------------------------------------------------
``detected``: the faulty channel's latched flag (kernel, exact at dt) lies in
``[onset, fault_end + T_d]``; ``detection_delay = t_flag - onset``.  ``missed``: a run with an
active fault that is not detected.  ``isolated``: detected and no other channel flagged by ``fault_end + T_d``
(nor any channel before the onset).  ``false_alarm``: any flag in a fault-free run, or a flag on a
healthy channel (at any time), or on the faulty channel before its onset.
``recon_nrmse = RMS(f_hat - f) / RMS(f)`` on the faulty channel over ``[onset + 0.5, fault_end)``
(the whole window if shorter), with ``f`` the fault alone (the sensor noise removed exactly).
``fault_active``: the fault changes the reading (peak ``|f| > 1e-9``, or a dropout); an inactive
fault (e.g. a saturation limit above the signal) has nothing to detect and is left out of the
detection statistics.
``t_rec``: theory §6 recovery time, counted from ``max(T_r, onset)`` to the horizon with
``tol_j = 0.05 max |x_ff,j|`` (``inf``: not recovered); ``peak_dev_rel = max_j max_{t >= onset}
|x_j - x_ff,j| / max |x_ff,j|`` over the monitored outputs.

ROC statistics (re-thresholding from the log)
---------------------------------------------
The persistent level ``m(t) = min |f_hat| over [t - T_d, t]`` (``inf`` where the channel's sample
is NaN) is computed from the ``log_dt`` log: the detector of theory §4.6 with threshold J flags at
the first t with ``m(t) > J``.  Stored per run: ``hl_<sensor>`` = max of m over the channel's
healthy time (whole run; the faulty channel before its onset), ``fa_level`` = their maximum (a
false alarm at J iff ``fa_level > J``), and ``det_delay_grid`` = the detection delay at each
threshold of ``detection.roc`` (NaN: not detected at that J, or the channel already flagged
before the onset).  Approximations: the minimum is taken over the logged samples only (a dip
between two log samples is missed, so the re-thresholded detector can flag slightly earlier than
the kernel), and the trajectory is the one simulated with the run's own J (flags change the
corrections after T_r; before T_r the trajectory does not depend on J).  ``det_delay_rethr``
(re-thresholded at the run's own J) lets the report measure the agreement with the kernel.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, ForkliftFTCError, ParameterError
from ..faults import Bias, Drift, Dropout, Gain, Noise, Saturation, Stuck
from ..metrics import recovery_time
from ..models.plant import Uncertainty
from ..sim.scenario import Scenario, Step, Theta
from .spec import CampaignSpec, Fixed

#: Independent sub-streams of a run's SeedSequence, in spawn order.
STREAMS = ("plant", "uncertainty", "theta", "noise", "reference", "detection", "fault")
#: Columns of the log record per sim: t, x(6), y(6), f(6), f_hat(3), flags(3), rho(3), u, r, xs(6), sigma, nu(3).
_LOG_WIDTH_6 = 40

#: A fault whose signal never exceeds this [sensor unit] changes nothing (e.g. a saturation limit
#: above the signal) and is "inactive": left out of the detection statistics.
ACTIVE_FAULT = 1e-9

_ENGINE_LOCK = threading.Lock()      # in-process Dask workers (threads) take turns on the engine
_CACHE_LOCK = threading.Lock()
_PLANTS: dict = {}
_OBSERVERS: dict = {}
_CONTROLLERS: dict = {}
_CACHE_MAX = 512


# =============================================================================================
# draws
# =============================================================================================

def run_seed_sequence(seed: int, i: int) -> np.random.SeedSequence:
    """Run ``i``'s SeedSequence, identical to ``SeedSequence(seed).spawn(N)[i]`` for any N > i."""
    return np.random.SeedSequence(seed, spawn_key=(int(i),))


def is_fault_free(share: float, i: int) -> bool:
    """Whether run ``i`` is fault-free: ``floor((i + 1) share) > floor(i share)``."""
    return math.floor((i + 1) * share + 1e-9) > math.floor(i * share + 1e-9)


@dataclass(frozen=True, eq=False)
class RunDraw:
    """Everything drawn for one run (units: s, m/s, kg, sensor units).

    ``fault_type`` is "none" in a fault-free run (the fault quantities are still drawn, so the other
    quantities do not depend on it).  ``dA`` (n, n), ``dB`` (n, m) are the drawn model errors;
    ``noise_seeds`` one seed per sensor of ``[noise] sensors``.
    """

    run_id: int
    fault_free: bool
    speed: float
    load_kg: float
    dA: np.ndarray
    dB: np.ndarray
    theta_on: bool
    theta_amp: float
    theta_omega: float
    theta_phase: float
    noise_sd: float
    noise_seeds: tuple
    ref_value: float
    J: float
    fault_type: str
    fault_sensor: str
    magnitude: float
    sign: float
    onset: float
    duration: float
    fault_noise_seed: int

    @property
    def fault_end(self) -> float:
        return self.onset + self.duration

    def fault_param(self) -> float:
        """The fault's own parameter: gain Delta, stuck value, bias, drift rate, sd or limit (NaN: none)."""
        t, m, s = self.fault_type, self.magnitude, self.sign
        return {"gain": 1.0 - m, "stuck": s * m, "bias": s * m, "drift": s * m, "noise": m,
                "saturation": m}.get(t, math.nan)


def _ball(rng, shape, rows, radius, norm, fill):
    G = rng.standard_normal(shape)
    u = float(rng.random())
    mask = np.zeros(shape, dtype=bool)
    mask[list(rows), :] = True
    G = np.where(mask, G, 0.0)
    k = int(mask.sum())
    if radius == 0.0 or k == 0:
        return np.zeros(shape)
    nG = np.linalg.norm(G, 2) if norm == "spectral" else np.linalg.norm(G, "fro")
    r = radius * (u ** (1.0 / k) if fill == "volume" else 1.0)
    return G * (r / nG)


def draw_run(spec: CampaignSpec, i: int) -> RunDraw:
    """Draw run ``i`` of ``spec`` (deterministic; see the module docstring)."""
    from ..forklift.model import SBW_STATES
    from ..paper.plant import paper_uncertainty

    if not 0 <= i < spec.runs:
        raise ParameterError(f"run index {i} is out of range 0..{spec.runs - 1}")
    subs = run_seed_sequence(spec.seed, i).spawn(len(STREAMS))
    rng = {name: np.random.default_rng(ss) for name, ss in zip(STREAMS, subs)}
    ps = spec.plant
    if ps.model == "family":
        speed = float(ps.speed.sample(rng["plant"]))
        load = float(ps.load.sample(rng["plant"]))
    else:
        speed = load = math.nan
    us = spec.uncertainty
    n, m = 6, 1
    g = rng["uncertainty"]
    if us.model == "paper":
        unc = paper_uncertainty(float(us.scale.sample(g)))
        dA, dB = np.array(unc.dA), np.array(unc.dB)
    elif us.model == "ball":
        ra = [SBW_STATES.index(s) for s in us.dA_rows]
        rb = [SBW_STATES.index(s) for s in us.dB_rows]
        dA = _ball(g, (n, n), ra, us.dA_radius, us.norm, us.fill)
        dB = _ball(g, (n, m), rb, us.dB_radius, us.norm, us.fill)
    else:
        dA, dB = np.zeros((n, n)), np.zeros((n, m))
    g = rng["theta"]
    th = spec.theta
    theta_on = bool(th.enabled.sample(g))
    amp, om, ph = (float(th.amplitude.sample(g)), float(th.omega.sample(g)), float(th.phase.sample(g)))
    g = rng["noise"]
    sd = float(spec.noise.sd.sample(g))
    seeds = tuple(int(g.integers(0, 2 ** 63 - 1)) for _ in spec.noise.sensors)
    ref = float(spec.reference.value.sample(rng["reference"]))
    J = float(spec.detection.J.sample(rng["detection"]))
    g = rng["fault"]
    fs = spec.faults
    ftype = str(fs.type.sample(g))
    sensor = str(fs.sensor.sample(g))
    onset = float(fs.onset.sample(g))
    duration = float(fs.duration.sample(g))
    mag = float(fs.magnitude[ftype].sample(g))
    u_sign = float(g.random())
    fseed = int(g.integers(0, 2 ** 63 - 1))
    sign = {"positive": 1.0, "negative": -1.0}.get(fs.sign, 1.0 if u_sign < 0.5 else -1.0)
    ff = is_fault_free(spec.fault_free_share, i)
    return RunDraw(run_id=i, fault_free=ff, speed=speed, load_kg=load, dA=dA, dB=dB, theta_on=theta_on,
                   theta_amp=amp, theta_omega=om, theta_phase=ph, noise_sd=sd, noise_seeds=seeds, ref_value=ref,
                   J=J, fault_type="none" if ff else ftype, fault_sensor="" if ff else sensor,
                   magnitude=math.nan if ff else mag, sign=math.nan if ff else sign,
                   onset=math.nan if ff else onset, duration=math.nan if ff else duration,
                   fault_noise_seed=fseed)


def make_fault(draw: RunDraw):
    """The fault object of a faulty draw (None for a fault-free one)."""
    if draw.fault_free:
        return None
    s, t0, t1, m = draw.fault_sensor, draw.onset, draw.fault_end, draw.magnitude
    kind = draw.fault_type
    if kind == "gain":
        return Gain(s, gain=1.0 - m, start=t0, end=t1)
    if kind == "stuck":
        return Stuck(s, value=draw.sign * m, start=t0, end=t1)
    if kind == "bias":
        return Bias(s, draw.sign * m, start=t0, end=t1)
    if kind == "drift":
        return Drift(s, rate=draw.sign * m, start=t0, end=t1)
    if kind == "noise":
        return Noise(s, sd=m, seed=draw.fault_noise_seed, start=t0, end=t1)
    if kind == "dropout":
        return Dropout(s, start=t0, end=t1)
    if kind == "saturation":
        return Saturation(s, limit=m, start=t0, end=t1)
    raise ParameterError(f"unknown fault type {kind!r}")  # pragma: no cover - validated at load


def _noise_possible(spec: CampaignSpec) -> bool:
    sd = spec.noise.sd
    return bool(spec.noise.sensors) and not (isinstance(sd, Fixed) and not sd.value > 0)


def sensor_noise(spec: CampaignSpec, draw: RunDraw) -> tuple:
    """The measurement-noise faults of a draw (white, on ``[noise] sensors``, the whole run).

    Present in every run of a spec whose noise level can be positive (with ``sd = 0`` where the
    draw is 0), so that every batch of the campaign has the same layout (see :func:`fault_table`).
    """
    if not _noise_possible(spec):
        return ()
    return tuple(Noise(s, sd=draw.noise_sd, seed=seed) for s, seed in zip(spec.noise.sensors, draw.noise_seeds))


def fault_table(spec: CampaignSpec, draw: RunDraw, *, baseline: bool = False) -> tuple:
    """The faults of one simulation, in a structure shared by every run of the spec.

    ``[fault or neutral, (noise fault or neutral noise), measurement noise...]``: the neutral
    entries (a zero bias, a zero-sd noise) change no reading but keep the kernel's fault and noise
    tables the same size in every batch, so a run's arithmetic cannot depend on which other runs
    share its batch (chunk size, worker, resume).  The baseline uses neutral entries in place of
    the fault.
    """
    s0 = spec.monitored[0]
    fault = None if baseline else make_fault(draw)
    rows = []
    if fault is None or isinstance(fault, Noise):
        rows.append(Bias(s0, 0.0, start=0.0, end=math.inf))
    else:
        rows.append(fault)
    if "noise" in spec.fault_types:
        rows.append(fault if isinstance(fault, Noise) else Noise(s0, sd=0.0, seed=0))
    return tuple(rows) + sensor_noise(spec, draw)


# =============================================================================================
# plants and designs (cached per process)
# =============================================================================================

def _cached(cache: dict, key, build):
    with _CACHE_LOCK:
        if key in cache:
            return cache[key]
    val = build()
    with _CACHE_LOCK:
        if len(cache) >= _CACHE_MAX:
            cache.pop(next(iter(cache)))
        cache[key] = val
    return val


def _plant(key):
    from ..forklift.family import family_plant
    from ..paper.plant import paper_plant

    def build():
        if key[0] == "paper":
            return paper_plant(physical=key[1])
        return family_plant(key[1], key[2], aligning_sign=key[3])
    return _cached(_PLANTS, key, build)


def plant_keys(spec: CampaignSpec, draw: RunDraw) -> tuple:
    """(design-plant key, true-plant key) of a draw."""
    ps = spec.plant
    if ps.model in ("paper", "paper-phys"):
        k = ("paper", ps.model == "paper-phys")
        return k, k
    true = ("family", draw.speed, draw.load_kg, ps.aligning_sign)
    if ps.design == "operating-point":
        return true, true
    return ("family", ps.design_speed, ps.design_load, ps.aligning_sign), true


def _opts_key(opts: dict) -> str:
    import json

    return json.dumps(opts, sort_keys=True, default=repr)


def designs_for(spec: CampaignSpec, plant_key, J: float, variant: str):
    """(observer, controller) for a design plant, threshold J and FTC variant (cached)."""
    from ..design.controller import design_controller
    from ..design.observer import design_observer

    plant = _plant(plant_key)
    okey = (plant_key, spec.monitored, spec.dt, J, spec.detection.T_d, _opts_key(spec.observer))
    obs = _cached(_OBSERVERS, okey, lambda: design_observer(plant, spec.monitored, dt=spec.dt, J=J,
                                                            T_d=spec.detection.T_d, **spec.observer))
    ckey = (plant_key, spec.monitored, spec.T_r, variant, _opts_key(spec.controller_design))

    def build_c():
        opts = dict(monitored=spec.monitored, T_r=spec.T_r, variant=variant)
        opts.update(spec.controller_design)
        return design_controller(plant, **opts)
    return obs, _cached(_CONTROLLERS, ckey, build_c)


@dataclass(frozen=True, eq=False)
class PreparedRun:
    """A draw turned into scenarios: ``sims`` maps a role ("baseline" or a variant) to
    (Scenario, observer, controller); ``invalid`` holds the reason when the draw cannot run."""

    draw: RunDraw
    sims: dict
    invalid: str = ""


def prepare_run(spec: CampaignSpec, draw: RunDraw) -> PreparedRun:
    """Scenarios of one draw: the fault-free baseline and one run per compared controller.

    A draw whose operating point or design is impossible (e.g. above the critical speed, or a
    failed faulty-loop check at an operating-point design) comes back with ``invalid`` set.
    """
    try:
        dkey, tkey = plant_keys(spec, draw)
        dplant = _plant(dkey)
        tplant = _plant(tkey)
        unc = Uncertainty(dA=tplant.A - dplant.A + draw.dA, dB=tplant.B - dplant.B + draw.dB)
        theta = Theta(amplitude=draw.theta_amp, omega=draw.theta_omega, phase=draw.theta_phase) \
            if draw.theta_on else None
        ref = (Step(spec.reference.start, spec.reference.end, draw.ref_value),)
        faults = fault_table(spec, draw)
        common = dict(plant=dplant, monitored=spec.monitored, horizon=spec.horizon, dt=spec.dt,
                      uncertainty=unc, theta=theta, reference=ref, T_r=spec.T_r)
        sims = {}
        obs, ctrl = designs_for(spec, dkey, draw.J, "noftc")
        sims["baseline"] = (Scenario(faults=fault_table(spec, draw, baseline=True), controller="noftc",
                                     name=f"run{draw.run_id}-baseline", **common), obs, ctrl)
        for v in spec.controllers:
            o, c = designs_for(spec, dkey, draw.J, v)
            sims[v] = (Scenario(faults=faults, controller=v, name=f"run{draw.run_id}-{v}", **common), o, c)
        return PreparedRun(draw, sims)
    except ForkliftFTCError as exc:
        return PreparedRun(draw, {}, invalid=" ".join(f"{type(exc).__name__}: {exc}".split()))


# =============================================================================================
# per-run reduction
# =============================================================================================

def _rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a ** 2))) if a.size else math.nan


def persistent_level(abs_fhat: np.ndarray, invalid: np.ndarray, w: int) -> np.ndarray:
    """``m[k] = min(|f_hat|[k-w .. k])`` per channel (``-inf`` for k < w, ``inf`` where invalid).

    Parameters
    ----------
    abs_fhat : (K, q) |f_hat| at the log samples; invalid : (K, q) bool, NaN sensor samples;
    w : int, persistence in log samples (``round(T_d / log_dt)``).
    """
    K = abs_fhat.shape[0]
    a = np.where(np.isfinite(abs_fhat), abs_fhat, np.inf)
    if w <= 0:
        m = a.copy()
    else:
        m = np.full_like(a, -np.inf)
        if K > w:
            mw = a[w:].copy()
            for s in range(1, w + 1):            # w vectorised passes: cheaper than a strided view
                np.minimum(mw, a[w - s:K - s], out=mw)
            m[w:] = mw
    m[invalid] = np.inf
    return m


def first_passage(t: np.ndarray, level: np.ndarray, thresholds: np.ndarray, t0: float) -> np.ndarray:
    """Delay from ``t0`` to the first sample with ``level > J`` for each J (NaN: never).

    ``t`` (K,) and ``level`` (K,) cover the detection window only; ``thresholds`` (nJ,).
    """
    out = np.full(thresholds.shape, np.nan)
    if t.size == 0:
        return out
    run_max = np.maximum.accumulate(level)
    idx = np.searchsorted(run_max, thresholds, side="right")
    ok = idx < t.size
    out[ok] = t[idx[ok]] - t0
    return out


@dataclass(frozen=True)
class ReduceContext:
    """What the reduction of every run of a spec shares."""

    S: tuple              # monitored sensor indices
    names: tuple          # monitored sensor names
    grid: np.ndarray      # ROC thresholds (nJ,)
    T_d: float
    horizon: float
    T_r: float
    log_every: int
    dt: float

    @classmethod
    def of(cls, spec: CampaignSpec) -> ReduceContext:
        from ..forklift.model import SBW_STATES

        S = tuple(SBW_STATES.index(s) for s in spec.monitored)
        return cls(S, tuple(spec.monitored), spec.detection.roc_thresholds, spec.detection.T_d, spec.horizon,
                   spec.T_r, spec.log_every, spec.dt)


def draw_columns(draw: RunDraw) -> dict:
    """The drawn quantities of a row."""
    def nrm(M):
        return float(np.linalg.norm(M, 2))
    return {"run_id": draw.run_id, "fault_free": draw.fault_free, "fault_type": draw.fault_type,
            "fault_sensor": draw.fault_sensor, "magnitude": draw.magnitude, "fault_param": draw.fault_param(),
            "onset": draw.onset, "duration": draw.duration, "fault_end": draw.fault_end,
            "speed": draw.speed, "load_kg": draw.load_kg, "dA_norm": nrm(draw.dA), "dB_norm": nrm(draw.dB),
            "theta_on": draw.theta_on, "theta_amp": draw.theta_amp, "noise_sd": draw.noise_sd,
            "ref_value": draw.ref_value, "J": draw.J}


def empty_outcome(ctx: ReduceContext) -> dict:
    """Outcome columns of a run that produced no valid result (NaN / False)."""
    nan = math.nan
    row = {"fault_active": False, "detected": False, "t_detect": nan, "detection_delay": nan,
           "det_delay_rethr": nan, "isolated": False, "false_alarm": False, "n_false_flags": 0, "missed": False,
           "first_flag": "", "recon_rmse": nan,
           "recon_nrmse": nan, "fault_rms": nan, "fault_peak": nan, "t_rec": nan, "t_rec10": nan,
           "peak_dev_rel": nan, "peak_u": nan, "max_false_fhat": nan, "fa_level": nan, "det_level": nan,
           "det_delay_grid": [nan] * len(ctx.grid)}
    for s in ctx.names:
        row[f"flag_t_{s}"] = nan
        row[f"peak_dev_{s}"] = nan
        row[f"hl_{s}"] = nan
    return row


def reduce_run(res, base, draw: RunDraw, variant: str, ctx: ReduceContext, noise_faults: tuple = ()) -> dict:
    """One result row: the draw, ``variant``, ``status`` and the metrics (module docstring).

    Parameters
    ----------
    res, base : SimResult
        The run and its fault-free baseline, logged at the same times.
    draw : RunDraw
    variant : str
    ctx : ReduceContext
    noise_faults : tuple of Noise
        The draw's measurement noise (removed from ``f`` for the reconstruction error).
    """
    row = draw_columns(draw)
    row["variant"] = variant
    out = empty_outcome(ctx)
    if res.status != "ok":
        t_end = float(res.t[-1]) if res.t.size else 0.0
        row.update(out, status="diverged", reason=f"run diverged near t = {t_end:.3f} s")
        return row
    if base.status != "ok":
        row.update(out, status="invalid", reason="the fault-free baseline diverged")
        return row
    S, names, eps = list(ctx.S), ctx.names, 1e-9
    t = res.t
    q = len(S)
    ft = np.asarray(res.flag_times, dtype=float)
    faulty = None if draw.fault_free else names.index(draw.fault_sensor)
    t0 = draw.onset
    t1 = min(draw.fault_end, ctx.horizon)
    t1d = t1 + ctx.T_d
    # --- latched flags of the kernel ----------------------------------------------------------
    false_ch = []
    for j in range(q):
        if not np.isfinite(ft[j]):
            continue
        if faulty is None or j != faulty or ft[j] < t0 - eps:
            false_ch.append(j)
    out["n_false_flags"] = len(false_ch)
    out["false_alarm"] = bool(false_ch)
    for j, s in enumerate(names):
        out[f"flag_t_{s}"] = float(ft[j])
    if np.isfinite(ft).any():
        out["first_flag"] = names[int(np.nanargmin(ft))]
    # --- persistent level, healthy levels, re-thresholding ------------------------------------
    log_dt = float(t[1] - t[0]) if t.size > 1 else ctx.dt * ctx.log_every
    w = int(round(ctx.T_d / log_dt))
    fh = np.asarray(res.f_hat, dtype=float)
    invalid = np.isnan(res.y[:, S])
    m = persistent_level(np.abs(fh), invalid, w)
    hl = []
    for j, s in enumerate(names):
        sel = np.ones(t.size, bool) if j != faulty else (t < t0 - eps)
        v = float(m[sel, j].max()) if sel.any() else math.nan
        v = math.nan if v == -math.inf else v
        out[f"hl_{s}"] = v
        hl.append(v)
    out["fa_level"] = float(np.nanmax(hl)) if np.isfinite(hl).any() or any(v == math.inf for v in hl) else math.nan
    healthy_cols = [j for j in range(q) if j != faulty]
    hsel = np.abs(fh[:, healthy_cols]) if healthy_cols else np.abs(fh[t < t0 - eps])
    out["max_false_fhat"] = float(np.nanmax(hsel)) if hsel.size else math.nan
    # --- deviations from the baseline ------------------------------------------------------------
    y_t = res.x[:, S]                      # C = I: the monitored outputs are these states
    y_ff = base.x[:, S]
    n = min(y_t.shape[0], y_ff.shape[0])
    y_t, y_ff, tt = y_t[:n], y_ff[:n], t[:n]
    dev = y_t - y_ff
    scale = np.max(np.abs(y_ff), axis=0)
    tol = 0.05 * scale
    from_t = 0.0 if faulty is None else t0
    sel = tt >= from_t - eps
    if sel.any():
        pk = np.max(np.abs(dev[sel]), axis=0)
        for j, s in enumerate(names):
            out[f"peak_dev_{s}"] = float(pk[j])
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(scale > 0, pk / scale, np.where(pk > 0, np.inf, 0.0))
        out["peak_dev_rel"] = float(np.max(rel))
    out["peak_u"] = float(np.nanmax(np.abs(res.u))) if res.u.size else math.nan
    if faulty is None:
        row.update(out, status="ok", reason="")
        return row
    # --- detection and isolation of the fault ----------------------------------------------------
    tf = ft[faulty]
    detected = bool(np.isfinite(tf) and t0 - eps <= tf <= t1d + eps)
    out["detected"] = detected
    out["missed"] = not detected
    out["t_detect"] = float(tf) if detected else math.nan
    out["detection_delay"] = float(tf - t0) if detected else math.nan
    others = [j for j in range(q) if j != faulty and np.isfinite(ft[j]) and ft[j] <= t1d + eps]
    out["isolated"] = bool(detected and not others)
    win = (t >= t0 - eps) & (t <= t1d + eps)
    pre_flag = bool(np.isfinite(ft[faulty]) and ft[faulty] < t0 - eps)
    lvl = m[win, faulty]
    out["det_level"] = float(lvl.max()) if lvl.size else math.nan
    grid = first_passage(t[win], lvl, ctx.grid, t0)
    pre = out[f"hl_{names[faulty]}"]
    if np.isfinite(pre) or pre == math.inf:
        grid[ctx.grid < pre] = np.nan       # already flagged before the onset at those thresholds
    out["det_delay_grid"] = [float(x) for x in grid]
    own = first_passage(t[win], lvl, np.array([draw.J]), t0)[0]
    out["det_delay_rethr"] = math.nan if (pre_flag or (np.isfinite(pre) and pre > draw.J)) else float(own)
    # --- reconstruction --------------------------------------------------------------------------
    i = S[faulty]
    f_tot = np.asarray(res.f[:, i], dtype=float)
    noise_i = noise_on_log(noise_faults, names[faulty], t.size, ctx.log_every)
    f_fault = f_tot - noise_i
    wsel = (t >= t0 - eps) & (t < t1 - eps)
    rsel = wsel & (t >= t0 + 0.5 - eps)
    if not rsel.any():
        rsel = wsel
    if wsel.any():
        out["fault_rms"] = _rms(f_fault[wsel])
        fin = f_fault[wsel][np.isfinite(f_fault[wsel])]
        out["fault_peak"] = float(np.max(np.abs(fin))) if fin.size else math.nan
        err = fh[rsel, faulty] - f_fault[rsel]
        out["recon_rmse"] = _rms(err)
        rf = _rms(f_fault[rsel])
        out["recon_nrmse"] = out["recon_rmse"] / rf if rf > ACTIVE_FAULT else math.nan
    out["fault_active"] = bool(draw.fault_type == "dropout" or out["fault_peak"] > ACTIVE_FAULT)
    out["missed"] = bool(out["fault_active"] and not detected)
    # --- recovery ---------------------------------------------------------------------------
    t_from = max(ctx.T_r, t0)
    if t_from < ctx.horizon:
        for key, k in (("t_rec", 1.0), ("t_rec10", 2.0)):
            v = recovery_time(tt, dev, k * tol, t_from, ctx.horizon)
            out[key] = math.inf if v is None else float(v)
    row.update(out, status="ok", reason="")
    return row


def noise_on_log(noise_faults, sensor: str, K: int, log_every: int) -> np.ndarray:
    """Measurement noise of ``sensor`` at the logged steps (row r = step r * log_every), shape (K,).

    Regenerated from the Noise fault's seed (:meth:`Noise.samples`: one sample per step).
    """
    for f in noise_faults:
        if f.sensor == sensor and f.sd > 0:
            z = f.samples((K - 1) * log_every + 1)[::log_every][:K]
            return f.sd * z
    return np.zeros(K)


# =============================================================================================
# chunks
# =============================================================================================

def _engine_kw(engine: str, spec: CampaignSpec, role: str) -> dict:
    """``engine=...``, and for the simd engine the role's fixed ``structure``, for
    :func:`simulate_batch`."""
    if engine == "simd":
        return {"engine": engine, "structure": campaign_structure(spec, role)}
    return {"engine": engine}


def _per_sim_bytes(spec: CampaignSpec) -> int:
    n_steps = int(round(spec.horizon / spec.dt))
    rows = -(-n_steps // spec.log_every)
    return rows * _LOG_WIDTH_6 * 8


#: parameter blocks fixed by the design (the design plant, observer and controller gains)
_DESIGN_BLOCKS = ("C", "H", "An", "Bn", "L", "Dt", "Wf", "op", "K0", "K", "N0", "As", "Bs", "Ss", "SsBi",
                  "SsAbk", "Cinv", "cp")
_STRUCTURES: dict = {}


def campaign_structure(spec: CampaignSpec, role: str) -> dict:
    """What every simulation of a role shares, for the simd engine's ``structure``.

    Parameters
    ----------
    spec : CampaignSpec
    role : {"baseline", "runs"}
        The fault-free baselines (run without the observer) or the compared controllers' runs;
        each role is simulated as its own batch.

    Fixed by construction, so the same for every batch (chunk size, worker, resume): the design
    blocks when the design plant is the same for every draw (paper plant, or one design point),
    restricted to the entries equal across the role's controllers (the threshold J only when it
    is fixed); and the fault-table fields that :func:`fault_table` fixes (noise columns; kind,
    sensor and window of the measurement-noise rows; the baseline's neutral rows whole).  A
    wrong entry would be caught by ``simulate_batch``, which checks that the runs share it.

    Returns
    -------
    dict  ``{block: indices within the block}`` (see :func:`..sim.batch.simulate_batch`)
    """
    if role not in ("baseline", "runs"):
        raise ParameterError(f"role must be 'baseline' or 'runs', got {role!r}")
    key = (id(spec), role)
    with _CACHE_LOCK:
        if key in _STRUCTURES and _STRUCTURES[key][0] is spec:
            return _STRUCTURES[key][1]
    from ..runtime import kernel as K
    from ..sim.simulate import pack_run

    out: dict = {}
    prep = None
    for i in range(min(spec.runs, 64)):
        p = prepare_run(spec, draw_run(spec, i))
        if not p.invalid:
            prep = p
            break
    if prep is not None:
        sims = [v for r, v in prep.sims.items() if (r == "baseline") == (role == "baseline")]
        specs = [pack_run(scn, o, c, observe=role != "baseline") for scn, o, c in sims]
        lay = specs[0].layout
        fixed_design = spec.plant.model in ("paper", "paper-phys") or spec.plant.design != "operating-point"
        if fixed_design:
            Ps = np.stack([sp.P for sp in specs])
            for block in _DESIGN_BLOCKS:
                sl = lay.P_slices[block]
                same = np.flatnonzero(np.all(Ps[:, sl] == Ps[0, sl], axis=0))
                if block == "op" and not isinstance(spec.detection.J, Fixed):
                    same = same[same != K.OP_J]
                if same.size:
                    out[block] = same.tolist()
        elif role == "baseline":
            out["op"] = [K.OP_OBS]                           # no observer in any baseline
        nf = lay.dims["nf"]
        r_noise = 1 + ("noise" in spec.fault_types)
        if role == "baseline":                               # neutral rows: a zero bias, a zero-sd noise
            ft = list(range(6 * r_noise))
        else:
            ft = [0 * 6 + 5]                                 # the fault row: no noise column (-1)
            if "noise" in spec.fault_types:
                ft += [1 * 6 + 0, 1 * 6 + 5]                 # the fault-noise row: kind Noise, column 0
        for r in range(r_noise, nf):                         # measurement noise: all but the sd
            ft += [r * 6 + 0, r * 6 + 1, r * 6 + 2, r * 6 + 3, r * 6 + 5]
        out["ftab"] = [j for j in ft if j < 6 * nf]
    with _CACHE_LOCK:
        _STRUCTURES[key] = (spec, out)
    return out


def run_chunk(spec: CampaignSpec, start: int, stop: int, *, threads: int | None = None,
              on_progress=None) -> object:
    """Simulate runs ``start .. stop-1`` and return their rows as a ``pyarrow.Table``.

    Parameters
    ----------
    spec : CampaignSpec
    start, stop : int
        Run range, ``0 <= start < stop <= spec.runs``.
    threads : int, optional
        Engine threads (default: all cores).
    on_progress : callable(int), optional
        Called with the number of runs finished after each engine batch.

    Returns
    -------
    pyarrow.Table, one row per (run, controller), ordered by run then ``spec.controllers``.
    """
    from ..sim.batch import simulate_batch
    from .store import rows_to_table

    if not 0 <= start < stop <= spec.runs:
        raise ParameterError(f"run range [{start}, {stop}) is not inside [0, {spec.runs})")
    ctx = ReduceContext.of(spec)
    preps = [prepare_run(spec, draw_run(spec, i)) for i in range(start, stop)]
    budget = max(1, int(spec.execution.max_log_mb * 1e6 // _per_sim_bytes(spec)))
    rows = []
    batch: list = []

    def flush():
        if not batch:
            return
        bases = [p.sims["baseline"] for p in batch]
        sims = [s for p in batch for r, s in p.sims.items() if r != "baseline"]
        with _ENGINE_LOCK:
            # the baselines without the observer (FTC off: their plant trajectory does not use it)
            base_res = simulate_batch([s[0] for s in bases], observers=[s[1] for s in bases],
                                      controllers=[s[2] for s in bases], log_every=spec.log_every,
                                      threads=threads, observe=False, **_engine_kw(spec.engine, spec, "baseline"))
            results = simulate_batch([s[0] for s in sims], observers=[s[1] for s in sims],
                                     controllers=[s[2] for s in sims], log_every=spec.log_every, threads=threads,
                                     **_engine_kw(spec.engine, spec, "runs")) if sims else []
        k = 0
        for p, base in zip(batch, base_res):
            roles = [r for r in p.sims if r != "baseline"]
            res = dict(zip(roles, results[k:k + len(roles)]))
            k += len(roles)
            noise = sensor_noise(spec, p.draw)
            for v in spec.controllers:
                rows.append(reduce_run(res[v], base, p.draw, v, ctx, noise))
        if on_progress is not None:
            on_progress(len(batch))
        batch.clear()

    n_sims = 0
    for p in preps:
        if p.invalid:
            for v in spec.controllers:
                row = draw_columns(p.draw)
                row.update(empty_outcome(ctx), variant=v, status="invalid", reason=p.invalid)
                rows.append(row)
            if on_progress is not None:
                on_progress(1)
            continue
        if batch and n_sims + len(p.sims) > budget:
            flush()
            n_sims = 0
        batch.append(p)
        n_sims += len(p.sims)
    flush()
    order = {v: k for k, v in enumerate(spec.controllers)}
    rows.sort(key=lambda r: (r["run_id"], order[r["variant"]]))
    return rows_to_table(rows, spec.monitored, len(ctx.grid))


# =============================================================================================
# campaign
# =============================================================================================

def preflight(spec: CampaignSpec) -> None:
    """Design the nominal observer/controllers once, so a design that cannot work fails at once
    (as a ConfigError naming [observer] / [controller_design]) instead of in every run."""
    if spec.plant.model == "family" and spec.plant.design == "operating-point":
        return
    draw = draw_run(spec, 0)
    dkey, _ = plant_keys(spec, draw)
    for v in ("noftc",) + tuple(spec.controllers):
        try:
            designs_for(spec, dkey, draw.J, v)
        except ForkliftFTCError as exc:
            msg = " ".join(str(exc).split())
            key = "controller_design" if "controller" in type(exc).__name__.lower() or \
                "faulty" in msg or "K0" in msg else "observer"
            raise ConfigError(f"{spec.source}: [{key}] the nominal design fails: {msg}") from None


def _chunk_task(spec: CampaignSpec, start: int, stop: int, threads):
    """Dask task: one chunk -> (start, stop, table, elapsed_s)."""
    t0 = time.perf_counter()
    table = run_chunk(spec, start, stop, threads=threads)
    return start, stop, table, time.perf_counter() - t0


def run_campaign(spec: CampaignSpec, out, *, resume: bool = False, scheduler=None, threads: int | None = None,
                 chunk_size: int | None = None, progress: bool = True, spec_text: str | None = None,
                 max_chunks: int | None = None, stream=None):
    """Run (or complete) a campaign into the directory ``out``.

    Parameters
    ----------
    spec : CampaignSpec
    out : path
        Campaign directory (created); holds the manifest, the spec and the Parquet chunks.
    resume : bool
        Complete the campaign already in ``out`` (must be the same spec); without it an existing
        campaign in ``out`` is an error.
    scheduler : str or distributed.Client, optional
        Dask scheduler address (or a Client): run the chunks on that cluster.  Default: local,
        the batch engine on all cores.
    threads : int, optional
        Engine threads for local execution (and per Dask task).
    chunk_size : int, optional
        Runs per chunk file (default ``[execution] chunk_size``); no effect on the results.
    progress : bool
        Show a progress bar with rate and ETA on ``stream`` (default stderr).
    spec_text : str, optional
        The TOML text of the spec, stored as ``campaign.toml`` (so ``--resume`` needs no SPEC).
    max_chunks : int, optional
        Stop after this many chunks (the campaign stays resumable).

    Returns
    -------
    CampaignStore of ``out``.
    """
    from .progress import Progress
    from .store import CampaignStore

    stream = sys.stderr if stream is None else stream
    store = CampaignStore.open(out, spec, resume=resume, spec_text=spec_text)
    with store.locked():
        size = int(chunk_size or spec.execution.chunk_size)
        if size < 1:
            raise ParameterError(f"chunk_size must be >= 1, got {size}")
        ranges = store.pending_ranges(size)
        if max_chunks is not None:
            ranges = ranges[:max(0, int(max_chunks))]
        if ranges:
            preflight(spec)
        bar = Progress(spec.runs, done=store.runs_done(), enabled=progress, stream=stream,
                       label=f"campaign {spec.name}")
        try:
            if scheduler is None:
                for a, b in ranges:
                    t0 = time.perf_counter()
                    table = run_chunk(spec, a, b, threads=threads, on_progress=bar.advance)
                    store.write_chunk(a, b, table, elapsed_s=time.perf_counter() - t0)
            else:
                _run_dask(spec, ranges, scheduler, threads, store, bar)
        finally:
            bar.close()
        store.finish_if_complete()
    return store


def _run_dask(spec, ranges, scheduler, threads, store, bar) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - dask is a pinned dependency of the cluster extra
        raise ParameterError("--scheduler needs dask.distributed: pip install 'forklift-ftc[cluster]'") from None
    own = not isinstance(scheduler, Client)
    if own:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ParameterError(f"cannot connect to the Dask scheduler at {scheduler!r}: {exc}") from None
    else:
        client = scheduler
    try:
        futures = [client.submit(_chunk_task, spec, a, b, threads, pure=False) for a, b in ranges]
        for fut in as_completed(futures):
            a, b, table, elapsed = fut.result()
            store.write_chunk(a, b, table, elapsed_s=elapsed)
            bar.advance(b - a)
    finally:
        if own:
            client.close()
