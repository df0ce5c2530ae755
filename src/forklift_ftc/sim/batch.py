"""Batch simulation: N runs in one compiled call, in parallel over the cores.

Every run is packed exactly as :func:`simulate` packs it (padded to common table sizes, which
changes nothing: padded rows are never active).  Two engines advance them:

* ``"scalar"``: the scalar ``kernel.run`` per run, parallel over runs; each run equals
  the same run simulated alone to the bit;
* ``"simd"``: :mod:`..runtime.batch_kernel`, the same step vectorised across runs (one SIMD lane
  per run, chunks of ``batch_kernel.LANES`` runs, parallel over the chunks) and specialised to
  what the runs share (``structure``), about 15x faster (``make bench``);
  each run equals the same run simulated alone to the bit: every engine computes the step in
  the definition's order with IEEE rounding and the step's own sine and tanh (theory §6.1; the
  one exception, a structural zero times an infinite or NaN value, which the lanes fold away,
  does not arise in a run that has not diverged).  The default, ``"auto"``, takes it from
  :data:`AUTO_SIMD_STEPS` steps on; below, a new structure's compile would cost more than it saves.

A run that diverges is flagged in its status and stops; the others finish.
"""

from __future__ import annotations

import os

import numpy as np

from .._validate import as_int
from ..errors import ArgumentTypeError, ParameterError
from ..faults import Noise, compile_faults
from ..runtime import batch_kernel as BK
from ..runtime import kernel as K
from ..runtime.layout import initial_state as initial_state_vector
from ..runtime.layout import record_columns
from ..runtime.rng import fill_streams
from .scenario import Scenario, steps_table
from .simulate import (
    MAX_LOG_ENTRIES,
    check_observe,
    SimState,
    log_rows,
    pack_run,
    resolve_designs,
    result_from_record,
)

#: Noise samples kept in memory per chunk of steps by the scalar engine (all runs together)
#: [float64 entries]: 8 MB, so that a chunk stays in the cache from its fill (runtime.rng) to the
#: kernel's read.  The simd engine draws its samples inside the kernel and keeps none.
NOISE_CHUNK_ENTRIES = 1_000_000


def _design_key(scn: Scenario):
    return (id(scn.plant), scn.monitored, scn.dt, repr(sorted(scn.observer_options.items())),
            scn.controller, scn.T_r, repr(sorted(scn.controller_options.items())), id(scn.calibration))


#: the batch engines (see the module docstring); "auto" picks one of the others
ENGINES = ("auto", "scalar", "simd", "c")
#: simulated steps of a batch (the sum of its runs' steps) from which engine "auto" takes the lane
#: engine.  Measured on the 2-core AMD EPYC (``make bench``, S1): the scalar batch 400-490 ns per
#: scenario-step, the lanes 26-29 ns, and a new structure's lane kernel 3-4 s to compile since its
#: bodies are lowered straight to LLVM IR (:mod:`..runtime.lane_ir`; 9-12 s before, as numba
#: source): the lanes finish first from about 7e6 steps on (3 s / 0.43 us).  1e7 leaves room for
#: a slower compile; it was 3e7 with the 10 s compile and 1e8 with the 25 s one.  Checked end to
#: end on 2026-12-24 with a cold kernel cache: 50 runs of S1 x 20 s (1e7 steps) took 5.1 s
#: scalar, 2.9 s simd; 75 runs 8.5 s against 3.3 s.
AUTO_SIMD_STEPS = 1e7


