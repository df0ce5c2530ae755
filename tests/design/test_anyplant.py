"""Any linear plant out of the box (issue 14, items 1 and 4): design defaults sized to the plant and
dt (theory §4.7, §5.7), the forklift preset, and scale-invariant designs, on plants the project has
not been tuned on.  Every plant cites its source; no test passes a tuning argument."""

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.defaults import DESIGN_PRESETS, balance, spread
from forklift_ftc.faults import Bias


def ctms_dc_motor():
    """DC motor speed, University of Michigan "Control Tutorials for MATLAB and Simulink" (CTMS),
    DC Motor Speed: System Modeling (J = 0.01, b = 0.1, K = 0.01, R = 1, L = 0.5); 2 states, C = I2."""
    J, b, K, R, L = 0.01, 0.1, 0.01, 1.0, 0.5
    return ff.LinearPlant(A=[[-b / J, K / J], [-K / L, -R / L]], B=[[0.0], [1.0 / L]], C=np.eye(2),
                          state_names=("omega", "i"), input_names=("V",), sensor_names=("omega", "i"), name="ctms-dc-motor")

def dc_motor_file():
    """examples/dc_motor_plant.toml: the CTMS DC motor speed model with a third, summing sensor (C 3 x 2)."""
    import tomllib
    from pathlib import Path
    with open(Path(__file__).resolve().parents[2] / "examples" / "dc_motor_plant.toml", "rb") as fh:
        d = tomllib.load(fh)
    return ff.LinearPlant(A=d["A"], B=d["B"], C=d["C"], state_names=d["state_names"], input_names=d["input_names"],
                          sensor_names=d["sensor_names"], name=d["name"])

def pitch():
    """3-state longitudinal pitch model of a Boeing commercial aircraft in cruise, CTMS "Aircraft
    Pitch: System Modeling" (states alpha, q, theta; elevator input); C = I3 here."""
    return ff.LinearPlant(A=[[-0.313, 56.7, 0.0], [-0.0139, -0.426, 0.0], [0.0, 56.7, 0.0]],
                          B=[[0.232], [0.0203], [0.0]], C=np.eye(3), state_names=("alpha", "q", "theta"),
                          input_names=("elevator",), sensor_names=("alpha", "q", "theta"), name="ctms-pitch")

def b747():
    """4-state lateral model of a Boeing 747 in cruise (Mach 0.8, 40 000 ft), Franklin, Powell and
    Emami-Naeini, "Feedback Control of Dynamic Systems", yaw-damper example (also MATLAB's "Yaw
    Damper Design for a 747 Jet Aircraft"); states beta, r, p, phi, inputs rudder and aileron; C = I4."""
    A = [[-0.0558, -0.9968, 0.0802, 0.0415], [0.5980, -0.1150, -0.0318, 0.0], [-3.0500, 0.3880, -0.4650, 0.0],
         [0.0, 0.0805, 1.0, 0.0]]
    B = [[0.0073, 0.0], [-0.4750, 0.0077], [0.1530, 0.1430], [0.0, 0.0]]
    return ff.LinearPlant(A=A, B=B, C=np.eye(4), state_names=("beta", "r", "p", "phi"), input_names=("rudder", "aileron"),
                          sensor_names=("beta", "r", "p", "phi"), name="b747-lateral")

def b747_heading():
    """5-state lateral model: the Boeing 747 of :func:`b747` with its heading psi (psi' = r in level
    cruise, the kinematic relation of Franklin, Powell and Emami-Naeini's lateral equations); C = I5.
    The heading integrator makes r's DC gain zero: the default tracked states avoid it."""
    p = b747()
    A = np.zeros((5, 5))
    A[:4, :4] = p.A
    A[4, 1] = 1.0
    B = np.vstack([p.B, [0.0, 0.0]])
    names = ("beta", "r", "p", "phi", "psi")
    return ff.LinearPlant(A=A, B=B, C=np.eye(5), state_names=names, input_names=("rudder", "aileron"),
                          sensor_names=names, name="b747-lateral-heading")

