"""Any linear plant out of the box (issue 14, items 1 and 4): design defaults sized to the plant and
dt (theory §4.7, §5.7), the forklift preset, and scale-invariant designs, on plants the project has
not been tuned on (``forklift_ftc.models.literature``, each with its source); no test passes a
tuning argument."""

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.defaults import DESIGN_PRESETS, balance, spread
from forklift_ftc.faults import Bias
from forklift_ftc.models.discrete import increment_form
from forklift_ftc.models.literature import b747_lateral as b747
from forklift_ftc.models.literature import b747_lateral_heading as b747_heading
from forklift_ftc.models.literature import ctms_dc_motor, helicopter, mass_chain
from forklift_ftc.models.literature import ctms_pendulum as pendulum
from forklift_ftc.models.literature import ctms_pitch as pitch
from forklift_ftc.models.literature import quadruple_tank as quadtank


def chain8():
    """8 states: four masses (forklift_ftc.models.literature.mass_chain)."""
    return mass_chain(4)


def dc_motor_file():
    """examples/dc_motor_plant.toml: the CTMS DC motor speed model with a third, summing sensor (C 3 x 2)."""
    import tomllib
    from pathlib import Path
    with open(Path(__file__).resolve().parents[2] / "examples" / "dc_motor_plant.toml", "rb") as fh:
        d = tomllib.load(fh)
    return ff.LinearPlant(A=d["A"], B=d["B"], C=d["C"], state_names=d["state_names"], input_names=d["input_names"],
                          sensor_names=d["sensor_names"], name=d["name"])


# (make, sensor, dt, bias, reference, fault start, T_r, horizon, controller options)
CLOSED = [
    (ctms_dc_motor, "omega", 1e-3, 0.05, 1.0, 2.0, 4.0, 8.0, {}),
    (pitch, "alpha", 1e-3, 0.05, 0.1, 5.0, 10.0, 25.0, {}),           # tracks theta (alpha, q: zero DC gain)
    (b747_heading, "r", 1e-2, 0.05, 0.05, 10.0, 30.0, 80.0, {}),
    (b747_heading, "beta", 1e-2, 0.05, 0.05, 10.0, 30.0, 80.0, {}),
    (b747, "r", 1e-2, 0.05, 0.05, 10.0, 30.0, 80.0, {}),
    (b747, "beta", 1e-2, 0.05, 0.05, 10.0, 30.0, 80.0, {}),
    # the default surface Ss = pinv(B) (Ss B = I) keeps the switching term in volts; Ss = B^T
    # (Ss B = B^T B = 0.007 on the tank) made it ~90 V and the loop did not recover
    (quadtank, "y3", 0.1, 0.2, 1.0, 100.0, 300.0, 800.0, {}),
    (quadtank, "y4", 0.1, 0.2, 1.0, 100.0, 300.0, 800.0, {}),
    # pole placement loses the loop with vx lost (+50.4): the search of theory §5.9 repairs it
    (helicopter, "vx", 1e-2, 0.05, 0.5, 10.0, 30.0, 80.0, {}),
    (chain8, "q1", 1e-2, 0.05, 0.5, 10.0, 30.0, 80.0, {}),
    (chain8, "v1", 1e-2, 0.05, 0.5, 10.0, 30.0, 80.0, {}),
]
OPEN = [
    (dc_motor_file, "speed", 1e-3, 0.05, 1.0, 1.0, 6.0),
    (pitch, "q", 1e-3, 0.05, 0.01, 5.0, 25.0),
    (pendulum, "phi", 1e-3, 0.05, 0.0, 0.5, 3.0),
    (pendulum, "x_dot", 1e-3, 0.05, 0.0, 0.5, 3.0),
]


def _steps(ref, m):
    return tuple(ff.Step(0.0, math.inf, ref, channel=j) for j in range(m)) if ref else ()


@pytest.mark.parametrize("make, s, dt, bias, ref, t_f, T_r, horizon, copts", CLOSED,
                         ids=[f"{c[0].__name__}-{c[1]}" for c in CLOSED])
def test_closed_loop_defaults_reconstruct_and_recover(make, s, dt, bias, ref, t_f, T_r, horizon, copts):
    plant = make()
    assert ff.check_existence(plant, [s]).passed
    obs = ff.design_observer(plant, [s], dt=dt)                          # no tuning argument
    assert obs.report.passed
    d = obs.report.quantities["defaults"]
    assert d["source"].startswith("derived") and len(d["poles"]) == plant.n_states
    ctrl = ff.design_controller(plant, monitored=[s], T_r=T_r, dt=dt, **copts)
    assert ctrl.report.quantities["defaults"]["source"].startswith("derived")
    scn = ff.Scenario(plant=plant, faults=(Bias(s, bias, start=t_f),), monitored=(s,), dt=dt, horizon=horizon,
                      theta=None, T_r=T_r, reference=_steps(ref, plant.n_inputs), controller_options=copts)
    res = ff.simulate(scn, observer=obs, controller=ctrl)
    base = ff.simulate(scn.fault_free(), observer=obs, controller=ctrl.with_variant("noftc"))
    assert res.status == "ok"
    late = res.t >= horizon - 0.2 * (horizon - t_f)
    assert np.abs(res.f_hat[late, 0] - bias).max() <= 0.02 * bias
    assert t_f < res.flag_times[0] < T_r
    ev = ff.evaluate(res, base)
    assert ev.t_recover_s is not None and ev.t_recover_s < horizon - T_r


@pytest.mark.parametrize("make, s, dt, bias, u, t_f, horizon", OPEN, ids=[f"{c[0].__name__}-{c[1]}" for c in OPEN])
def test_open_loop_defaults_reconstruct(make, s, dt, bias, u, t_f, horizon):
    plant = make()
    assert ff.check_existence(plant, [s]).passed
    obs = ff.design_observer(plant, [s], dt=dt)
    assert obs.report.passed
    scn = ff.Scenario(plant=plant, faults=(Bias(s, bias, start=t_f),), monitored=(s,), dt=dt, horizon=horizon,
                      theta=None, controller=None, reference=_steps(u, plant.n_inputs))
    res = ff.simulate(scn, observer=obs)
    assert res.status == "ok"
    late = res.t >= horizon - 0.2 * (horizon - t_f)
    assert np.abs(res.f_hat[late, 0] - bias).max() <= 0.02 * bias
    assert np.abs(res.f_hat[res.t < t_f, 0]).max() < 0.1 * bias


