"""Shared fixtures: the paper plant, its default designs and the S1 run at dt = 1e-3.

Everything expensive is session-scoped and must be treated as read-only by the tests.  Shared
constants and helpers that are not fixtures: tests/helpers.py.
"""

from __future__ import annotations

import pytest

import forklift_ftc as ff

from tests.helpers import MON, paper_case


@pytest.fixture(scope="session")
def paper():
    """The printed 6-state model (theory §1.3)."""
    return ff.paper.paper_plant()


@pytest.fixture(scope="session")
def paper_phys():
    """A_phys: the printed model with the restoring aligning sign (theory §1.3)."""
    return ff.paper.paper_plant(physical=True)


@pytest.fixture(scope="session")
def observer(paper):
    """Default joint SMO at the acceptance step dt = 1e-4 (theory §4.3, §7)."""
    return ff.design_observer(paper, MON, dt=1e-4)


@pytest.fixture(scope="session")
def controller(paper):
    """Default integral SMC, faulty-loop check on the monitored sensors (theory §5.5)."""
    return ff.design_controller(paper, monitored=MON)


@pytest.fixture(scope="session")
def s1_runs():
    """(result, baseline) of paper scenario S1 at dt = 1e-3."""
    scn = paper_case("S1")
    return ff.simulate(scn), ff.simulate(scn.fault_free())
