"""Where a log's sensor noise reaches the reconstruction f_hat (theory §4.13, docs/field_logs.md).

    python scripts/noise_paths.py [--scenario S2] [--rates 1000,100] [--sd 0.001]

For the default design of a log (``design_for_log``, the robust gain with the input directions
weighted) and for the scenario's pole-placed gain, at each rate: a seeded noise-only replay (20 s,
the first fifth dropped) with white noise of sd ``--sd`` on every sensor, then on one sensor at a
time, printing the sd of the raw f_hat (no decision smoothing) per monitored channel, split into
the injection ``nu`` and the term ``Wf e_y``.  Beside each healthy sensor: the prediction
``|Wf[i, h]| sd s_z``, with ``s_z = a_f dt / sqrt(1 - (1 - kappa dt)^2)`` the sd of the healthy
filtered-output error that white noise of unit sd drives (the filter error decays at kappa; the
Wf columns of the healthy sensors are ``-C_S Lo``, theory §4.5).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from forklift_ftc.design.observer import design_observer
from forklift_ftc.design.options import ObserverOptions
from forklift_ftc.models.discrete import increment_form, input_increments
from forklift_ftc.paper.scenarios import paper_scenario
from forklift_ftc.runtime import kernel as K
from forklift_ftc.runtime.layout import initial_state, make_layout, pack_parameters, record_columns
from forklift_ftc.sim.diagnose import design_for_log


def replay(obs, Y):
    """``(f_hat, nu)`` (K, q) of ``obs`` (no relation, no smoothing) on readings ``Y`` with zero input."""
    plant = obs.plant
    n, m, p, q, d = plant.n_states, plant.n_inputs, plant.n_sensors, len(obs.monitored), plant.n_disturbances
    dt = obs.dt
    An, _ = increment_form(plant.A, plant.B, dt, discretisation="zoh")
    W_in = input_increments(plant.A, plant.B, dt, np.zeros((Y.shape[0], m)), hold="zoh")
    lay = make_layout(n=n, m=n, p=p, q=q, d=d, nf=0, ns=0, nn=0, monitored=list(obs.monitored))
    P = pack_parameters(lay, Ap=An, Bp=np.eye(n), An=An, Bn=np.eye(n), plant=plant, theta_table=np.zeros((d, 4)),
                        observer=obs, controller=None, sig_tab=np.zeros((0, 4)), ftab=np.zeros((0, 6)), dt=dt,
                        parity_input=None)
    X, W = initial_state(lay, obs.rho0), np.zeros(lay.nW)
    cols = record_columns(n, n, p, q)
    rec = np.full((Y.shape[0], cols["_width"]), np.nan)
    rows = K.replay(0, dt, np.ascontiguousarray(Y), np.ascontiguousarray(W_in), np.zeros(Y.shape[0]), X, P, lay.I,
                    W, 1, rec, 0)
    return rec[:rows, cols["f_hat"]], rec[:rows, cols["nu"]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="S2")
    ap.add_argument("--rates", default="1000,100")
    ap.add_argument("--sd", type=float, default=1e-3)
    a = ap.parse_args(argv)
    scn = paper_scenario(a.scenario)
    plant = scn.plant
    fmt = lambda v: "[" + ", ".join(f"{x:.5f}" for x in v) + "]"   # noqa: E731
    for rate in (int(r) for r in a.rates.split(",")):
        dt = 1.0 / rate
        log_obs, rep = design_for_log(plant, scn.monitored, dt=dt, observer_options=scn.observer_options,
                                      noise_sd=a.sd)
        placed = design_observer(plant, scn.monitored, dt=dt, **ObserverOptions.build(scn.observer_options).to_dict())
        for label, obs in (("log design: " + rep["gain"], log_obs), ("pole-placed gain", placed)):
            obs = dataclasses.replace(obs, parity=None, decision_eps=None)
            healthy = list(obs.aug.healthy)
            s_z = obs.aug.a_f * dt / math.sqrt(1.0 - (1.0 - obs.kappa * dt) ** 2)
            k = max(4000, int(round(20.0 / dt)))
            base = np.random.default_rng(0).standard_normal((k, plant.n_sensors)) * a.sd
            keep = slice(k // 5, None)
            f, nu = replay(obs, base)
            print(f"{a.scenario} {rate} Hz, {label}; ||L|| {np.linalg.norm(obs.L, 2):.0f}; channels "
                  f"{list(obs.monitored_names)}")
            print(f"  every sensor sd {a.sd:g}: f_hat sd {fmt(f[keep].std(0))}  nu {fmt(nu[keep].std(0))}  "
                  f"Wf e_y {fmt((f - nu)[keep].std(0))}")
            for j, name in enumerate(plant.sensor_names):
                Yj = np.zeros_like(base)
                Yj[:, j] = base[:, j]
                f, nu = replay(obs, Yj)
                pred = f"  predicted |Wf[:, {name}]| sd s_z {fmt(np.abs(obs.Wf[:, j]) * a.sd * s_z)}" if j in healthy else ""
                print(f"  noise on {name:10s}: f_hat sd {fmt(f[keep].std(0))}  nu {fmt(nu[keep].std(0))}  "
                      f"Wf e_y {fmt((f - nu)[keep].std(0))}{pred}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