def test_failing_cases_are_the_checks_verdicts():
    """Where the defaults cannot work the checks say why: theta alone cannot observe the pitch
    model's alpha and q; losing the pitch-rate sensor destabilises the loop before T_r."""
    assert not ff.check_existence(pitch(), ["theta"]).passed
    assert not ff.check_existence(quadtank(), ["y1"]).passed        # tank 1 is seen by y1 only
    assert not ff.check_existence(pendulum(), ["x"]).passed         # the cart position by x only
    with pytest.raises(ff.DesignError, match="faulty loop before T_r"):
        ff.design_controller(pitch(), monitored=["q"], T_r=10.0, tracked=("theta",), faulty_loop_synthesis="none")
    # ... which the search of theory §5.9 (the default where pole placement fails) repairs
    plant = pitch()
    ctrl = ff.design_controller(plant, monitored=["q"], T_r=10.0, tracked=("theta",))
    assert ctrl.report.quantities["faulty_loop_synthesis"]["method"].startswith("search")
    for g in (1.0, 0.0, 0.3):
        M = np.diag([1.0, g, 1.0])
        assert np.linalg.eigvals(plant.A - plant.B @ ctrl.K_tot @ M).real.max() < -0.0096
    # losing theta leaves its integrator unseen: no controller of this form exists
    with pytest.raises(ff.DesignError, match="no controller of this form exists"):
        ff.design_controller(plant, monitored=["theta"], T_r=10.0, tracked=("theta",))


def test_default_tracked_states_avoid_a_zero_dc_gain():
    """The first m states unless their DC gain is singular, else the best-conditioned set: the
    pitch model tracks theta (alpha and q settle at 0 under the theta integrator); the 747 with
    heading tracks two states other than r; an explicit choice that cannot work is refused."""
    ctrl = ff.design_controller(pitch(), monitored=["alpha"], T_r=10.0)
    assert ctrl.report.quantities["tracked_states"] == ["theta"]
    assert "best-conditioned" in ctrl.report.quantities["defaults"]["why"]
    dc = -np.linalg.solve(ctrl.As, ctrl.Bs)[list(ctrl.tracked)]
    np.testing.assert_allclose(dc, np.eye(1), atol=1e-9)
    c5 = ff.design_controller(b747_heading(), monitored=["beta"], T_r=30.0)
    assert "r" not in c5.report.quantities["tracked_states"] and len(c5.tracked) == 2
    np.testing.assert_allclose(-np.linalg.solve(c5.As, c5.Bs)[list(c5.tracked)], np.eye(2), atol=1e-9)
    with pytest.raises(ff.DesignError, match="zero DC gain"):
        ff.design_controller(b747_heading(), monitored=["beta"], T_r=30.0, tracked=("beta", "r"))
    # the forklift keeps its preset (delta), and explicit states are used as given
    assert ff.design_controller(ff.paper.paper_plant(), monitored=["gamma"]).tracked == (4,)


def test_controller_poles_capped_by_the_sample_time():
    """design_controller(dt=) caps omega_p at 0.04 / (3 dt) (theory §5.7): the fastest error pole stays
    at 0.04 of the sample rate; without dt, or where the plant is slow enough, nothing changes."""
    plant = chain8()                                        # omega_p = 1.88 rad/s
    free = ff.design_controller(plant, monitored=["q1"], T_r=30.0)
    capped = ff.design_controller(plant, monitored=["q1"], T_r=30.0, dt=0.05)
    w = 0.04 / (3 * 0.05)
    # (8 poles placed by one input: the placement is accurate to ~1e-4 relative here)
    assert np.abs(np.linalg.eigvals(capped.As)).max() == pytest.approx(1.5 * w, rel=1e-3)
    assert np.abs(np.linalg.eigvals(free.As)).max() > 1.5 * 1.8
    assert "capped by the sample time" in capped.report.quantities["defaults"]["why"]
    same = ff.design_controller(plant, monitored=["q1"], T_r=30.0, dt=1e-3)
    np.testing.assert_allclose(same.K_tot, free.K_tot)


def test_literature_plants_are_plain_plants():
    """Every builder of forklift_ftc.models.literature gives a named plant without a design preset
    (so the rules apply), with the dimensions its source states."""
    from forklift_ftc.models.literature import LITERATURE_PLANTS

    dims = {"dc-motor": (2, 1, 2), "pitch": (3, 1, 3), "b747": (4, 2, 4), "b747-heading": (5, 2, 5),
            "quadruple-tank": (4, 2, 4), "pendulum": (4, 1, 3), "helicopter": (4, 2, 4), "mass-chain": (8, 1, 8)}
    names = set()
    for key, make in LITERATURE_PLANTS.items():
        pl = make()
        assert isinstance(pl, ff.LinearPlant) and pl.design_preset is None
        assert (pl.n_states, pl.n_inputs, pl.n_sensors) == dims[key]
        names.add(pl.name)
    assert len(names) == len(LITERATURE_PLANTS)
    assert np.linalg.eigvals(pendulum().A).real.max() == pytest.approx(5.565, abs=1e-3)   # CTMS: unstable
    with pytest.raises(ff.ParameterError, match="n_masses"):
        mass_chain(0)


def test_forklift_preset_keeps_the_tuned_values():
    paper = ff.paper.paper_plant()
    assert paper.design_preset == "forklift" and ff.forklift.family_plant(2.0, 1000.0).design_preset == "forklift"
    obs = ff.design_observer(paper, ["gamma", "p", "delta"], dt=1e-4)
    pre = DESIGN_PRESETS["forklift"]
    assert obs.aug.a_f == 10.0 and obs.kappa == 50.0
    assert obs.report.quantities["defaults"]["source"].startswith("design preset 'forklift'")
    explicit = ff.design_observer(paper, ["gamma", "p", "delta"], dt=1e-4, **pre["observer"])
    np.testing.assert_array_equal(obs.L, explicit.L)
    ctrl = ff.design_controller(paper, monitored=["gamma", "p", "delta"])
    again = ff.design_controller(paper, monitored=["gamma", "p", "delta"], **pre["controller"])
    np.testing.assert_array_equal(ctrl.K_tot, again.K_tot)
    # the same matrices without the preset get the rule
    bare = paper.replace(design_preset=None)
    assert ff.design_observer(bare, ["gamma", "p", "delta"], dt=1e-4).report.quantities["defaults"]["source"].startswith("derived")


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 12])
def test_spread_is_distinct_damped_and_conjugate_closed(n):
    p = np.array(spread(2.0, n))
    assert p.size == n and np.all(p.real <= -2.0 * 0.99)
    assert np.all(np.abs(np.angle(-p)) <= np.pi / 4 + 1e-12)                  # damping >= 0.707
    np.testing.assert_allclose(np.sort_complex(p), np.sort_complex(p.conj()))
    assert np.min(np.abs(p[:, None] - p[None, :]) + np.eye(n) * 10) > 1e-3


def test_derived_observer_respects_the_sample_time():
    """The rate check and g <= 2 hold at each dt; slower sampling gives a slower observer."""
    plant = ctms_dc_motor()
    w = []
    for dt in (1e-4, 1e-3, 1e-2):
        obs = ff.design_observer(plant, ["omega"], dt=dt)
        assert obs.report.passed and obs.loop_gain <= 2.0
        assert obs.report.quantities["max_sample_time_s"] >= dt
        w.append(obs.aug.a_f)
    assert w[0] >= w[1] >= w[2]


