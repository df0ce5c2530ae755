"""Campaign specs: TOML loading, distributions, validation errors, per-run draws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from forklift_ftc.campaign import campaign_from_dict, draw_run, load_campaign_spec
from forklift_ftc.campaign.runner import is_fault_free, make_fault, run_seed_sequence
from forklift_ftc.campaign.spec import (
    Choice,
    Fixed,
    LogUniform,
    Normal,
    Uniform,
    _Ctx,
    parse_distribution,
)
from forklift_ftc.errors import ConfigError
from forklift_ftc.faults import Bias, Drift, Gain, Stuck

from tests.helpers import EXAMPLES, write_toml


@pytest.mark.parametrize("name", ["campaign_paper.toml", "campaign_paper_10k.toml", "campaign_family.toml",
                                  "campaign_family_operating_point.toml",
                                  "campaign_smoke.toml", "campaign_dc_motor.toml"])
def test_examples_load(name):
    spec = load_campaign_spec(EXAMPLES / name)
    assert spec.runs >= 1 and spec.controllers[0] == "ismc"
    assert len(spec.spec_hash) == 64
    for t in spec.fault_types:
        assert t in spec.faults.magnitude


def test_paper_example_values():
    spec = load_campaign_spec(EXAMPLES / "campaign_paper.toml")
    assert (spec.runs, spec.seed, spec.dt, spec.horizon, spec.log_every) == (1000, 20240611, 1e-4, 20.0, 10)
    assert spec.controllers == ("ismc", "smc", "noftc")
    assert isinstance(spec.faults.duration, Choice) and spec.faults.duration.values == (math.inf, 3.0)
    assert spec.uncertainty.model == "ball" and spec.uncertainty.dA_rows == ("gamma", "beta", "p", "delta_dot")
    assert isinstance(spec.faults.magnitude["drift"], LogUniform)
    assert spec.engine == "simd"


def test_10k_example_is_the_engine_target():
    """Issue #4's campaign: 10,000 runs x 20 s at dt = 1e-4, 100-step log decimation, no noise."""
    spec = load_campaign_spec(EXAMPLES / "campaign_paper_10k.toml")
    assert (spec.runs, spec.dt, spec.horizon, spec.log_every, spec.controllers) == (10000, 1e-4, 20.0, 100, ("ismc",))
    from forklift_ftc.campaign.runner import draw_run, sensor_noise

    assert spec.engine == "simd" and "noise" not in spec.fault_types
    assert sensor_noise(spec, draw_run(spec, 0)) == ()           # no measurement-noise streams


# ---------------------------------------------------------------------------------------------
# bad specs: specific errors naming the file and the key
# ---------------------------------------------------------------------------------------------

