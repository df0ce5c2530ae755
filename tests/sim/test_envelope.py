"""Runs across an operating envelope (theory §6.2) and the envelope certificate."""

from __future__ import annotations

import numpy as np
import pytest

from forklift_ftc.design.envelope import envelope_certificate, rate_ratio
from forklift_ftc.design.loop import loop_matrix
from forklift_ftc.errors import ArgumentTypeError, ParameterError
from forklift_ftc.faults import Bias
from forklift_ftc.forklift.schedule import design_schedule
from forklift_ftc.sim.envelope import OperatingProfile, simulate_envelope
from forklift_ftc.models.plant import Uncertainty
from forklift_ftc.sim.scenario import Scenario, Step
from forklift_ftc.sim.simulate import simulate

MONITORED = ("gamma", "p", "delta")
DT = 1e-3


@pytest.fixture(scope="module")
def schedule():
    return design_schedule((2.0, 3.0), (0.0, 1000.0), monitored=MONITORED, dt=DT,
                           controller_options={"check_faulty_loops": False})


@pytest.fixture(scope="module")
def scenario(schedule):
    return Scenario(plant=schedule.plants[0][0], faults=(Bias("p", 0.05, start=3.0),), horizon=10.0, dt=DT,
                    name="envelope", reference=(Step(1.0, 9.0, 0.1),))


RAMP = OperatingProfile((0.0, 6.0, 10.0), {"v": (2.0, 3.0, 3.0), "load_kg": (0.0, 1000.0, 1000.0)})


@pytest.fixture(scope="module")
def ramp_runs(schedule, scenario):
    return {(mode, faulty): simulate_envelope(scenario if faulty else scenario.fault_free(), family=schedule,
                                              profile=RAMP, period=0.05, designs=mode)
            for mode in ("scheduled", "fixed") for faulty in (True, False)}


# ----------------------------------------------------------------------------------------------
# the profile
# ----------------------------------------------------------------------------------------------

def test_profile_is_linear_between_knots_and_held_after():
    prof = OperatingProfile((0.0, 4.0), {"v": (1.0, 3.0), "load_kg": 500.0})
    assert prof.at(1.0) == {"v": 1.5, "load_kg": 500.0}
    assert prof.at(9.0) == {"v": 3.0, "load_kg": 500.0}
    assert prof.max_rates() == {"v": 0.5, "load_kg": 0.0}
    assert prof.bounds() == {"v": (1.0, 3.0), "load_kg": (500.0, 500.0)}


def test_profile_parse_merges_the_channels_knots():
    prof = OperatingProfile.parse({"v": "0:1,10:4", "load_kg": "0:0,5:3500"})
    assert prof.times == (0.0, 5.0, 10.0)
    assert prof.at(5.0) == {"v": 2.5, "load_kg": 3500.0}
    assert OperatingProfile.parse({"v": "2"}).at(7.0) == {"v": 2.0}


@pytest.mark.parametrize("times, channels, match", [
    ((1.0, 2.0), {"v": (1, 2)}, "start at 0"),
    ((0.0, 0.0), {"v": (1, 2)}, "strictly increasing"),
    ((0.0, 1.0), {"v": (1, 2, 3)}, "one per knot"),
    ((0.0, 1.0), {"v": (1, np.nan)}, "finite"),
    ((0.0, 1.0), {"not a name": (1, 2)}, "identifiers"),
])
def test_bad_profiles_are_refused_by_name(times, channels, match):
    with pytest.raises(ParameterError, match=match):
        OperatingProfile(times, channels)


def test_bad_profile_text_is_refused():
    with pytest.raises(ParameterError, match="'v'"):
        OperatingProfile.parse({"v": "0:1,x:2"})
    with pytest.raises(ParameterError, match="start at 0"):
        OperatingProfile.parse({"v": "1:1,2:2"})


# ----------------------------------------------------------------------------------------------
# the run
# ----------------------------------------------------------------------------------------------

