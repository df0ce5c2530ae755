"""The paper's scenarios S1-S8 (theory §2, §6, §8) and the metric windows of its protocol (§6).

:func:`paper_scenario` builds one scenario with the default design of §7;
:data:`PAPER_WINDOWS` are the windows :func:`forklift_ftc.metrics.evaluate` measures the
paper's figures in (chattering 13-15.5 s, peak deviation 4-8 s, late RMS from 14 s in S3/S8
and 11 s elsewhere).
"""

from __future__ import annotations

import math

from ..errors import ParameterError
from ..faults import Bias, Drift, Dropout, Gain, Noise, Saturation, Stuck
from ..metrics import MetricWindows
from ..sim.scenario import Scenario, Step, Theta, register_default_scenario
from .plant import paper_plant, paper_uncertainty

#: Metric windows of the paper's protocol (theory §6, §9) for scenarios without a recovery_end.
PAPER_WINDOWS = MetricWindows(chatter=(13.0, 15.5), peak=(4.0, 8.0), late_from=11.0)
#: ... and for S3, S8 (recovery window ending at 10 s): the late RMS from 14 s.
PAPER_WINDOWS_LATE = MetricWindows(chatter=(13.0, 15.5), peak=(4.0, 8.0), late_from=14.0)


def paper_windows(scenario: Scenario) -> MetricWindows:
    """The paper's metric windows for one of its scenarios (the late window depends on recovery_end)."""
    return PAPER_WINDOWS_LATE if scenario.recovery_end is not None else PAPER_WINDOWS


PAPER_SCENARIOS = {
    "S1": ("gain fault on the yaw-rate sensor (Table 1, row 1)", (Gain("gamma", gain=0.3, start=4.0),)),
    "S2": ("stuck roll-rate sensor (Table 1, row 2)", (Stuck("p", value=0.04, start=4.0),)),
    "S3": ("intermittent bias on the wheel-angle sensor (Table 1, row 3)",
           (Bias("delta", windows=((4.0, 10.0, 0.06), (10.0, 12.0, 0.0), (12.0, math.inf, 0.09))),)),
    "S4": ("drift of the yaw-rate sensor", (Drift("gamma", rate=0.02, start=4.0),)),
    "S5": ("white noise on the roll-rate sensor", (Noise("p", sd=0.005, start=4.0, seed=5),)),
    "S6": ("dropout of the wheel-angle sensor", (Dropout("delta", start=9.0, end=9.5),)),
    "S7": ("saturation of the wheel-angle sensor", (Saturation("delta", limit=0.05),)),
    "S8": ("S1 + S2 + S3 together", None),
}


def paper_scenario(name: str, *, dt: float = 1e-4, physical: bool = False, uncertainty: bool = True,
                   theta: bool = True, controller: str | None = "ismc", **changes) -> Scenario:
    """One of the paper's scenarios S1-S8 (theory §2, §8) with the default design of §7.

    Parameters
    ----------
    name : {"S1", ..., "S8"}
    dt : float
        Euler step [s] (acceptance: 1e-4).
    physical : bool
        Use ``A_phys`` (restoring aligning torque) instead of the printed A.
    uncertainty, theta : bool
        Switch the ΔA/ΔB realisation and the output disturbance on or off.
    controller : {"ismc", "smc", "noftc"} or None
    **changes
        Any other :class:`Scenario` field.
    """
    key = str(name).upper()
    if key not in PAPER_SCENARIOS:
        raise ParameterError(f"unknown paper scenario {name!r}; known: {', '.join(PAPER_SCENARIOS)}")
    desc, faults = PAPER_SCENARIOS[key]
    if faults is None:
        faults = PAPER_SCENARIOS["S1"][1] + PAPER_SCENARIOS["S2"][1] + PAPER_SCENARIOS["S3"][1]
    kw = dict(plant=paper_plant(physical=physical), faults=faults, monitored=("gamma", "p", "delta"),
              horizon=20.0, dt=dt, uncertainty=paper_uncertainty() if uncertainty else None,
              theta=Theta() if theta else None, reference=(Step(2.0, 16.0, 0.1),), controller=controller,
              T_r=8.0, name=key, description=desc, recovery_end=10.0 if key in ("S3", "S8") else None)
    kw.update(changes)
    return Scenario(**kw)


#: a recorded log without a scenario or a plant is diagnosed as the paper's S1 (the forklift with its known theta)
register_default_scenario(lambda: paper_scenario("S1"))