BAD = [
    ("unknown sensor", 'runs = 4\nseed = 1\n[faults]\nsensor = {dist = "choice", values = ["gamma", "yaw"]}\n',
     "[faults.sensor] unknown sensor 'yaw'"),
    ("unmonitored sensor", 'runs = 4\nseed = 1\n[faults]\nsensor = "beta"\n',
     "[faults.sensor] sensor 'beta' is not monitored"),
    ("negative magnitude bound", 'runs = 4\nseed = 1\n[faults.magnitude]\nbias = {dist = "uniform", low = -0.1, high = 0.1}\n',
     "[faults.magnitude.bias] low = -0.1 is below 0: a fault magnitude must be >= 0"),
    ("negative fixed magnitude", 'runs = 4\nseed = 1\n[faults]\ntype = "stuck"\n[faults.magnitude]\nstuck = -0.2\n',
     "[faults.magnitude.stuck] value = -0.2 is below 0"),
    ("unbounded normal magnitude", 'runs = 4\nseed = 1\n[faults.magnitude]\ngain = {dist = "normal", mean = 0.5, sd = 0.1}\n',
     "[faults.magnitude.gain] normal distribution can draw below"),
    ("N = 0", "runs = 0\nseed = 1\n", "[runs] must be >= 1 (the number of Monte Carlo runs N), got 0"),
    ("N not integer", "runs = 2.5\nseed = 1\n", "[runs] must be an integer"),
    ("missing seed", "runs = 3\n", "[seed] is required"),
    ("unknown distribution", 'runs = 4\nseed = 1\n[faults]\nonset = {dist = "gauss", mean = 4.0, sd = 1.0}\n',
     "[faults.onset] unknown distribution 'gauss'; known: choice, fixed, loguniform, normal, uniform"),
    ("missing dist key", 'runs = 4\nseed = 1\n[faults]\nonset = {low = 1.0, high = 2.0}\n',
     "[faults.onset] a distribution table needs a 'dist' key"),
    ("uniform high < low", 'runs = 4\nseed = 1\n[faults]\nonset = {dist = "uniform", low = 5.0, high = 2.0}\n',
     "[faults.onset] high = 2 must be >= low = 5"),
    ("onset beyond horizon", 'runs = 4\nseed = 1\nhorizon = 5.0\n[faults]\nonset = {dist = "uniform", low = 1.0, high = 6.0}\n',
     "[faults.onset] high = 6 is at or above 5: an onset must lie in [0, horizon = 5) s"),
    ("unknown fault type", 'runs = 4\nseed = 1\n[faults]\ntype = {dist = "choice", values = ["gain", "stuk"]}\n',
     "[faults.type] unknown value 'stuk'"),
    ("unknown controller", 'runs = 4\nseed = 1\ncontrollers = ["ismc", "pid"]\n', "[controllers] unknown controller 'pid'"),
    ("unknown top key", "runs = 4\nseed = 1\nrunz = 3\n", "unknown key(s) ['runz']"),
    ("unknown section key", 'runs = 4\nseed = 1\n[noise]\nlevel = 0.1\n', "[noise] unknown key(s) ['level']"),
    ("speed on paper plant", 'runs = 4\nseed = 1\n[plant]\nmodel = "paper"\nspeed = 2.0\n',
     "[plant.speed] applies only to model = 'family'"),
    ("load above capacity", 'runs = 4\nseed = 1\n[plant]\nmodel = "family"\nload = {dist = "uniform", low = 0.0, high = 5000.0}\n',
     "[plant.load] high = 5000 is above 3500"),
    ("bad weights", 'runs = 4\nseed = 1\n[faults]\nsensor = {dist = "choice", values = ["gamma", "p"], weights = [1.0]}\n',
     "[faults.sensor] 'weights' must be 2 numbers >= 0"),
    ("share > 1", "runs = 4\nseed = 1\nfault_free_share = 1.5\n", "[fault_free_share] must be <= 1"),
    ("J in observer", 'runs = 4\nseed = 1\n[observer]\nJ = 0.05\n', "[observer.J] give J in [detection]"),
    ("unknown observer option", 'runs = 4\nseed = 1\n[observer]\nkapa = 5.0\n', "[observer.kapa] observer options has unknown option(s) ['kapa']"),
    ("log_dt not multiple", "runs = 4\nseed = 1\ndt = 1e-3\nlog_dt = 1.5e-3\n", "[log_dt] must be a whole multiple of dt"),
    ("zero J", 'runs = 4\nseed = 1\n[detection]\nJ = 0.0\n', "[detection.J] value = 0 is at or below 0"),
    ("unknown engine", 'runs = 4\nseed = 1\nengine = "gpu"\n', "[engine] unknown engine 'gpu'; known: auto, simd, scalar, c"),
    ("not TOML", "runs = = 4\n", "not valid TOML"),
]


