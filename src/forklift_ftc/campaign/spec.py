"""Campaign specification: the frozen dataclasses of a validated campaign and the layout of a
campaign file.

The distributions live in :mod:`.distributions`, the TOML -> :class:`CampaignSpec` parser
(:func:`load_campaign_spec`, :func:`campaign_from_dict`, :func:`campaign_from_toml`) in
:mod:`.loader`; both are re-exported here.

A campaign file (``forklift-ftc campaign run SPEC --out DIR``) describes N Monte Carlo runs.
Every random quantity is a *distribution*, written in TOML either as a plain value (fixed) or as
an inline table with a ``dist`` key:

=============  ================================================  ===============================
``dist``       keys                                              draw
=============  ================================================  ===============================
``fixed``      ``value``                                         ``value`` (also: a bare value)
``uniform``    ``low``, ``high`` (``low <= high``)               ``U(low, high)``
``loguniform`` ``low > 0``, ``high``                             ``exp U(log low, log high)``
``normal``     ``mean``, ``sd >= 0``, optional ``low``/``high``  ``N(mean, sd^2)`` truncated to
                                                                 [low, high] by rejection
``choice``     ``values``, optional ``weights`` (>= 0)           one of ``values``
=============  ================================================  ===============================

Layout (every table and key optional except ``runs`` and ``seed``; units in brackets)::

    name = "paper-mc"
    runs = 1000                  # N >= 1
    seed = 20240611              # master seed (integer >= 0); run i uses SeedSequence(seed).spawn(N)[i]
    fault_free_share = 0.2       # share of fault-free runs (false-alarm statistics), in [0, 1]
    dt = 1e-4                    # sample time of the sensors, observer and controller [s] (or sample_time = ...)
    discretisation = "zoh"       # truth and observer model over a sample: "zoh" (exact, default) or "euler"
    horizon = 20.0               # [s]
    T_r = 8.0                    # FTC switch-on [s]
    log_dt = 1e-3                # log step used for the per-run metrics [s] (a multiple of dt)
    engine = "auto"              # batch engine: "simd", "scalar" or "auto" (simd unless the runs carry
                                 # noise, whose lane packing is slower today); part of the results
    controllers = ["ismc", "smc", "noftc"]   # compared on the same draws; the first is the primary
    monitored = ["gamma", "p", "delta"]      # default: these (forklift), a plant file's monitored

    [plant]
    model = "paper"              # "paper", "paper-phys" or "family" (speed and load below), or
                                 # your own plant (model = "linear", implied by the keys):
    # file = "my_plant.toml"     #   a plant file (matrices, names, optional monitored), relative to
                                 #   this file (the default of the top-level monitored), or
    # A = [[...]], B = [[...]], C = [[...]], H = [[...]], state_names = [...], input_names = [...],
    # sensor_names = [...], name = "..."    the matrices inline, as a scenario file's [plant]
    speed = 2.7778               # family: [m/s], a distribution
    load = {dist = "uniform", low = 0.0, high = 3500.0}   # family: cargo [kg]
    aligning_sign = 1            # family: +1 printed, -1 physical (theory §1.3)
    design = "nominal"           # family: "nominal" (design at design_speed/design_load) or
                                 #         "operating-point" (design at each drawn point)
    design_speed = 2.7778        # [m/s]
    design_load = 0.0            # [kg]

    [uncertainty]                # model error of the truth (the design uses the nominal plant)
    model = "ball"               # "none", "paper" (theory §1.4 times scale; forklift plants only)
                                 # or "ball"; default "paper", for a linear plant "none"
    scale = 0.1                  # paper: a distribution
    dA_radius = 0.1              # ball: bound on ||dA||
    dB_radius = 0.1              # ball: bound on ||dB||
    norm = "spectral"            # "spectral" (2-norm) or "frobenius"
    fill = "volume"              # "volume": radius = bound U^(1/k); "surface": radius = bound
    dA_rows = ["gamma", "beta", "p", "delta_dot"]   # perturbed rows (default: all but psi, delta;
    dB_rows = ["delta_dot"]                         #   a linear plant: every state, both matrices)

    [theta]                      # theta enters the sensors through H (off for a plant without H)
    enabled = {dist = "choice", values = [true, false], weights = [0.8, 0.2]}
    amplitude = 1.0
    omega = 2.0                  # [rad/s]
    phase = 0.0                  # [rad]

    [noise]                      # white sensor noise N(0, sd^2) per sample, added after the fault
    sd = {dist = "uniform", low = 0.0, high = 0.002}
    sensors = "all"              # or a list of sensor names

    [reference]                  # commanded r = value on [start, end) (the forklift: wheel angle)
    value = 0.1                  # [reference unit; the forklift: rad], a distribution
    start = 2.0
    end = 16.0
    input = 0                    # the reference's input channel: an input name or index (default 0)

    [detection]
    J = 0.02                     # threshold on |f_hat| (a distribution; ROC covers a sweep anyway)
    T_d = 0.02                   # persistence [s]
    roc = {min = 1e-3, max = 1.0, count = 37}      # log-spaced thresholds stored for the ROC
    threshold = "adaptive"       # or "fixed" (one diagnoser), or instead a list of diagnosers:
    diagnosers = ["adaptive", "fixed", "robust", "kalman"]   # compared on the same draws (first: primary; also "cusum", "parity")
    kalman = {x_ref = 0.1, u_ref = 0.1, bias_rate = 1.0}     # the Kalman baseline's tuning (theory §4.10)

    [faults]                     # one fault per faulty run, on a monitored sensor
    type = {dist = "choice", values = ["gain", "stuck", "bias", "drift", "noise", "dropout"]}
    sensor = {dist = "choice", values = ["gamma", "p", "delta"]}
    onset = {dist = "uniform", low = 3.0, high = 6.0}     # [s]
    duration = inf               # [s] (inf: to the horizon)
    sign = "random"              # sign of stuck value / bias / drift rate: random|positive|negative

    [faults.magnitude]           # one entry per fault type (defaults below), always >= 0
    gain = {dist = "uniform", low = 0.2, high = 1.0}      # loss 1 - Delta: reading (1 - m) c
    stuck = ...                  # |stuck value| [sensor unit]
    bias = ...                   # |bias| [sensor unit]
    drift = ...                  # |rate| [sensor unit / s]
    noise = ...                  # sd [sensor unit]
    dropout = 0.0                # unused (the duration matters)
    saturation = ...             # limit [sensor unit] (> 0; smaller is more severe)

    [observer]                   # design_observer options / preset (J, T_d: in [detection])
    [controller_design]          # design_controller options
    [execution]                  # no effect on the results: chunk_size (runs per chunk file),
    chunk_size = 50              # max_log_mb (memory of one batch's logs)
    [report]
    magnitude_bins = 4

Every error is a :class:`~forklift_ftc.errors.ConfigError` whose message names the file and the
key, e.g. ``spec.toml: [faults.magnitude.gain] low = -0.1 is below 0: a fault magnitude must be >= 0``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from .distributions import (
    DIST_NAMES,
    Choice,
    Distribution,
    Fixed,
    LogUniform,
    Normal,
    Uniform,
    _Ctx,
    _jsonable,
    parse_distribution,
)

#: Fault types a campaign can draw (theory §2; "combined" = several faults is not drawn).
CAMPAIGN_FAULT_TYPES = ("gain", "stuck", "bias", "drift", "noise", "dropout", "saturation")
#: Fault types whose parameter carries a sign (``faults.sign``).
SIGNED_TYPES = ("stuck", "bias", "drift")
PLANT_MODELS = ("paper", "paper-phys", "family", "linear")
#: the keys of ``[plant]`` that give a user's plant (``model = "linear"``): a plant file or the matrices
LINEAR_PLANT_KEYS = ("file", "A", "B", "C", "H", "state_names", "input_names", "sensor_names", "name")
UNCERTAINTY_MODELS = ("none", "paper", "ball")
#: Default magnitude per fault type (theory §2 values lie inside).
DEFAULT_MAGNITUDES = {
    "gain": {"dist": "uniform", "low": 0.2, "high": 1.0},
    "stuck": {"dist": "uniform", "low": 0.0, "high": 0.1},
    "bias": {"dist": "uniform", "low": 0.02, "high": 0.12},
    "drift": {"dist": "loguniform", "low": 0.005, "high": 0.05},
    "noise": {"dist": "loguniform", "low": 0.002, "high": 0.02},
    "dropout": {"dist": "fixed", "value": 0.0},
    "saturation": {"dist": "uniform", "low": 0.02, "high": 0.1},
}
MAGNITUDE_MEANING = {
    "gain": "loss fraction 1 - Delta (reading (1 - m) c)",
    "stuck": "|stuck value| [sensor unit]",
    "bias": "|bias| [sensor unit]",
    "drift": "|drift rate| [sensor unit/s]",
    "noise": "fault noise sd [sensor unit]",
    "dropout": "unused (the duration sets the fault)",
    "saturation": "saturation limit [sensor unit] (smaller is more severe)",
}
SBW_KINEMATIC_ROWS = ("psi", "delta")


@dataclass(frozen=True)
class PlantSpec:
    """Which plant the runs use (see the module docstring, ``[plant]``)."""

    model: str = "paper"
    speed: Distribution | None = None
    load: Distribution | None = None
    aligning_sign: int = 1
    design: str = "nominal"
    design_speed: float = 10.0 / 3.6
    design_load: float = 0.0
    #: ``model = "linear"``: the plant as a table (A, B, C, H as nested lists of floats, the names
    #: filled in), the one copy the runs, the designs and the hash read; None for the forklift models
    linear: dict | None = None


@dataclass(frozen=True)
class UncertaintySpec:
    """Model error of the truth (``[uncertainty]``)."""

    model: str = "paper"
    scale: Distribution = Fixed(0.1)
    dA_radius: float = 0.1
    dB_radius: float = 0.1
    norm: str = "spectral"
    fill: str = "volume"
    dA_rows: tuple = ("gamma", "beta", "p", "delta_dot")
    dB_rows: tuple = ("delta_dot",)


@dataclass(frozen=True)
class ThetaSpec:
    """Output disturbance ``theta = amplitude sin(omega t + phase)`` (``[theta]``)."""

    enabled: Distribution = Fixed(True)
    amplitude: Distribution = Fixed(1.0)
    omega: Distribution = Fixed(2.0)
    phase: Distribution = Fixed(0.0)


@dataclass(frozen=True)
class NoiseSpec:
    """White sensor noise on ``sensors`` (``[noise]``)."""

    sd: Distribution = Fixed(0.0)
    sensors: tuple = ()


@dataclass(frozen=True)
class ReferenceSpec:
    """Commanded ``value`` on ``[start, end)`` for input channel ``channel`` (``[reference]``; the
    forklift: the wheel angle)."""

    value: Distribution = Fixed(0.1)
    start: float = 2.0
    end: float = 16.0
    channel: int = 0


@dataclass(frozen=True)
class DetectionSpec:
    """Threshold, persistence and the stored ROC thresholds (``[detection]``)."""

    J: Distribution = Fixed(0.02)
    T_d: float = 0.02
    roc_min: float = 1e-3
    roc_max: float = 1.0
    roc_count: int = 37
    #: "calibrated": the adaptive threshold scaled by a calibration on healthy runs (theory
    #: §4.14, the ``[calibration]`` table; the loader's default where the spec gives an
    #: uncertainty set); "adaptive": J_i(t) designed from the campaign's stated bounds (theory
    #: §4.8), with J as its floor; "fixed": the constant J
    threshold: str = "adaptive"
    #: noise level of the adaptive threshold in standard deviations
    n_sigma: float = 4.0
    #: diagnosers compared on the same draws (:data:`DIAGNOSERS`); empty: ``(threshold,)``
    diagnosers: tuple = ()
    #: keywords of :func:`~forklift_ftc.design.kalman.design_kalman_diagnoser` for "kalman"
    kalman: dict = field(default_factory=dict)

    @property
    def diagnoser_list(self) -> tuple:
        """The compared diagnosers, the primary (an observer) first."""
        return tuple(self.diagnosers) or (self.threshold,)

    @property
    def observer_diagnosers(self) -> tuple:
        """The diagnosers that are the sliding-mode observer (each simulated)."""
        return tuple(d for d in self.diagnoser_list if d not in POST_DIAGNOSERS)

    @property
    def roc_thresholds(self) -> np.ndarray:
        """Thresholds ``J`` at which the per-run detection delay is stored, shape (roc_count,)."""
        return np.geomspace(self.roc_min, self.roc_max, self.roc_count)


#: The diagnosers a campaign can compare (``[detection] diagnosers``): the observer with the
#: adaptive threshold scaled by the campaign's calibration (theory §4.14), with the
#: fixed J, with the adaptive threshold (theory §4.8; over a set of sampled plants with the
#: observer's defaults, the min-max gain of §4.9 and the exact relations of §4.12 in the kernels),
#: with the robust gain and the adaptive threshold and no relations (§4.9), and, run on the primary
#: observer's logged trajectories, the Kalman bias
#: diagnoser (§4.10), the CUSUM decision on the primary's normalised residual (§4.11) and the
#: exact parity relations (§4.12; the primary's decisions on the channels without one).
DIAGNOSERS = ("calibrated", "adaptive", "fixed", "robust", "kalman", "cusum", "parity")
#: the diagnosers that post-process the primary observer's log (not simulated themselves)
POST_DIAGNOSERS = ("kalman", "cusum", "parity")


@dataclass(frozen=True)
class CalibrationSpec:
    """How the calibrated threshold is learnt (``[calibration]``, theory §4.14): ``runs`` healthy
    runs drawn like the campaign's fault-free runs from their own ``seed`` (default: derived from
    the master seed, never a test draw), the stated false-alarm probability ``alpha`` per run,
    ``mode`` "pac" (P(FAR > alpha) <= ``delta``) or "marginal" (E[FAR] <= alpha); or ``file``: a
    calibration written by ``forklift-ftc calibrate`` (then nothing is simulated)."""

    runs: int = 1000
    seed: int | None = None
    alpha: float = 0.01
    mode: str = "pac"
    delta: float = 0.05
    file: str | None = None


@dataclass(frozen=True)
class FaultSpec:
    """What fault a faulty run gets (``[faults]``)."""

    type: Distribution = Choice(("gain", "stuck", "bias", "drift"), (0.25, 0.25, 0.25, 0.25))
    sensor: Distribution = Choice(("gamma", "p", "delta"), (1 / 3, 1 / 3, 1 / 3))
    onset: Distribution = Uniform(3.0, 6.0)
    duration: Distribution = Fixed(math.inf)
    sign: str = "random"
    magnitude: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ExecutionSpec:
    """How the campaign is executed; has no effect on the results (``[execution]``)."""

    chunk_size: int = 50
    max_log_mb: float = 512.0


@dataclass(frozen=True)
class ReportSpec:
    """Presentation only (``[report]``)."""

    magnitude_bins: int = 4
    size_bins: int = 6


@dataclass(frozen=True)
class CampaignSpec:
    """A validated Monte Carlo campaign (see the module docstring for every key).

    Build it with :func:`load_campaign_spec` (TOML file) or :func:`campaign_from_dict`.
    ``spec_hash`` identifies everything that affects the results (not ``execution``/``report``).
    """

    name: str
    runs: int
    seed: int
    description: str = ""
    fault_free_share: float = 0.2
    dt: float = 1e-4
    horizon: float = 20.0
    T_r: float = 8.0
    log_dt: float = 1e-3
    discretisation: str = "zoh"
    engine: str = "scalar"
    controllers: tuple = ("ismc", "smc", "noftc")
    monitored: tuple = ("gamma", "p", "delta")
    plant: PlantSpec = PlantSpec()
    uncertainty: UncertaintySpec = UncertaintySpec()
    theta: ThetaSpec = ThetaSpec()
    noise: NoiseSpec = NoiseSpec()
    reference: ReferenceSpec = ReferenceSpec()
    detection: DetectionSpec = DetectionSpec()
    calibration: CalibrationSpec = CalibrationSpec()
    faults: FaultSpec = FaultSpec()
    observer: dict = field(default_factory=dict)
    controller_design: dict = field(default_factory=dict)
    execution: ExecutionSpec = ExecutionSpec()
    report: ReportSpec = ReportSpec()
    source: str = "campaign"
    #: the calibration the ``"calibrated"`` diagnoser decides with (theory §4.14): set by
    #: :func:`~forklift_ftc.campaign.calibrate.with_campaign_calibration`, derived from the spec
    #: (not part of :meth:`to_dict` or the hash)
    calibrated: object = None
    #: the keys the spec left out that were sized to its linear plant, with their values as TOML
    #: values (:mod:`forklift_ftc.sizing`; empty for the forklift models)
    sized: dict = field(default_factory=dict)
    #: what the sizing had to change (e.g. times shrunk to the most samples of a run)
    sizing_notes: tuple = ()

    @property
    def needs_calibration(self) -> bool:
        """True when a compared diagnoser is the calibrated threshold."""
        return "calibrated" in self.detection.diagnoser_list

    @property
    def primary(self) -> str:
        """The FTC variant whose runs give the detection statistics (the first of ``controllers``)."""
        return self.controllers[0]

    @property
    def log_every(self) -> int:
        """Log decimation ``round(log_dt / dt)`` (>= 1)."""
        return max(1, int(round(self.log_dt / self.dt)))

    @property
    def fault_types(self) -> tuple:
        """Fault types drawn with positive probability."""
        return tuple(self.faults.type.outcomes())

    def to_dict(self) -> dict:
        """A JSON-able dict of the whole spec (distributions as their TOML tables)."""
        def conv(v):
            if dataclasses.is_dataclass(v) and not isinstance(v, type):
                if hasattr(v, "to_dict") and not isinstance(v, (CampaignSpec,)):
                    return v.to_dict()
                return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
            if isinstance(v, dict):
                return {k: conv(x) for k, x in v.items()}
            if isinstance(v, (tuple, list)):
                return [conv(x) for x in v]
            return _jsonable(v)
        out = {f.name: conv(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "calibrated"}
        out.pop("source")
        return out

    def results_dict(self) -> dict:
        """The part of :meth:`to_dict` that determines the results (hashed into ``spec_hash``)."""
        d = self.to_dict()
        for k in ("execution", "report", "name", "description", "sized", "sizing_notes"):
            d.pop(k)
        return d

    @property
    def spec_hash(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`results_dict`."""
        blob = json.dumps(self.results_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    def replace(self, **changes) -> CampaignSpec:
        """A copy with some top-level fields changed (not re-validated; prefer editing the dict)."""
        return dataclasses.replace(self, **changes)


# The parser, re-exported (it imports the dataclasses above, hence at the end).
from .loader import (  # noqa: E402
    ENGINES,
    SECTION_KEYS,
    TOP_KEYS,
    campaign_from_dict,
    campaign_from_toml,
    load_campaign_spec,
)

__all__ = ["CampaignSpec", "PlantSpec", "UncertaintySpec", "ThetaSpec", "NoiseSpec", "ReferenceSpec", "DetectionSpec",
           "FaultSpec", "CalibrationSpec", "ExecutionSpec", "ReportSpec", "CAMPAIGN_FAULT_TYPES", "SIGNED_TYPES", "PLANT_MODELS",
           "LINEAR_PLANT_KEYS",
           "UNCERTAINTY_MODELS", "DEFAULT_MAGNITUDES", "MAGNITUDE_MEANING", "SBW_KINEMATIC_ROWS",
           # re-exported from .distributions and .loader (defined here before the split)
           "DIST_NAMES", "Distribution", "Fixed", "Uniform", "LogUniform", "Normal", "Choice", "parse_distribution",
           "_Ctx", "ENGINES", "TOP_KEYS", "SECTION_KEYS", "load_campaign_spec", "campaign_from_dict",
           "campaign_from_toml"]
