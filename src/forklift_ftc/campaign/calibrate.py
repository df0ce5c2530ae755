"""The calibrated threshold of a campaign (theory §4.14).

Healthy runs are drawn exactly like the campaign's fault-free runs (plant, load, speed, model
error, disturbance, reference, sensor noise, floor ``J``), from a seed stream of their own
(:func:`calibration_seed`: never a test draw), and simulated with the primary controller and the
adaptive threshold of theory §4.8, the shape that the calibration scales.  Each run gives one
score (:func:`~forklift_ftc.design.calibration.run_score`, from a record of every e-th sample
with e at most the campaign's own log step and such that the persistence window keeps at least
:data:`WINDOW_SAMPLES` recorded samples: an upper bound of the exact score, so the guarantee
stays); the conformal rank gives
the scale.  The campaign's ``"calibrated"`` diagnoser decides with it; the runs share the lane
kernel of the test runs (the scaled threshold entries are run-time parameters there).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..design.calibration import ThresholdCalibration, calibrate_threshold, persistence_samples, run_score
from ..errors import ConfigError, DesignError, ForkliftFTCError
from .designs import prepare_run
from .draws import draw_run
from .reduce import draw_columns
from .spec import CampaignSpec

#: entropy mixed with the master seed for the calibration's seed (independent of every test draw)
CAL_ENTROPY = 0xCA11B8A7E
#: recorded samples kept at least per persistence window of a calibration run (the score's
#: resolution: an upper bound of the exact score, tighter with more).  Measured on
#: campaign_paper_10k_noise.toml (T_d = 0.02 s, dt = 1e-4 s): the scale is 0.41441 with 20 per
#: window (e = 10, 17 s for 1000 runs), 0.41482 with 2 (e = 100, the campaign's own log: 8 s)
WINDOW_SAMPLES = 2
#: the draw descriptors whose ranges a calibration records (for the range check of a test set)
RANGE_COLUMNS = ("noise_sd", "dA_norm", "dB_norm", "speed", "load_kg", "theta_amp", "ref_value", "J")


def calibration_seed(spec: CampaignSpec) -> int:
    """The calibration runs' master seed: ``[calibration] seed``, else derived from the spec's
    seed with :data:`CAL_ENTROPY` (a SeedSequence of other entropy than any test run's)."""
    if spec.calibration.seed is not None:
        return int(spec.calibration.seed)
    return int(np.random.SeedSequence([int(spec.seed), CAL_ENTROPY]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def shape_spec(spec: CampaignSpec) -> CampaignSpec:
    """``spec`` with the calibrated diagnoser replaced by the threshold shape it scales (the
    adaptive threshold): what the calibration runs simulate and the kernel structure is built from."""
    det = spec.detection
    if det.diagnosers:
        diags = tuple(dict.fromkeys("adaptive" if d == "calibrated" else d for d in det.diagnosers))
        det = dataclasses.replace(det, diagnosers=diags)
    elif det.threshold == "calibrated":
        det = dataclasses.replace(det, threshold="adaptive")
    return spec.replace(detection=det, calibrated=None)


def calibration_draw_spec(spec: CampaignSpec) -> CampaignSpec:
    """The spec whose draws are the calibration runs: ``[calibration] runs`` fault-free draws of
    the primary controller from :func:`calibration_seed`."""
    s = shape_spec(spec)
    det = dataclasses.replace(s.detection, threshold="adaptive", diagnosers=())
    return s.replace(runs=spec.calibration.runs, seed=calibration_seed(spec), fault_free_share=1.0,
                     controllers=(spec.primary,), detection=det)


def record_every(spec: CampaignSpec) -> int:
    """Decimation of the calibration runs' record: at most the campaign's ``log_every``, and
    at least :data:`WINDOW_SAMPLES` recorded samples per persistence window."""
    N = persistence_samples(spec.detection.T_d, spec.dt)
    return max(1, min(spec.log_every, (N + 1) // WINDOW_SAMPLES))


def healthy_scores(spec: CampaignSpec, ids=None, *, draw_spec: CampaignSpec | None = None, threads: int | None = None,
                   on_progress=None) -> dict:
    """Scores of healthy runs of a campaign (theory §4.14).

    Parameters
    ----------
    spec : CampaignSpec, the campaign (its kernel structure and design)
    ids : sequence of int, optional, the run ids of ``draw_spec`` (default all)
    draw_spec : CampaignSpec, optional, whose draws are simulated fault-free (default
        :func:`calibration_draw_spec`); e.g. the campaign itself for its own fault-free runs
    threads : int, optional, engine threads; on_progress : callable(int), optional

    Returns
    -------
    dict with ``scores`` (n, q) (``inf`` for a diverged run: it alarms at every scale),
    ``run_id`` (n,), ``columns`` (descriptor -> (n,) values) and ``invalid`` (draws that could
    not run, with the reason).
    """
    from ..sim.batch import simulate_batch
    from .runner import _ENGINE_LOCK
    from .structure import _engine_kw, _per_sim_bytes

    shape = shape_spec(spec)
    ds = calibration_draw_spec(spec) if draw_spec is None else draw_spec
    ids = range(ds.runs) if ids is None else ids
    e = record_every(spec)
    role = (spec.primary, "adaptive")
    per_sim = _per_sim_bytes(shape.replace(log_dt=spec.dt * e))
    budget = max(1, int(spec.execution.max_log_mb * 1e6 // per_sim))
    S = None
    scores, run_ids, cols, invalid, diverged = [], [], {c: [] for c in RANGE_COLUMNS}, [], []
    # the test runs' kernel structure (the scale a run-time entry): one compiled kernel for both
    kw = _engine_kw(spec.engine, spec if spec.needs_calibration else shape, "runs")

    def flush(batch):
        nonlocal S
        if not batch:
            return
        sims = [p.sims[role] for p in batch]
        with _ENGINE_LOCK:
            res = simulate_batch([s[0] for s in sims], observers=[s[1] for s in sims], controllers=[s[2] for s in sims],
                                 log_every=e, threads=threads, **kw)
        for p, r in zip(batch, res):
            if S is None:
                S = list(r.observer.monitored)
            if r.status != "ok":
                sc = np.full(len(S), math.inf)
                diverged.append((p.draw.run_id, float(r.t[-1]) if r.t.size else 0.0))
            else:
                sc = run_score(r.f_hat, r.J, dt=spec.dt, T_d=spec.detection.T_d, record_every=e,
                               invalid=np.isnan(r.y[:, S]))
            scores.append(sc)
            run_ids.append(p.draw.run_id)
            dc = draw_columns(p.draw)
            for c in RANGE_COLUMNS:
                cols[c].append(dc[c])
        if on_progress is not None:
            on_progress(len(batch))

    batch = []
    for i in ids:
        d = draw_run(ds, int(i))
        if not d.fault_free:
            raise ConfigError(f"{ds.source}: run {int(i)} is not fault-free: healthy scores come from healthy runs")
        p = prepare_run(ds if draw_spec is None else shape, d)
        if p.invalid:
            invalid.append((int(i), p.invalid))
            continue
        batch.append(p)
        if len(batch) >= budget:
            flush(batch)
            batch = []
    flush(batch)
    q = len(spec.monitored)
    return {"scores": np.array(scores, dtype=float).reshape(len(scores), q), "run_id": np.array(run_ids, dtype=int),
            "columns": {c: np.array(v, dtype=float) for c, v in cols.items()}, "invalid": invalid,
            "diverged": diverged}


def calibrate_campaign(spec: CampaignSpec, *, threads: int | None = None, progress: bool = False,
                       stream=None) -> ThresholdCalibration:
    """The calibrated threshold of a campaign: ``[calibration] file`` when given, else learnt
    from ``[calibration] runs`` healthy runs (see the module docstring).

    Raises
    ------
    ConfigError
        The calibration cannot be learnt (too few valid runs for alpha, a zero healthy residual)
        or the file does not fit the campaign (other sensors, other threshold shape).
    """
    c = spec.calibration
    if c.file is not None:
        cal = ThresholdCalibration.load(c.file)
        if tuple(cal.sensors) != tuple(spec.monitored) or cal.shape != "adaptive":
            raise ConfigError(f"{spec.source}: [calibration] file {c.file} calibrates a {cal.shape} threshold of "
                              f"{list(cal.sensors)}, the campaign decides with the adaptive threshold of "
                              f"{list(spec.monitored)}")
        return cal
    import sys

    from .progress import Progress

    bar = Progress(c.runs, enabled=progress, stream=sys.stderr if stream is None else stream,
                   label=f"calibration {spec.name}")
    try:
        out = healthy_scores(spec, threads=threads, on_progress=bar.advance)
    finally:
        bar.close()
    if out["invalid"] and not out["scores"].size:
        i, why = out["invalid"][0]
        raise ConfigError(f"{spec.source}: [calibration] no calibration draw can run (e.g. run {i}: {why})")
    notes = []
    if out["invalid"]:
        i, why = out["invalid"][0]
        notes.append(f"{len(out['invalid'])} of {c.runs} calibration draws cannot run (e.g. run {i}: {why})")
    if out["diverged"]:
        i, t_end = out["diverged"][0]
        notes.append(f"{len(out['diverged'])} of {c.runs} healthy runs diverged (e.g. run {i} near t = {t_end:.3f} s: "
                     "the loop is not stable for every model error the [uncertainty] set draws; a smaller set, or "
                     "controller gains that tolerate it in [controller_design])")
    msg = "; ".join(notes)
    try:
        cal = calibrate_threshold(out["scores"], alpha=c.alpha, mode=c.mode, delta=c.delta, sensors=spec.monitored,
                                  shape="adaptive", unit="run", unit_s=spec.horizon, ranges=out["columns"],
                                  source=f"{spec.name}: {out['scores'].shape[0]} healthy runs drawn like the "
                                         f"campaign's fault-free runs, seed {calibration_seed(spec)}"
                                         + (f"; {msg}" if msg else ""))
    except (DesignError, ForkliftFTCError) as exc:
        raise ConfigError(f"{spec.source}: [calibration] {' '.join(str(exc).split())}"
                          + (f" ({msg})" if msg else "")) from None
    return cal


def with_campaign_calibration(spec: CampaignSpec, calibration: ThresholdCalibration | None) -> CampaignSpec:
    """``spec`` whose ``"calibrated"`` diagnoser decides with ``calibration``."""
    return spec.replace(calibrated=calibration)


_CALIBRATIONS: dict = {}


def ensure_calibrated(spec: CampaignSpec, *, threads: int | None = None) -> CampaignSpec:
    """``spec`` with its calibration (computed once per process and spec hash) where it needs one."""
    if not spec.needs_calibration or spec.calibrated is not None:
        return spec
    key = spec.spec_hash
    if key not in _CALIBRATIONS:
        _CALIBRATIONS[key] = calibrate_campaign(spec, threads=threads)
    return with_campaign_calibration(spec, _CALIBRATIONS[key])