@pytest.mark.parametrize("label,text,fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_specs_give_specific_errors(tmp_path, label, text, fragment):
    path = write_toml(tmp_path, text, "spec.toml")
    with pytest.raises(ConfigError) as exc:
        load_campaign_spec(path)
    msg = str(exc.value)
    assert msg.startswith(str(path)), msg
    assert fragment in msg, msg


def test_missing_file_names_it(tmp_path):
    with pytest.raises(ConfigError, match="cannot read campaign spec"):
        load_campaign_spec(tmp_path / "nope.toml")


# ---------------------------------------------------------------------------------------------
# distributions
# ---------------------------------------------------------------------------------------------

def test_distributions_sample_in_support():
    ctx = _Ctx("t")
    rng = np.random.default_rng(0)
    u = parse_distribution({"dist": "uniform", "low": 1.0, "high": 2.0}, ctx=ctx, key="k")
    lu = parse_distribution({"dist": "loguniform", "low": 1e-3, "high": 1e-1}, ctx=ctx, key="k")
    nm = parse_distribution({"dist": "normal", "mean": 0.0, "sd": 1.0, "low": 0.0, "high": 0.5}, ctx=ctx, key="k")
    ch = parse_distribution({"dist": "choice", "values": ["a", "b"], "weights": [3, 1]}, ctx=ctx, key="k", kind="str")
    assert isinstance(u, Uniform) and isinstance(lu, LogUniform) and isinstance(nm, Normal) and isinstance(ch, Choice)
    xs = [u.sample(rng) for _ in range(500)]
    assert 1.0 <= min(xs) and max(xs) < 2.0
    ls = np.array([lu.sample(rng) for _ in range(2000)])
    assert ls.min() >= 1e-3 and ls.max() <= 1e-1
    assert abs(np.mean(np.log10(ls)) + 2.0) < 0.05         # uniform in log10 over [-3, -1]
    ns = [nm.sample(rng) for _ in range(500)]
    assert min(ns) >= 0.0 and max(ns) <= 0.5
    cs = [ch.sample(rng) for _ in range(4000)]
    assert abs(cs.count("a") / 4000 - 0.75) < 0.03
    assert ch.weights == (0.75, 0.25)
    assert parse_distribution(0.3, ctx=ctx, key="k") == Fixed(0.3)
    assert parse_distribution(True, ctx=ctx, key="k", kind="bool") == Fixed(True)
    with pytest.raises(ConfigError, match=r"\[k\] takes only 'fixed' or 'choice'"):
        parse_distribution({"dist": "uniform", "low": 0, "high": 1}, ctx=ctx, key="k", kind="bool")


def test_normal_with_tiny_mass_is_rejected():
    with pytest.raises(ConfigError, match="holds only"):
        parse_distribution({"dist": "normal", "mean": 0.0, "sd": 0.01, "low": 1.0, "high": 2.0}, ctx=_Ctx("t"), key="k")


# ---------------------------------------------------------------------------------------------
# seeds and draws
# ---------------------------------------------------------------------------------------------

def test_run_seed_is_child_i_of_spawn():
    kids = np.random.SeedSequence(1234).spawn(20)
    for i in (0, 7, 19):
        a, b = run_seed_sequence(1234, i), kids[i]
        assert a.spawn_key == b.spawn_key
        np.testing.assert_array_equal(a.generate_state(8), b.generate_state(8))


def test_fault_free_share_is_exact_and_spread():
    for N, s in ((10, 0.2), (37, 0.25), (100, 0.0), (9, 1.0), (1000, 0.2)):
        ff = [is_fault_free(s, i) for i in range(N)]
        assert sum(ff) == math.floor(N * s + 1e-9)
    assert [i for i in range(10) if is_fault_free(0.2, i)] == [4, 9]


def base_dict(**kw):
    d = {"runs": 50, "seed": 99, "dt": 1e-3, "horizon": 10.0,
         "uncertainty": {"model": "ball", "dA_radius": 0.1, "dB_radius": 0.05},
         "noise": {"sd": {"dist": "uniform", "low": 0.0, "high": 0.001}},
         "faults": {"type": {"dist": "choice", "values": ["gain", "stuck", "bias", "drift"]}}}
    d.update(kw)
    return d


def test_draws_do_not_depend_on_N_or_other_groups():
    a = campaign_from_dict(base_dict())
    b = campaign_from_dict(base_dict(runs=500))
    c = campaign_from_dict(base_dict(noise={"sd": 0.0}))           # another noise group
    for i in (0, 3, 17, 49):
        da, db, dc = draw_run(a, i), draw_run(b, i), draw_run(c, i)
        for f in ("fault_free", "fault_type", "fault_sensor", "magnitude", "onset", "noise_sd", "J", "theta_amp"):
            x, y = getattr(da, f), getattr(db, f)
            assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), f
        np.testing.assert_array_equal(da.dA, db.dA)
        np.testing.assert_array_equal(da.dA, dc.dA)               # the noise change leaves dA alone
        assert (da.fault_type, da.fault_sensor) == (dc.fault_type, dc.fault_sensor)
    assert draw_run(a, 5).onset != draw_run(a, 6).onset


