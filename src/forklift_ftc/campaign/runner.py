"""Campaign execution: per-run draws -> scenarios -> batch simulation -> one metrics row per run.

Per draw, the fault-free baseline (same plant, uncertainty, theta, reference and sensor noise;
no fault; FTC off, theory §6) and one run per compared controller.  The baselines of a batch of
draws run as one engine batch without the observer (with FTC off their plant trajectory does not
use it: ``simulate(observe=False)``), the controllers' runs as another; observers and
controllers are designed once per distinct design (plant, options, J) and cached per process.

The jobs live in their own modules, re-exported here: :mod:`.draws` (seed sequences, draws,
faults, noise), :mod:`.designs` (plants, design caches, :func:`prepare_run`), :mod:`.reduce` (the
per-run metrics row), :mod:`.structure` (the simd engine's fixed structure, memory estimate).
This module runs chunks (:func:`run_chunk`), checks the nominal design (:func:`preflight`) and
runs a campaign locally or on Dask (:func:`run_campaign`).
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time

from ..errors import ArgumentTypeError, ConfigError, ForkliftFTCError, ParameterError
from .designs import (PreparedRun, cusum_for, designs_for, family_points, kalman_for, parity_for, plant_keys,
                      prepare_run)
from .draws import (
           STREAMS,
           RunDraw,
           draw_run,
           fault_table,
           is_fault_free,
           make_fault,
           run_seed_sequence,
           sensor_noise,
)
from .reduce import (
           ACTIVE_FAULT,
           ReduceContext,
           draw_columns,
           empty_outcome,
           first_passage,
           noise_on_log,
           persistent_level,
           reduce_run,
)
from .spec import CampaignSpec
from .structure import _engine_kw, _per_sim_bytes, campaign_structure

__all__ = ["STREAMS", "ACTIVE_FAULT", "RunDraw", "PreparedRun", "ReduceContext", "run_seed_sequence", "is_fault_free",
           "draw_run", "make_fault", "sensor_noise", "fault_table", "plant_keys", "designs_for", "prepare_run",
           "persistent_level", "first_passage", "draw_columns", "empty_outcome", "reduce_run", "noise_on_log",
           "campaign_structure", "run_chunk", "preflight", "run_campaign"]

_ENGINE_LOCK = threading.Lock()      # in-process Dask workers (threads) take turns on the engine


def run_chunk(spec: CampaignSpec, start: int, stop: int, *, threads: int | None = None,
              on_progress=None) -> object:
    """Simulate runs ``start .. stop-1`` and return their rows as a ``pyarrow.Table``.

    Parameters
    ----------
    spec : CampaignSpec
    start, stop : int
        Run range, ``0 <= start < stop <= spec.runs``.
    threads : int, optional
        Engine threads (default: all cores).
    on_progress : callable(int), optional
        Called with the number of runs finished after each engine batch.

    Returns
    -------
    pyarrow.Table, one row per (run, controller), ordered by run then ``spec.controllers``.
    """
    from ..sim.batch import simulate_batch
    from .store import rows_to_table

    if not 0 <= start < stop <= spec.runs:
        raise ParameterError(f"run range [{start}, {stop}) is not inside [0, {spec.runs})")
    from .calibrate import ensure_calibrated

    spec = ensure_calibrated(spec, threads=threads)      # the calibrated threshold (theory §4.14), once
    ctx = ReduceContext.of(spec)
    diags = spec.detection.diagnoser_list
    preps = [prepare_run(spec, draw_run(spec, i)) for i in range(start, stop)]
    budget = max(1, int(spec.execution.max_log_mb * 1e6 // _per_sim_bytes(spec)))
    rows = []
    batch: list = []

    def flush():
        if not batch:
            return
        bases = [p.sims["baseline"] for p in batch]
        sims = [s for p in batch for r, s in p.sims.items() if r != "baseline"]
        with _ENGINE_LOCK:
            # the baselines without the observer (FTC off: their plant trajectory does not use it),
            # except where the controller feeds back the observer's estimate (theory §5.8)
            base_obs = [getattr(s[2], "state_source", None) == "estimate" for s in bases]
            base_res = simulate_batch([s[0] for s in bases], observers=[s[1] for s in bases],
                                      controllers=[s[2] for s in bases], log_every=spec.log_every,
                                      threads=threads, observe=base_obs if any(base_obs) else False,
                                      **_engine_kw(spec.engine, spec, "baseline"))
            results = simulate_batch([s[0] for s in sims], observers=[s[1] for s in sims],
                                     controllers=[s[2] for s in sims], log_every=spec.log_every, threads=threads,
                                     **_engine_kw(spec.engine, spec, "runs")) if sims else []
        k = 0
        for p, base in zip(batch, base_res):
            roles = [r for r in p.sims if r != "baseline"]
            res = dict(zip(roles, results[k:k + len(roles)]))
            k += len(roles)
            noise = sensor_noise(spec, p.draw)
            for v in spec.controllers:
                prim = None
                for dg in diags:
                    if dg == "kalman":
                        rows.append(kalman_row(spec, ctx, res[(v, diags[0])], base, p.draw, v, noise, prim))
                    elif dg == "cusum":
                        rows.append(cusum_row(spec, ctx, res[(v, diags[0])], base, p.draw, v, noise, prim))
                    elif dg == "parity":
                        rows.append(parity_row(spec, ctx, res[(v, diags[0])], base, p.draw, v, noise, prim))
                    else:
                        rows.append({**reduce_run(res[(v, dg)], base, p.draw, v, ctx, noise), "diagnoser": dg})
                        prim = rows[-1] if prim is None else prim
        if on_progress is not None:
            on_progress(len(batch))
        batch.clear()

    n_sims = 0
    for p in preps:
        if p.invalid:
            for v in spec.controllers:
                for dg in diags:
                    row = draw_columns(p.draw)
                    row.update(empty_outcome(ctx), variant=v, diagnoser=dg, status="invalid", reason=p.invalid)
                    rows.append(row)
            if on_progress is not None:
                on_progress(1)
            continue
        if batch and n_sims + len(p.sims) > budget:
            flush()
            n_sims = 0
        batch.append(p)
        n_sims += len(p.sims)
    flush()
    order = {v: k for k, v in enumerate(spec.controllers)}
    dorder = {d: k for k, d in enumerate(diags)}
    rows.sort(key=lambda r: (r["run_id"], order[r["variant"]], dorder[r["diagnoser"]]))
    return rows_to_table(rows, spec.monitored, len(ctx.grid))


#: columns of a Kalman row that describe the loop (the observer's FTC), not the diagnoser: NaN
_LOOP_COLUMNS = ("t_rec", "t_rec10", "peak_dev_rel", "peak_u")


def kalman_row(spec: CampaignSpec, ctx: ReduceContext, res, base, draw, variant: str, noise, primary_row) -> dict:
    """The Kalman baseline's row (theory §4.10) for a run: the diagnoser over the primary
    observer's logged trajectory (``y``, ``u`` at ``log_dt``), reduced as the observer's rows are
    (its bias estimates in place of ``f_hat``, its thresholds in place of ``J``; see :func:`_post_row`)."""
    from ..sim.diagnosers import run_kalman

    if res.status != "ok" or base.status != "ok":
        return {**reduce_run(res, base, draw, variant, ctx, noise), "diagnoser": "kalman"}
    dkey, _ = plant_keys(spec, draw)
    kd = kalman_for(spec, dkey, draw.J)
    kr = run_kalman(kd, res.y, res.u, t0=float(res.t[0]), theta=res.scenario.theta)
    return _post_row(spec, ctx, res, base, draw, variant, noise, primary_row, "kalman", kr.b_hat, kr.flag_times, kd.h)


def cusum_row(spec: CampaignSpec, ctx: ReduceContext, res, base, draw, variant: str, noise, primary_row) -> dict:
    """The CUSUM decision's row (theory §4.11) for a run: over the primary observer's logged
    ``f_hat`` and ``J`` (at ``log_dt``), its statistic ``g`` in place of ``f_hat`` and its ``h``
    in place of ``J`` (see :func:`_post_row`)."""
    import numpy as np

    from ..sim.diagnosers import run_cusum

    if res.status != "ok" or base.status != "ok":
        return {**reduce_run(res, base, draw, variant, ctx, noise), "diagnoser": "cusum"}
    dkey, _ = plant_keys(spec, draw)
    cd = cusum_for(spec, dkey, draw.J)
    cr = run_cusum(cd, res.f_hat, res.J, t0=float(res.t[0]), missing=np.isnan(res.y[:, list(res.observer.monitored)]))
    return _post_row(spec, ctx, res, base, draw, variant, noise, primary_row, "cusum", cr.g, cr.flag_times, cd.h)


def parity_row(spec: CampaignSpec, ctx: ReduceContext, res, base, draw, variant: str, noise, primary_row) -> dict:
    """The exact parity relations' row (theory §4.12) for a run: the relations over the primary
    observer's logged ``y``, ``u``, and on the channels without a relation the primary's own
    ``f_hat``, ``J`` and flags.  ``detectable`` / ``size_ratio`` are its own: a relation's channel
    compares the noise-free response of its reconstruction to the fault with ``2 h - floor``; the
    other channels are the primary's."""
    import numpy as np

    from ..sim.diagnosers import run_parity
    from .reduce import detectability, noise_on_log

    if res.status != "ok" or base.status != "ok":
        return {**reduce_run(res, base, draw, variant, ctx, noise), "diagnoser": "parity"}
    dkey, _ = plant_keys(spec, draw)
    pd = parity_for(spec, dkey, draw.J)
    pr = run_parity(pd, res.y, res.u, t0=float(res.t[0]), theta=res.scenario.theta)
    stat = np.array(res.f_hat, dtype=float)
    J = np.broadcast_to(np.asarray(res.J if res.J is not None else draw.J, dtype=float), stat.shape).copy()
    flags = np.array(res.flag_times, dtype=float)
    for c in pd.channels:
        stat[:, c], J[:, c], flags[c] = pr.f_hat[:, c], pd.h[c], pr.flag_times[c]
    row = _post_row(spec, ctx, res, base, draw, variant, noise, primary_row, "parity", stat, flags, J)
    if not draw.fault_free and draw.fault_type != "dropout":
        c = spec.monitored.index(draw.fault_sensor)
        if c in pd.channels:
            t = res.t
            sensor = res.scenario.plant.sensor_index(draw.fault_sensor)
            f_fault = np.asarray(res.f[:, sensor], dtype=float) - noise_on_log(noise, draw.fault_sensor, t.size,
                                                                                ctx.log_every)
            log_dt = float(t[1] - t[0]) if t.size > 1 else ctx.dt * ctx.log_every
            pseudo = dataclasses.replace(res, J=J, observer=_KalmanAsObserver(draw.J))
            args = (pseudo, c, draw.onset, min(draw.fault_end, ctx.horizon), int(round(ctx.T_d / log_dt)))
            # detectable: what the reconstruction makes of the fault; size_ratio: the fault's own size
            row["detectable"] = detectability(t, pd.fault_response(c, f_fault), *args)["detectable"]
            row["size_ratio"] = detectability(t, f_fault, *args)["size_ratio"]
    return row