def test_a_plant_too_fast_for_the_sample_time_gets_an_observer_on_its_sampled_model():
    """A fast unstable mode (+50 1/s) at dt = 10 ms: the sample time caps the rule's observer far
    below the plant, and every candidate designed on A is unstable at dt.  Designed on the sampled
    model (the increment form A_e the kernel integrates), the rule's poles are the sampled error
    system's (radius max |1 + dt lambda| < 1), no warning leaks, and a run with the exact truth
    reconstructs a constant bias; the same design refuses a forward-Euler run."""
    import warnings

    from forklift_ftc.design.observer import SAMPLED_MODEL

    plant = ff.LinearPlant(A=[[50.0, 1.0, 0.0], [0.0, 17.5, 1.0], [0.0, 0.0, -42.0]], B=[[0.0], [0.0], [1.0]],
                           C=np.eye(3), sensor_names=["a", "b", "c"])
    dt = 1e-2
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs = ff.design_observer(plant, ["b"], dt=dt)
    q = obs.report.quantities
    assert obs.report.passed and q["observer_model"] == SAMPLED_MODEL == "zoh"
    assert "designed on the sampled model" in q["defaults"]["why"]
    A_e, _ = increment_form(plant.A, plant.B, dt)
    M = np.array(obs.aug.Ab)
    M[:3, :3] = A_e
    lam = np.linalg.eigvals(M - obs.L @ np.array(obs.aug.Cb))
    assert np.allclose(np.sort_complex(lam), np.sort_complex(q["requested_poles"]), rtol=1e-6, atol=1e-6)
    assert np.abs(1.0 + dt * lam).max() < 1.0
    scn = ff.Scenario(plant=plant, monitored=("b",), controller=None, theta=None, dt=dt, horizon=20.0,
                      faults=(ff.faults.Bias("b", value=0.1, start=5.0),))
    res = ff.simulate(scn, observer=obs)
    assert res.status == "ok" and np.abs(res.f_hat[res.t > 15.0, 0] - 0.1).max() < 1e-6
    with pytest.raises(ff.ParameterError, match="sampled model.*euler"):
        ff.simulate(scn.replace(discretisation="euler"), observer=obs)
    with pytest.raises(ff.ParameterError, match="the real-time step runs discretisation='euler'"):
        ff.RealtimeFTC(obs, discretisation="euler")
    ff.RealtimeFTC(obs)                                   # the exact model: a real-time step
    from forklift_ftc.sim.diagnose import diagnose

    y, u = res.y[:50], np.zeros((50, 1))
    with pytest.raises(ff.ParameterError, match="the log diagnosis runs discretisation='euler'"):
        diagnose(obs, y, u, discretisation="euler")
    assert np.array_equal(diagnose(obs, y, u).f_hat.shape, (50, 1))


def test_the_capped_refusal_names_a_sample_time_that_works(monkeypatch):
    """Where no observer holds at dt, also on the sampled model (here: that design taken away),
    the refusal says the sample time capped the rule's observer and names the first of dt/2, dt/4,
    ... at which the rule's observer holds, and it does hold there."""
    import re

    from forklift_ftc.design import observer as O

    monkeypatch.setattr(O, "_sampled_model_design", lambda *a, **k: None)
    plant = ff.LinearPlant(A=[[50.0, 1.0, 0.0], [0.0, 17.5, 1.0], [0.0, 0.0, -42.0]], B=[[0.0], [0.0], [1.0]],
                           C=np.eye(3), sensor_names=["a", "b", "c"])
    with pytest.raises(ff.DesignError, match="the sample time caps the observer") as info:
        ff.design_observer(plant, ["b"], dt=1e-2)
    msg = str(info.value)
    assert "unstable at +50" in msg and "\n" not in msg
    dt_ok = float(re.search(r"sample at dt <= ([0-9.e+-]+) s \(the rule's observer holds there\)", msg).group(1))
    assert dt_ok < 1e-2
    obs = ff.design_observer(plant, ["b"], dt=dt_ok)
    assert obs.report.passed and obs.report.quantities["max_sample_time_s"] >= dt_ok
    assert "observer_model" not in obs.report.quantities


def _scaled(plant, S):
    S = np.asarray(S, dtype=float)
    return plant.replace(A=plant.A * S[:, None] / S[None, :], B=plant.B * S[:, None], C=plant.C / S[None, :])


@pytest.mark.parametrize("factor", [1e4, 1e-4])
@pytest.mark.parametrize("make, s, dt, bias, u, t_f, horizon", [OPEN[0], OPEN[2]] + [
    (quadtank, "y3", 0.1, 0.2, 1.0, 100.0, 400.0)], ids=["dc_motor_file", "pendulum", "quadtank"])
def test_state_units_do_not_change_verdicts_or_reconstruction(factor, make, s, dt, bias, u, t_f, horizon):
    """x -> S x with S diagonal (1e+-4 on alternate states, so the plant is badly scaled):
    the same existence verdicts for every sensor and the same reconstruction of a constant bias."""
    plant = make()
    S = [factor if i % 2 == 0 else 1.0 for i in range(plant.n_states)]
    scaled = _scaled(plant, S)
    for sensor in plant.sensor_names:
        a = ff.check_existence(plant, [sensor])
        b = ff.check_existence(scaled, [sensor])
        assert [c.passed for c in a.checks] == [c.passed for c in b.checks]
    runs = []
    for pl in (plant, scaled):
        obs = ff.design_observer(pl, [s], dt=dt)
        assert obs.report.passed
        scn = ff.Scenario(plant=pl, faults=(Bias(s, bias, start=t_f),), monitored=(s,), dt=dt, horizon=horizon,
                          theta=None, controller=None, reference=_steps(u, pl.n_inputs))
        runs.append(ff.simulate(scn, observer=obs))
    late = runs[0].t >= horizon - 0.2 * (horizon - t_f)
    for r in runs:
        assert np.abs(r.f_hat[late, 0] - bias).max() <= 0.02 * bias
    np.testing.assert_allclose(runs[1].f_hat[:, 0], runs[0].f_hat[:, 0], atol=1e-3 * bias)


@pytest.mark.parametrize("factor", [1e4, 1e-4])
def test_state_units_do_not_change_the_controller(factor):
    """The quadruple tank with its states rescaled: the controller still designs (no "zero DC
    gain"), with the same closed-loop eigenvalues (with m = 2 inputs the gain itself is not unique:
    the placement's minimum-norm choice depends on the coordinates)."""
    plant = quadtank()
    S = np.array([factor, 1.0, factor, 1.0])
    scaled = _scaled(plant, S)
    a = ff.design_controller(plant, monitored=["y3"], T_r=300.0)
    b = ff.design_controller(scaled, monitored=["y3"], T_r=300.0)
    assert b.report.passed
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(scaled.A - scaled.B @ b.K_tot)),
                               np.sort_complex(np.linalg.eigvals(plant.A - plant.B @ a.K_tot)), rtol=1e-6)


