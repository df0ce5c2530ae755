"""Simulation (theory §4-§6, §8): determinism of split and decimated runs, fault reconstruction
in closed and open loop (also on a second plant), the S1 run and its baseline, divergence
handling, the dataframe and plot of a run, and the pure-Python kernel.  The paper scenarios S1-S3
against theory §8: tests/paper/test_scenarios.py.

All runs use dt = 1e-3 (theory §8: S1-S3 numbers change by <= 1e-4 / 0.01 s against 1e-4).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.faults import Bias

from tests.helpers import DT, MON, RUN_FIELDS, assert_same_run, paper_case

STATE_FIELDS = ("x", "z", "xh", "rho", "xs", "integ", "sig_off", "yhold", "dstate")


def concat(*runs):
    """The fields of consecutive pieces of one run, joined."""
    return {name: np.concatenate([getattr(r, name) for r in runs]) for name in RUN_FIELDS}


# ----------------------------------------------------------------------------------------------
# determinism: split runs and decimation
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["S1", "S5", "S6"])
def test_split_run_equals_whole_run(name):
    scn = paper_case(name)
    whole = ff.simulate(scn)
    a = ff.simulate(scn, t_end=7.0)
    assert a.t[-1] == pytest.approx(7.0 - DT) and a.final_state.k == 7000
    # across the FTC switch-on at T_r = 8 s (and the S6 dropout at 9 s)
    b = ff.simulate(scn, t_end=8.3, initial_state=a.final_state)
    c = ff.simulate(scn, initial_state=b.final_state)
    assert whole.status == a.status == b.status == c.status == "ok"
    assert_same_run(concat(a, b, c), whole)
    np.testing.assert_array_equal(c.flag_times, whole.flag_times)
    for k in STATE_FIELDS:
        np.testing.assert_allclose(c.final_state.view(k), whole.final_state.view(k), rtol=0, atol=1e-12)
    assert c.final_state.k == whole.final_state.k == scn.n_steps
    # two halves only
    d = ff.simulate(scn, initial_state=a.final_state)
    assert_same_run(concat(a, d), whole)


def test_initial_state_is_not_consumed():
    scn = paper_case("S1", horizon=3.0)
    a = ff.simulate(scn, t_end=1.5)
    snapshot = {k: a.final_state.view(k) for k in STATE_FIELDS}
    b1 = ff.simulate(scn, initial_state=a.final_state)
    b2 = ff.simulate(scn, initial_state=a.final_state)
    assert_same_run(b1, b2, atol=0)
    for k in STATE_FIELDS:
        np.testing.assert_array_equal(a.final_state.view(k), snapshot[k])


def test_log_every_is_exact_decimation(s1_runs):
    full, _ = s1_runs
    scn = full.scenario
    dec = ff.simulate(scn, log_every=10)
    assert dec.log_every == 10 and len(dec.t) == scn.n_steps // 10
    for name in RUN_FIELDS:
        np.testing.assert_array_equal(getattr(dec, name), getattr(full, name)[::10], err_msg=name)
    np.testing.assert_array_equal(dec.flag_times, full.flag_times)   # exact even with decimation


def test_log_every_with_split_off_the_grid(s1_runs):
    full, _ = s1_runs
    scn = full.scenario
    a = ff.simulate(scn, log_every=10, t_end=7.0037)      # stops at step 7004, not a multiple of 10
    b = ff.simulate(scn, log_every=10, initial_state=a.final_state)
    assert a.final_state.k == 7004
    joined = concat(a, b)
    for name in RUN_FIELDS:
        np.testing.assert_array_equal(joined[name], getattr(full, name)[::10], err_msg=name)


# ----------------------------------------------------------------------------------------------
# reconstruction of constant faults, closed loop, exact model
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bias_runs(paper):
    """Constant bias 0.1 on p from 1 s, exact model (no dA, dB), theta on, FTC off."""
    out = {}
    for mode in ("full", "nu"):
        scn = ff.Scenario(plant=paper, faults=(Bias("p", 0.1, start=1.0),), monitored=MON, dt=DT, horizon=10.0,
                          uncertainty=None, reference=(ff.Step(2.0, 16.0, 0.1),), T_r=math.inf,
                          observer_options={"fhat_mode": mode})
        out[mode] = ff.simulate(scn)
    return out


def test_constant_bias_reconstructed(bias_runs):
    res = bias_runs["full"]
    assert res.status == "ok"
    late = res.t >= 6.0
    fh = res.f_hat[late]
    assert np.abs(fh[:, 1] - 0.1).max() <= 0.01 * 0.1          # within 1 % of the bias
    assert np.abs(fh[:, [0, 2]]).max() < 1e-6                   # healthy channels: no false estimate
    # detection of p only; theory §4.6: |f_hat| > J for T_d
    assert np.isnan(res.flag_times[[0, 2]]).all()
    assert 1.0 < res.flag_times[1] < 1.1


def test_small_bias_reconstructed_with_dA_dB_off(paper):
    scn = ff.Scenario(plant=paper, faults=(Bias("delta", 0.03, start=1.0),), monitored=MON, dt=DT, horizon=6.0,
                      uncertainty=None, reference=(ff.Step(2.0, 16.0, 0.1),))
    res = ff.simulate(scn)
    late = res.t >= 4.0
    assert np.abs(res.f_hat[late, 2] - 0.03).max() <= 0.01 * 0.03


def test_adaptive_gain_settles_on_the_band(bias_runs):
    """Plestan law (theory §4.4): rho is stationary only where |s| = lambda; rho settles below
    |f|(1 + delta/lambda) (the 'about' value of theory §4.4, reached when nu carries all of f)."""
    res = bias_runs["full"]
    obs = res.observer
    late = res.t >= 6.0
    rho, nu = res.rho[late, 1], res.nu[late, 1]
    assert np.ptp(rho) < 1e-6                                  # stationary
    s = obs.delta * np.abs(nu) / (rho - np.abs(nu))            # invert nu = rho s / (|s| + delta)
    np.testing.assert_allclose(s, obs.lam, rtol=0.02)
    assert 0.1 < rho[-1] <= 0.1 * (1 + obs.delta / obs.lam)


def test_fhat_nu_mode_has_boundary_layer_bias(bias_runs):
    # theory §4.5: f_hat = nu alone leaves a bias of about kappa * lambda / a_f = 0.025
    res = bias_runs["nu"]
    obs = res.observer
    late = res.t >= 6.0
    bias = np.mean(res.f_hat[late, 1] - 0.1)
    expected = obs.kappa * obs.lam / obs.aug.a_f
    assert expected == pytest.approx(0.025)
    assert abs(bias) == pytest.approx(expected, rel=0.05)
    full_err = np.abs(bias_runs["full"].f_hat[late, 1] - 0.1).max()
    assert full_err < 0.1 * abs(bias)


def test_fhat_nu_mode_worse_on_S1(s1_runs):
    full, base = s1_runs
    nu = ff.simulate(paper_case("S1", observer_options={"fhat_mode": "nu"}))
    assert nu.observer.fhat_mode == "nu"
    m_full = ff.evaluate(full, base).windows[0]["rms_error"]
    m_nu = ff.evaluate(nu, ff.simulate(nu.scenario.fault_free())).windows[0]["rms_error"]
    # theory §8 sensitivity: f_hat = nu gives 0.027 in S1 against 0.0066
    assert m_nu > 0.02
    assert m_nu > 3 * m_full


# ----------------------------------------------------------------------------------------------
# open-loop observer on second plants from the literature
# ----------------------------------------------------------------------------------------------

def dc_motor():
    """DC motor speed model, University of Michigan "Control Tutorials for MATLAB and Simulink"
    (CTMS), DC Motor Speed: System Modeling: J = 0.01 kg m^2, b = 0.1 N m s, K = 0.01 V s/rad
    (= N m/A), R = 1 ohm, L = 0.5 H; states [omega, i], input V; both speed and current measured."""
    J, b, K, R, L = 0.01, 0.1, 0.01, 1.0, 0.5
    return ff.LinearPlant(A=[[-b / J, K / J], [-K / L, -R / L]], B=[[0.0], [1.0 / L]], C=np.eye(2),
                          state_names=("omega", "i"), input_names=("V",), sensor_names=("omega", "i"),
                          name="ctms-dc-motor")


def aircraft_pitch():
    """Longitudinal pitch model of a Boeing commercial aircraft in cruise, CTMS "Aircraft Pitch:
    System Modeling": states [alpha, q, theta], input elevator deflection; C = I3 here."""
    return ff.LinearPlant(A=[[-0.313, 56.7, 0.0], [-0.0139, -0.426, 0.0], [0.0, 56.7, 0.0]],
                          B=[[0.232], [0.0203], [0.0]], C=np.eye(3), state_names=("alpha", "q", "theta"),
                          input_names=("elevator",), sensor_names=("alpha", "q", "theta"), name="ctms-pitch")