def test_uncertainty_ball_norm_and_rows():
    spec = campaign_from_dict(base_dict())
    for i in range(20):
        d = draw_run(spec, i)
        assert np.linalg.norm(d.dA, 2) <= 0.1 + 1e-12
        assert np.linalg.norm(d.dB, 2) <= 0.05 + 1e-12
        assert np.all(d.dA[[2, 4], :] == 0.0)                    # kinematic rows psi, delta untouched
        assert np.all(d.dB[:5] == 0.0)
    sur = campaign_from_dict(base_dict(uncertainty={"model": "ball", "fill": "surface", "norm": "frobenius"}))
    assert abs(np.linalg.norm(draw_run(sur, 3).dA, "fro") - 0.1) < 1e-12
    pap = campaign_from_dict(base_dict(uncertainty={"model": "paper", "scale": 0.1}))
    np.testing.assert_allclose(np.diag(draw_run(pap, 0).dA), [0.1, -0.1, 0, 0.1, 0, 0])


def test_fault_objects_follow_the_magnitude_convention():
    spec = campaign_from_dict(base_dict(faults={"type": "gain", "sensor": "gamma", "onset": 4.0,
                                                "magnitude": {"gain": 0.7}}))
    d = draw_run(spec, 0)
    f = make_fault(d)
    assert isinstance(f, Gain) and f.gain == pytest.approx(0.3) and f.start == 4.0 and f.end == math.inf
    for kind, cls, attr in (("stuck", Stuck, "value"), ("bias", Bias, "value"), ("drift", Drift, "rate")):
        for sign, want in (("positive", 0.05), ("negative", -0.05)):
            s = campaign_from_dict(base_dict(faults={"type": kind, "sign": sign, "duration": 2.0,
                                                     "magnitude": {kind: 0.05}}))
            f = make_fault(draw_run(s, 1))
            assert isinstance(f, cls) and getattr(f, attr) == pytest.approx(want)
            assert f.end - f.start == pytest.approx(2.0)
    assert make_fault(draw_run(spec, 4)) is None          # share 0.2: run 4 is fault-free


def test_spec_hash_ignores_execution_and_report():
    a = campaign_from_dict(base_dict())
    b = campaign_from_dict(base_dict(execution={"chunk_size": 7}, report={"magnitude_bins": 9}, name="other"))
    c = campaign_from_dict(base_dict(seed=100))
    assert a.spec_hash == b.spec_hash
    assert a.spec_hash != c.spec_hash


def test_sample_time_and_discretisation_keys():
    """``sample_time`` is the campaign's dt by another name; the discretisation reaches every run."""
    from forklift_ftc.campaign.designs import prepare_run

    a = campaign_from_dict({"runs": 2, "seed": 1, "sample_time": 2e-3, "horizon": 10.0, "T_r": 8.0,
                            "discretisation": "euler"})
    assert a.dt == 2e-3 and a.discretisation == "euler"
    assert campaign_from_dict({"runs": 2, "seed": 1}).discretisation == "zoh"
    run = prepare_run(a, draw_run(a, 0))
    assert all(s.discretisation == "euler" and s.dt == 2e-3 for s, _, _ in run.sims.values())
    with pytest.raises(ConfigError, match=r"\[sample_time\] give the sample time once"):
        campaign_from_dict({"runs": 2, "seed": 1, "dt": 1e-3, "sample_time": 1e-3})
    with pytest.raises(ConfigError, match=r"\[discretisation\] must be \"zoh\""):
        campaign_from_dict({"runs": 2, "seed": 1, "discretisation": "rk4"})


def test_a_nominal_family_campaign_designs_with_the_sampled_plants():
    """``design = "nominal"`` over the family: the designer's set is the family's grid plants, each
    kept exactly (their model errors around the design plant), with the [uncertainty] ball around
    each; the operating-point design has no sampled plants (its design plant is the drawn one)."""
    from forklift_ftc.campaign import designs as D

    spec = load_campaign_spec(EXAMPLES / "campaign_family.toml")
    draw = draw_run(spec, 0)
    dkey, tkey = D.plant_keys(spec, draw)
    unc = D.uncertainty_set(spec, dkey)
    dplant = D._plant(dkey)
    errs = unc.plant_errors()
    assert 2 <= len(errs) <= 26 and unc.dA_radius == spec.uncertainty.dA_radius
    corner = D._plant(("family", 1.0, 0.0, spec.plant.aligning_sign))
    assert any(np.array_equal(a, corner.A - dplant.A) for a, _ in errs)
    truth = D._plant(tkey)
    assert unc.as_ball().dA_radius >= np.linalg.norm(truth.A - dplant.A, 2) * 0.9
    op = load_campaign_spec(EXAMPLES / "campaign_family_operating_point.toml")
    okey, _ = D.plant_keys(op, draw_run(op, 0))
    assert D.uncertainty_set(op, okey).plants == ()


