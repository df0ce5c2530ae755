"""Input validation across the public API: every malformed input raises a ForkliftFTCError
subclass that is also a ValueError or TypeError (errors.py), with a message naming the problem."""

from __future__ import annotations

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.errors import (ArgumentTypeError, DesignError, DimensionError, ForkliftFTCError, NonFiniteError,
                                 ParameterError, UnknownNameError)
from forklift_ftc.faults import Gain

from tests.helpers import MON, paper_case

P = ff.paper.paper_plant()


def scenario(**kw):
    base = dict(plant=P, monitored=MON, dt=1e-3, horizon=1.0)
    base.update(kw)
    return ff.Scenario(**base)


CASES = {
    # plant matrices
    "non-square A": (lambda: ff.LinearPlant(A=np.ones((6, 5)), B=P.B, C=P.C), DimensionError, "A"),
    "B rows": (lambda: ff.LinearPlant(A=P.A, B=np.ones((5, 1)), C=P.C), DimensionError, "B"),
    "C columns": (lambda: ff.LinearPlant(A=P.A, B=P.B, C=np.eye(5)), DimensionError, "C"),
    "3-D A": (lambda: ff.LinearPlant(A=np.ones((2, 2, 2)), B=[[1.0], [1.0]], C=np.eye(2)), DimensionError, "A"),
    "NaN in A": (lambda: P.replace(A=np.where(np.eye(6) > 0, np.nan, P.A)), NonFiniteError, "A"),
    "Inf in C": (lambda: P.replace(C=np.diag([1, 1, 1, 1, 1, np.inf])), NonFiniteError, "C"),
    "A not numeric": (lambda: ff.LinearPlant(A=[["a", "b"], ["c", "d"]], B=[[1.0], [1.0]], C=np.eye(2)),
                      ArgumentTypeError, "A"),
    "sensor names count": (lambda: P.replace(sensor_names=("a", "b")), DimensionError, "sensor_names"),
    "duplicate sensor names": (lambda: P.replace(sensor_names=("a",) * 6), ParameterError, "unique"),
    "Uncertainty shape": (lambda: scenario(uncertainty=ff.Uncertainty(np.eye(2), np.ones((2, 1)))),
                          DimensionError, "dA"),
    "forklift parameter": (lambda: ff.forklift.ForkliftParams(k1=-1.0), ParameterError, "k1"),
    # names
    "unknown monitored sensor": (lambda: ff.design_observer(P, ["gamma", "gyro"], dt=1e-4), UnknownNameError, "gyro"),
    "unknown fault sensor": (lambda: scenario(faults=(Gain("yaw", gain=0.3),)), UnknownNameError, "yaw"),
    "unknown scenario monitored": (lambda: scenario(monitored=("gamma", "roll")), UnknownNameError, "roll"),
    "monitored twice": (lambda: ff.design_observer(P, ["gamma", "gamma"], dt=1e-4), ParameterError, "twice"),
    "monitored empty": (lambda: ff.design_observer(P, [], dt=1e-4), ParameterError, "monitored"),
    "unknown paper scenario": (lambda: ff.paper.paper_scenario("S9"), ParameterError, "S9"),
    # scenario / simulation options
    "negative dt": (lambda: scenario(dt=-1e-3), ParameterError, "dt"),
    "zero dt": (lambda: scenario(dt=0.0), ParameterError, "dt"),
    "dt > horizon": (lambda: scenario(dt=2.0, horizon=1.0), ParameterError, "horizon"),
    "infinite horizon": (lambda: scenario(horizon=math.inf), NonFiniteError, "horizon"),
    "bad controller variant": (lambda: scenario(controller="pid"), ParameterError, "controller"),
    "reference not a Step": (lambda: scenario(reference=(0.1,)), ArgumentTypeError, "Step"),
    "reference channel": (lambda: scenario(reference=(ff.Step(0.0, 1.0, 0.1, channel=1),)), ParameterError, "channel"),
    "step end before start": (lambda: ff.Step(2.0, 1.0, 0.1), ParameterError, "end"),
    "theta NaN": (lambda: ff.Theta(amplitude=float("nan")), NonFiniteError, "amplitude"),
    "observer_options type": (lambda: scenario(observer_options=[("kappa", 1)]), ArgumentTypeError,
                              "observer_options"),
    "plant type": (lambda: ff.Scenario(plant="paper"), ArgumentTypeError, "plant"),
    "log_every = 0": (lambda: ff.simulate(scenario(controller=None), log_every=0), ParameterError, "log_every"),
    "log_every float": (lambda: ff.simulate(scenario(controller=None), log_every=2.5), ArgumentTypeError,
                        "log_every"),
    "simulate non-scenario": (lambda: ff.simulate("S1"), ArgumentTypeError, "scenario"),
    "t_end before start": (lambda: ff.simulate(scenario(controller=None), t_end=-1.0), ParameterError, "t_end"),
    # observer design options
    "bad theta_mode": (lambda: ff.design_observer(P, MON, dt=1e-4, theta_mode=3), ParameterError, "theta_mode"),
    "bad fhat_mode": (lambda: ff.design_observer(P, MON, dt=1e-4, fhat_mode="sgn"), ParameterError, "fhat_mode"),
    "observer poles count": (lambda: ff.design_observer(P, MON, dt=1e-4, poles=(-8, -9, -10)), ParameterError,
                             "poles"),
    "unstable observer pole": (lambda: ff.design_observer(P, MON, dt=1e-4, poles=(-8, -9, -10, -11, -12, 1.0)),
                               ParameterError, "poles"),
    "rho0 above rho_max": (lambda: ff.design_observer(P, MON, dt=1e-4, rho0=20.0), ParameterError, "rho0"),
    "rho0 below rho_min": (lambda: ff.design_observer(P, MON, dt=1e-4, rho0=0.01), ParameterError, "rho0"),
    "rho_max < rho_min": (lambda: ff.design_observer(P, MON, dt=1e-4, rho_max=0.01), ParameterError, "rho_max"),
    "negative delta": (lambda: ff.design_observer(P, MON, dt=1e-4, delta=-0.01), ParameterError, "delta"),
    "observer dt": (lambda: ff.design_observer(P, MON, dt=-1e-4), ParameterError, "dt"),
    "zero a_f": (lambda: ff.design_observer(P, MON, dt=1e-4, a_f=0.0), ParameterError, "a_f"),
    "kappa string": (lambda: ff.design_observer(P, MON, dt=1e-4, kappa="50"), ArgumentTypeError, "kappa"),
    "dt too large for delta": (lambda: ff.design_observer(P, MON, dt=0.5), DesignError, "dt"),
    # controller design options
    "reference poles count": (lambda: ff.design_controller(P, monitored=MON, reference_poles=(-1, -2)),
                              ParameterError, "reference_poles"),
    "error pole unstable": (lambda: ff.design_controller(P, monitored=MON, error_poles=(-6, -7, -8, -9, -10, 2)),
                            ParameterError, "error_poles"),
    "K wrong length": (lambda: ff.design_controller(P, monitored=MON, K=[1.0, 2.0]), DimensionError, "K"),
    "negative tau": (lambda: ff.design_controller(P, monitored=MON, tau=-0.5), ParameterError, "tau"),
    "tracked count": (lambda: ff.design_controller(P, monitored=MON, tracked=("gamma", "delta")), ParameterError,
                      "tracked"),
}