def _post_row(spec, ctx, res, base, draw, variant, noise, primary_row, name, stat, flag_times, h) -> dict:
    """The row of a diagnoser that post-processes the primary's log: ``res`` with ``stat`` (N, q)
    in place of ``f_hat``, ``flag_times`` (q,) and the constant thresholds ``h`` in place of ``J``,
    reduced as the observer's rows are (the ROC re-thresholds ``|stat|`` at scaled ``h``); the
    loop columns are NaN and ``detectable`` / ``size_ratio`` are the primary's (such a diagnoser
    has no minimum detectable fault of its own)."""
    import dataclasses

    import numpy as np

    pseudo = dataclasses.replace(res, f_hat=stat, flag_times=flag_times,
                                 J=np.broadcast_to(np.asarray(h, dtype=float), stat.shape).copy(),
                                 observer=_KalmanAsObserver(draw.J))
    row = {**reduce_run(pseudo, base, draw, variant, ctx, noise), "diagnoser": name}
    for c in _LOOP_COLUMNS + tuple(f"peak_dev_{m}" for m in spec.monitored):
        row[c] = float("nan")
    row["detectable"], row["size_ratio"] = primary_row["detectable"], primary_row["size_ratio"]
    return row


class _KalmanAsObserver:
    """What :func:`reduce_run` reads of an observer, for the rows of :func:`_post_row` (Kalman, CUSUM): ``J`` (the run's floor)
    and a ``threshold`` whose ``J_floor`` is that floor, so that the ROC re-thresholds
    ``|b_hat| J / h`` (the kernel-equivalent decision at the run's J)."""

    def __init__(self, J: float):
        self.J = float(J)
        self.threshold = self
        self.J_floor = float(J)


