"""The electric forklift with steer-by-wire: physical models, the speed/load family and
gain-scheduled designs over it (theory §1; built on the generic core).

- ``ForkliftParams``, ``forklift_plant``, ``lateral_model``   models from physical parameters [§1.1-§1.3]
- ``forklift_params``, ``family_plant``, ``forklift_family``   the truck over speed and cargo load
- ``design_schedule``, ``ScheduledDesign``                     gain-scheduled observer/controller
- ``envelope_study``                                           fixed vs scheduled across a speed/load
                                                               profile within one run, with the certificate
"""

from .family import (LoadGeometry, UnstableOperatingPointWarning, axle_loads, critical_speed, family_plant,
                     forklift_family, forklift_params, understeer_gradient)
from .model import DEFAULT_H, SBW_STATES, SBW_UNITS, ForkliftParams, forklift_plant, lateral_matrices, lateral_model
from .envelope import envelope_study
from .schedule import ScheduledDesign, design_schedule

__all__ = ["ForkliftParams", "forklift_plant", "lateral_model", "lateral_matrices", "SBW_STATES", "SBW_UNITS",
           "DEFAULT_H", "LoadGeometry", "UnstableOperatingPointWarning", "axle_loads", "critical_speed",
           "family_plant", "forklift_family", "forklift_params", "understeer_gradient", "ScheduledDesign",
           "design_schedule", "envelope_study"]
