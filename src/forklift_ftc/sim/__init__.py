"""Simulation: scenarios, single runs, batches, runs across an operating envelope, log replay and
observer banks (theory §6).

The paper's scenarios and isolation study are in :mod:`forklift_ftc.paper` (their old names here
forward, with a DeprecationWarning).
"""

from .._deprecated import renamed
from .banks import BankRun, run_bank
from .batch import simulate_batch
from .diagnose import Diagnosis, diagnose
from .envelope import EnvelopeResult, OperatingProfile, simulate_envelope
from .scenario import Scenario, Step, Theta
from .simulate import SimResult, SimState, designs_for_scenario, simulate

__all__ = ["Scenario", "Step", "Theta", "SimResult", "SimState", "simulate", "designs_for_scenario", "simulate_batch",
           "Diagnosis", "diagnose", "BankRun", "run_bank", "OperatingProfile", "simulate_envelope", "EnvelopeResult"]

__getattr__ = renamed(__name__, {k: "forklift_ftc.paper" for k in (
    "PAPER_SCENARIOS", "paper_scenario", "IsolationStudy", "forklift_scenario", "isolation_study", "STUDY_PATTERNS")})
