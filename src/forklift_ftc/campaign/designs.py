"""Plants and designs of a campaign, cached per process: plant keys, the design caches,
:func:`designs_for` and :func:`prepare_run` (a draw -> its baseline and controller scenarios).

Observers and controllers are designed once per distinct design (plant, options, J) and cached
per process (at most ``_CACHE_MAX`` entries per cache, oldest evicted first).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass

from ..errors import ForkliftFTCError, ParameterError
from ..models.plant import Uncertainty
from ..sim.scenario import Scenario, Step, Theta
from .draws import RunDraw, fault_table
from .spec import CampaignSpec

_CACHE_LOCK = threading.Lock()
_PLANTS: dict = {}
_OBSERVERS: dict = {}
_CONTROLLERS: dict = {}
_CACHE_MAX = 512


def _cached(cache: dict, key, build):
    with _CACHE_LOCK:
        if key in cache:
            return cache[key]
    val = build()
    with _CACHE_LOCK:
        if len(cache) >= _CACHE_MAX:
            cache.pop(next(iter(cache)))
        cache[key] = val
    return val


def _plant(key):
    from ..forklift.family import family_plant
    from ..paper.plant import paper_plant

    def build():
        if key[0] == "paper":
            return paper_plant(physical=key[1])
        if key[0] == "linear":
            from ..io.config import plant_from_dict

            return plant_from_dict(json.loads(key[1]), source="campaign [plant]")
        return family_plant(key[1], key[2], aligning_sign=key[3])
    return _cached(_PLANTS, key, build)


def linear_table(plant) -> dict:
    """A :class:`~forklift_ftc.models.plant.LinearPlant` as the table a campaign spec keeps
    (:attr:`~.spec.PlantSpec.linear`): A, B, C (and H where the plant has one) as nested lists of
    floats, the state, input and sensor names and the name; :func:`table_plant` inverts it exactly."""
    t = {"A": plant.A.tolist(), "B": plant.B.tolist(), "C": plant.C.tolist(),
         "state_names": list(plant.state_names), "input_names": list(plant.input_names),
         "sensor_names": list(plant.sensor_names), "name": plant.name}
    if plant.n_disturbances:
        t["H"] = plant.H.tolist()
    return t


def _linear_key(table: dict) -> tuple:
    return ("linear", json.dumps(table, sort_keys=True, separators=(",", ":")))


def table_plant(table: dict):
    """The plant of a :func:`linear_table` (cached)."""
    return _plant(_linear_key(table))


def model_plant(model: str, aligning_sign: int = 1):
    """A plant of the campaign plant model ``model`` ("paper", "paper-phys", or "family" at its
    base point), for what every plant of the model shares: the dimensions, the state and sensor
    names and the output matrix C (cached).  A linear plant: :func:`table_plant`."""
    if model == "family":
        from ..forklift.family import BASE_SPEED

        return _plant(("family", BASE_SPEED, 0.0, aligning_sign))
    if model == "linear":
        raise ParameterError("a linear campaign plant is read from its table (table_plant(spec.plant.linear))")
    return _plant(("paper", model == "paper-phys"))


def plant_of(ps):
    """The plant of a :class:`~.spec.PlantSpec`: :func:`model_plant` of a forklift model, or the
    linear plant of its table (cached)."""
    if ps.model == "linear":
        return table_plant(ps.linear)
    return model_plant(ps.model, ps.aligning_sign)


def spec_plant(spec: CampaignSpec):
    """:func:`plant_of` a spec's ``[plant]``."""
    return plant_of(spec.plant)


def plant_keys(spec: CampaignSpec, draw: RunDraw) -> tuple:
    """(design-plant key, true-plant key) of a draw."""
    ps = spec.plant
    if ps.model in ("paper", "paper-phys"):
        k = ("paper", ps.model == "paper-phys")
        return k, k
    if ps.model == "linear":
        k = _linear_key(ps.linear)
        return k, k
    true = ("family", draw.speed, draw.load_kg, ps.aligning_sign)
    if ps.design == "operating-point":
        return true, true
    return ("family", ps.design_speed, ps.design_load, ps.aligning_sign), true


