"""Acceptance against theory §8 at the acceptance step dt = 1e-4 (the whole S1-S8 set).

Reference values: ``forklift_ftc.paper.SPEC_REFERENCE`` (copied from docs/theory.md §8, produced by
the independent reference simulation of theory §8).
"""

import pytest

from forklift_ftc.comparison import run_case
from forklift_ftc.paper import SPEC_REFERENCE
from forklift_ftc.paper import paper_scenario

#: S1-S8 at dt = 1e-4, the ISMC run and its baseline each: 6-13 s
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cases():
    return {name: run_case(paper_scenario(name, dt=1e-4), variants=["ismc"], plot_every=50)
            for name in SPEC_REFERENCE}


@pytest.mark.parametrize("name", list(SPEC_REFERENCE))
def test_reconstruction_rms_within_tolerance(cases, name):
    m = cases[name].metrics["ismc"]
    ref = SPEC_REFERENCE[name]["rms_error"]
    got = [w["rms_error"] for w in m.windows]
    assert len(got) >= len(ref)
    for g, r in zip(got, ref):
        assert abs(g - r) <= max(0.25 * r, 0.002), (name, got, ref)


@pytest.mark.parametrize("name", list(SPEC_REFERENCE))
def test_recovery_time_within_0_3_s(cases, name):
    m = cases[name].metrics["ismc"]
    ref = SPEC_REFERENCE[name]["t_recover_s"]
    assert m.t_recover_s is not None
    assert abs(m.t_recover_s - ref) <= 0.3, (name, m.t_recover_s, ref)


@pytest.mark.parametrize("name", ["S1", "S2", "S3", "S8"])
def test_detection_at_4_02(cases, name):
    assert abs(cases[name].metrics["ismc"].t_detect_s - 4.02) <= 0.05


@pytest.mark.parametrize("name", ["S1", "S2", "S3", "S4", "S8"])
def test_paper_claim_outputs_back_within_3_s_of_T_r(cases, name):
    m = cases[name].metrics["ismc"]
    assert m.t_recover_s is not None and m.t_recover_s <= 3.0


@pytest.mark.parametrize("name", ["S1", "S2", "S3", "S4", "S5", "S6", "S8"])
def test_no_false_flags_on_healthy_channels(cases, name):
    assert cases[name].metrics["ismc"].false_flags == []
