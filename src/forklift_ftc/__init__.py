"""forklift-ftc: sensor fault diagnosis and fault-tolerant control based on sliding mode theory.

The generic core (section of docs/theory.md in brackets):

- ``LinearPlant``, ``Uncertainty``   frozen LTI plant (A, B, C, H) with signal names, model error [§1]
- ``faults``             Gain, Stuck, Bias, Drift, Noise, Dropout, Saturation [§2]
- ``design_observer``    joint adaptive SMO by Algorithm A (or B), with a verified report [§3, §4]
- ``design_controller``  integral SMC with the faulty-loop check [§5], from the corrected
  measurement or from the observer's estimate; ``check_loop`` the observer-controller loop [§5.8]
- ``check_existence``    every existence condition with verdict, numbers, reason and remedy [§4.2]
- ``Scenario``, ``Step``, ``Theta``   simulation cases [§2, §6]
- ``simulate``, ``SimResult``, ``SimState``, ``simulate_batch``   compiled simulation [§6]
- ``simulate_envelope``, ``OperatingProfile``        runs across an operating envelope [§6.2]
- ``evaluate``, ``Metrics``, ``MetricWindows``, ``run_case``     metrics against the fault-free baseline [§6]
- ``RealtimeFTC``        allocation-free observer/controller stepper, one sample at a time
- ``diagnose``           run a designed observer over a recorded log (y, u)
- ``design_bank``, ``run_bank``   observer banks for isolation
- ``DesignError`` and the other errors in ``forklift_ftc.errors``

On top of it: ``forklift_ftc.forklift`` (the truck from physical parameters, its speed/load
family, scheduled designs), ``forklift_ftc.paper`` (the printed plant, S1-S8, the experiment and
its studies) and ``forklift_ftc.campaign`` (Monte Carlo campaigns, imported on use).  The paper's
and the forklift's names at this level (``ff.paper_plant``, ...) still work for one release, with
a DeprecationWarning.
"""

from . import faults
from ._deprecated import renamed as _renamed
from .comparison import CaseResult, run_case
from .design import ControllerDesign, DesignReport, ObserverDesign, check_loop, design_controller, design_observer
from .design.banks import ObserverBank, design_bank
from .design.checks import check_existence, check_per_sensor_module
from .errors import (ConfigError, DesignError, DimensionError, ForkliftFTCError, NonFiniteError, ParameterError,
                     UnknownNameError)
from .metrics import Metrics, MetricWindows, evaluate
from .models import LinearPlant, Uncertainty
from .realtime import RealtimeFTC
from .sim import (Diagnosis, OperatingProfile, Scenario, SimResult, SimState, Step, Theta, diagnose, run_bank, simulate,
                  simulate_batch, simulate_envelope)
from . import forklift, paper  # noqa: E402  (built on the core above)

__version__ = "0.1.0"

_MOVED = {**{k: "forklift_ftc.paper" for k in ("paper_plant", "paper_uncertainty", "paper_scenario",
                                               "isolation_study")},
          **{k: "forklift_ftc.forklift" for k in ("ForkliftParams", "forklift_plant", "lateral_model",
                                                  "forklift_params", "family_plant", "forklift_family",
                                                  "design_schedule", "ScheduledDesign")}}
_moved_getattr = _renamed(__name__, _MOVED)


def __getattr__(name):
    """``forklift_ftc.campaign`` on first use (it imports pyarrow and the report's plotting); the
    paper's and forklift's old top-level names, with a DeprecationWarning."""
    if name == "campaign":
        import importlib

        return importlib.import_module(".campaign", __name__)
    return _moved_getattr(name)


__all__ = ["faults", "LinearPlant", "Uncertainty", "design_observer", "design_controller", "ObserverDesign",
           "check_loop", "ControllerDesign", "DesignReport", "Scenario", "Step", "Theta", "simulate", "SimResult", "SimState",
           "evaluate", "Metrics", "MetricWindows", "run_case", "CaseResult", "ForkliftFTCError", "DesignError",
           "DimensionError", "ParameterError", "NonFiniteError", "UnknownNameError", "ConfigError",
           "simulate_batch", "RealtimeFTC", "diagnose", "Diagnosis", "check_existence", "check_per_sensor_module",
           "design_bank", "ObserverBank", "run_bank", "OperatingProfile", "simulate_envelope", "forklift", "paper",
           "campaign"]
