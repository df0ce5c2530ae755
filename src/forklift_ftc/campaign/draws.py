"""Per-run draws and the faults they map to: seed sequences, :class:`RunDraw`, :func:`draw_run`,
:func:`make_fault`, the measurement noise and the fixed-layout fault table of a simulation.

Reproducibility
---------------
Run ``i`` draws everything from ``SeedSequence(seed).spawn(N)[i]`` (built directly as
``SeedSequence(seed, spawn_key=(i,))``, which is the same sequence), split into one sub-stream
per group of quantities (:data:`STREAMS`), so a run's draws do not depend on N, on the chunk it
lands in, on the worker that runs it or on how often the campaign was resumed; changing one
group's distribution leaves the other groups' draws unchanged.  Whether run ``i`` is fault-free
is fixed by its index (``floor((i + 1) s) > floor(i s)`` for the share ``s``), which gives exactly
``floor(N s)`` fault-free runs spread evenly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..faults import Bias, Drift, Dropout, Gain, Noise, Saturation, Stuck
from .spec import CampaignSpec, Fixed

#: Independent sub-streams of a run's SeedSequence, in spawn order.
STREAMS = ("plant", "uncertainty", "theta", "noise", "reference", "detection", "fault")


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
    from ..paper.plant import paper_uncertainty
    from .designs import spec_plant           # designs imports this module: imported at call time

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
    plant = spec_plant(spec)                  # dimensions and state names of the campaign's plants
    n, m = plant.n_states, plant.n_inputs
    g = rng["uncertainty"]
    if us.model == "paper":
        unc = paper_uncertainty(float(us.scale.sample(g)))
        dA, dB = np.array(unc.dA), np.array(unc.dB)
    elif us.model == "ball":
        ra = [plant.state_index(s) for s in us.dA_rows]
        rb = [plant.state_index(s) for s in us.dB_rows]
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