def family_points(spec: CampaignSpec) -> list:
    """The (speed [m/s], load [kg]) of the sampled plants of :func:`uncertainty_set` for a family
    designed away from the drawn point, in the set's order: the design point, then the 5 x 5 grid
    of the ``[plant]`` speed and load supports where the family has a plant.  Empty otherwise."""
    import numpy as np

    ps = spec.plant
    if ps.model != "family" or ps.design == "operating-point":
        return []
    pts = [(float(ps.design_speed), float(ps.design_load))]
    v0, v1 = ps.speed.support()
    m0, m1 = ps.load.support()
    for v in np.linspace(v0, v1, 5):
        for m in np.linspace(m0, m1, 5):
            try:
                _plant(("family", float(v), float(m), ps.aligning_sign))
            except ForkliftFTCError:
                continue                     # no plant there (above the critical speed): those draws are invalid
            pts.append((float(v), float(m)))
    return pts


def uncertainty_set(spec: CampaignSpec, plant_key):
    """The :class:`~forklift_ftc.design.thresholds.UncertaintySet` a campaign's designer knows for
    the design plant ``plant_key``: the ``[uncertainty]`` bound (the ball's radii and rows, or the
    paper's structured error at the largest ``|scale|`` of its distribution), the ``[noise]``
    table's largest standard deviation, and, for a family designed away from the drawn point,
    the family's plants on a 5 x 5 grid of the ``[plant]`` speed and load supports (corners
    included; points where the family has no plant, above the critical speed, are left out: their
    draws are invalid) as sampled plants (``UncertaintySet.plants``), with the ball around each,
    or with the paper's structured error at each end of its scale's support (each grid plant twice),
    or as they are (``model = "none"``).  Never a draw: every run of the campaign gets the same
    set.  The grid bounds the plants between its points only approximately."""
    import numpy as np

    from ..design.thresholds import UncertaintySet
    from ..paper.plant import paper_uncertainty

    us, ns = spec.uncertainty, spec.noise
    dplant = _plant(plant_key)
    noise = dict(noise_sd=float(max(abs(v) for v in ns.sd.support())) if ns.sensors else 0.0,
                 noise_sensors=tuple(ns.sensors) if ns.sensors else None)
    if us.model == "paper":
        s = max(abs(v) for v in us.scale.support())
        unc = paper_uncertainty(s)
        base = dict(dA=unc.dA, dB=unc.dB)
    elif us.model == "ball":
        base = None
    else:
        base = dict(dA=np.zeros_like(dplant.A), dB=np.zeros_like(dplant.B))
    ps = spec.plant
    plants = [dplant] + [_plant(("family", v, m, ps.aligning_sign)) for v, m in family_points(spec)[1:]]
    if base is not None and len(plants) > 1:
        # a family with the structured error (or none): every grid plant at each end of the scale's
        # support, kept exact as sampled plants (the error is affine in the scale; between the ends,
        # as between grid points, the set is sampled, not covered)
        ends = sorted({float(v) for v in us.scale.support()}) if us.model == "paper" else [0.0]
        unit = paper_uncertainty(1.0)                # the direction (scale 1)
        sampled = tuple((pl.A - dplant.A + e * unit.dA, pl.B - dplant.B + e * unit.dB) for pl in plants for e in ends)
        return UncertaintySet(plants=sampled, **noise)
    if base is not None:
        from ..models.plant import LinearPlant

        plants = [LinearPlant(A=pl.A + base["dA"], B=pl.B + base["dB"], C=pl.C, H=pl.H, state_names=pl.state_names,
                              input_names=pl.input_names, sensor_names=pl.sensor_names) for pl in plants]
        return UncertaintySet.from_plants(dplant, plants, **noise)
    # the ball of [uncertainty] around the model, or around each sampled plant of the family (their
    # exact model errors: the threshold uses each one's own error dynamics, theory §4.8)
    sampled = tuple((pl.A - dplant.A, pl.B - dplant.B) for pl in plants) if len(plants) > 1 else ()
    return UncertaintySet(dA_radius=us.dA_radius, dB_radius=us.dB_radius, dA_rows=tuple(us.dA_rows),
                          dB_rows=tuple(us.dB_rows), plants=sampled, **noise)


def _set_key(spec: CampaignSpec) -> str:
    """Cache key of what :func:`uncertainty_set` reads: the ``[uncertainty]``, ``[noise]`` and
    ``[plant]`` tables (two campaigns in one process may differ only there)."""
    return repr((spec.uncertainty, spec.noise, spec.plant))