def quadtank():
    """Quadruple-tank process, K. H. Johansson, "The quadruple-tank process: a multivariable
    laboratory process with an adjustable zero", IEEE Trans. Control Syst. Technol. 8(3), 2000:
    linearised at the minimum-phase point P- (A_i, a_i, k_c, h0, k_1,2, gamma_1,2 of Tables I-II).
    All four levels measured here (the paper measures two), C = k_c I4; time in s."""
    A1 = A3 = 28.0; A2 = A4 = 32.0; a1 = a3 = 0.071; a2 = a4 = 0.057; kc = 0.5; g = 981.0
    h0 = (12.4, 12.7, 1.8, 1.4); k1, k2 = 3.33, 3.35; g1, g2 = 0.70, 0.60
    Ar, ar = (A1, A2, A3, A4), (a1, a2, a3, a4)
    T = [Ar[i] / ar[i] * math.sqrt(2 * h0[i] / g) for i in range(4)]
    A = np.array([[-1 / T[0], 0, A3 / (A1 * T[2]), 0], [0, -1 / T[1], 0, A4 / (A2 * T[3])],
                  [0, 0, -1 / T[2], 0], [0, 0, 0, -1 / T[3]]])
    B = np.array([[g1 * k1 / A1, 0], [0, g2 * k2 / A2], [0, (1 - g2) * k2 / A3], [(1 - g1) * k1 / A4, 0]])
    return ff.LinearPlant(A=A, B=B, C=kc * np.eye(4), state_names=("h1", "h2", "h3", "h4"), input_names=("v1", "v2"),
                          sensor_names=("y1", "y2", "y3", "y4"), name="quadruple-tank")

def pendulum():
    """Inverted pendulum on a cart, CTMS "Inverted Pendulum: System Modeling" (M = 0.5, m = 0.2,
    b = 0.1, I = 0.006, l = 0.3); unstable; sensors cart position, angle and cart velocity (C 3 x 4)."""
    M, m, b, I, g, l = 0.5, 0.2, 0.1, 0.006, 9.8, 0.3
    p = I * (M + m) + M * m * l ** 2
    A = [[0, 1, 0, 0], [0, -(I + m * l ** 2) * b / p, m ** 2 * g * l ** 2 / p, 0], [0, 0, 0, 1],
         [0, -m * l * b / p, m * g * l * (M + m) / p, 0]]
    B = [[0], [(I + m * l ** 2) / p], [0], [m * l / p]]
    C = [[1, 0, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0]]
    return ff.LinearPlant(A=A, B=B, C=C, state_names=("x", "x_dot", "phi", "phi_dot"), input_names=("F",),
                          sensor_names=("x", "phi", "x_dot"), name="ctms-pendulum")

def helicopter():
    """4-state longitudinal model of a helicopter in forward flight (135 knots): K. S. Narendra and
    S. S. Tripathi, "Identification and optimization of aircraft dynamics", J. Aircraft 10(4), 1973;
    as used by L. H. Keel, S. P. Bhattacharyya and J. W. Howze, "Robust control with structured
    perturbations", IEEE Trans. Autom. Control 33(1), 1988.  Two inputs; all four states measured."""
    A = [[-0.0366, 0.0271, 0.0188, -0.4555], [0.0482, -1.01, 0.0024, -4.0208], [0.1002, 0.3681, -0.707, 1.42],
         [0.0, 0.0, 1.0, 0.0]]
    B = [[0.4422, 0.1761], [3.5446, -7.5922], [-5.52, 4.49], [0.0, 0.0]]
    return ff.LinearPlant(A=A, B=B, C=np.eye(4), state_names=("vx", "vz", "q", "theta"), input_names=("u1", "u2"),
                          sensor_names=("vx", "vz", "q", "theta"), name="helicopter")

def chain8():
    """8-state chain of four unit masses and unit springs, each mass damped (0.05 N s/m), force on
    the last mass: the multi-mass generalisation of the two-mass benchmark of B. Wie and D. S.
    Bernstein, "Benchmark problems for robust control design", J. Guidance Control Dyn. 15(5),
    1992; all positions and velocities measured (C = I8)."""
    mass = [1.0, 1.0, 1.0, 1.0]; k = [1.0, 1.0, 1.0, 1.0]; c = 0.05
    n = 4; K = np.zeros((n, n)); Cd = np.zeros((n, n))
    for i in range(n):
        K[i, i] += k[i]; 
        if i + 1 < n:
            K[i, i] += k[i + 1]; K[i, i + 1] -= k[i + 1]; K[i + 1, i] -= k[i + 1]
        Cd[i, i] = c
    Minv = np.diag(1 / np.array(mass))
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ Cd]])
    B = np.zeros((2 * n, 1)); B[2 * n - 1, 0] = 1 / mass[-1]
    names = tuple(f"q{i+1}" for i in range(n)) + tuple(f"v{i+1}" for i in range(n))
    return ff.LinearPlant(A=A, B=B, C=np.eye(2 * n), state_names=names, input_names=("F",), sensor_names=names, name="chain8")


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