# =============================================================================================
# campaign
# =============================================================================================

def design_notes(obs, ctrl) -> dict:
    """What a campaign's nominal observer and controller were designed with, in words: the
    observer's gain (placed or robust, and why), the controller's gains (the preset's, the plant's
    default poles, LQR for the stated model error, or given) and the small-gain verdict over the
    stated model error (theory §4.9, §5.10)."""
    out = {}
    if obs is not None:
        od = obs.report.quantities.get("defaults", {}) or {}
        rob = "gain_synthesis" in obs.report.quantities
        out["observer gain"] = od.get("gain_synthesis") or ("robust (theory §4.9)" if rob else
                                                            "pole placement (theory §4.7)")
    if ctrl is not None:
        q = ctrl.report.quantities
        cd = q.get("defaults", {}) or {}
        out["controller gains"] = cd.get("gains") or str(cd.get("source", "given"))
        rs = q.get("robust_stability")
        if rs is not None:
            out["controller for the stated model error"] = (
                f"small-gain bound gamma = {rs['gamma']:.3g}: " +
                ("tolerated (gamma < 1)" if rs["tolerated"] else
                 "not guaranteed (gamma >= 1; some draws may make the loop unstable)"))
    return out


def preflight(spec: CampaignSpec) -> dict:
    """Design the nominal observer/controllers once, so a design that cannot work fails at once
    (as a ConfigError naming [observer] / [controller_design]) instead of in every run.  Returns
    :func:`design_notes` per compared (controller, diagnoser) (empty for a family designed at each
    draw's point)."""
    notes = {}
    if spec.plant.model == "family" and spec.plant.design == "operating-point":
        return notes
    shaped = {}
    if spec.needs_calibration and spec.calibrated is None:
        from .calibrate import shape_spec

        given = spec.detection.diagnoser_list
        spec = shape_spec(spec)                  # the design the calibration scales
        if "adaptive" not in given:              # its notes under the name the spec gives it
            shaped = {"adaptive": "calibrated: the adaptive threshold it scales"}
    draw = draw_run(spec, 0)
    dkey, _ = plant_keys(spec, draw)
    for v, dg in [("noftc", None)] + [(v, dg) for v in spec.controllers for dg in spec.detection.observer_diagnosers]:
        try:
            o, c = designs_for(spec, dkey, draw.J, v, dg)
            if v != "noftc" or dg is not None:
                name = dg or spec.detection.observer_diagnosers[0]
                notes[f"{v} ({shaped.get(name, name)})"] = design_notes(o, c)
        except ForkliftFTCError as exc:
            msg = " ".join(str(exc).split())
            key = "controller_design" if "controller" in type(exc).__name__.lower() or \
                "faulty" in msg or "K0" in msg else "observer"
            k = getattr(exc, "details", {}).get("plant")
            pts = family_points(spec)
            if k is not None and k < len(pts):
                msg += (f" (the family's plant at {pts[k][0]:g} m/s, {pts[k][1]:g} kg; in a campaign: [observer] "
                        "gain_synthesis = \"auto\" (the default) designs over the family's plants, with the exact "
                        "relations, theory §4.9, §4.12)")
            raise ConfigError(f"{spec.source}: [{key}] the nominal design fails: {msg}") from None
    for name, build in (("kalman", kalman_for), ("cusum", cusum_for), ("parity", parity_for)):
        if name not in spec.detection.diagnoser_list:
            continue
        try:
            build(spec, dkey, draw.J)
        except ForkliftFTCError as exc:
            raise ConfigError(f"{spec.source}: [detection] {name}: the nominal design fails: "
                              f"{' '.join(str(exc).split())}") from None
    return notes