def simulate_batch(scenarios, *, observers=None, controllers=None, log_every: int = 100,
                   threads: int | None = None, engine: str = "auto", structure="auto",
                   observe=True, lanes: int | None = None) -> list:
    """Simulate N scenarios in one compiled, parallel call (theory §6 for each run).

    Parameters
    ----------
    scenarios : sequence of Scenario
        Same dimensions (n, m, p, q, d) and the same dt; horizons may differ.
    observers, controllers : sequence, optional
        Designs per run (default: designed from each scenario; runs whose plant object, monitored
        set and options are the same share one design).
    log_every : int
        Log decimation (default 100 steps).
    threads : int, optional
        Worker threads (default: numba's, i.e. all cores).
    engine : {"auto", "scalar", "simd"}
        ``"scalar"``: one scalar kernel call per run (equal to single runs to the bit);
        ``"simd"``: the step vectorised across runs (about 15x faster; the same bits, as above).
        The first simd call for a new structure compiles its kernel (about 4 s; cached on disk
        after).  ``"auto"`` (default): ``"simd"`` from
        :data:`AUTO_SIMD_STEPS` simulated steps (all runs together) on, where it finishes first
        even with its compile, else ``"scalar"``.  ``"c"``: the scalar engine's step printed as
        C (:mod:`..runtime.ckernel`, theory §6.1), one run after the other on one core: the scalar
        engine's bits (a check of the C, not a faster path).
    structure : "auto", "none" or dict, simd engine only
        What the simd kernel may compile in (:func:`..runtime.batch_kernel.batch_structure`):
        parameters that every run of the batch shares are read once per call for all lanes, and
        those that are small integers (the zeros and ones of C, sparse matrices, fault kinds,
        channels, modes) become literals, so that their terms vanish.  ``"auto"`` (default): every
        parameter the runs of this batch share; ``"none"``: nothing; a dict ``{block: None |
        indices}`` (blocks of :data:`..runtime.kernel.P_FIELDS`, indices within the block, None:
        the whole block): only those, which must then be equal in every run (checked).  The results
        are the same bits whatever the structure (what it compiles in is exact); a fixed dict
        makes every batch of runs of the same kind (a campaign's chunks) reuse one kernel.
    observe : bool or sequence of bool
        Per run (or for all): False skips the observer (see :func:`simulate`; only for open-loop
        or ``"noftc"`` runs).  A simd batch in which no run observes compiles without it.
    lanes : int, optional, simd engine only
        Runs per lane chunk (default :data:`..runtime.batch_kernel.LANES`); 1 gives the one-lane
        kernel that ``simulate(engine="simd")`` uses.  The results do not depend on it.

    Returns
    -------
    list of SimResult, in the order of ``scenarios``; ``status`` is "ok" or "diverged" per run.
    """
    scenarios = list(scenarios)
    if not scenarios:
        raise ParameterError("scenarios must hold at least one Scenario")
    for i, s in enumerate(scenarios):
        if not isinstance(s, Scenario):
            raise ArgumentTypeError(f"scenarios[{i}] must be a Scenario, got {type(s).__name__}")
    log_every = as_int("log_every", log_every, low=1)
    if not isinstance(engine, str):
        raise ArgumentTypeError(f"engine must be a str, got {type(engine).__name__}")
    if engine not in ENGINES:
        raise ParameterError(f"unknown engine {engine!r}; known: {', '.join(ENGINES)}")
    N = len(scenarios)
    if engine == "auto":
        engine = "simd" if sum(s.n_steps for s in scenarios) >= AUTO_SIMD_STEPS else "scalar"
    L = BK.LANES if lanes is None else as_int("lanes", lanes, low=1)
    for name, seq in (("observers", observers), ("controllers", controllers)):
        if seq is not None and len(seq) != N:
            raise ParameterError(f"{name} must hold one design per scenario ({N}), got {len(seq)}")
    dt = scenarios[0].dt
    if any(s.dt != dt for s in scenarios):
        raise ParameterError("all scenarios of a batch must share dt; got " +
                             ", ".join(sorted({repr(s.dt) for s in scenarios})))
    cache, designs = {}, []
    for i, s in enumerate(scenarios):
        o = observers[i] if observers is not None else None
        c = controllers[i] if controllers is not None else None
        key = _design_key(s)
        if o is None and c is None and key in cache:
            designs.append(cache[key])
            continue
        od, cd = resolve_designs(s, o, c)
        if o is None and c is None:
            cache[key] = (od, cd)
        designs.append((od, cd))
    # table sizes of the batch (rows of the fault and reference tables, noise streams), then one
    # packing per run padded to them (padded rows are never active)
    nf = max(compile_faults(s.faults, s.plant, 0)[0].shape[0] for s in scenarios)
    ns = max(steps_table(s.reference, s.plant.n_inputs).shape[0] for s in scenarios)
    nn = max(sum(isinstance(f, Noise) for f in s.faults) for s in scenarios)
    if isinstance(observe, (bool, np.bool_)):
        observe = [bool(observe)] * N
    else:
        observe = list(observe)
        if len(observe) != N:
            raise ParameterError(f"observe must be a bool or hold one bool per scenario ({N}), got {len(observe)}")
    for s, (od, cd), ob in zip(scenarios, designs, observe):
        check_observe(ob, s, cd)
    packed = {}                          # the design part of P, packed once per design (pack_run)
    specs = [pack_run(s, od, cd, nf=nf, ns=ns, nn=nn, observe=ob, designs=packed)
             for s, (od, cd), ob in zip(scenarios, designs, observe)]
    dims0 = specs[0].layout.dims
    core = ("n", "m", "p", "q", "d")
    for i, sp in enumerate(specs):
        if any(sp.layout.dims[k] != dims0[k] for k in core) or \
                not np.array_equal(sp.layout.I[K.OFF_S:K.OFF_S + dims0["q"]], specs[0].layout.I[K.OFF_S:K.OFF_S + dims0["q"]]):
            raise ParameterError(f"scenarios[{i}] has dimensions {[sp.layout.dims[k] for k in core]} or a monitored set "
                                 f"other than scenarios[0] ({[dims0[k] for k in core]}); a batch needs one layout")
    lay = specs[0].layout
    n, m, p, q = (lay.dims[k] for k in ("n", "m", "p", "q"))
    k1s = np.array([s.n_steps for s in scenarios], dtype=np.int64)
    kmax = int(k1s.max())
    _, n_rows = log_rows(0, kmax, log_every)
    width = record_columns(n, m, p, q)["_width"]
    if N * n_rows * width > MAX_LOG_ENTRIES:
        raise ParameterError(f"the batch log would hold {N} x {n_rows} x {width} entries "
                             f"({N * n_rows * width * 8 / 1e9:.1f} GB); raise log_every or split the batch")
    x0 = {}                              # one initial state per rho0 (by its bits)
    for od, _ in designs:
        x0.setdefault(np.float64(od.rho0).tobytes(), od.rho0)
    x0 = {k: initial_state_vector(lay, v) for k, v in x0.items()}
    Xs = np.stack([x0[np.float64(od.rho0).tobytes()] for od, _ in designs])
    Ps = np.ascontiguousarray(np.stack([sp.P for sp in specs]))
    recs = np.empty((N, n_rows, width))   # every logged row is written whole; results see rows[:count]
    rows = np.zeros(N, dtype=np.int64)
    status = np.zeros(N, dtype=np.int64)
    kend = np.zeros(N, dtype=np.int64)
    from ..runtime.rng import stream_key

    keys = [[stream_key(f.seed) for f in sp.noise_faults] for sp in specs]     # noise stream keys
    old_threads = None
    if threads is not None:
        import numba

        threads = as_int("threads", threads, low=1)
        old_threads = numba.get_num_threads()
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        if engine == "simd":
            shared = _structure(lay, Ps, structure)
            Xs = _run_simd(lay, Xs, Ps, k1s, dt, nn, keys, log_every, recs, rows, status, kend, shared, L,
                           threads)
        elif engine == "c":
            from ..runtime.ckernel import kernel_c

            _run_scalar(lay, Xs, Ps, k1s, kmax, dt, nn, keys, log_every, recs, rows, status, kend, threads,
                        run_batch=kernel_c().run_batch)
        else:
            _run_scalar(lay, Xs, Ps, k1s, kmax, dt, nn, keys, log_every, recs, rows, status, kend, threads)
    finally:
        if old_threads is not None:
            import numba

            numba.set_num_threads(old_threads)
    out = []
    for r, (s, (od, cd)) in enumerate(zip(scenarios, designs)):
        final = SimState(int(kend[r]), Xs[r].copy(), (n, m, p, q))
        out.append(result_from_record(s, od, cd, recs[r, :rows[r]], final, log_every, int(status[r]), lay))
    return out


