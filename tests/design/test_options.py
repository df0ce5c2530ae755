"""Design options as frozen objects: one list of names for the designs, scenarios, banks, schedules."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.options import ControllerOptions, ObserverOptions
from forklift_ftc.errors import ArgumentTypeError, ParameterError

MON = ["gamma", "p", "delta"]


def test_options_object_equals_keywords(paper):
    a = ff.design_observer(paper, MON, dt=1e-3, options=ObserverOptions(kappa=40.0, J=0.03))
    b = ff.design_observer(paper, MON, dt=1e-3, kappa=40.0, J=0.03)
    c = ff.design_observer(paper, MON, dt=1e-3, options={"kappa": 40.0}, J=0.03)   # dict + override
    for o in (b, c):
        np.testing.assert_array_equal(a.L, o.L)
        assert (a.kappa, a.J) == (o.kappa, o.J) == (40.0, 0.03)
    ctl = ff.design_controller(paper, monitored=MON, options=ControllerOptions(tau=0.7), sigma0=0.02)
    assert (ctl.tau, ctl.sigma0) == (0.7, 0.02)


def test_options_are_frozen_and_replace_checks_names():
    o = ObserverOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.kappa = 1.0
    assert o.replace(kappa=30.0).kappa == 30.0 and o.kappa is None      # None: preset or sized to the plant
    with pytest.raises(ParameterError, match=r"unknown option\(s\) \['kapa'\]"):
        o.replace(kapa=30.0)


def test_unknown_and_reserved_names_are_refused(paper):
    with pytest.raises(ParameterError, match=r"observer options has unknown option\(s\) \['pole'\]"):
        ff.design_observer(paper, MON, dt=1e-3, pole=(-1.0,) * 6)
    with pytest.raises(ParameterError, match=r"\['dt'\] \(dt come\(s\) from the scenario itself\)"):
        ff.Scenario(plant=paper, observer_options={"dt": 1e-3})
    with pytest.raises(ParameterError, match=r"controller_options has unknown option\(s\) \['T_r'\]"):
        ff.Scenario(plant=paper, controller_options={"T_r": 5.0})
    with pytest.raises(ArgumentTypeError, match="ObserverOptions, a dict or None"):
        ff.design_observer(paper, MON, dt=1e-3, options=[("kappa", 1.0)])


@pytest.mark.parametrize("cls", [ObserverOptions, ControllerOptions])
def test_every_option_is_documented(cls):
    doc = cls.__doc__
    missing = [n for n in cls.names() if n not in doc]
    assert not missing, f"{cls.__name__} does not document {missing}"
