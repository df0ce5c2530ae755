"""The fixed kernel structure of a campaign's batches (:func:`campaign_structure`), the engine
keyword arguments of a role and the memory estimate of one simulation's log.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from .designs import _CACHE_LOCK, prepare_run, spec_plant
from .draws import draw_run
from .spec import CampaignSpec, Fixed


def _engine_kw(engine: str, spec: CampaignSpec, role: str) -> dict:
    """``engine=...``, and for the simd engine the role's fixed ``structure``, for
    :func:`simulate_batch`."""
    if engine == "simd":
        return {"engine": engine, "structure": campaign_structure(spec, role)}
    return {"engine": engine}


def _per_sim_bytes(spec: CampaignSpec) -> int:
    """Memory of one simulation's log [bytes]: its rows times the record width of the campaign's
    plant (t, x, y, f, f_hat, flags, rho, u, r, xs, sigma, nu; 40 columns for the 6-state truck)."""
    from ..runtime.layout import record_columns

    plant = spec_plant(spec)
    width = record_columns(plant.n_states, plant.n_inputs, plant.n_sensors, len(spec.monitored))["_width"]
    n_steps = int(round(spec.horizon / spec.dt))
    rows = -(-n_steps // spec.log_every)
    return rows * width * 8


#: parameter blocks fixed by the design (the design plant, observer and controller gains)
_DESIGN_BLOCKS = ("C", "H", "An", "Bn", "L", "Dt", "Wf", "op", "K0", "K", "N0", "As", "Bs", "Ss", "SsBi",
                  "SsAbk", "Cinv", "cp", "thr", "par")
_STRUCTURES: dict = {}


def campaign_structure(spec: CampaignSpec, role: str) -> dict:
    """What every simulation of a role shares, for the simd engine's ``structure``.

    Parameters
    ----------
    spec : CampaignSpec
    role : {"baseline", "runs"}
        The fault-free baselines (run without the observer) or the compared controllers' runs;
        each role is simulated as its own batch.

    Fixed by construction, so the same for every batch (chunk size, worker, resume): the design
    blocks when the design plant is the same for every draw (paper plant, or one design point),
    restricted to the entries equal across the role's controllers (the threshold J only when it
    is fixed); and the fault-table fields that :func:`fault_table` fixes (noise columns; kind,
    sensor and window of the measurement-noise rows; the baseline's neutral rows whole).  A
    wrong entry would be caught by ``simulate_batch``, which checks that the runs share it.

    Returns
    -------
    dict  ``{block: indices within the block}`` (see :func:`..sim.batch.simulate_batch`)
    """
    if role not in ("baseline", "runs"):
        raise ParameterError(f"role must be 'baseline' or 'runs', got {role!r}")
    key = (id(spec), role)
    with _CACHE_LOCK:
        if key in _STRUCTURES and _STRUCTURES[key][0] is spec:
            return _STRUCTURES[key][1]
    out = _structure(spec, role)
    with _CACHE_LOCK:
        _STRUCTURES[key] = (spec, out)
    return out


def _structure(spec: CampaignSpec, role: str) -> dict:
    """:func:`campaign_structure` uncached.  With the calibrated diagnoser (theory §4.14) the
    structure is that of the threshold shape it scales, without the scale ``op[OP_JSCALE]``: one
    kernel serves the calibration runs, the calibrated runs and every calibration seed."""
    from ..runtime import schema as S
    scaled = spec.needs_calibration
    if scaled:
        from .calibrate import shape_spec

        spec = shape_spec(spec)
    from ..sim.simulate import pack_run

    out: dict = {}
    prep = None
    for i in range(min(spec.runs, 64)):
        p = prepare_run(spec, draw_run(spec, i))
        if not p.invalid:
            prep = p
            break
    if prep is not None:
        sims = [v for r, v in prep.sims.items() if (r == "baseline") == (role == "baseline")]
        specs = [pack_run(scn, o, c, observe=role != "baseline") for scn, o, c in sims]
        lay = specs[0].layout
        fixed_design = spec.plant.model in ("paper", "paper-phys") or spec.plant.design != "operating-point"
        if fixed_design:
            Ps = np.stack([sp.P for sp in specs])
            for block in _DESIGN_BLOCKS:
                sl = lay.P_slices[block]
                same = np.flatnonzero(np.all(Ps[:, sl] == Ps[0, sl], axis=0))
                if block == "op" and not isinstance(spec.detection.J, Fixed):
                    same = same[same != S.OP_J]
                if block == "thr" and not isinstance(spec.detection.J, Fixed):   # J0 = floor J + noise level
                    j0 = S.thr_slices(lay.dims["q"])["J0"]
                    same = same[(same < j0.start) | (same >= j0.stop)]
                if block == "op" and scaled:                 # the calibrated scale: 1 in the calibration runs
                    same = same[same != S.OP_JSCALE]
                if block == "par" and not isinstance(spec.detection.J, Fixed):   # h = floor J + noise level
                    npr = S.par_size(lay.dims["p"], lay.dims["m"])
                    same = same[same % npr != S.par_row_slices(lay.dims["p"], lay.dims["m"])["h"].start]
                if same.size:
                    out[block] = same.tolist()
        elif role == "baseline":
            out["op"] = [S.OP_OBS]                           # no observer in any baseline
        nf = lay.dims["nf"]
        r_noise = 1 + ("noise" in spec.fault_types)
        w = S.FAULT_COLUMNS                                  # a fault-table row (schema FT_*)
        if role == "baseline":                               # neutral rows: a zero bias, a zero-sd noise
            ft = list(range(w * r_noise))
        else:
            ft = [0 * w + S.FT_P2]                           # the fault row: no noise column (-1)
            if "noise" in spec.fault_types:
                ft += [1 * w + S.FT_KIND, 1 * w + S.FT_P2]   # the fault-noise row: kind Noise, column 0
        for r in range(r_noise, nf):                         # measurement noise: all but the sd
            ft += [r * w + c for c in (S.FT_KIND, S.FT_SENSOR, S.FT_T0, S.FT_T1, S.FT_P2)]
        out["ftab"] = [j for j in ft if j < w * nf]
    return out