def test_a_constant_profile_is_the_run_at_that_point_to_the_bit(schedule, scenario):
    """Split runs carry every state: a constant envelope run equals one run at the point."""
    point = {"v": 2.4, "load_kg": 300.0}
    prof = OperatingProfile((0.0,), {k: (v,) for k, v in point.items()})
    env = simulate_envelope(scenario, family=schedule, profile=prof, period=0.1)
    d = schedule.at(**point)
    truth = schedule.plant_at(**point)           # d.plant itself where the point's design did not fall back
    unc = Uncertainty(dA=truth.A - d.plant.A, dB=truth.B - d.plant.B)
    whole = simulate(scenario.replace(plant=d.plant, uncertainty=unc), observer=d.observer, controller=d.controller)
    r = env.result
    assert len(env.segments) == 100
    for name in ("t", "x", "f_hat", "rho", "u", "flags", "J", "sigma"):
        np.testing.assert_array_equal(getattr(r, name), getattr(whole, name), err_msg=name)
    np.testing.assert_array_equal(r.flag_times, whole.flag_times)
    np.testing.assert_array_equal(r.final_state.X, whole.final_state.X)


def test_scheduled_run_detects_and_isolates_across_the_ramp(ramp_runs):
    env = ramp_runs["scheduled", True]
    r = env.result
    assert r.status == "ok"
    # the bias on p (channel 1) from 3 s, nothing else
    assert np.isnan(r.flag_times[[0, 2]]).all()
    assert 3.0 < r.flag_times[1] < 3.5
    err = np.abs(r.f_hat - r.reconstruction_target())
    assert err[-1000:].max() < 1e-3 * 0.05          # reconstructed to 0.1 % of the bias at the end
    healthy = ramp_runs["scheduled", False].result
    assert np.isnan(healthy.flag_times).all()


def test_segments_follow_the_profile_and_the_designs_follow_them(ramp_runs):
    env = ramp_runs["scheduled", True]
    assert len(env.segments) == 200 and env.period == pytest.approx(0.05)
    assert env.segments[0].point == {"v": 2.0, "load_kg": 0.0}
    mid = env.segments[60]                            # t = 3 s: halfway up the ramp
    assert mid.t0 == pytest.approx(3.0)
    assert mid.point == pytest.approx({"v": 2.5, "load_kg": 500.0})
    assert all(s.design_point == s.point for s in env.segments)
    assert {s.method for s in env.segments} <= {"grid", "bilinear", "nearest"}
    assert env.fallbacks and all(s.method == "nearest" for s in env.fallbacks)


def test_fallback_point_designs_at_the_point_where_interpolation_fails(schedule):
    """fallback='point': every design's model is the truth there, the report says why."""
    own = schedule.with_fallback("point")
    assert own.observers is schedule.observers                   # the grid designs are shared
    grid = {"v": (2.0, 2.25, 2.5, 2.75, 3.0), "load_kg": (0.0, 250.0, 500.0, 750.0, 1000.0)}
    near, mine = envelope_certificate(schedule, grid), envelope_certificate(own, grid)
    assert near.quantities["off_model"] and not mine.quantities["off_model"]
    assert mine.checks[1].passed and not near.checks[1].passed
    v, load = near.quantities["off_model"][0]
    pt = own.at(v, load)
    assert pt.method == "point" and pt.fell_back and "designed at the point itself" in pt.note
    np.testing.assert_array_equal(pt.plant.A, own.plant_at(v, load).A)
    with pytest.raises(ParameterError, match="fallback must be one of"):
        schedule.with_fallback("grid")


def test_a_fixed_design_on_the_moving_truck_raises_false_alarms_the_schedule_does_not(ramp_runs):
    fixed = ramp_runs["fixed", False]
    assert {s.method for s in fixed.segments} == {"fixed"}
    assert all(s.design_point == {"v": 2.0, "load_kg": 0.0} for s in fixed.segments)
    assert not np.isnan(fixed.result.flag_times).all()          # the model error flags a healthy sensor
    sched = ramp_runs["scheduled", False].result
    late = sched.t > 6.5                                        # after the ramp, both settled
    assert np.abs(sched.f_hat[late]).max() < 0.1 * np.abs(fixed.result.f_hat[late]).max()


