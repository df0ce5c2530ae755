"""Design time: augmentation, observer and controller synthesis, existence checks (theory §3-§5)."""

from .augment import AugmentedSystem, augment
from .calibration import ThresholdCalibration, calibrate_threshold, run_score, with_calibration
from .checks import invariant_zeros, obsv_rank, smo_existence_checks, unobservable_modes
from .controller import ControllerDesign, design_controller
from .loop import check_loop
from .lmi import LMISolution, compare_observer_designs, solve_observer_lmi
from .observer import ObserverDesign, design_observer
from .report import Check, DesignReport

__all__ = ["AugmentedSystem", "augment", "ThresholdCalibration", "calibrate_threshold", "run_score",
           "with_calibration", "invariant_zeros", "obsv_rank", "smo_existence_checks",
           "unobservable_modes", "ControllerDesign", "design_controller", "ObserverDesign", "design_observer",
           "Check", "DesignReport", "check_loop", "LMISolution", "compare_observer_designs", "solve_observer_lmi"]