def test_balance_is_powers_of_two_and_identity_on_the_forklift():
    paper = ff.paper.paper_plant()
    s = balance(paper.A, paper.B, paper.C)
    assert np.all(np.log2(s) == np.round(np.log2(s))) and max(s.max(), 1 / s.min()) <= 2 ** 10


def test_cli_literature_plants():
    """forklift-ftc design / check --literature NAME: the same plants, named as in the library."""
    import json

    from forklift_ftc.cli import LITERATURE_NAMES
    from forklift_ftc.models.literature import LITERATURE_PLANTS
    from tests.helpers import run_cli

    assert set(LITERATURE_NAMES) == set(LITERATURE_PLANTS)
    code, out, err = run_cli(["design", "--literature", "helicopter", "--monitored", "vx", "--dt", "1e-2", "--json"])
    assert code == 0, err
    reports = json.loads(out)
    ctrl = reports[1]["quantities"]
    assert ctrl["faulty_loop_synthesis"]["method"].startswith("search")
    assert all(c["passed"] for r in reports for c in r["checks"])
    code, out, err = run_cli(["check", "--literature", "pitch", "--monitored", "theta"])
    assert code == 1 and "FAIL" in out
    code, out, err = run_cli(["design", "--literature", "nosuch"])
    assert code == 2 and "invalid choice" in err


# --- issue 23: defaults that hold on any plant ------------------------------------------------

def test_random_plants_pass_the_end_to_end_check():
    """A handful of the seeded random plants of ``scripts/anyplant_sweep.py --random``
    (``forklift_ftc.models.random_plants``: unstable, lightly damped, redundant sensor rows, state
    units up to 1e+-4) through ``forklift_ftc.anyplant.check_case``: the defaults design, the bias is
    reconstructed to 2 %, flagged before T_r, and the loop recovers and stays bounded."""
    from forklift_ftc.anyplant import check_case
    from forklift_ftc.models.random_plants import random_plants

    drawn = [r for r in random_plants(16, 25) if r.plant.n_states <= 4 and r.plant.n_sensors >= 2][:4]
    assert len(drawn) == 4 and any(r.redundant for r in drawn) and any(r.scaling.max() > 10 for r in drawn)
    assert any(r.plant.n_sensors == r.plant.n_states for r in drawn)       # a corrected-measurement loop
    for r in drawn:
        for s in r.plant.sensor_names[:2]:
            v = check_case(r.plant, s, dt=r.dt)
            assert v.verdict == "pass", (r.plant.name, s, v.why)
            assert v.figures["err"] <= 0.02


def test_error_gain_of_a_large_reference_gain_is_placed_on_the_plant():
    """One input moving ten slow, weakly reached modes (``random-5-3`` of the sweep): the
    reference gain K0 is the decay-rate Riccati gain and large (|K0| ~ 1e7), so A_s = A - B K0 has
    entries of ~1e7 and a placement on (A_s, B) failed.  The error gain is placed as the total gain
    on (A, B), less K0: the same closed loop, A_s - B K = A - B K_tot, with the error decay asked
    for, and the case passes end to end."""
    from forklift_ftc.anyplant import check_case
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(5, 4)[3]
    plant = r.plant
    assert (plant.n_states, plant.n_inputs) == (10, 1)
    ctrl = ff.design_controller(plant, monitored=["y1"], T_r=1.0, dt=r.dt)
    assert np.linalg.norm(ctrl.K0) > 1e6                          # the case the old form failed on
    ev_tot = np.linalg.eigvals(plant.A - plant.B @ ctrl.K_tot)
    sigma = float(np.abs(np.real(ctrl.report.quantities["defaults"]["error_poles"])).min())
    assert ev_tot.real.max() < 0.0
    notes = ctrl.report.quantities["defaults"].get("placement", {})
    assert ev_tot.real.max() <= -0.99 * sigma / 2 ** 8 and ("error" in notes or ev_tot.real.max() <= -0.99 * sigma)
    v = check_case(plant, "y1", dt=r.dt)
    assert v.verdict == "pass", v.why


def test_random_plants_are_seeded():
    from forklift_ftc.models.random_plants import random_plants

    a, b = random_plants(11, 3), random_plants(11, 3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.plant.A, y.plant.A)
        assert x.dt == y.dt and 1e-4 <= x.dt <= 1e-2
        assert 2 <= x.plant.n_states <= 10 and 1 <= x.plant.n_sensors <= x.plant.n_states + 2


def test_redundant_sensor_row_places_the_default_poles():
    """Issue 23, class (a): 4 states, 5 sensors, y5 a combination of y1 and y2.  Monitoring y1, y2 or
    y5 leaves healthy rows of full rank, where the spread poles' complex pairs came out nearly
    parallel ("cannot be placed with independent eigenvectors (cond 1e12 - 2e13)"); the pair is now
    updated as one (theory §4.7, design.placement)."""
    rng = np.random.default_rng(5)
    for _ in range(1):
        A, B = rng.standard_normal((4, 4)), rng.standard_normal((4, 1))
        C = rng.standard_normal((4, 4))
        plant = ff.LinearPlant(A=A, B=B, C=np.vstack([C, 0.7 * C[0] - 1.3 * C[1]]), name="redundant")
        for s in plant.sensor_names:
            obs = ff.design_observer(plant, [s], dt=1e-3)
            got = np.sort_complex(np.linalg.eigvals(plant.A + obs.aug.a_f * obs.report.quantities["Lo_columns_healthy"]
                                                    @ plant.C[list(obs.aug.healthy)]))
            np.testing.assert_allclose(got, np.sort_complex(np.array(obs.report.quantities["defaults"]["poles"])),
                                       rtol=1e-6)


def test_badly_scaled_plant_certificate_is_not_a_rounding_verdict():
    """Issue 23, class (b): 3 states with modes 0.05 .. 28 rad/s and states 1e4 apart.  The
    certificate P = T^T diag(P1, P2) T is positive definite by construction, but with a large L_ES
    its computed lambda_min was -1.5e-10 ("P > 0 fails"); it is now checked in the coordinates
    where it is block diagonal, equilibrated, so no verdict is a 1e-10 tolerance."""
    from forklift_ftc.models.random_plants import _real_block

    rng = np.random.default_rng(2)
    rounding = []
    for trial in range(2):
        ev = [-0.05, -rng.uniform(0.5, 5), -28.0] if trial % 2 else [-0.05, complex(-1, 28), complex(-1, -28)]
        V = rng.standard_normal((3, 3))
        A = V @ _real_block(ev) @ np.linalg.inv(V)
        S = np.array([1.0, 10 ** rng.uniform(1.5, 2.5), 10 ** rng.uniform(3.5, 4.5)])
        plant = ff.LinearPlant(A=A * S[:, None] / S[None, :], B=rng.standard_normal((3, 1)) * S[:, None],
                               C=np.eye(3) / S[None, :], name="scaled")
        for s in plant.sensor_names:
            obs = ff.design_observer(plant, [s], dt=1e-4)
            checks = {c.name: c for c in obs.report.checks}
            assert checks["P > 0"].value > 1e-6 and checks["Lyapunov: (Ab-LCb)^T P + P (Ab-LCb) < 0"].value > 1e-6
            rounding.append(np.linalg.eigvalsh(obs.P).min())
    assert min(rounding) < 0            # the case of the issue: the old verdict was the rounding's sign


