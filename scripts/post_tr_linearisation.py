"""The loop after T_r linearised through the step's one definition (docs/any_plant.md, "A lead, not
built"): the local spectral radius of one kernel step at the origin, with the monitored sensor's
flag latched, FTC on, the sensor read as ``g y`` and the injection amplitude ``rho`` held at a value.

The Jacobian is taken by central differences (``EPS`` = 1e-7, inside every boundary layer at the
origin) over the loop's states: plant ``x``, output filter ``z``, observer ``xh``, reference model
``xs`` and the surface integral; ``rho`` (held), the flags and the other discrete states are left
out.  A radius above 1 is a loop that leaves the origin; below 1, one that returns.

    python scripts/post_tr_linearisation.py --seed 12 --plant random-12-22 --sensor y8
    python scripts/post_tr_linearisation.py --forklift            # S1's design, each monitored sensor
"""

from __future__ import annotations

import argparse
import dataclasses
import warnings

import numpy as np

import forklift_ftc as ff
from forklift_ftc.faults import Gain
from forklift_ftc.runtime import kernel as K
from forklift_ftc.runtime import schema as S
from forklift_ftc.runtime.layout import initial_state, record_columns
from forklift_ftc.sim.scenario import Scenario
from forklift_ftc.sim.simulate import pack_run

EPS = 1e-7
GAINS = (0.0, 0.5, 1.0, 1.5, 2.0)
LOOP_STATES = ("x", "z", "xh", "xs", "integ")


def post_tr_radius(plant, observer, controller, sensor: str, g: float, rho: float) -> float:
    """Spectral radius of the step's Jacobian at the origin after T_r (module text)."""
    s = plant.sensor_index(sensor)
    dt = observer.dt
    faults = (Gain(plant.sensor_names[s], gain=g, start=0.0),) if g != 1.0 else ()
    scn = Scenario(plant=plant, faults=faults, monitored=tuple(observer.monitored_names), dt=dt, horizon=10 * dt,
                   theta=None, T_r=0.0, reference=())
    spec = pack_run(scn, observer, dataclasses.replace(controller, T_r=0.0), nf=1)
    lay, P = spec.layout, spec.P
    X0 = initial_state(lay, observer.rho0)
    X0[lay.X_slices["rho"]] = rho
    q = len(observer.monitored)
    ds, o = S.dstate_slices(q), lay.X_slices["dstate"].start
    j = list(observer.monitored).index(s)
    for block, value in (("flag", 1.0), ("flag_time", 0.0), ("ftc", 1.0)):
        X0[o + ds[block].start + j] = value
    X0[o + ds["init"].start] = 1.0
    idx = np.concatenate([np.arange(lay.X_slices[b].start, lay.X_slices[b].stop) for b in LOOP_STATES])
    rec = np.zeros((1, record_columns(*(lay.dims[k] for k in ("n", "m", "p", "q")))["_width"]))
    noise = np.zeros((1, max(1, lay.dims["nn"])))
    k0 = 10

    def step(X):
        X = X.copy()
        K.run(k0, k0 + 1, dt, X, P, lay.I, np.zeros(lay.nW), noise, k0, 1 << 40, rec, 1)
        return X[idx]

    J = np.empty((idx.size, idx.size))
    for c, i in enumerate(idx):
        Xp, Xm = X0.copy(), X0.copy()
        Xp[i] += EPS
        Xm[i] -= EPS
        J[:, c] = (step(Xp) - step(Xm)) / (2 * EPS)
    return float(np.abs(np.linalg.eigvals(J)).max())


def table(plant, observer, controller, sensors) -> None:
    for src in ("measurement", "estimate"):
        c = controller if controller.state_source == src else ff.design_controller(
            plant, monitored=list(observer.monitored_names), T_r=1.0, dt=observer.dt, state_source=src)
        for s in sensors:
            for name, rho in (("rho_min", observer.rho_min), ("rho_max", observer.rho_max)):
                r = [post_tr_radius(plant, observer, c, s, g, rho) for g in GAINS]
                print(f"  x_c {src:11s} {s:9s} {name} = {rho:<6.3g}: "
                      + "  ".join(f"g={g:g}: {v:.5f}" for g, v in zip(GAINS, r)))


def main() -> None:
    warnings.filterwarnings("ignore", message='Input "a" has an eigenvalue pair')
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--plant", help="a plant of random_plants(seed, count), e.g. random-12-22")
    ap.add_argument("--sensor", help="its monitored sensor, e.g. y8")
    ap.add_argument("--forklift", action="store_true", help="the paper's S1 design instead")
    a = ap.parse_args()
    if a.forklift:
        scn = ff.paper.paper_scenario("S1", dt=1e-4)
        obs = ff.design_observer(scn.plant, scn.monitored, dt=scn.dt)
        ctrl = ff.design_controller(scn.plant, monitored=scn.monitored, dt=scn.dt)
        print(f"forklift S1, dt = {scn.dt}: default x_c = {ctrl.state_source}")
        table(scn.plant, obs, ctrl, obs.monitored_names)
        return
    if not (a.plant and a.sensor):
        ap.error("give --plant and --sensor, or --forklift")
    from forklift_ftc.models.random_plants import random_plants

    rps = {r.plant.name: r for r in random_plants(a.seed, a.count)}
    if a.plant not in rps:
        ap.error(f"--plant: {a.plant!r} is not a plant of random_plants({a.seed}, {a.count})")
    rp = rps[a.plant]
    if a.sensor not in rp.plant.sensor_names:
        ap.error(f"--sensor: {a.plant} has sensors {list(rp.plant.sensor_names)}, got {a.sensor!r}")
    obs = ff.design_observer(rp.plant, [a.sensor], dt=rp.dt)
    ctrl = ff.design_controller(rp.plant, monitored=[a.sensor], T_r=1.0, dt=rp.dt)
    print(f"{a.plant} {a.sensor}, dt = {rp.dt:.3g}: default x_c = {ctrl.state_source}")
    table(rp.plant, obs, ctrl, [a.sensor])


if __name__ == "__main__":
    main()
