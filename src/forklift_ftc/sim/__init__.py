"""Simulation: scenarios, single runs, batches, log replay and observer banks (theory §6)."""

from .banks import STUDY_PATTERNS, BankRun, IsolationStudy, forklift_scenario, isolation_study, run_bank
from .batch import simulate_batch
from .diagnose import Diagnosis, diagnose
from .scenario import PAPER_SCENARIOS, Scenario, Step, Theta, paper_scenario
from .simulate import SimResult, SimState, simulate

__all__ = ["PAPER_SCENARIOS", "Scenario", "Step", "Theta", "paper_scenario", "SimResult", "SimState", "simulate",
           "simulate_batch", "Diagnosis", "diagnose", "BankRun", "IsolationStudy", "forklift_scenario",
           "isolation_study", "run_bank", "STUDY_PATTERNS"]