def _opts_key(opts: dict) -> str:
    import json

    return json.dumps(opts, sort_keys=True, default=repr)


def designs_for(spec: CampaignSpec, plant_key, J: float, variant: str, diagnoser: str | None = None):
    """(observer, controller) for a design plant, threshold J, FTC variant and observer diagnoser
    (``"fixed"``, ``"adaptive"``, ``"robust"``; default the spec's primary) (cached)."""
    from ..design.controller import design_controller
    from ..design.observer import design_observer

    plant = _plant(plant_key)
    det = spec.detection
    diagnoser = det.observer_diagnosers[0] if diagnoser is None else diagnoser
    if diagnoser == "calibrated":            # the adaptive threshold, scaled by the calibration (theory §4.14)
        from ..design.calibration import with_calibration

        if spec.calibrated is None:
            raise ParameterError("the calibrated diagnoser needs the campaign's calibration "
                                 "(campaign.calibrate.ensure_calibrated(spec))")
        obs, ctrl = designs_for(spec, plant_key, J, variant, "adaptive")
        ckey = ("calibrated", plant_key, spec.monitored, spec.dt, J, det.T_d, _opts_key(spec.observer), det.n_sigma,
                _set_key(spec), spec.calibrated.scale)
        return _cached(_OBSERVERS, ckey, lambda: with_calibration(obs, spec.calibrated)), ctrl
    okey = (plant_key, spec.monitored, spec.dt, J, det.T_d, _opts_key(spec.observer), diagnoser, det.n_sigma,
            _set_key(spec) if diagnoser in ("adaptive", "robust") else None)

    def build_o():
        opts = dict(spec.observer)
        if diagnoser in ("adaptive", "robust"):
            opts.update(uncertainty=uncertainty_set(spec, plant_key), n_sigma=det.n_sigma)
        if diagnoser == "robust":                # the robust observer alone, without the relations
            opts["gain_synthesis"] = "robust"
            opts.setdefault("parity", False)
        return design_observer(plant, spec.monitored, dt=spec.dt, J=J, T_d=det.T_d, **opts)
    obs = _cached(_OBSERVERS, okey, build_o)
    # the controller is designed for the stated model error (its gains where the default's do not
    # tolerate it, theory §5.10): the set of the adaptive threshold, whatever the diagnoser
    stated = spec.uncertainty.model != "none" or len(family_points(spec)) > 1
    ckey = (plant_key, spec.monitored, spec.T_r, variant, spec.dt, _opts_key(spec.controller_design),
            _set_key(spec) if stated else None)
    opts = dict(monitored=spec.monitored, T_r=spec.T_r, variant=variant, dt=spec.dt)
    opts.update(spec.controller_design)

    def build_c():
        return design_controller(plant, uncertainty=uncertainty_set(spec, plant_key) if stated else None, **opts)
    ctrl = _cached(_CONTROLLERS, ckey, build_c)
    if stated and ctrl.state_source == "estimate" and spec.discretisation == "zoh":
        # fed by the estimate: the gains chosen for the whole loop with this observer (theory §5.10),
        # whose observer-controller loop is then checked (theory §5.8)
        return obs, _cached(_CONTROLLERS, ("loop", ckey, okey), lambda: design_controller(
            plant, uncertainty=uncertainty_set(spec, plant_key), observer=obs, **opts))
    if ctrl.state_source == "estimate" and spec.discretisation == "zoh":
        # a controller fed by the estimate: its observer-controller loop (theory §5.8) checked with
        # this observer, as the scenario recipe does (controller_for_loop); the runs reuse the check
        from ..design.controller import with_observer_loop

        ctrl = _cached(_CONTROLLERS, ("loop", ckey, okey), lambda: with_observer_loop(ctrl, obs))
    return obs, ctrl


def kalman_for(spec: CampaignSpec, plant_key, J: float):
    """The Kalman baseline (theory §4.10) for a design plant and floor J, at the log's sample time
    ``log_dt`` (it runs over the logged trajectory), designed from the same uncertainty set as the
    adaptive threshold and the ``[detection] kalman`` tuning (cached)."""
    from ..design.kalman import design_kalman_diagnoser

    det = spec.detection
    kw = {"n_sigma": det.n_sigma, **det.kalman}
    key = ("kalman", plant_key, spec.monitored, spec.dt * spec.log_every, J, det.T_d, _opts_key(kw), _set_key(spec))
    return _cached(_OBSERVERS, key, lambda: design_kalman_diagnoser(
        _plant(plant_key), spec.monitored, dt=spec.dt * spec.log_every, uncertainty=uncertainty_set(spec, plant_key),
        J=J, T_d=det.T_d, **kw))