def test_sampled_state_feedback_is_designed_for_the_zoh_plant():
    """Issue 23, the sampled observer-controller loop: on ``random-0-24`` (3 states, eigenvalues
    below 0.3 rad/s, ``||A||`` 1e4, dt = 1e-2) the continuous error gain places its poles, yet the
    state feedback sampled at dt (ZOH) has radius 1.048.  With ``dt`` the error gain is designed for
    the ZOH plant (theory §5.8), the report says so, and the loop check passes; without ``dt`` the
    continuous design is kept."""
    from forklift_ftc.design.loop import check_loop
    from forklift_ftc.models.discrete import increment_form
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(0, 25)[24]
    plant, dt = r.plant, r.dt
    Ae, Be = increment_form(plant.A, plant.B, dt)

    def radius(ctrl):
        return np.abs(np.linalg.eigvals(np.eye(plant.n_states) + dt * (Ae - Be @ ctrl.K_tot))).max()

    cont = ff.design_controller(plant, monitored=["y1"], T_r=1.0)
    assert "sampled_design" not in cont.report.quantities["defaults"] and radius(cont) > 1.0
    obs = ff.design_observer(plant, ["y1"], dt=dt)
    ctrl = ff.design_controller(plant, monitored=["y1"], T_r=1.0, dt=dt, observer=obs)
    entry = ctrl.report.quantities["defaults"]["sampled_design"]
    assert entry["radius_continuous_design"] > 1.0 and radius(ctrl) < 1.0
    assert entry["radius"] == pytest.approx(radius(ctrl))
    np.testing.assert_array_equal(ctrl.K0, cont.K0)                        # the reference model is kept
    assert ctrl.loop_check.passed and check_loop(plant, obs, ctrl).passed


def test_the_surface_integrates_the_error_dynamics_the_sampled_gain_was_placed_for():
    """``random-11-22`` (2 states 1e4 apart, modes at 28 rad/s, dt = 0.69 ms): the error gain is
    placed on the ZOH pair (theory §5.8), and its continuous ``A_s - B K`` has an eigenvalue at
    -1.6e4 1/s, nothing like the loop the kernel runs.  A surface integrating that rate drifted far
    beyond the boundary layer; the switching term then kept the fault-free loop in a limit cycle
    (the input +-1900) and no sensor case recovered.  The surface integrates the sampled error
    system ``Ss (A_e - B_e K_tot)`` instead, and every sensor case passes end to end; so does
    ``random-5-23`` y1, which failed the same way."""
    from forklift_ftc.anyplant import check_case
    from forklift_ftc.models.discrete import increment_form
    from forklift_ftc.models.random_plants import random_plants

    r = next(r for r in random_plants(11, 23) if r.plant.name == "random-11-22")
    plant, dt = r.plant, r.dt
    ctrl = ff.design_controller(plant, monitored=["y1"], T_r=1.0, dt=dt)
    assert "radius" in ctrl.report.quantities["defaults"]["sampled_design"] and ctrl.error_dt == dt
    Ae, Be = increment_form(plant.A, plant.B, dt)
    np.testing.assert_allclose(ctrl.surface_rate, ctrl.Ss @ (Ae - Be @ ctrl.K_tot), rtol=1e-12)
    cont = ff.design_controller(plant, monitored=["y1"], T_r=1.0)     # no dt: the continuous design's rate
    assert cont.error_dt is None
    np.testing.assert_array_equal(cont.surface_rate, cont.Ss @ (cont.As - plant.B @ cont.K))
    for s in plant.sensor_names:
        v = check_case(plant, s, dt=dt)
        assert v.verdict == "pass", (s, v.why)
    r = next(r for r in random_plants(5, 24) if r.plant.name == "random-5-23")    # 3 inputs, B's rows 1e6 apart
    assert ff.design_controller(r.plant, monitored=["y1"], T_r=1.0, dt=r.dt).error_dt == r.dt
    v = check_case(r.plant, "y1", dt=r.dt)
    assert v.verdict == "pass", v.why


def test_loop_eigenvalues_follow_the_separation_on_a_large_gain():
    """``random-0-43`` (5 states, 6 sensors, dt = 1e-4): ``||K_tot||`` 2.6e10, ``||L||`` 2.4e7.  The
    state feedback and the observer's error system are stable at dt, and by the separation of
    theory §5.8 the nominal loop has exactly their eigenvalues; on the full loop matrix rounding
    put one at 1.047.  ``loop_eigenvalues`` computes them block by block (error coordinates)."""
    from forklift_ftc.design.loop import check_loop, loop_eigenvalues, loop_matrix
    from forklift_ftc.models.discrete import increment_form
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(0, 44)[43]
    plant, dt, n, p = r.plant, r.dt, r.plant.n_states, r.plant.n_sensors
    obs = ff.design_observer(plant, ["y3"], dt=dt)
    ctrl = ff.design_controller(plant, monitored=["y3"], T_r=1.0, dt=dt)
    Ae, Be = increment_form(plant.A, plant.B, dt)
    Ab = np.array(obs.aug.Ab)
    Ab[:n, :n] = Ae
    parts = np.concatenate([np.linalg.eigvals(np.eye(n) + dt * (Ae - Be @ ctrl.K_tot)),
                            np.linalg.eigvals(np.eye(n + p) + dt * (Ab - obs.L @ obs.aug.Cb)),
                            np.full(p, 1.0 - dt * obs.aug.a_f)])
    got = loop_eigenvalues(loop_matrix(plant, obs, ctrl), n + p)
    np.testing.assert_allclose(np.sort(np.abs(got)), np.sort(np.abs(parts)), atol=1e-4)   # the state
    # feedback's eigenvalues are themselves ill-conditioned (a non-normal block): 1e-5 of rounding
    assert np.abs(parts).max() < 1.0 and check_loop(plant, obs, ctrl).passed