@pytest.mark.parametrize("make, sensor, poles, bias, u", [
    (dc_motor, "omega", (-8.0, -9.0), 0.05, 1.0),
    (aircraft_pitch, "q", (-4.0, -5.0, -6.0), 0.03, 0.01),
])
def test_open_loop_observer_on_second_plant(make, sensor, poles, bias, u):
    plant = make()
    obs = ff.design_observer(plant, [sensor], dt=DT, poles=poles)
    assert obs.report.passed
    Ao = obs.aug.Ab - obs.L @ obs.aug.Cb
    want = list(poles) + [-obs.kappa] * plant.n_sensors
    got = np.sort_complex(np.linalg.eigvals(Ao))
    np.testing.assert_allclose(got, np.sort_complex(np.array(want, dtype=complex)), atol=1e-6 * 50)
    scn = ff.Scenario(plant=plant, faults=(Bias(sensor, bias, start=1.0),), monitored=(sensor,), dt=DT,
                      horizon=6.0, theta=None, controller=None, reference=(ff.Step(0.0, math.inf, u),),
                      observer_options={"poles": poles})
    res = ff.simulate(scn)
    assert res.status == "ok" and res.controller is None
    np.testing.assert_allclose(res.u[:, 0], u)                  # open loop: the input is the reference
    assert np.abs(res.x).max() > 0                              # the plant was excited
    late = res.t >= 4.0
    assert np.abs(res.f_hat[late, 0] - bias).max() <= 0.02 * bias
    before = res.t < 1.0
    assert np.abs(res.f_hat[before, 0]).max() < 0.1 * bias      # no false estimate before onset
    assert 1.0 < res.flag_times[0] < 1.2


