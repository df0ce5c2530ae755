"""The seed paper: its printed plant, scenarios S1-S8, metric windows, reference figures and the
studies built on them (theory §1.3, §6, §8; built on the generic core and the forklift package).

- ``paper_plant``, ``paper_uncertainty``, ``PAPER_A/B/H``   the printed model and its ΔA, ΔB [§1.3, §1.4]
- ``paper_scenario``, ``PAPER_SCENARIOS``                  S1-S8 [§2, §8]
- ``PAPER_WINDOWS``, ``paper_windows``                     the protocol's metric windows [§6]
- ``reproduce``, ``SPEC_REFERENCE``, ``paper_metrics_table``   the experiment and its §8 table [§8]
- ``isolation_study``, ``STUDY_PATTERNS``, ``forklift_scenario``               bank isolation study
- ``compare_fixed_vs_scheduled``                           fixed against gain-scheduled design
"""

from .isolation import STUDY_PATTERNS, STUDY_SCHEMES, IsolationStudy, forklift_scenario, isolation_study, study_faults
from .plant import PAPER_A, PAPER_B, PAPER_H, paper_plant, paper_uncertainty
from .reproduce import SPEC_REFERENCE, paper_metrics_table, reproduce
from .scenarios import PAPER_SCENARIOS, PAPER_WINDOWS, PAPER_WINDOWS_LATE, paper_scenario, paper_windows


def __getattr__(name):
    """The scheduling study on first use (it designs over the forklift family)."""
    if name == "compare_fixed_vs_scheduled":
        from .scheduling import compare_fixed_vs_scheduled

        return compare_fixed_vs_scheduled
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["paper_plant", "paper_uncertainty", "PAPER_A", "PAPER_B", "PAPER_H", "paper_scenario", "PAPER_SCENARIOS",
           "PAPER_WINDOWS", "PAPER_WINDOWS_LATE", "paper_windows", "reproduce", "SPEC_REFERENCE", "paper_metrics_table", "isolation_study", "IsolationStudy", "STUDY_PATTERNS", "STUDY_SCHEMES",
           "forklift_scenario", "study_faults", "compare_fixed_vs_scheduled"]