def test_tracked_dc_gain_is_not_refused_for_a_large_reference_gain():
    """Issue 23, the zero-DC-gain class: on ``random-0-169`` (8 states, lightly damped modes down to
    0.004 rad/s, no integrator) every state's DC gain through ``A_s = A - B K0`` is 1e-11 of the
    cancellation-free bound ``|Ct| |A_s^-1| |B|`` (``K0`` cancels large entries of ``A``), so every
    set was called singular.  The refusal now needs an invariant zero of ``(A, B, Ct)`` at s = 0
    (independent of ``K0``): the first state is tracked, with unit DC gain."""
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(0, 170)[169]
    ctrl = ff.design_controller(r.plant, monitored=["y1"], T_r=1.0, dt=r.dt)
    assert ctrl.tracked == (0,)
    dc = -np.linalg.solve(ctrl.As, ctrl.Bs)[list(ctrl.tracked)]
    np.testing.assert_allclose(dc, np.eye(1), rtol=1e-4)


def test_refused_corrected_measurement_falls_back_to_the_estimate(monkeypatch):
    """Issue 23, the faulty-loop synthesis class: on ``random-0-118`` (2 states, C = 2 x 2, an
    unstable pair at 5.7 rad/s, y1 monitored) no gain keeps the loop with y1 lost at the accepted
    decay rate (the best static feedback from y2 alone decays at 0.039 1/s, the search accepts
    0.057), so the corrected-measurement ISMC is refused.  The default then feeds back the
    observer's estimate (theory §5.8), says why, and the case passes the end-to-end check.  The
    search runs from its fixed starts only (the 16 random ones cost 2 s and find nothing here)."""
    import forklift_ftc.design.controller as dc
    from forklift_ftc.anyplant import check_case
    from forklift_ftc.models.random_plants import random_plants

    monkeypatch.setattr(dc, "SEARCH_RANDOM_STARTS", 0)
    r = random_plants(0, 119)[118]
    v = check_case(r.plant, "y1", dt=r.dt)
    assert v.verdict == "pass", v.why
    assert v.figures["source"] == "estimate" and v.figures["err"] <= 0.02
    assert v.figures["source_why"].startswith("x_c = estimate because: controller design: no gain keeps every "
                                              "faulty loop before T_r")


def test_bias_amplification_of_a_first_order_loop_is_its_dc_gain():
    """The contract of ``bias_amplification`` where the answer is known: for ``x' = a x + b u``,
    ``y = c x`` and ``u = -k x_c`` the bias response is monotone, so its peak is its steady state
    and the figure is ``|b k / (b k - a)|`` (here 9 / 10), whatever the unit of x (x scaled by s:
    ``b -> s b``, ``c -> c / s``, ``k -> k / s``)."""
    from forklift_ftc.design.loop import bias_amplification

    for sc in (1.0, 1e-4, 3e5):
        plant = ff.LinearPlant(A=[[-1.0]], B=[[sc]], C=[[2.0 / sc]])
        amp = bias_amplification(plant, np.array([[9.0 / sc]]), np.array([[sc / 2.0]]), 0)
        assert amp == pytest.approx(0.9, rel=1e-9)
    # the step response by the eigenvectors (well conditioned) and by the matrix exponential (a
    # near-Jordan block, cond(V) ~ 1e10) against the exponential of [[A, g], [0, 0]] t, time by time
    import scipy.linalg as sla

    from forklift_ftc.models.discrete import lti_response

    ts = np.logspace(-2, 1.5, 30)
    for A in (np.array([[-1.0, 5.0], [0.0, -3.0]]), np.array([[-1.0, 1e4], [0.0, -1.000001]])):
        g = np.array([1.0, 2.0])
        M = np.zeros((3, 3))
        M[:2, :2], M[:2, 2] = A, g
        ref = np.array([sla.expm(M * t)[:2, 2] for t in ts])
        got = lti_response(A, g[:, None], np.eye(2), ts, step=True)[:, :, 0]
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def test_a_corrected_measurement_that_amplifies_a_bias_feeds_back_the_estimate():
    """``random-13-33`` (7 states, one input, C square, cond(C) large, dt = 8.4 ms): the
    corrected-measurement loop's faulty loops are all stable, but a bias of 0.1 on y2 before T_r
    moved the plant 7e3 times the error it put into x_c, past the state limit ("run diverged").
    The default design reports that bias amplification and, above the limit, feeds back the
    estimate (theory §5.9), whose Algorithm A estimate does not read the monitored sensor; the case
    then passes end to end.  An explicit ``state_source="measurement"`` keeps the corrected
    measurement and reports the figure."""
    from forklift_ftc.anyplant import check_case
    from forklift_ftc.design.loop import BIAS_AMPLIFICATION_LIMIT
    from forklift_ftc.models.random_plants import random_plants

    r = next(r for r in random_plants(13, 34) if r.plant.name == "random-13-33")
    meas = ff.design_controller(r.plant, monitored=["y2"], T_r=1.0, dt=r.dt, state_source="measurement")
    assert meas.state_source == "measurement"
    assert meas.report.quantities["bias_amplification"]["y2"] > 10 * BIAS_AMPLIFICATION_LIMIT
    auto = ff.design_controller(r.plant, monitored=["y2"], T_r=1.0, dt=r.dt)
    assert auto.state_source == "estimate"
    assert "bias amplification" in auto.report.quantities["defaults"]["state_source"]
    v = check_case(r.plant, "y2", dt=r.dt)
    assert v.verdict == "pass", v.why
    fork = ff.design_controller(ff.paper.paper_scenario("S1").plant, monitored=["gamma", "p", "delta"])
    assert fork.state_source == "measurement"                                  # the paper's design stays
    assert max(fork.report.quantities["bias_amplification"].values()) < BIAS_AMPLIFICATION_LIMIT


def test_estimate_fallback_only_on_the_default_path(monkeypatch):
    """The fallback of ``design_controller`` (theory §5.8) is the default's only: an explicit
    ``state_source="measurement"`` or ``faulty_loop_synthesis`` raises the refusal, another refusal
    is not caught, and a plant with no observer for the monitored sensor keeps the refusal.  The
    synthesis is replaced by its refusal (the real one is the test above)."""
    import forklift_ftc.design.controller as dc
    from forklift_ftc.models.random_plants import random_plants

    def refuse(*a, **k):
        raise ff.DesignError("controller design: no gain keeps every faulty loop (stub)",
                             condition="faulty-loop synthesis")

    monkeypatch.setattr(dc, "_synthesise", refuse)
    r = random_plants(0, 119)[118]
    plant, dt = r.plant, r.dt
    for kw in ({"state_source": "measurement"}, {"faulty_loop_synthesis": "auto"}):
        with pytest.raises(ff.DesignError, match=r"\(stub\)") as info:
            ff.design_controller(plant, monitored=["y1"], T_r=1.0, dt=dt, **kw)
        assert info.value.condition == "faulty-loop synthesis"
    ctrl = ff.design_controller(plant, monitored=["y1"], T_r=1.0, dt=dt)
    assert ctrl.state_source == "estimate"
    assert ctrl.report.quantities["defaults"]["state_source"] == ("x_c = estimate because: controller design: no "
                                                                  "gain keeps every faulty loop (stub)")
    # with the observer given, its loop is checked (theory §5.8): the same gains
    obs = ff.design_observer(plant, ["y1"], dt=dt)
    with_obs = ff.design_controller(plant, monitored=["y1"], T_r=1.0, dt=dt, observer=obs)
    assert with_obs.loop_check.passed and with_obs.loop_observer is obs
    np.testing.assert_array_equal(with_obs.K_tot, ctrl.K_tot)
    # the pitch model with theta monitored: no observer exists, the refusal stands
    with pytest.raises(ff.DesignError, match=r"\(stub\)"):
        ff.design_controller(pitch(), monitored=["theta"], T_r=10.0, tracked=("theta",))