def test_envelope_run_refuses_bad_input_by_name(schedule, scenario):
    with pytest.raises(ArgumentTypeError, match="plant_at"):
        simulate_envelope(scenario, family=object(), profile=RAMP)
    with pytest.raises(ParameterError, match="designs must be one of"):
        simulate_envelope(scenario, family=schedule, profile=RAMP, designs="adaptive")
    with pytest.raises(ParameterError, match="fixed_point"):
        simulate_envelope(scenario, family=schedule, profile=RAMP, fixed_point={"v": 2.0, "load_kg": 0.0})
    with pytest.raises(ParameterError, match="period"):
        simulate_envelope(scenario, family=schedule, profile=RAMP, period=0.0)
    with pytest.raises(ParameterError, match="T_r"):
        simulate_envelope(scenario.replace(T_r=2.0), family=schedule, profile=RAMP)
    with pytest.raises(ParameterError, match="load_kg must lie within"):
        simulate_envelope(scenario, family=schedule,
                          profile=OperatingProfile((0.0, 1.0), {"v": (2.0, 2.0), "load_kg": (0.0, 2000.0)}))
    with pytest.raises(ArgumentTypeError, match="OperatingProfile"):
        simulate_envelope(scenario, family=schedule, profile={"v": 2.0})


# ----------------------------------------------------------------------------------------------
# the loop on another truth, the certificate
# ----------------------------------------------------------------------------------------------

def test_loop_matrix_on_its_own_plant_as_truth_is_the_nominal_loop(schedule):
    d = schedule.at(v=2.5, load_kg=500.0)
    for dt in (0.0, None):
        np.testing.assert_array_equal(loop_matrix(d.plant, d.observer, d.controller, dt=dt, truth=d.plant),
                                      loop_matrix(d.plant, d.observer, d.controller, dt=dt))
    other = schedule.plant_at(3.0, 1000.0)
    F0 = loop_matrix(d.plant, d.observer, d.controller, dt=0.0)
    F1 = loop_matrix(d.plant, d.observer, d.controller, dt=0.0, truth=other)
    n = d.plant.n_states
    assert not np.array_equal(F0[:n], F1[:n])                   # the truth's rows change
    np.testing.assert_array_equal(F0[n:], F1[n:])               # filter and observer do not


@pytest.fixture(scope="module")
def certificate(schedule):
    return envelope_certificate(schedule, {"v": (2.0, 2.5, 3.0), "load_kg": (0.0, 500.0, 1000.0)})


def test_certificate_checks_every_point_and_reports_certified_rates(certificate):
    q = certificate.quantities
    assert q["points"] == 9
    names = [c.name for c in certificate.checks]
    assert names[:3] == ["designs meet their contract at every check point", "designs' model is the truth at every check point",
                         "loop on the truth stable at every check point"]
    assert set(q["certified_rates"]) == {"v", "load_kg"}
    assert all(r > 0 for r in q["certified_rates"].values())


def test_rate_check_is_linear_in_the_rate_and_sharp_at_the_certified_rate(schedule):
    """kappa(c r) = c kappa(r); one channel alone passes just below its certified rate, fails just above."""
    grid = {"v": (2.0, 2.5, 3.0), "load_kg": (0.0, 500.0, 1000.0)}
    cert = envelope_certificate(schedule, grid)
    r_load = cert.quantities["certified_rates"]["load_kg"]
    below = envelope_certificate(schedule, grid, rates={"load_kg": 0.99 * r_load})
    above = envelope_certificate(schedule, grid, rates={"load_kg": 1.01 * r_load})
    assert below.checks[-1].passed and not above.checks[-1].passed
    assert above.quantities["rate_ratio"] == pytest.approx(1.01 / 0.99 * below.quantities["rate_ratio"], rel=1e-9)
    assert envelope_certificate(schedule, grid, rates={"v": 0.0}).quantities["rate_ratio"] == 0.0