def cusum_for(spec: CampaignSpec, plant_key, J: float):
    """The CUSUM decision (theory §4.11) on the primary observer of a design plant and floor J,
    at the log's sample time (it runs over the logged reconstruction and threshold) (cached)."""
    from ..design.decisions import design_cusum

    det = spec.detection
    obs, _ = designs_for(spec, plant_key, J, "noftc", det.observer_diagnosers[0])
    key = ("cusum", plant_key, spec.monitored, spec.dt * spec.log_every, J, det.T_d, _opts_key(spec.observer),
           det.observer_diagnosers[0], det.n_sigma, _set_key(spec))
    return _cached(_OBSERVERS, key, lambda: design_cusum(obs, dt=spec.dt * spec.log_every))


def parity_for(spec: CampaignSpec, plant_key, J: float):
    """The exact parity relations (theory §4.12) of a design plant and floor J, at the log's
    sample time (they run over the logged trajectory), from the same uncertainty set as the
    adaptive threshold (its exact rows and noise level) (cached)."""
    from ..design.parity import design_parity

    det = spec.detection
    key = ("parity", plant_key, spec.monitored, spec.dt * spec.log_every, J, det.T_d, det.n_sigma, _set_key(spec))
    return _cached(_OBSERVERS, key, lambda: design_parity(
        _plant(plant_key), spec.monitored, dt=spec.dt * spec.log_every, uncertainty=uncertainty_set(spec, plant_key),
        J=J, T_d=det.T_d, n_sigma=det.n_sigma))


@dataclass(frozen=True, eq=False)
class PreparedRun:
    """A draw turned into scenarios: ``sims`` maps a role ("baseline", or a (variant, observer
    diagnoser) pair) to (Scenario, observer, controller); ``invalid`` holds the reason when the
    draw cannot run."""

    draw: RunDraw
    sims: dict
    invalid: str = ""


def prepare_run(spec: CampaignSpec, draw: RunDraw) -> PreparedRun:
    """Scenarios of one draw: the fault-free baseline and one run per compared controller.

    A draw whose operating point or design is impossible (e.g. above the critical speed, or a
    failed faulty-loop check at an operating-point design) comes back with ``invalid`` set.
    """
    try:
        dkey, tkey = plant_keys(spec, draw)
        dplant = _plant(dkey)
        tplant = _plant(tkey)
        unc = Uncertainty(dA=tplant.A - dplant.A + draw.dA, dB=tplant.B - dplant.B + draw.dB)
        theta = Theta(amplitude=draw.theta_amp, omega=draw.theta_omega, phase=draw.theta_phase) \
            if draw.theta_on else None
        ref = (Step(spec.reference.start, spec.reference.end, draw.ref_value, spec.reference.channel),)
        faults = fault_table(spec, draw)
        common = dict(plant=dplant, monitored=spec.monitored, horizon=spec.horizon, dt=spec.dt,
                      uncertainty=unc, theta=theta, reference=ref, T_r=spec.T_r, discretisation=spec.discretisation)
        sims = {}
        obs, ctrl = designs_for(spec, dkey, draw.J, "noftc")
        sims["baseline"] = (Scenario(faults=fault_table(spec, draw, baseline=True), controller="noftc",
                                     name=f"run{draw.run_id}-baseline", **common), obs, ctrl)
        for v in spec.controllers:
            for dg in spec.detection.observer_diagnosers:
                o, c = designs_for(spec, dkey, draw.J, v, dg)
                name = f"run{draw.run_id}-{v}" + (f"-{dg}" if len(spec.detection.observer_diagnosers) > 1 else "")
                sims[(v, dg)] = (Scenario(faults=faults, controller=v, name=name, **common), o, c)
        return PreparedRun(draw, sims)
    except ForkliftFTCError as exc:
        return PreparedRun(draw, {}, invalid=" ".join(f"{type(exc).__name__}: {exc}".split()))