def test_synthesised_gain_is_stable_at_the_sample_time():
    """Issue 23, ``random-0-131`` y1 (4 states, C 4 x 4, dt = 1e-2): the search of theory §5.9
    answered with every loop Hurwitz (decay 0.15) but a lightly damped pair at 7.1 rad/s, radius
    1.0009 sampled at dt, and the run diverged.  With ``dt`` the search takes only answers whose
    loops (nominal and faulty) are stable sampled at dt (ZOH).  (The corrected measurement named:
    its loop is stable for y1 only up to a gain of 1.03, so the default feeds back the estimate,
    theory §5.9.)"""
    from forklift_ftc.design.faulty_lmi import loop_cases, sampled_loop_radius
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(0, 132)[131]
    plant, dt = r.plant, r.dt
    ctrl = ff.design_controller(plant, monitored=["y1"], T_r=1.0, dt=dt, state_source="measurement")
    assert ctrl.state_source == "measurement"
    assert ctrl.report.quantities["faulty_loop_synthesis"]["method"].startswith("search")
    Ci = np.linalg.inv(plant.C)
    gammas = [Ci @ M @ plant.C for *_, M in loop_cases(plant, [0], ctrl.fault_gains)]
    assert sampled_loop_radius(plant, ctrl.K_tot, gammas, dt) < 1.0
    assert all(np.linalg.eigvals(plant.A - plant.B @ ctrl.K_tot @ G).real.max() < 0 for G in gammas)


def test_a_badly_conditioned_observer_is_designed_on_the_sampled_model_and_passes_end_to_end():
    """``random-11-2`` y5 of the sweep (3 states, 2 inputs, 5 sensors, dt = 8.9 ms): every rule
    candidate designed on A had a sampled error radius above 1 (1.001), and the rate check asked
    for dt <= 4e-6 s; designed on the sampled model the case passes end to end (reconstruction,
    flag, recovery)."""
    from forklift_ftc.anyplant import check_case
    from forklift_ftc.models.random_plants import random_plants

    r = next(r for r in random_plants(11, 3) if r.plant.name == "random-11-2")
    obs = ff.design_observer(r.plant, ["y5"], dt=r.dt)
    assert obs.report.quantities["observer_model"] == "zoh"
    v = check_case(r.plant, "y5", dt=r.dt)
    assert v.verdict == "pass", v.why
    assert v.figures["err"] <= 0.02


def test_a_gain_fault_on_a_random_plant_is_reconstructed_and_the_loop_recovers():
    """``check_case(..., fault="gain")``: the reading halves from t_f, the monitored output put at 1
    there, so the fault is the signal-dependent -0.5 y; it is reconstructed to 2 % of its size,
    flagged before T_r, and the loop recovers (the corrected measurement fed back: a gain fault
    changes the loop's gain before T_r, which a bias does not).  Bad fault arguments are refused."""
    from forklift_ftc.anyplant import check_case
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(12, 33)[32]
    assert (r.plant.n_states, r.plant.n_sensors) == (2, 2)
    for s in r.plant.sensor_names:
        v = check_case(r.plant, s, dt=r.dt, fault="gain")
        assert v.verdict == "pass", (s, v.why)
        assert v.figures["source"] == "measurement" and v.figures["err"] <= 0.02
    with pytest.raises(ff.errors.ParameterError, match="fault must be one of bias, gain, drift"):
        check_case(r.plant, "y1", dt=r.dt, fault="stuck")
    with pytest.raises(ff.errors.ParameterError, match="gain must be a finite factor other than 1"):
        check_case(r.plant, "y1", dt=r.dt, fault="gain", gain=1.0)


def test_a_lost_sensor_after_T_r_is_read_as_the_observer_output_estimate_by_default(monkeypatch):
    """A sensor lost (gain 0) on ``random-13-33`` y1: after T_r the paper's corrected reading
    ``y_m - f_hat`` is ``-f_hat`` for that sensor, so the loop closes through the reconstruction's
    dynamics and settles into an oscillation that ``f_hat`` lags (50 % off).  The default reads the
    corrected sensor as ``c_i x_hat`` (the reconstruction's value in ideal sliding): reconstructed
    to 1e-12 and the loop recovers.  The forklift's design preset keeps the paper's law; a bad
    value is refused."""
    import dataclasses

    import forklift_ftc.anyplant as AP
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(13, 34)[33]
    assert r.plant.name == "random-13-33" and r.plant.design_preset is None
    ctrl = ff.design_controller(r.plant, monitored=["y1"], T_r=1.0, dt=r.dt)
    assert ctrl.corrected_sensor == "output_estimate" and ctrl.state_source == "measurement"
    assert "no preset" in ctrl.report.quantities["defaults"]["corrected_sensor"]
    v = AP.check_case(r.plant, "y1", dt=r.dt, fault="gain", gain=0.0)
    assert v.verdict == "pass" and v.figures["err"] <= 1e-6, v.why
    design = AP.design_controller            # the same case with the paper's law
    monkeypatch.setattr(AP, "design_controller", lambda *a, **k: dataclasses.replace(
        design(*a, **k), corrected_sensor="reconstruction", k_f=1.0))
    w = AP.check_case(r.plant, "y1", dt=r.dt, fault="gain", gain=0.0)
    assert w.verdict == "FAIL" and w.figures["err"] > 0.1, w.why
    scn = ff.paper.paper_scenario("S1", dt=1e-3)
    assert ff.design_controller(scn.plant, monitored=scn.monitored).corrected_sensor == "reconstruction"
    with pytest.raises(ff.errors.ParameterError, match="corrected_sensor must be one of"):
        ff.design_controller(r.plant, monitored=["y1"], corrected_sensor="measured")