def _run_scalar(lay, Xs, Ps, k1s, kmax, dt, nn, keys, log_every, recs, rows, status, kend, threads=None,
                run_batch=None) -> None:
    """The scalar engine: ``kernel.run_batch`` (or ``run_batch``, the C kernel's) over chunks of
    steps (noise drawn per chunk)."""
    run_batch = K.run_batch if run_batch is None else run_batch
    N = Xs.shape[0]
    Ws = np.zeros((N, lay.nW))
    kcur = np.zeros(N, dtype=np.int64)
    chunk = kmax if nn == 0 else max(1, min(kmax, NOISE_CHUNK_ENTRIES // max(1, N * nn)))
    if nn:
        karr, idx = _noise_index(keys, [[(r, j) if j < len(keys[r]) else None for j in range(nn)] for r in range(N)])
    for c0 in range(0, kmax, chunk):
        c1 = min(kmax, c0 + chunk)
        noises = np.empty((N, c1 - c0 if nn else 1, nn))
        if nn:
            fill_streams(karr, idx, c0, noises)
        ends = np.minimum(k1s, c1)   # a run ends at its own horizon
        run_batch(kcur, ends, dt, Xs, Ps, lay.I, Ws, noises, c0, log_every, recs, rows, status, kend)
        kcur = kend.copy()


def _noise_index(keys, slots) -> tuple[np.ndarray, np.ndarray]:
    """``(karr, idx)`` for :func:`forklift_ftc.runtime.rng.fill_streams`: ``keys[r][j]`` is the key of
    run r's j-th noise stream (:func:`forklift_ftc.runtime.rng.stream_key`), ``slots[g][w]`` names the
    ``(r, j)`` stream of column w of group g (None: zeros).  Built once per batch; each chunk of
    steps is then one compiled pass, in parallel over the groups."""
    streams = sorted({sl for row in slots for sl in row if sl is not None})
    at = {sl: i for i, sl in enumerate(streams)}
    karr = np.array([keys[r][j] for r, j in streams], dtype=np.uint64)
    idx = np.array([[-1 if sl is None else at[sl] for sl in row] for row in slots], dtype=np.int64)
    return karr, idx


def _structure(lay, Ps: np.ndarray, structure) -> tuple:
    """The shared parameters of a simd batch (see ``simulate_batch``'s ``structure``)."""
    if isinstance(structure, str):
        if structure == "auto":
            return BK.batch_structure(Ps, BK.literal_classes(lay.I))
        if structure == "none":
            return ()
        raise ParameterError(f"structure must be 'auto', 'none' or a dict of blocks, got {structure!r}")
    if not isinstance(structure, dict):
        raise ArgumentTypeError(f"structure must be 'auto', 'none' or a dict, got {type(structure).__name__}")
    idx = []
    for block, sel in structure.items():
        if block not in lay.P_slices:
            raise ParameterError(f"structure: unknown parameter block {block!r}; known: {', '.join(K.P_FIELDS)}")
        sl = lay.P_slices[block]
        size = sl.stop - sl.start
        local = np.arange(size) if sel is None else np.asarray(sel, dtype=np.int64).ravel()
        if local.size and (local.min() < 0 or local.max() >= size):
            raise ParameterError(f"structure: indices of block {block!r} must lie in [0, {size}), got {sel!r}")
        cols = sl.start + local
        bad = ~np.all(Ps[:, cols] == Ps[0, cols], axis=0)
        if bad.any():
            raise ParameterError(f"structure: block {block!r} entries {local[bad][:5].tolist()} differ between "
                                 "the runs of the batch; they cannot be shared")
        idx.append(cols)
    if not idx:
        return ()
    cols = np.unique(np.concatenate(idx))
    full = dict(BK.batch_structure(Ps[:, cols], BK.literal_classes(lay.I)[cols]))
    return tuple((int(c), full[k]) for k, c in enumerate(cols))


def _run_simd(lay, Xs, Ps, k1s, dt, nn, keys, log_every, recs, rows, status, kend, shared, L,
              threads=None) -> np.ndarray:
    """The lane engine (:mod:`..runtime.batch_kernel`); returns the final states (N, nX).

    Runs are sorted by horizon (stable) before they are cut into lane chunks, so that a chunk's
    lanes end together; records and states are written per run in the original order.
    """
    mod = BK.kernel_for(lay.I, L, shared)
    order = np.argsort(-k1s, kind="stable")
    B, lane_pos = BK.pack_lanes(lay.I, Xs[order], Ps[order], L)
    runs = np.where(lane_pos >= 0, order[np.maximum(lane_pos, 0)], -1).astype(np.int64)
    C = runs.shape[0]
    Xout = Xs.copy()
    # the kernel draws the noise itself, step by step (runtime.rng.fill_row): it needs the keys only
    keys_c = np.zeros((C, max(nn * L, 1)), dtype=np.uint64)
    on_c = np.zeros((C, max(nn * L, 1)))
    if nn:
        karr, idx = _noise_index(keys, [[(runs[c, l], j) if runs[c, l] >= 0 and j < len(keys[runs[c, l]]) else None
                                         for j in range(nn) for l in range(L)] for c in range(C)])
        keys_c[:] = karr[np.maximum(idx, 0)]
        on_c[:] = idx >= 0
    BK.run_lanes(mod, 0, k1s, dt, B, keys_c, on_c, runs, log_every, recs, rows, status, kend, Xout)
    return Xout


def default_threads() -> int:
    """Cores numba will use (NUMBA_NUM_THREADS, else the CPU count)."""
    return int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1))
