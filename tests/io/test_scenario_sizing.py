"""Scenario files on a ``[plant]`` table: the times and the reference they leave out are sized to
the plant (forklift_ftc.sizing; docs/campaigns.md "Defaults sized to the plant")."""

from __future__ import annotations

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.campaign.designs import linear_table
from forklift_ftc.errors import ConfigError
from forklift_ftc.io.config import scenario_from_dict
from forklift_ftc.models import literature as lit


def _tank(**extra):
    plant = lit.quadruple_tank()
    d = {"plant": linear_table(plant), "monitored": ["y3"],
         "faults": [{"type": "bias", "sensor": "y3", "value": 0.1, "start": 100.0}]}
    d.update(extra)
    return scenario_from_dict(d, source="tank.toml")


def test_a_slow_plant_gets_its_own_times_and_the_run_covers_the_fault():
    """The quadruple tank (time constants of tens of seconds), a bias at 100 s, no time given: with
    the forklift's 20 s horizon the fault would never act."""
    scn = _tank()
    sized = dict(scn.sized)
    assert set(sized) == {"dt", "horizon", "T_r", "reference"}
    assert (scn.dt, scn.horizon, scn.T_r) == (sized["dt"], sized["horizon"], sized["T_r"])
    omega_p = float(np.abs(np.linalg.eigvals(scn.plant.A)).max())
    assert 15 * omega_p * scn.dt <= 0.04
    assert scn.horizon > 100.0 and scn.dt >= 1e-2            # minutes of plant time, not 200,000 samples
    assert scn.reference[0].value == sized["reference"] and scn.reference[0].start == 0.0
    res = ff.simulate(scn)
    assert res.status == "ok"
    flag = res.flag_times[0]
    assert 100.0 < flag < min(scn.T_r, 100.0 + scn.T_r / 20)    # within one loop time constant of the onset


def test_given_times_are_kept_and_the_horizon_reaches_past_the_latest_event():
    scn = _tank(dt=0.1, horizon=700.0)
    assert scn.dt == 0.1 and scn.horizon == 700.0 and "dt" not in dict(scn.sized)
    full = _tank(dt=0.1, horizon=700.0, T_r=300.0, reference=[{"value": 1.0}])
    assert full.sized == () and full.T_r == 300.0 and full.reference[0].value == 1.0
    late = _tank(faults=[{"type": "bias", "sensor": "y3", "value": 0.1, "start": 2000.0}])
    assert late.horizon > 2000.0


def test_named_plants_and_open_loop_keep_the_documented_defaults():
    paper = scenario_from_dict({}, source="paper.toml")
    assert paper.sized == () and (paper.dt, paper.horizon, paper.T_r) == (1e-4, 20.0, 8.0)
    open_loop = _tank(controller="none")
    assert open_loop.sized == () and open_loop.dt == 1e-4


def test_a_plant_whose_defaults_cannot_be_sized_is_a_one_line_error():
    with pytest.raises(ConfigError, match=r"tank.toml.*sized to a \[plant\] table.*give them in the file") as e:
        _tank(observer={"poles": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]})     # unstable poles: refused
    assert "\n" not in str(e.value)
    assert math.isfinite(_tank().T_r)


@pytest.mark.slow
def test_a_unit_reference_beyond_the_state_limit_is_scaled_down_before_measuring():
    """random-21-1 (seeded generator): a reference of 1 on its tracked state drives the others past
    the runs' divergence limit; the sizing measures with a smaller one and keeps the loop in range."""
    from forklift_ftc.models.random_plants import random_plants

    plant = random_plants(21, 2)[1].plant
    scn = scenario_from_dict({"plant": linear_table(plant), "monitored": ["y1"]}, source="random.toml")
    assert 0 < scn.reference[0].value < 1e-2
    res = ff.simulate(scn.replace(horizon=scn.T_r, faults=(ff.faults.Bias("y1", 0.1, start=scn.T_r / 2.5),)))
    assert res.status == "ok" and scn.T_r / 2.5 < res.flag_times[0] < scn.T_r
