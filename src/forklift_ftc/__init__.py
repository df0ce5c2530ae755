"""forklift-ftc: sensor fault diagnosis and fault-tolerant control based on sliding mode theory.

Public API (section of docs/theory.md in brackets):

- ``LinearPlant``        frozen LTI plant (A, B, C, H) with signal names [§1]
- ``ForkliftParams``     physical forklift parameters with units [§1.2]
- ``forklift_plant``     6-state steer-by-wire model from parameters [§1.3]
- ``lateral_model``      4-state lateral/yaw/roll model [§1.1]
- ``paper_plant``        the paper's printed 6-state matrices [§1.3]
- ``paper_uncertainty``  the ΔA, ΔB realisation [§1.4]
- ``faults``             Gain, Stuck, Bias, Drift, Noise, Dropout, Saturation [§2]
- ``design_observer``    joint adaptive SMO by Algorithm A, with a verified report [§3, §4]
- ``design_controller``  integral SMC with the faulty-loop check [§5]
- ``Scenario``, ``Step``, ``Theta``, ``paper_scenario``   simulation cases [§2, §6, §8]
- ``simulate``, ``SimResult``, ``SimState``   fixed-step compiled simulation [§6]
- ``evaluate``           metrics against the fault-free baseline [§6]
- ``simulate_batch``     N runs in one parallel compiled call, per-run status
- ``RealtimeFTC``        allocation-free observer/controller stepper, one sample at a time
- ``diagnose``           run a designed observer over a recorded log (y, u)
- ``check_existence``    every existence condition with verdict, numbers, reason and remedy [§4.2]
- ``design_bank``, ``run_bank``, ``isolation_study``   observer banks for isolation
- ``forklift_params``, ``family_plant``, ``design_schedule``   the forklift over speed and load
- ``campaign``           Monte Carlo robustness campaigns (``forklift_ftc.campaign``, imported on use)
- ``DesignError`` and the other errors in ``forklift_ftc.errors``
"""

from . import faults
from .design import ControllerDesign, DesignReport, ObserverDesign, design_controller, design_observer
from .errors import (ConfigError, DesignError, DimensionError, ForkliftFTCError, NonFiniteError, ParameterError,
                     UnknownNameError)
from .metrics import Metrics, evaluate
from .models import (ForkliftParams, LinearPlant, Uncertainty, forklift_plant, lateral_model, paper_plant,
                     paper_uncertainty)
from .design.banks import ObserverBank, design_bank
from .design.checks import check_existence, check_per_sensor_module
from .design.schedule import ScheduledDesign, design_schedule
from .models import family_plant, forklift_family, forklift_params
from .realtime import RealtimeFTC
from .sim import (Diagnosis, Scenario, SimResult, SimState, Step, Theta, diagnose, isolation_study, paper_scenario,
                  run_bank, simulate, simulate_batch)

__version__ = "0.1.0"


def __getattr__(name):
    """``forklift_ftc.campaign`` on first use (it imports pyarrow and the report's plotting)."""
    if name == "campaign":
        import importlib

        return importlib.import_module(".campaign", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["faults", "LinearPlant", "Uncertainty", "ForkliftParams", "forklift_plant", "lateral_model",
           "paper_plant", "paper_uncertainty", "design_observer", "design_controller", "ObserverDesign",
           "ControllerDesign", "DesignReport", "Scenario", "Step", "Theta", "paper_scenario", "simulate",
           "SimResult", "SimState", "evaluate", "Metrics", "ForkliftFTCError", "DesignError", "DimensionError",
           "ParameterError", "NonFiniteError", "UnknownNameError", "ConfigError", "simulate_batch", "RealtimeFTC",
           "diagnose", "Diagnosis", "check_existence", "check_per_sensor_module", "design_bank", "ObserverBank",
           "run_bank", "isolation_study", "forklift_params", "family_plant", "forklift_family", "design_schedule",
           "ScheduledDesign", "campaign"]