def _chunk_task(spec: CampaignSpec, start: int, stop: int, threads):
    """Dask task: one chunk -> (start, stop, table, elapsed_s)."""
    t0 = time.perf_counter()
    table = run_chunk(spec, start, stop, threads=threads)
    return start, stop, table, time.perf_counter() - t0


def run_campaign(spec: CampaignSpec, out, *, resume: bool = False, scheduler=None, threads: int | None = None,
                 chunk_size: int | None = None, progress: bool = True, spec_text: str | None = None,
                 max_chunks: int | None = None, stream=None):
    """Run (or complete) a campaign into the directory ``out``.

    Parameters
    ----------
    spec : CampaignSpec
    out : path
        Campaign directory (created); holds the manifest, the spec and the Parquet chunks.
    resume : bool
        Complete the campaign already in ``out`` (must be the same spec); without it an existing
        campaign in ``out`` is an error.
    scheduler : str or distributed.Client, optional
        Dask scheduler address (or a Client): run the chunks on that cluster.  Default: local,
        the batch engine on all cores.
    threads : int, optional
        Engine threads for local execution (and per Dask task).
    chunk_size : int, optional
        Runs per chunk file (default ``[execution] chunk_size``); no effect on the results.
    progress : bool
        Show a progress bar with rate and ETA on ``stream`` (default stderr).
    spec_text : str, optional
        The TOML text of the spec, stored as ``campaign.toml`` (so ``--resume`` needs no SPEC).
    max_chunks : int, optional
        Stop after this many chunks (the campaign stays resumable).

    Returns
    -------
    CampaignStore of ``out``.
    """
    from .progress import Progress
    from .store import CampaignStore

    stream = sys.stderr if stream is None else stream
    if isinstance(scheduler, str):
        check_scheduler_address(scheduler)              # before the directory is created
    store = CampaignStore.open(out, spec, resume=resume, spec_text=spec_text)
    with store.locked():
        size = int(chunk_size or spec.execution.chunk_size)
        if size < 1:
            raise ParameterError(f"chunk_size must be >= 1, got {size}")
        ranges = store.pending_ranges(size)
        if max_chunks is not None:
            ranges = ranges[:max(0, int(max_chunks))]
        if ranges:
            notes = preflight(spec)
            if "designs" not in store.manifest:         # what the nominal designs were made with
                store.manifest["designs"] = notes
                store._write_manifest()
        if ranges and spec.needs_calibration:
            spec = _calibrated(spec, store, threads, progress, stream)
        bar = Progress(spec.runs, done=store.runs_done(), enabled=progress, stream=stream,
                       label=f"campaign {spec.name}")
        try:
            if scheduler is None:
                for a, b in ranges:
                    t0 = time.perf_counter()
                    table = run_chunk(spec, a, b, threads=threads, on_progress=bar.advance)
                    store.write_chunk(a, b, table, elapsed_s=time.perf_counter() - t0)
            else:
                _run_dask(spec, ranges, scheduler, threads, store, bar)
        finally:
            bar.close()
        store.finish_if_complete()
    return store