# ----------------------------------------------------------------------------------------------
# the S1 run and its baseline (paper S1-S3 against theory §8: tests/paper/test_scenarios.py)
# ----------------------------------------------------------------------------------------------

def test_fault_free_baseline(s1_runs):
    _, base = s1_runs
    assert base.scenario.faults == () and base.controller.variant == "noftc"
    assert np.isnan(base.flag_times).all()
    assert np.abs(base.f).max() <= 1e-15
    # theory §4.6: false-estimate level from the model uncertainty stays below J
    assert np.abs(base.f_hat).max() < base.observer.J


def test_reference_signal_and_model(s1_runs):
    res, _ = s1_runs
    on = (res.t >= 2.0) & (res.t < 16.0)
    np.testing.assert_array_equal(res.r[on, 0], 0.1)
    np.testing.assert_array_equal(res.r[~on, 0], 0.0)
    # reference model has unit DC gain to delta (theory §5.2): settled at 16 s
    k = np.searchsorted(res.t, 16.0 - DT)
    assert res.xs[k, 4] == pytest.approx(0.1, abs=1e-4)
    assert np.abs(res.xs[:int(2.0 / DT)]).max() == 0


def test_explicit_designs_equal_default_designs(s1_runs):
    res, _ = s1_runs
    scn = res.scenario
    obs = ff.design_observer(scn.plant, scn.monitored, dt=scn.dt)
    ctrl = ff.design_controller(scn.plant, monitored=scn.monitored, T_r=scn.T_r)
    again = ff.simulate(scn, observer=obs, controller=ctrl)
    assert_same_run(res, again, atol=0)


def test_simulate_refuses_a_controller_designed_for_another_run(s1_runs):
    """One source of truth: the scenario's T_r and variant must be the design's (refused before any step)."""
    res, _ = s1_runs
    scn = res.scenario
    obs = ff.design_observer(scn.plant, scn.monitored, dt=scn.dt)
    ctrl = ff.design_controller(scn.plant, monitored=scn.monitored, T_r=scn.T_r)
    with pytest.raises(ff.ParameterError, match=r"designed with T_r = 8.0 s, scenario .* has T_r = 5.0 s"):
        ff.simulate(scn.replace(T_r=5.0), observer=obs, controller=ctrl)
    with pytest.raises(ff.ParameterError, match=r"designed as variant 'ismc', scenario .* runs 'smc'"):
        ff.simulate(scn.replace(controller="smc"), observer=obs, controller=ctrl)
    with pytest.raises(ff.ParameterError, match="variant 'smc'"):
        ff.simulate_batch([scn], observers=[obs], controllers=[ctrl.with_variant("smc")])
    # "noftc" never switches, so its T_r does not matter
    ff.simulate(scn.fault_free().replace(T_r=5.0), observer=obs, controller=ctrl.with_variant("noftc"), t_end=0.01)