def test_the_fault_term_is_on_only_where_the_loop_reads_the_reconstruction(monkeypatch):
    """``k_f`` left None: 1 where x_c reads ``f_hat`` after T_r (the paper's corrected measurement,
    the forklift), 0 where x_c is the estimate or reads a corrected sensor as ``c_i x_hat``; an
    explicit value is kept.  On ``random-0-45`` y4 lost (x_c the estimate, nothing of f_hat in the
    loop) the term's switching, growing with |f_hat|, keeps the deviation growing and spoils the
    reconstruction (1.6 %); without it the case passes, reconstructed to 1e-6."""
    import functools

    import forklift_ftc.anyplant as AP
    from forklift_ftc.models.literature import ctms_dc_motor
    from forklift_ftc.models.random_plants import random_plants

    pl = ctms_dc_motor()
    for kw, kf, why in (({}, 0.0, "c_i x_hat"), ({"state_source": "estimate"}, 0.0, "the estimate"),
                        ({"corrected_sensor": "reconstruction"}, 1.0, "reads the reconstruction"),
                        ({"k_f": 2.5}, 2.5, None)):
        c = ff.design_controller(pl, monitored=["omega"], T_r=1.0, dt=1e-3, **kw)
        assert c.k_f == kf, kw
        got = c.report.quantities["defaults"].get("k_f")
        assert (got is None) if why is None else (why in got), (kw, got)
    scn = ff.paper.paper_scenario("S1", dt=1e-3)
    assert ff.design_controller(scn.plant, monitored=scn.monitored).k_f == 1.0
    r = random_plants(0, 46)[45]
    assert r.plant.name == "random-0-45"
    v = AP.check_case(r.plant, "y4", dt=r.dt, fault="gain", gain=0.0)
    assert v.figures["source"] == "estimate"
    assert v.verdict == "pass" and v.figures["err"] <= 1e-6, v.why
    monkeypatch.setattr(AP, "design_controller", functools.partial(AP.design_controller, k_f=1.0))
    w = AP.check_case(r.plant, "y4", dt=r.dt, fault="gain", gain=0.0)    # the same case, the fault term on
    assert w.verdict == "FAIL" and w.figures["growth"] > 1.05 and w.figures["err"] > 1e-3, w.why


def test_a_drift_on_a_random_plant_is_followed_and_the_loop_recovers():
    """``check_case(..., fault="drift")``: the reading ramps from t_f at the rate that makes the
    fault the bias case's at T_r, and keeps ramping to the horizon.  The ramp is reconstructed to
    2 % of its size over the last fifth, flagged before T_r, and the loop recovers and stays
    bounded."""
    from forklift_ftc.anyplant import check_case
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(12, 33)[32]
    for s in r.plant.sensor_names:
        v = check_case(r.plant, s, dt=r.dt, fault="drift")
        assert v.verdict == "pass", (s, v.why)
        f = v.figures
        assert f["err"] <= 0.02 and f["t_f"] < f["t_f"] + f["flag_delay_s"] < f["T_r"]


def test_sensor_gain_margin_of_a_triple_integrator_is_its_routh_interval():
    """The contract of ``sensor_gain_margin`` where the answer is known: three integrators,
    ``C = I``, ``u = -[1 3 3] x_c`` (poles at -1, triple).  With x1 read as ``g x1`` the
    characteristic polynomial is ``s^3 + 3 s^2 + 3 s + g``: stable for ``0 < g < 9`` (Routh; the
    crossing at ``w = sqrt(3)``); with x3 read as ``g x3`` it is ``s^3 + 3 g s^2 + 3 s + 1``: stable
    for ``g > 1/9``.  The same in other state units (x scaled by s)."""
    from forklift_ftc.design.loop import sensor_gain_margin
    from forklift_ftc.models.discrete import lti_frequency_response

    A = np.diag([1.0, 1.0], 1)
    B = np.array([[0.0], [0.0], [1.0]])
    K = np.array([[1.0, 3.0, 3.0]])
    for sc in (np.ones(3), np.array([1e-4, 1.0, 3e5])):
        S, Si = np.diag(sc), np.diag(1.0 / sc)
        plant = ff.LinearPlant(A=S @ A @ Si, B=S @ B, C=Si)
        lo, hi = sensor_gain_margin(plant, K @ Si, S, 0)
        assert lo == pytest.approx(0.0, abs=1e-9) and hi == pytest.approx(9.0, rel=1e-7)
        lo, hi = sensor_gain_margin(plant, K @ Si, S, 2)
        assert lo == pytest.approx(1.0 / 9.0, rel=1e-7) and hi == math.inf
    # the response by the eigenvectors and by one solve per frequency (a near-Jordan block)
    ws = np.logspace(-2, 3, 40)
    for Am in (np.array([[-1.0, 5.0], [0.0, -3.0]]), np.array([[-1.0, 1e4], [0.0, -1.000001]])):
        b, c = np.array([[1.0], [2.0]]), np.array([[1.0, -1.0]])
        ref = np.array([c @ np.linalg.solve(1j * w * np.eye(2) - Am, b) for w in ws])
        np.testing.assert_allclose(lti_frequency_response(Am, b, c, ws), ref, rtol=1e-9)


def test_a_corrected_measurement_that_a_sensor_gain_destabilises_feeds_back_the_estimate():
    """``random-13-1`` (7 states, 2 inputs, C square): the corrected-measurement design keeps the
    loops with y5 lost or at 0.3 stable, but y5 read 1.2 % high already destabilises it (the
    nominal loop's complementary sensitivity at y5 peaks near 94), and with y5 at half its
    reading the FTC loop after T_r grew without bound (``check_case(..., fault="gain")``).  The
    default design reports each monitored sensor's gain margin and, where it does not cover
    [0, 2], feeds back the estimate (theory §5.9).  An explicit ``state_source="measurement"``
    keeps the corrected measurement.  The forklift's margins cover [0, 2]: it keeps it."""
    from forklift_ftc.design.loop import SENSOR_GAIN_RANGE
    from forklift_ftc.models.random_plants import random_plants

    r = random_plants(13, 2)[1]
    pl = r.plant
    meas = ff.design_controller(pl, monitored=["y5"], T_r=1.0, dt=r.dt, state_source="measurement")
    lo, hi = meas.report.quantities["sensor_gain_margin"]["y5"]
    assert lo < 0.0 < 1.0 < hi < SENSOR_GAIN_RANGE[1]
    s = pl.sensor_index("y5")
    for g, stable in ((hi * 0.999, True), (hi * 1.001, False)):       # the margin is where the loop turns
        M = np.eye(pl.n_sensors)
        M[s, s] = g
        assert (np.linalg.eigvals(pl.A - pl.B @ meas.K_tot @ meas.Cinv @ M @ pl.C).real.max() < 0) == stable
    dflt = ff.design_controller(pl, monitored=["y5"], T_r=1.0, dt=r.dt)
    assert dflt.state_source == "estimate"
    assert "sensor gain margin" in dflt.report.quantities["defaults"]["state_source"]
    scn = ff.paper.paper_scenario("S1", dt=1e-4)
    fk = ff.design_controller(scn.plant, monitored=scn.monitored)
    assert fk.state_source == "measurement"
    for lo, hi in fk.report.quantities["sensor_gain_margin"].values():
        assert lo < SENSOR_GAIN_RANGE[0] and hi > SENSOR_GAIN_RANGE[1]