def _calibrated(spec: CampaignSpec, store, threads, progress: bool, stream) -> CampaignSpec:
    """``spec`` with its calibration (theory §4.14): the one in the manifest (a resumed campaign
    keeps it), else learnt now and written to the manifest before any chunk."""
    from ..design.calibration import ThresholdCalibration
    from .calibrate import calibrate_campaign, with_campaign_calibration

    d = store.manifest.get("calibration")
    if d is not None:
        cal = ThresholdCalibration.from_dict(d, source=f"{store.root}/manifest.json")
    else:
        t0 = time.perf_counter()
        cal = calibrate_campaign(spec, threads=threads, progress=progress, stream=stream)
        store.manifest["calibration"] = cal.to_dict()
        store.manifest["calibration_elapsed_s"] = time.perf_counter() - t0
        store._write_manifest()
    return with_campaign_calibration(spec, cal)


#: the address schemes of a Dask scheduler (distributed's communication backends)
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def check_scheduler_address(address) -> str:
    """``address`` if it is a Dask scheduler address, ``host:port`` or ``scheme://host:port``
    (scheme one of :data:`SCHEDULER_SCHEMES`, port 1-65535; or the ``inproc://...`` address of a
    cluster in this process); :class:`ParameterError` otherwise."""
    expected = (f"a Dask scheduler address host:port or scheme://host:port (scheme {', '.join(SCHEDULER_SCHEMES)}; "
                "e.g. tcp://10.0.0.5:8786)")
    if not isinstance(address, str):
        raise ArgumentTypeError(f"scheduler must be {expected} or a distributed.Client, got "
                                f"{type(address).__name__}")
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme == "inproc" and rest:          # a LocalCluster(processes=False) of this process
        return address
    host, colon, port = rest.rpartition(":")
    why = None
    if scheme not in SCHEDULER_SCHEMES:
        why = f"unknown scheme {scheme!r}"
    elif not colon or not port:
        why = "no port"
    elif not host or "/" in host:
        why = "no host" if not host else f"host {host!r} is not a host name"
    elif not port.isdigit() or not 1 <= int(port) <= 65535:
        why = f"port {port!r} is not a number in 1-65535"
    if why is not None:
        raise ParameterError(f"scheduler must be {expected}, got {address!r} ({why})")
    return address


def _run_dask(spec, ranges, scheduler, threads, store, bar) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - dask is a pinned dependency of the cluster extra
        raise ParameterError("--scheduler needs dask.distributed: pip install 'forklift-ftc[cluster]'") from None
    own = not isinstance(scheduler, Client)
    if own:
        try:
            client = Client(scheduler, timeout="20s")
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, distributed's own: any failure to connect
            msg = " ".join(str(exc).split()) or type(exc).__name__
            raise ParameterError(f"cannot connect to the Dask scheduler at {scheduler!r}: {msg} (the campaign in "
                                 f"{store.root} is resumable: rerun with --resume)") from None
    else:
        client = scheduler
    try:
        futures = [client.submit(_chunk_task, spec, a, b, threads, pure=False) for a, b in ranges]
        for fut in as_completed(futures):
            a, b, table, elapsed = fut.result()
            store.write_chunk(a, b, table, elapsed_s=elapsed)
            bar.advance(b - a)
    finally:
        if own:
            client.close()
