"""Scenarios: plant, faults, disturbance, uncertainty, reference and options (theory §2, §6, §8)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .._validate import as_float, check_magnitude
from ..design.controller import VARIANTS
from ..errors import ArgumentTypeError, ParameterError
from ..faults import _Fault
from ..models.discrete import check_discretisation
from ..models.plant import LinearPlant, Uncertainty


@dataclass(frozen=True)
class Theta:
    """Output disturbance ``theta_j(t) = bias + amplitude sin(omega t + phase)`` (theory §1.4).

    Scalars apply to every column of H.  Default: ``sin 2t``.
    """

    amplitude: float = 1.0
    omega: float = 2.0
    phase: float = 0.0
    bias: float = 0.0

    def __post_init__(self):
        for k in ("amplitude", "omega", "phase", "bias"):
            object.__setattr__(self, k, as_float(k, getattr(self, k)))

    def table(self, d: int) -> np.ndarray:
        """Kernel table, shape (d, 4): ``[bias, amplitude, omega, phase]`` per channel."""
        return np.array([[self.bias, self.amplitude, self.omega, self.phase]] * d, dtype=float).reshape(d, 4)

    def values(self, t, d: int) -> np.ndarray:
        """``theta(t)`` of the ``d`` channels: (K, d) for times ``t`` (K,) [s], (d,) for a scalar
        ``t`` (:func:`theta_values` of :meth:`table`)."""
        return theta_values(self.table(d), t)


def theta_values(table, t) -> np.ndarray:
    """``theta_j(t) = bias_j + amplitude_j sin(omega_j t + phase_j)`` from a kernel table (d, 4)
    (:meth:`Theta.table`): (K, d) for times ``t`` (K,) [s], (d,) for a scalar ``t``.

    The one evaluation of theta(t) outside the compiled kernels: the simulation's record, the
    NumPy reference loop and every log diagnosis call it.  The scalar kernel
    (``runtime.kernel.theta_eval``) and the lane generator (``runtime.batch_kernel``) evaluate the
    same expression from the same table inside the compiled step (numba cannot call this NumPy
    function there, and the lanes use their own branch-free ``sin``); tests/sim/test_theta.py
    checks both against this one.
    """
    tab = np.asarray(table, dtype=float)
    tt = np.asarray(t, dtype=float)
    return tab[:, 0] + tab[:, 1] * np.sin(np.multiply.outer(tt, tab[:, 2]) + tab[:, 3])


def known_disturbance(plant: LinearPlant, theta, t, theta_mode: int = 0) -> np.ndarray:
    """``H theta(t)`` on the grid ``t`` (K,) [s], shape (K, p) [sensor unit]: what the observer
    removes from each sensor (zeros without theta (``theta`` None), for a plant without
    disturbance channels, and in theta mode 2 where ``f_hat`` carries it)."""
    K, p = np.asarray(t).size, plant.n_sensors
    if theta is None or theta_mode == 2 or plant.n_disturbances == 0:
        return np.zeros((K, p))
    return theta.values(np.reshape(np.asarray(t, dtype=float), -1), plant.n_disturbances) @ \
        np.asarray(plant.H, dtype=float).T


@dataclass(frozen=True)
class Step:
    """A piecewise-constant signal segment: ``value`` on ``[start, end)`` for input ``channel``."""

    start: float
    end: float
    value: float
    channel: int = 0

    def __post_init__(self):
        t0 = as_float("start", self.start, low=0.0)
        t1 = as_float("end", self.end, allow_inf=True)
        if not t1 > t0:
            raise ParameterError(f"step end must be > start, got [{t0}, {t1})")
        object.__setattr__(self, "start", t0)
        object.__setattr__(self, "end", t1)
        object.__setattr__(self, "value", as_float("value", self.value))
        check_magnitude("step value", self.value)
        if isinstance(self.channel, bool) or not isinstance(self.channel, (int, np.integer)) or self.channel < 0:
            raise ParameterError(f"step channel must be an input index >= 0, got {self.channel!r}")


def steps_table(steps, m: int) -> np.ndarray:
    """Kernel table ``[t0, t1, channel, value]`` (n_steps, 4) of a sequence of Steps."""
    rows = []
    for s in steps:
        if s.channel >= m:
            raise ParameterError(f"step channel {s.channel} is out of range for a plant with m = {m} input(s)")
        rows.append([s.start, s.end, float(s.channel), s.value])
    return np.array(rows, dtype=float).reshape(-1, 4)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A simulation case.

    Parameters
    ----------
    plant : LinearPlant
        Nominal (design) plant.  The simulated truth is ``plant + uncertainty``.
    faults : sequence of faults (see :mod:`forklift_ftc.faults`)
    monitored : sequence of sensor names/indices
        Sensors with a fault channel in the observer.
    horizon : float
        Simulated time [s].
    dt : float
        Sample time [s]: the sensors are read, the observer and controller run and the actuator
        command is held once per ``dt`` (also :attr:`sample_time`).
    uncertainty : Uncertainty or None
        Model error of the truth (None: exact model).
    theta : Theta or None
        Output disturbance through H (None: off).
    reference : sequence of Step
        Commanded r (closed loop) or the input u itself (``controller=None``, open loop).
    controller : {"ismc", "smc", "noftc"} or None
        FTC variant, or None to run open loop with ``reference`` as the input.
    T_r : float
        FTC switch-on time [s]; ``inf``: never.  A Scenario accepts ``T_r >= horizon`` (a run
        cut short before the switch-on, e.g. the first 0.5 s of a paper scenario, is the same as
        ``T_r = inf``); the file readers reject a ``T_r`` written at or beyond the horizon
        (:func:`check_switch_time`), where it is a typo rather than a truncated run.
    observer_options, controller_options : dict
        Keyword options for :func:`design_observer` / :func:`design_controller`.
    name, description : str
    recovery_end : float or None
        End of the recovery-time window (theory §6: 10 s in S3, S8); default the horizon.
    discretisation : {"zoh", "euler"}
        How the truth and the observer's model of the plant advance over a sample (theory §6):
        ``"zoh"`` (default) exactly, with the input held over the sample (matrix exponential,
        :mod:`forklift_ftc.models.discrete`), so the simulated truth does not depend on the
        algorithm's rate; ``"euler"``: forward Euler, exact only as ``dt -> 0`` (the behaviour
        before sampled-data truth; the truth then shares the observer's discretisation).
    calibration : ThresholdCalibration or None
        A detection threshold calibrated on healthy data (theory §4.14): the observer designed
        from the options decides with it (:func:`forklift_ftc.design.calibration.with_calibration`;
        ``[detection] calibration`` of a scenario file).  None: the design's own threshold.
    sized : tuple of (str, value)
        What a scenario file on a ``[plant]`` table left out and had sized to its plant
        (``dt``, ``horizon``, ``T_r``, ``reference``: :mod:`forklift_ftc.sizing`); a record for the
        user, not read by the run.
    """

    plant: LinearPlant
    faults: tuple = ()
    monitored: tuple = ("gamma", "p", "delta")
    horizon: float = 20.0
    dt: float = 1e-4
    uncertainty: Uncertainty | None = None
    theta: Theta | None = field(default_factory=Theta)
    reference: tuple = ()
    controller: str | None = "ismc"
    T_r: float = 8.0
    observer_options: dict = field(default_factory=dict)
    controller_options: dict = field(default_factory=dict)
    name: str = "scenario"
    description: str = ""
    recovery_end: float | None = None
    discretisation: str = "zoh"
    calibration: object = None
    sized: tuple = ()

    def __post_init__(self):
        if not isinstance(self.plant, LinearPlant):
            raise ArgumentTypeError(f"plant must be a LinearPlant, got {type(self.plant).__name__}")
        faults = tuple(self.faults)
        for f in faults:
            if not isinstance(f, _Fault):
                raise ArgumentTypeError(f"faults must hold fault objects (Gain, Stuck, ...), got {type(f).__name__}")
            self.plant.sensor_index(f.sensor)
        object.__setattr__(self, "faults", faults)
        mon = (self.monitored,) if isinstance(self.monitored, (str, int)) else tuple(self.monitored)
        for s in mon:
            self.plant.sensor_index(s)
        object.__setattr__(self, "monitored", mon)
        object.__setattr__(self, "horizon", as_float("horizon", self.horizon, low=0.0, low_open=True))
        object.__setattr__(self, "dt", as_float("dt", self.dt, low=0.0, low_open=True))
        if self.dt > self.horizon:
            raise ParameterError(f"dt = {self.dt} must not exceed the horizon = {self.horizon}")
        object.__setattr__(self, "T_r", as_float("T_r", self.T_r, low=0.0, allow_inf=True))
        if self.uncertainty is not None:
            if not isinstance(self.uncertainty, Uncertainty):
                raise ArgumentTypeError(f"uncertainty must be an Uncertainty or None, got {type(self.uncertainty).__name__}")
            self.uncertainty.check(self.plant)
        if self.theta is not None and not isinstance(self.theta, Theta):
            raise ArgumentTypeError(f"theta must be a Theta or None, got {type(self.theta).__name__}")
        ref = tuple(self.reference)
        for s in ref:
            if not isinstance(s, Step):
                raise ArgumentTypeError(f"reference must hold Step objects, got {type(s).__name__}")
            if s.channel >= self.plant.n_inputs:
                raise ParameterError(f"reference step channel {s.channel} is out of range for m = {self.plant.n_inputs}")
        object.__setattr__(self, "reference", ref)
        if self.controller is not None and self.controller not in VARIANTS:
            raise ParameterError(f"controller must be one of {VARIANTS} or None (open loop), got {self.controller!r}")
        _check_options(self.observer_options, self.controller_options)
        if self.recovery_end is not None:
            object.__setattr__(self, "recovery_end", as_float("recovery_end", self.recovery_end, low=0.0))
        check_discretisation(self.discretisation)
        if self.calibration is not None:
            from ..design.calibration import ThresholdCalibration

            if not isinstance(self.calibration, ThresholdCalibration):
                raise ArgumentTypeError(f"calibration must be a ThresholdCalibration or None, got "
                                        f"{type(self.calibration).__name__}")

    @property
    def sample_time(self) -> float:
        """The sample time [s] (``dt``)."""
        return self.dt

    @property
    def n_steps(self) -> int:
        """Number of Euler steps, ``round(horizon / dt)``."""
        return int(round(self.horizon / self.dt))

    def replace(self, **changes) -> "Scenario":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def fault_free(self) -> "Scenario":
        """The fault-free baseline: same plant, uncertainty and theta, no faults, FTC off (§6)."""
        return self.replace(faults=(), controller=None if self.controller is None else "noftc",
                            name=f"{self.name}-fault-free")

    def fault_windows(self) -> list[tuple[int, float, float]]:
        """``(sensor index, t0, t1)`` of every active fault window, t1 clipped to the horizon."""
        out = []
        for f in self.faults:
            i = self.plant.sensor_index(f.sensor)
            for t0, t1 in f.windows():
                if t0 < self.horizon:
                    out.append((i, t0, min(t1, self.horizon)))
        return out