def test_rate_ratio_is_the_worst_sign_combination():
    Q = np.diag([1.0, 4.0])
    dP = {"a": np.diag([1.0, 0.0]), "b": np.diag([0.0, 4.0])}
    # Q^-1/2 (sa ra dPa + sb rb dPb) Q^-1/2 = diag(sa ra, sb rb): worst |.| is max(ra, rb)
    assert rate_ratio(Q, dP, {"a": 0.3, "b": 0.7}) == pytest.approx(0.7)
    assert rate_ratio(-Q, dP, {"a": 0.3}) == np.inf


class _FixedFamily:
    """Every point runs the designs of one point: the loop on a far truth goes unstable."""

    def __init__(self, schedule, point):
        self.schedule, self.design = schedule, schedule.at(**point)

    def plant_at(self, **point):
        return self.schedule.plant_at(**point)

    def at(self, **point):
        return self.design


def test_certificate_fails_the_loop_where_a_design_runs_on_a_far_truth(schedule):
    wide = design_schedule((1.0, 4.0), (0.0, 3500.0), monitored=MONITORED, dt=DT,
                           controller_options={"check_faulty_loops": False})
    cert = envelope_certificate(_FixedFamily(wide, {"v": 1.0, "load_kg": 0.0}), {"v": (1.0, 4.0),
                                                                                  "load_kg": (0.0, 3500.0)})
    loop = cert.checks[2]
    assert not loop.passed and cert.quantities["loop_max_re"] > 0
    own = envelope_certificate(wide, {"v": (1.0, 4.0), "load_kg": (0.0, 3500.0)})
    assert own.checks[2].passed                                  # each grid design on its own truth


def test_certificate_refuses_bad_input(schedule):
    with pytest.raises(ParameterError, match="strictly increasing"):
        envelope_certificate(schedule, {"v": (3.0, 2.0)})
    with pytest.raises(ParameterError, match="channels"):
        envelope_certificate(schedule, {"v": (2.0, 3.0), "load_kg": (0.0,)}, rates={"speed": 1.0})
    with pytest.raises(ParameterError, match="rates"):
        envelope_certificate(schedule, {"v": (2.0, 3.0), "load_kg": (0.0,)}, rates={"v": -1.0})
    with pytest.raises(ArgumentTypeError, match="plant_at"):
        envelope_certificate(object(), {"v": (2.0,)})


def test_envelope_study_runs_both_modes_with_baselines_and_the_certificate(schedule):
    import json

    from forklift_ftc.forklift.envelope import check_grid, envelope_study
    from forklift_ftc.paper.scenarios import paper_scenario

    prof = OperatingProfile.parse({"v": "0:2,4:3", "load_kg": "0:0,4:1000"})
    study = envelope_study(paper_scenario("S1", dt=DT), prof, schedule=schedule.with_fallback("point"), period=0.1)
    assert study.scheduled.status == "ok" and study.scheduled.healthy_flags == ()
    assert study.fixed.healthy_flags                              # the start point's designs on the moving truck
    assert study.fixed_point == {"v": 2.0, "load_kg": 0.0}
    assert all(s.method != "fixed" for s in study.scheduled.baseline.segments)
    assert study.scheduled.baseline.result.controller.variant == "noftc"
    assert study.certificate.quantities["grid"] == {k: list(v) for k, v in check_grid(schedule, prof).items()}
    doc = json.loads(json.dumps(study.to_dict()))
    assert doc["scheduled"]["flag_times"]["gamma"] == pytest.approx(study.scheduled.run.result.flag_times[0])
    with pytest.raises(ParameterError, match="controller_options apply to the default schedule"):
        envelope_study(paper_scenario("S1", dt=DT), prof, schedule=schedule, controller_options={})
    with pytest.raises(ParameterError, match="channels"):
        envelope_study(paper_scenario("S1", dt=DT), OperatingProfile.parse({"v": "2"}), schedule=schedule)