def test_the_design_caches_tell_campaigns_apart_by_their_uncertainty_set():
    """Two campaigns in one process that differ only in [uncertainty] or [noise] get their own
    adaptive design (the per-process caches key on the set, not only on plant, dt and J)."""
    from forklift_ftc.campaign import designs as D

    base = {"runs": 2, "seed": 1, "dt": 1e-3,
            "uncertainty": {"model": "ball", "dA_radius": 0.05, "dB_radius": 0.05},
            "detection": {"diagnosers": ["adaptive"]}}
    a = campaign_from_dict(base)
    b = campaign_from_dict({**base, "uncertainty": {"model": "ball", "dA_radius": 0.1, "dB_radius": 0.1}})
    c = campaign_from_dict({**base, "noise": {"sd": {"dist": "uniform", "low": 0.0, "high": 0.001}}})
    key, _ = D.plant_keys(a, draw_run(a, 0))
    obs = [D.designs_for(s, key, 0.02, "ismc")[0] for s in (a, b, c)]
    assert obs[0] is not obs[1] and obs[0] is not obs[2]
    assert not np.array_equal(obs[0].threshold.kx, obs[1].threshold.kx)
    assert not np.array_equal(obs[0].threshold.J0, obs[2].threshold.J0)
    assert D.designs_for(a, key, 0.02, "ismc")[0] is obs[0]


def test_a_nominal_family_with_the_structured_error_keeps_its_plants_exact():
    """``[uncertainty] model = "paper"`` (the default) over a family designed at one point: each
    grid plant with the structured error at both ends of the scale's support, as sampled plants
    (not one covering ball, which no observer design survives); the default diagnoser then designs
    over them, with the exact relations; ``model = "none"``: the grid plants themselves."""
    from forklift_ftc.campaign import designs as D
    from forklift_ftc.campaign.runner import preflight
    from forklift_ftc.paper.plant import paper_uncertainty

    fam = {"model": "family", "speed": {"dist": "uniform", "low": 1.0, "high": 4.0},
           "load": {"dist": "uniform", "low": 0.0, "high": 3500.0}, "design": "nominal"}
    spec = campaign_from_dict({"runs": 2, "seed": 1, "dt": 1e-3, "plant": fam,
                               "uncertainty": {"model": "paper", "scale": {"dist": "uniform", "low": 0.0,
                                                                           "high": 0.1}}})
    key, _ = D.plant_keys(spec, draw_run(spec, 0))
    unc = D.uncertainty_set(spec, key)
    pts = D.family_points(spec)
    errs = unc.plant_errors()
    assert len(errs) == 2 * len(pts) and unc.dA_radius == 0.0
    dirA = paper_uncertainty(0.1).dA
    assert any(np.array_equal(a, dirA) for a, _ in errs)                   # the design plant at scale 0.1
    preflight(spec)
    obs, _ = D.designs_for(spec, key, 0.02, "ismc", "adaptive")
    assert obs.parity is not None and obs.parity.channels == (1, 2)
    none = campaign_from_dict({"runs": 2, "seed": 1, "dt": 1e-3, "plant": fam, "uncertainty": {"model": "none"}})
    assert len(D.uncertainty_set(none, key).plant_errors()) == len(pts)


def test_auto_engine_is_the_lane_engine_unless_a_noisy_campaign_is_too_small_to_pay_its_compile():
    """engine = "auto": the lane engine (equal to the scalar one to rounding, noise included:
    test_campaign_engines) wherever its compile pays: noise-free, or from 1e8 simulated steps on."""
    from forklift_ftc.campaign.loader import AUTO_SIMD_STEPS

    noisy = {"seed": 1, "noise": {"sd": 0.001}, "controllers": ["ismc"], "horizon": 10.0, "dt": 1e-3}
    per_run = 2 * 10.0 / 1e-3
    assert campaign_from_dict({**noisy, "runs": 4}).engine == "scalar"
    assert campaign_from_dict({**noisy, "runs": int(AUTO_SIMD_STEPS / per_run) + 1}).engine == "simd"
    assert campaign_from_dict({**noisy, "runs": 4, "noise": {"sd": 0.0}}).engine == "simd"
    assert campaign_from_dict({**noisy, "runs": 4, "engine": "simd"}).engine == "simd"