@pytest.mark.parametrize("key", list(CASES))
def test_malformed_input(key):
    make, exc, word = CASES[key]
    with pytest.raises(exc) as info:
        make()
    err = info.value
    assert isinstance(err, ForkliftFTCError)
    assert isinstance(err, (ValueError, TypeError))
    assert word in str(err), str(err)


def test_at_least_ten_distinct_cases():
    assert len(CASES) >= 10
    assert len({exc for _, exc, _ in CASES.values()}) >= 5


def test_errors_are_catchable_as_builtins():
    with pytest.raises(ValueError):
        ff.paper.paper_scenario("S9")
    with pytest.raises(TypeError):
        ff.simulate("S1")
    with pytest.raises(KeyError):
        P.sensor_index("gyro")
    assert issubclass(NonFiniteError, ParameterError)


def test_design_error_carries_condition():
    with pytest.raises(DesignError) as info:
        ff.design_observer(P, list(P.sensor_names), dt=1e-4)
    assert info.value.condition and isinstance(info.value.details, dict)


# ----------------------------------------------------------------------------------------------
# inputs the current code does not validate (these tests document the expected contract)
# ----------------------------------------------------------------------------------------------

def test_t_end_nan_is_rejected():
    with pytest.raises(ForkliftFTCError, match="t_end"):
        ff.simulate(scenario(controller=None), t_end=float("nan"))


def test_unknown_observer_option_is_a_package_error():
    # caught when the Scenario is built, before any design or simulation
    with pytest.raises(ParameterError, match="kapa"):
        scenario(controller=None, observer_options={"kapa": 50.0})
    with pytest.raises(ParameterError, match="from the scenario itself"):
        scenario(controller=None, observer_options={"dt": 1e-3})
    with pytest.raises(ParameterError, match="controller_options"):
        scenario(controller_options={"tua": 0.5})


def test_initial_state_of_another_layout_is_rejected():
    """A final_state from a run with q = 3 monitored sensors must not be accepted by a run with
    q = 2 (the compiled kernel does no bounds checking, so the arrays must be checked first)."""
    scn3 = paper_case("S1", horizon=2.0)
    state = ff.simulate(scn3, t_end=1.0).final_state
    scn2 = scn3.replace(monitored=("gamma", "p"))
    with pytest.raises(ForkliftFTCError):
        ff.simulate(scn2, initial_state=state)


@pytest.mark.slow
def test_smaller_initial_state_does_not_corrupt_memory(tmp_path):
    """The converse case (q = 2 state into a q = 3 run) makes the kernel index past the arrays;
    run in a subprocess so that a crash fails this test only.  Expected: a ForkliftFTCError."""
    import subprocess
    import sys

    code = (
        "import forklift_ftc as ff\n"
        "s3 = ff.paper.paper_scenario('S1', dt=1e-3, horizon=2.0)\n"
        "st = ff.simulate(s3.replace(monitored=('gamma', 'p')), t_end=1.0).final_state\n"
        "try:\n"
        "    ff.simulate(s3, initial_state=st)\n"
        "except ff.ForkliftFTCError as e:\n"
        "    print('rejected:', e)\n"
        "else:\n"
        "    print('accepted')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"crashed (rc {proc.returncode}): {proc.stderr[-500:]}"
    assert proc.stdout.startswith("rejected"), proc.stdout
