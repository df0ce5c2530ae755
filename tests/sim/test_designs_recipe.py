"""The one recipe of a scenario's designs (issue 24, item 5): ``designs_for_scenario`` equals what
each former copy (simulate/resolve_designs and run_case, ``forklift-ftc design --config``,
``monitor``) designed, on S1 (measurement feedback) and on a scenario fed by the estimate."""

import dataclasses
import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.calibration import ThresholdCalibration, decision_scale
from forklift_ftc.errors import ParameterError
from forklift_ftc.faults import Bias
from forklift_ftc.models.literature import ctms_pendulum
from forklift_ftc.sim import designs_for_scenario
from tests.helpers import paper_case


def _arrays(design) -> dict:
    return {f.name: getattr(design, f.name) for f in dataclasses.fields(design)
            if isinstance(getattr(design, f.name), np.ndarray)}


def _same_design(a, b) -> None:
    """Every matrix of two designs equal to the bit (the same computation)."""
    got, want = _arrays(a), _arrays(b)
    assert got.keys() == want.keys() and got
    for k in want:
        assert np.array_equal(got[k], want[k]), k


def _estimate_scenario():
    pl = ctms_pendulum()                      # C not square: 'auto' feeds back the estimate (theory §5.8)
    return ff.Scenario(plant=pl, faults=(Bias("phi", 0.05, start=0.5),), monitored=("phi",), dt=1e-3, horizon=2.0,
                       theta=None, T_r=1.0, reference=(ff.Step(0.0, math.inf, 0.2),), controller="ismc")


@pytest.mark.parametrize("which", ["S1", "estimate"])
def test_recipe_equals_every_former_copy(which):
    scn = paper_case("S1") if which == "S1" else _estimate_scenario()
    obs, ctrl = designs_for_scenario(scn)
    # the former copies: simulate's resolve_designs and run_case (observer from the scenario's options,
    # controller from its variant, T_r, dt and options), the CLI (the estimate's controller re-designed
    # with the observer) and monitor (the same controller call, the log's observer given)
    old_obs = ff.design_observer(scn.plant, scn.monitored, dt=scn.dt, **scn.observer_options)
    opts = dict(monitored=scn.monitored, T_r=scn.T_r, variant=scn.controller, dt=scn.dt, **scn.controller_options)
    old_ctrl = ff.design_controller(scn.plant, **opts)
    _same_design(obs, old_obs)
    _same_design(ctrl, old_ctrl)
    assert ctrl.variant == scn.controller and ctrl.T_r == scn.T_r
    if which == "estimate":
        assert ctrl.state_source == "estimate"
        cli_ctrl = ff.design_controller(scn.plant, observer=old_obs, **opts)
        _same_design(ctrl, cli_ctrl)
        # designed with the observer it runs with: the loop check is in the report and reused by simulate
        assert ctrl.loop_observer is obs and ctrl.loop_check.passed
        assert [c.name for c in ctrl.report.checks] == [c.name for c in cli_ctrl.report.checks]
    else:
        assert ctrl.state_source == "measurement" and ctrl.loop_check is None
    # given designs come back as they are (the controller for the given observer, as monitor does)
    o2, c2 = designs_for_scenario(scn, observer=obs)
    assert o2 is obs
    _same_design(c2, ctrl)
    o3, c3 = designs_for_scenario(scn, observer=obs, controller=ctrl)
    assert o3 is obs and c3 is ctrl
    # an open-loop scenario has no controller
    assert designs_for_scenario(scn.replace(controller=None), observer=obs) == (obs, None)


def test_recipe_options_calibration_and_refusals():
    scn = paper_case("S1")
    cal = ThresholdCalibration(scale=1.5, alpha=0.01, mode="pac", delta=0.05, n=3, k=3, unit="run", unit_s=1.0,
                               scores=(0.1, 0.2, 0.3), sensors=(), shape="fixed")
    obs, _ = designs_for_scenario(scn.replace(calibration=cal, controller=None))
    assert decision_scale(obs) == 1.5                   # the scenario's calibration decides (theory §4.14)
    raw, _ = designs_for_scenario(scn.replace(calibration=cal, controller=None), calibrate=False)
    assert decision_scale(raw) == 1.0
    _same_design(raw, obs)
    with pytest.raises(ParameterError, match="observer_options apply to an observer designed here"):
        designs_for_scenario(scn, observer=obs, observer_options={"J": 0.1})
    with pytest.raises(ParameterError, match="controller_options apply to a controller designed here"):
        designs_for_scenario(scn, observer=obs, controller=designs_for_scenario(scn, observer=obs)[1],
                             controller_options={"tau": 1.0})