# ----------------------------------------------------------------------------------------------
# divergence, dataframe
# ----------------------------------------------------------------------------------------------

def test_diverging_run_reports_status(paper):
    # printed A has the unstable mode +0.625; open loop with a huge input it leaves +-1e6
    scn = ff.Scenario(plant=paper, monitored=MON, dt=DT, horizon=20.0, controller=None, theta=None,
                      reference=(ff.Step(0.0, math.inf, 1e3),))
    res = ff.simulate(scn)
    assert res.status == "diverged"
    assert len(res.t) < scn.n_steps and res.t[-1] < scn.horizon
    assert res.final_state.k == len(res.t)
    assert np.all(np.isfinite(res.x))


def test_to_dataframe_columns(s1_runs):
    res, _ = s1_runs
    df = res.to_dataframe()
    names = res.scenario.plant.sensor_names
    expected = ([f"x_{s}" for s in names] + [f"y_{s}" for s in names] + [f"f_{s}" for s in names]
                + [f"{k}_{s}" for k in ("fhat", "flag", "rho") for s in MON] + ["u_u", "r_u"])
    assert set(expected) <= set(df.columns)
    assert len(df) == len(res.t) and df.index.name == "t"
    np.testing.assert_array_equal(df.index.to_numpy(), res.t)
    np.testing.assert_array_equal(df["fhat_gamma"].to_numpy(), res.f_hat[:, 0])
    np.testing.assert_array_equal(df["x_delta"].to_numpy(), res.x[:, 4])
    assert df["flag_gamma"].dtype == bool and df["flag_gamma"].iloc[-1] and not df["flag_p"].any()


# ----------------------------------------------------------------------------------------------
# the same kernel as plain Python
# ----------------------------------------------------------------------------------------------

SCENARIO_CODE = textwrap.dedent("""
    import numpy as np
    import forklift_ftc as ff
    from forklift_ftc.faults import Stuck, Noise, Dropout, Bias
    scn = ff.paper.paper_scenario("S1", dt=1e-3, horizon=1.0, T_r=0.6, reference=(ff.Step(0.05, 16.0, 0.1),),
                            faults=(Stuck("gamma", value=0.05, start=0.3), Noise("p", sd=0.005, start=0.2, seed=3),
                                    Dropout("delta", start=0.5, end=0.55), Bias("delta", 0.05, start=0.7)))
    res = ff.simulate(scn)
    FIELDS = ("x", "y", "f", "f_hat", "flags", "rho", "u", "r", "xs", "sigma", "nu")
    packed = np.hstack([res.t[:, None]] + [getattr(res, k) for k in FIELDS])
""")


@pytest.mark.slow
def test_numba_disabled_kernel_matches_compiled(tmp_path):
    out = tmp_path / "nojit.npy"
    code = SCENARIO_CODE + textwrap.dedent(f"""
        import numba
        from forklift_ftc.runtime import kernel
        assert numba.config.DISABLE_JIT and not hasattr(kernel.run, "py_func"), "JIT still on"
        np.save({str(out)!r}, packed)
        np.save({str(tmp_path / 'flag_times.npy')!r}, res.flag_times)
        print(res.status)
    """)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "ok"
    ns: dict = {}
    exec(SCENARIO_CODE, ns)
    compiled = ns["packed"]
    py = np.load(out)
    assert py.shape == compiled.shape and py.shape[0] == 1000
    assert ns["res"].flag_times[0] > 0.3 and ns["res"].flag_times[2] == pytest.approx(0.5)
    np.testing.assert_allclose(py, compiled, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_array_equal(np.load(tmp_path / "flag_times.npy"), ns["res"].flag_times)


def test_simresult_plot_returns_a_figure():
    res = ff.simulate(paper_case("S2", horizon=6.0), log_every=10)
    fig = res.plot(title="S2")
    assert len(fig.axes) == 6 and fig._suptitle.get_text() == "S2"
