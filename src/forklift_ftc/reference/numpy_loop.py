"""The closed loop of theory §6 in plain NumPy, one equation per line (no numba).

This is the reference path of the compiled kernel: ``tests/test_reference.py`` checks that both
give the same trajectories, and ``benchmarks/bench.py`` times it (and wraps it in a
python-control ``NonlinearIOSystem``) as the performance baselines.  It supports the faults,
theta modes, dropout hold, latched detection and the ISMC of the kernel, from the corrected
measurement or from the observer's estimate (``state_source``, theory §5.8).
"""

from __future__ import annotations

import numpy as np

from ..design.calibration import decision_scale
from ..faults import Bias, Drift, Dropout, Gain, Noise, Saturation, Stuck
from ..models.discrete import increment_form
from ..sim.simulate import truth_increments


class NumpyLoop:
    """State and one-step update of a scenario's closed loop (or open loop).

    Parameters
    ----------
    scenario : Scenario
    observer : ObserverDesign
    controller : ControllerDesign or None
    """

    def __init__(self, scenario, observer, controller):
        self.scn, self.obs, self.ctrl = scenario, observer, controller
        pl = scenario.plant
        # truth and the observer's plant model in increment form (theory §6): x += dt (A_e x + B_e u)
        self.Ap, self.Bp = truth_increments(scenario)
        An, Bn = increment_form(pl.A, pl.B, scenario.dt, discretisation=scenario.discretisation)
        n_ = pl.n_states
        self.Ab = observer.aug.Ab.copy()
        self.Ab[:n_, :n_] = An
        self.Bb = observer.aug.Bb.copy()
        self.Bb[:n_] = Bn
        self.S = list(observer.monitored)
        self.aug = observer.aug
        q = len(self.S)
        self.noise = {id(f): f.samples(scenario.n_steps + 1) for f in scenario.faults if isinstance(f, Noise)}
        n, m, p = pl.n_states, pl.n_inputs, pl.n_sensors
        self.x, self.z, self.xh = np.zeros(n), np.zeros(p), np.zeros(n + p)
        self.rho = np.full(q, observer.rho0)
        self.xs, self.integ, self.sig_off = np.zeros(n), np.zeros(m), np.zeros(m)
        self.yhold = np.zeros(p)
        self.flags = np.zeros(q, dtype=bool)
        self.t_exceed = np.full(q, -1.0)
        self.flag_time = np.full(q, np.nan)
        self.corr = np.zeros(q, dtype=bool)
        self.initialised = False
        if controller is not None:
            c = controller
            self.SsAbk = c.surface_rate

    # --- signals --------------------------------------------------------------------------------
    def theta(self, t):
        th = self.scn.theta
        d = self.scn.plant.n_disturbances
        if th is None:
            return np.zeros(d)
        return th.values(t, d)

    def signal(self, t):
        m = self.scn.plant.n_inputs
        v = np.zeros(m)
        for s in self.scn.reference:
            if s.start <= t < s.end:
                v[s.channel] += s.value
        return v

    def measure(self, k, t, x, theta):
        """Faults act on c = C x, then + H theta (§2)."""
        pl = self.scn.plant
        c = pl.C @ x
        hth = pl.H @ theta
        rd = c.copy()
        for f in self.scn.faults:
            i = pl.sensor_index(f.sensor)
            wins = f.windows_ if isinstance(f, Bias) else [(f.start, f.end, None)]
            for t0, t1, val in wins:
                if not (t0 <= t < t1):
                    continue
                if isinstance(f, Gain):
                    rd[i] = f.gain * rd[i]
                elif isinstance(f, Stuck):
                    rd[i] = f.value
                elif isinstance(f, Bias):
                    rd[i] = rd[i] + val
                elif isinstance(f, Drift):
                    rd[i] = rd[i] + f.rate * (t - f.start)
                elif isinstance(f, Noise):
                    rd[i] = rd[i] + f.sd * self.noise[id(f)][k]
                elif isinstance(f, Dropout):
                    rd[i] = np.nan
                elif isinstance(f, Saturation):
                    rd[i] = np.clip(rd[i] + hth[i], -f.limit, f.limit) - hth[i]
        return rd + hth

    # --- one step ------------------------------------------------------------------------------
    def control(self, t, y_raw, theta):
        """Everything up to u (§6 order); returns (u, f_hat, r, e_y, s, nu, y_used)."""
        obs, S = self.obs, self.S
        pl = self.scn.plant
        n = pl.n_states
        invalid = np.isnan(y_raw)
        y = np.where(invalid, self.yhold, y_raw)                    # dropout hold
        self.yhold = y.copy()
        e_y = self.z - self.xh[n:]                                  # e_y = z - Cb xh
        s = obs.Dt @ e_y                                            # s = Dt e_y
        nu = self.rho * s / (np.abs(s) + obs.delta)                 # nu_i = rho_i s_i/(|s_i| + delta)
        f_hat = nu + (obs.Wf @ e_y if obs.fhat_mode == "full" else 0.0)   # §4.5
        if obs.theta_mode == 1:
            f_hat = f_hat - pl.H[S] @ theta
        for i in range(len(S)):                                     # latched flags (§4.6)
            if self.flags[i]:
                continue
            if invalid[S[i]]:
                self.flags[i], self.flag_time[i] = True, t
            elif abs(f_hat[i]) > obs.J * decision_scale(obs):   # calibrated scale, theory §4.14
                if self.t_exceed[i] < 0:
                    self.t_exceed[i] = t
                if t - self.t_exceed[i] >= obs.T_d - 1e-9 * self.scn.dt:
                    self.flags[i], self.flag_time[i] = True, t
            else:
                self.t_exceed[i] = -1.0
        c = self.ctrl
        if c is None:
            u = self.signal(t)
            return u, f_hat, u, e_y, s, nu, y
        after = c.variant != "noftc" and t >= c.T_r
        corr = self.flags & after
        changed = (not self.initialised) or np.any(corr != self.corr)
        self.corr = corr
        ym = y - (pl.H @ theta if obs.theta_mode != 2 else 0.0)
        ym = ym.copy()
        for i in range(len(S)):
            if not corr[i]:
                continue
            if c.corrected_sensor == "output_estimate":
                ym[S[i]] = pl.C[S[i]] @ self.xh[:n]                 # the corrected sensor reads c_i x_hat (5.1)
            else:
                ym[S[i]] -= f_hat[i]                                # x_c = C^-1 (y_m - sum e_S f_hat)
        x_c = self.xh[:n].copy() if c.state_source == "estimate" else c.Cinv @ ym   # §5.8 / §5.1
        e_t = x_c - self.xs
        r = self.signal(t)
        if changed:                                                 # bumpless re-initialisation
            self.sig_off = c.Ss @ e_t
            self.integ = np.zeros_like(self.integ)
            self.initialised = True
        sigma = c.Ss @ e_t - self.sig_off - self.integ
        gain = c.tau + c.kappa_th + ((c.k_f * np.linalg.norm(f_hat) + c.kappa_f) if after else 0.0)
        u = -c.K0 @ x_c - c.K @ e_t + c.N0 @ r                       # u_eq (eq. 32)
        den = np.linalg.norm(sigma) + c.sigma0
        if c.variant != "smc" and den > 0:
            u = u - c.SsB_inv @ (gain * sigma / den)                # u_sw (eqs 33-35)
        self._e_t = e_t
        return u, f_hat, r, e_y, s, nu, y

    def update(self, dt, u, r, e_y, s, nu, y, theta):
        """Forward-Euler update of every state (§6)."""
        obs, aug = self.obs, self.aug
        if self.ctrl is not None:
            c = self.ctrl
            self.integ = self.integ + dt * (self.SsAbk @ self._e_t)
            self.xs = self.xs + dt * (c.As @ self.xs + c.Bs @ r)
        dxh = self.Ab @ self.xh + self.Bb @ u + obs.L @ e_y + aug.Fb @ nu
        if obs.theta_mode == 0:
            dxh = dxh + aug.Hb @ theta
        self.xh = self.xh + dt * dxh
        a = np.abs(s)
        sw = np.tanh((a - obs.lam) / obs.eps_l) if obs.eps_l > 0 else np.sign(a - obs.lam)
        self.rho = np.clip(self.rho + dt * obs.eta * a * sw, obs.rho_min, obs.rho_max)
        self.z = self.z + dt * aug.a_f * (y - self.z)
        self.x = self.x + dt * (self.Ap @ self.x + self.Bp @ u)

    def step(self, k):
        """One whole step at t = k dt; returns (t, x before the update, u, f_hat)."""
        dt = self.scn.dt
        t = k * dt
        th = self.theta(t)
        x = self.x.copy()
        y_raw = self.measure(k, t, self.x, th)
        u, f_hat, r, e_y, s, nu, y = self.control(t, y_raw, th)
        self.update(dt, u, r, e_y, s, nu, y, th)
        return t, x, u, f_hat

    def run(self, k1):
        """Steps 0..k1-1; returns arrays t (K,), x (K, n), u (K, m), f_hat (K, q)."""
        out = [self.step(k) for k in range(k1)]
        return (np.array([o[0] for o in out]), np.array([o[1] for o in out]), np.array([o[2] for o in out]),
                np.array([o[3] for o in out]))