def check_switch_time(T_r: float, horizon: float, controller: str | None) -> None:
    """Raise :class:`ParameterError` if the FTC of a closed-loop ``controller`` ("ismc", "smc")
    would never engage: a finite switch-on time ``T_r`` at or after the ``horizon``.

    ``T_r = inf`` says "never" on purpose and passes; so does any ``T_r`` with ``controller``
    "noftc" or None (open loop), which ignore it.  The kernel switches at ``t >= T_r`` and the
    last step starts at ``horizon - dt``, so ``T_r == horizon`` never engages either.  Used by
    the TOML readers (scenario files, campaign specs), which name the file and the key.
    """
    if controller in ("ismc", "smc") and math.isfinite(T_r) and T_r >= horizon:
        where = "beyond" if T_r > horizon else "at"
        raise ParameterError(f"T_r = {T_r:g} s is {where} the horizon {horizon:g} s: the FTC would never engage "
                             f"(give T_r < horizon, or T_r = inf for no switch-on)")


#: the factory of the default log scenario (one at most; :func:`register_default_scenario`)
_DEFAULT_SCENARIO: list = []


def register_default_scenario(factory) -> None:
    """Register ``factory() -> Scenario``: the scenario a recorded log is diagnosed with when
    neither a scenario nor a plant is given (``forklift-ftc diagnose`` / ``monitor`` without
    ``--config``).  The core has none; the paper registers its S1 (:mod:`forklift_ftc.paper.scenarios`).
    Registering again replaces it."""
    if not callable(factory):
        raise ArgumentTypeError(f"factory must be callable, got {type(factory).__name__}")
    _DEFAULT_SCENARIO[:] = [factory]


def default_scenario() -> Scenario | None:
    """A fresh copy of the registered default log scenario (None when none is registered)."""
    return _DEFAULT_SCENARIO[0]() if _DEFAULT_SCENARIO else None


def _check_options(observer_options, controller_options) -> None:
    """Option dicts must be dicts whose keys are design options (theory §4, §5)."""
    from ..design.options import ControllerOptions, ObserverOptions

    for key, opts, cls, reserved in (("observer_options", observer_options, ObserverOptions, ()),
                                     ("controller_options", controller_options, ControllerOptions, ())):
        if not isinstance(opts, dict):
            raise ArgumentTypeError(f"{key} must be a dict, got {type(opts).__name__}")
        cls.check_keys(opts, what=key, reserved_by="the scenario itself")


from .._deprecated import renamed as _renamed  # noqa: E402  (old paths of the paper's scenarios)

__getattr__ = _renamed(__name__, {"PAPER_SCENARIOS": "forklift_ftc.paper.scenarios",
                                  "paper_scenario": "forklift_ftc.paper.scenarios"})
