"""Single closed-loop (or open-loop) simulation: builds arrays, calls the kernel, reads results (§6)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validate import as_float, as_int
from ..design.controller import ControllerDesign, controller_for_loop
from ..design.observer import ObserverDesign, check_observer_model, design_observer
from ..errors import ArgumentTypeError, DimensionError, ParameterError
from ..faults import Noise, compile_faults
from ..runtime import kernel as K
from ..runtime import schema as S
from ..models.discrete import increment_form
from ..runtime.layout import Layout, make_layout, pack_design, put_run_blocks, record_columns
from ..runtime.layout import initial_state as initial_state_vector
from .scenario import Scenario, steps_table

STATUS_NAMES = {K.STATUS_OK: "ok", K.STATUS_DIVERGED: "diverged"}


@dataclass(frozen=True, eq=False)
class SimState:
    """Every evolving quantity of a run at step ``k`` (time ``k dt``); pass it back to continue.

    ``X`` is the kernel's flat state vector (plant, filter, observer, rho, reference model,
    surface integral and offset, held samples, flags); ``dims`` the sizes it was made for.
    Use :meth:`view` to read one part, e.g. ``state.view("rho")``.
    """

    k: int
    X: np.ndarray
    dims: tuple

    def check(self, layout) -> None:
        """Raise :class:`DimensionError` unless the state fits a run with ``layout``."""
        want = tuple(layout.dims[k] for k in ("n", "m", "p", "q"))
        if tuple(self.dims) != want or not isinstance(self.X, np.ndarray) or self.X.shape != (layout.nX,) \
                or self.X.dtype != np.float64:
            raise DimensionError(f"initial_state was made for (n, m, p, q) = {tuple(self.dims)} with "
                                 f"{getattr(self.X, 'shape', None)} entries; this scenario needs {want} with "
                                 f"({layout.nX},)")
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k < 0:
            raise ParameterError(f"initial_state.k must be a step index >= 0, got {self.k!r}")

    def view(self, name: str) -> np.ndarray:
        """A copy of one part (the blocks of :data:`forklift_ftc.runtime.schema.X_FIELDS`): x, z, xh,
        rho, xs, integ, sig_off, yhold, dstate, wthr or par."""
        slices, _ = S.block_slices(S.X_FIELDS, S.x_sizes(*self.dims))
        if name not in slices:
            raise ParameterError(f"unknown state part {name!r}; known: {', '.join(slices)}")
        return self.X[slices[name]].copy()

    def copy(self) -> "SimState":
        return SimState(self.k, self.X.copy(), tuple(self.dims))


@dataclass(frozen=True, eq=False)
class SimResult:
    """Logged trajectories of one run.

    Attributes (K logged samples)
    ----------
    t : (K,) time [s]
    x : (K, n) true plant state
    y : (K, p) measured sensors (NaN where a sample dropped out; never altered)
    f : (K, p) true additive-equivalent fault of the conditioned signal
    f_hat : (K, q) reconstructed faults of the monitored sensors, the ones the flags test (a
                   channel's exact parity relation where the observer has one, theory §4.12)
    flags : (K, q) latched detection flags (0/1)
    rho : (K, q) adaptive gains
    u : (K, m) plant input;  r : (K, m) reference;  xs : (K, n) reference-model state
    sigma : (K, m) sliding variable;  nu : (K, q) switching injection
    flag_times : (q,) time each flag latched [s] (NaN: never), exact even with decimation
    status : "ok" or "diverged"
    final_state : SimState to continue the run
    J : (K, q) detection threshold J_i(t) each flag was tested against (theory §4.8; constant
        ``observer.J`` without an adaptive threshold)
    f_obs : (K, q) the observer's own reconstruction (before a channel's parity relation or decision
        smoothing; ``f_hat`` is the statistic the flags test), which a sequential decision accumulates
        (theory §4.13)
    """

    scenario: Scenario
    observer: ObserverDesign
    controller: ControllerDesign | None
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    f: np.ndarray
    f_hat: np.ndarray
    flags: np.ndarray
    rho: np.ndarray
    u: np.ndarray
    r: np.ndarray
    xs: np.ndarray
    sigma: np.ndarray
    nu: np.ndarray
    flag_times: np.ndarray
    status: str
    final_state: SimState
    log_every: int
    J: np.ndarray | None = None
    f_obs: np.ndarray | None = None

    @property
    def monitored_names(self) -> tuple[str, ...]:
        return self.observer.monitored_names

    def theta(self) -> np.ndarray:
        """The output disturbance theta at the logged times, shape (K, d) (zeros when off)."""
        d = self.scenario.plant.n_disturbances
        th = self.scenario.theta
        if th is None:
            return np.zeros((self.t.size, d))
        return th.values(self.t, d)

    def reconstruction_target(self) -> np.ndarray:
        """What ``f_hat`` estimates, shape (K, q): ``f_S``, or ``f_S + F_S^T H theta`` in theta mode 2 (§4.5)."""
        mon = list(self.observer.monitored)
        target = self.f[:, mon]
        if self.observer.theta_mode == 2:
            target = target + self.theta() @ self.scenario.plant.H[mon, :].T
        return target

    def plot(self, **kw):
        """Measured vs true outputs and faults vs reconstructions (a matplotlib Figure, the paper's Figs 4-6)."""
        from ..plots.figures import plot_reconstruction

        return plot_reconstruction(self, **kw)

    def to_dataframe(self):
        """A pandas DataFrame indexed by t, one column per logged signal (``x_gamma``, ``fhat_p``, ...)."""
        import pandas as pd

        plant = self.scenario.plant
        cols = {}
        for j, s in enumerate(plant.state_names):
            cols[f"x_{s}"] = self.x[:, j]
        for j, s in enumerate(plant.sensor_names):
            cols[f"y_{s}"] = self.y[:, j]
            cols[f"f_{s}"] = self.f[:, j]
        for j, s in enumerate(self.monitored_names):
            cols[f"fhat_{s}"] = self.f_hat[:, j]
            cols[f"flag_{s}"] = self.flags[:, j].astype(bool)
            cols[f"rho_{s}"] = self.rho[:, j]
        for j, s in enumerate(plant.input_names):
            cols[f"u_{s}"] = self.u[:, j]
            cols[f"r_{s}"] = self.r[:, j]
        return pd.DataFrame(cols, index=pd.Index(self.t, name="t"))


@dataclass(frozen=True, eq=False)
class RunSpec:
    """A run packed for the kernel: its layout, parameter vector and noise faults."""

    layout: Layout
    P: np.ndarray
    noise_faults: tuple
    rho0: float


def pack_run(scenario: Scenario, observer: ObserverDesign, controller: ControllerDesign | None, *,
             nf: int | None = None, ns: int | None = None, nn: int | None = None, observe: bool = True,
             designs: dict | None = None) -> RunSpec:
    """Pack one run for the kernel; the table sizes may be padded up (for batches).

    ``designs``, a dict the caller keeps (one batch's), holds the design part of P
    (:func:`~forklift_ftc.runtime.layout.pack_design`) by the designs, plant, dt and layout it was
    packed for: runs of one design then copy it and write only their own blocks.  The packed P
    is the same as without it.
    """
    plant = scenario.plant
    check_observer_model(observer, scenario.discretisation, f"scenario {scenario.name!r}")
    n, m, p, q, d = plant.n_states, plant.n_inputs, plant.n_sensors, len(observer.monitored), plant.n_disturbances
    ftab, _ = compile_faults(scenario.faults, plant, 0)
    noise_faults = tuple(f for f in scenario.faults if isinstance(f, Noise))
    sig_tab = steps_table(scenario.reference, m)
    nf = ftab.shape[0] if nf is None else nf
    ns = sig_tab.shape[0] if ns is None else ns
    nn = len(noise_faults) if nn is None else nn
    layout = make_layout(n=n, m=m, p=p, q=q, d=d, nf=nf, ns=ns, nn=nn, monitored=list(observer.monitored))
    Ap, Bp = truth_increments(scenario)
    th = scenario.theta.table(d) if scenario.theta is not None else np.zeros((d, 4))
    # the key holds the objects themselves beside their ids, so that no id is reused while the
    # dict lives
    key = (id(observer), id(controller), id(plant), scenario.dt, scenario.discretisation, bool(observe),
           layout.I.tobytes())
    hit = designs.get(key) if designs is not None else None
    if hit is None:
        An, Bn = increment_form(plant.A, plant.B, scenario.dt, discretisation=scenario.discretisation)
        P0 = pack_design(layout, An=An, Bn=Bn, plant=plant, observer=observer, controller=controller,
                         dt=scenario.dt, observe=observe)
        if designs is not None:
            designs[key] = ((observer, controller, plant), P0)
        P = P0.copy() if designs is not None else P0
    else:
        P = hit[1].copy()
    put_run_blocks(P, layout, Ap=Ap, Bp=Bp, theta_table=th, sig_tab=sig_tab, ftab=ftab)
    return RunSpec(layout, P, noise_faults, observer.rho0)


def truth_increments(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The truth ``(A + dA, B + dB)`` in the kernel's increment form for the scenario's sample time
    and discretisation (:func:`forklift_ftc.models.discrete.increment_form`)."""
    unc = scenario.uncertainty
    Ap = scenario.plant.A + (unc.dA if unc is not None else 0.0)
    Bp = scenario.plant.B + (unc.dB if unc is not None else 0.0)
    try:
        return increment_form(Ap, Bp, scenario.dt, discretisation=scenario.discretisation)
    except ParameterError as exc:
        extra = "" if unc is None else f" (with the uncertainty: max |dA| = {float(np.abs(unc.dA).max()):.3g})"
        raise ParameterError(f"the scenario's truth A + dA{extra}: {exc}") from None


def noise_block(noise_faults, k0: int, k1: int, nn: int) -> np.ndarray:
    """Standard-normal samples of steps k0..k1-1, shape (k1-k0, nn) (§2: one per step; column j
    is the counter-based stream of ``noise_faults[j]``'s seed, :mod:`forklift_ftc.runtime.rng`)."""
    from ..runtime.rng import fill_streams, stream_key

    out = np.zeros((1, max(k1 - k0, 0), nn))
    if nn and noise_faults:
        keys = np.array([stream_key(f.seed) for f in noise_faults], dtype=np.uint64)
        idx = np.array([[j if j < len(noise_faults) else -1 for j in range(nn)]], dtype=np.int64)
        fill_streams(keys, idx, int(k0), out)
    return out[0]


def designs_for_scenario(scenario: Scenario, *, observer: ObserverDesign | None = None,
                         controller: ControllerDesign | None = None, observer_options: dict | None = None,
                         controller_options: dict | None = None, observe: bool = True, calibrate: bool = True):
    """The observer and controller a scenario runs with: the one recipe that designs them from
    the scenario's fields (used by :func:`simulate`, :func:`simulate_batch`,
    :func:`~forklift_ftc.comparison.run_case`, ``forklift-ftc design`` and ``monitor``).

    Parameters
    ----------
    scenario : Scenario
        Its plant, monitored sensors, dt, observer options, controller variant and options, T_r,
        discretisation and calibration.
    observer : ObserverDesign, optional
        Run with this observer (checked: the scenario's dimensions, designed for its dt) instead of
        ``design_observer(scenario.plant, scenario.monitored, dt=scenario.dt,
        **{**scenario.observer_options, **observer_options})`` followed, where the scenario has a
        calibration and ``calibrate``, by :func:`~forklift_ftc.design.calibration.with_calibration`
        (theory §4.14).
    controller : ControllerDesign, optional
        Run with this controller (checked: the scenario's variant and T_r) instead of
        ``design_controller(scenario.plant, monitored=scenario.monitored, T_r=scenario.T_r,
        variant=scenario.controller, dt=scenario.dt, **{**scenario.controller_options,
        **controller_options})``.  Ignored (None comes back) for an open-loop scenario
        (``scenario.controller is None``).
    observer_options, controller_options : dict, optional
        Options over the scenario's own (only where that design is made here).
    observe : bool
        False for a run that does not evaluate the observer (the observer is then designed with
        ``check_rate=False``: it need not be valid at dt).
    calibrate : bool
        Apply the scenario's calibration to a designed observer (False: the design's own threshold).

    Returns
    -------
    (ObserverDesign, ControllerDesign or None)
        A designed controller fed by the estimate (``state_source == "estimate"``, theory §5.8) is
        designed with the observer (its report holds the observer-controller loop check, kept as
        ``loop_check``) where the scenario is sampled by ZOH; the loop of every estimate
        controller is checked at the scenario's dt and discretisation
        (:func:`check_designed_loop`: a failing loop raises DesignError unless the controller was
        designed with ``check_faulty_loops=False``).
    """
    plant = scenario.plant
    dt = scenario.dt
    if observer is None:
        opts = {**scenario.observer_options, **(observer_options or {})}
        if not observe:
            opts["check_rate"] = False
        observer = design_observer(plant, scenario.monitored, dt=dt, **opts)
        if calibrate and scenario.calibration is not None:   # a threshold calibrated on healthy data (§4.14)
            from ..design.calibration import with_calibration

            observer = with_calibration(observer, scenario.calibration)
    elif observer_options:
        raise ParameterError("observer_options apply to an observer designed here; an observer was given")
    elif not isinstance(observer, ObserverDesign):
        raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    elif observer.plant.A.shape != plant.A.shape or observer.plant.C.shape != plant.C.shape:
        raise ParameterError("observer was designed for a plant of other dimensions than the scenario's")
    elif not math.isclose(observer.dt, dt, rel_tol=1e-9):
        raise ParameterError(f"observer was designed (loop gain checked) for dt = {observer.dt}, "
                             f"the scenario runs at dt = {dt}; design it for the scenario's dt")
    if scenario.controller is None:
        return observer, None
    if controller is None:
        opts = dict(monitored=scenario.monitored, T_r=scenario.T_r, variant=scenario.controller, dt=dt)
        opts.update(scenario.controller_options)
        opts.update(controller_options or {})
        # the observer-controller loop (theory §5.8) checked with the design's observer, in its report
        controller = controller_for_loop(plant, observer=observer if scenario.discretisation == "zoh" else None,
                                         **opts)
    elif controller_options:
        raise ParameterError("controller_options apply to a controller designed here; a controller was given")
    elif not isinstance(controller, ControllerDesign):
        raise ArgumentTypeError(f"controller must be a ControllerDesign, got {type(controller).__name__}")
    else:
        if controller.variant != scenario.controller:
            raise ParameterError(f"controller was designed as variant {controller.variant!r}, scenario "
                                 f"{scenario.name!r} runs {scenario.controller!r}; pass "
                                 f"controller.with_variant({scenario.controller!r}) or set the scenario's controller")
        same_T_r = controller.T_r == scenario.T_r or math.isclose(controller.T_r, scenario.T_r, rel_tol=1e-12)
        if controller.variant != "noftc" and not same_T_r:          # "noftc" never switches
            raise ParameterError(f"controller was designed with T_r = {controller.T_r} s, scenario "
                                 f"{scenario.name!r} has T_r = {scenario.T_r} s (the metrics measure recovery "
                                 "from the scenario's T_r); design the controller with the scenario's T_r")
    if controller.state_source == "estimate":
        check_designed_loop(scenario, observer, controller)
    return observer, controller


def resolve_designs(scenario: Scenario, observer, controller, *, observe: bool = True):
    """:func:`designs_for_scenario` with the given designs (None: designed from the scenario)."""
    return designs_for_scenario(scenario, observer=observer, controller=controller, observe=observe)


def check_designed_loop(scenario: Scenario, observer: ObserverDesign, controller: ControllerDesign):
    """The observer-controller loop of a controller fed by the estimate (theory §5.8), at the
    scenario's dt and discretisation: reused from the design where it was checked with this
    observer there, else computed; a failing loop raises DesignError unless the controller was
    designed with ``check_faulty_loops=False``.  Returns the loop report."""
    from ..design.loop import check_loop, failure_message
    from ..errors import DesignError

    rep = controller.loop_check
    if not (rep is not None and controller.loop_observer is observer
            and math.isclose(rep.quantities["dt"], scenario.dt, rel_tol=1e-12)
            and rep.quantities["discretisation"] == scenario.discretisation):
        rep = check_loop(scenario.plant, observer, controller, dt=scenario.dt, discretisation=scenario.discretisation)
    if not rep.passed and controller.check_faulty_loops:
        raise DesignError(f"scenario {scenario.name!r}: the observer-controller loop is unstable: "
                          f"{failure_message(rep)} (theory §5.8); or design the controller with "
                          "check_faulty_loops=False", condition=rep.failed()[0].name,
                          details={"loops": rep.quantities["loops"]})
    return rep


def check_observe(observe, scenario: Scenario, controller) -> None:
    """Validate ``observe``: a bool, and False only where the loop does not use the observer."""
    if not isinstance(observe, (bool, np.bool_)):
        raise ArgumentTypeError(f"observe must be a bool, got {type(observe).__name__}")
    if not observe and controller is not None and getattr(controller, "state_source", None) == "estimate":
        raise ParameterError(f"observe=False needs a loop that does not use the observer; scenario "
                             f"{scenario.name!r} feeds the observer's estimate to the controller (state_source "
                             "'estimate', theory §5.8), also in 'noftc'")
    if not observe and controller is not None and controller.variant != "noftc":
        raise ParameterError(f"observe=False needs a loop that does not use the observer (open loop or "
                             f"controller 'noftc'); scenario {scenario.name!r} runs {controller.variant!r}")


#: Largest log a single call may allocate [float64 entries] (8 GB); beyond it, decimate.
MAX_LOG_ENTRIES = 1_000_000_000


def log_rows(k0: int, k1: int, log_every: int) -> tuple[int, int]:
    """(first logged step, number of rows) for steps k0..k1-1 logged every ``log_every``."""
    first = -(-k0 // log_every) * log_every
    return first, max(0, -(-(k1 - first) // log_every))


def result_from_record(scenario, observer, controller, rec, final: SimState, log_every: int, status: int,
                       layout: Layout) -> "SimResult":
    """A SimResult from a kernel record array and the final state."""
    dims = layout.dims
    q = dims["q"]
    cols = record_columns(dims["n"], dims["m"], dims["p"], q)
    ft = layout.view(final.X, "dstate", "flag_time").copy()
    ft[ft < 0] = np.nan
    g = {name: rec[:, sl] for name, sl in cols.items() if name != "_width"}
    return SimResult(scenario=scenario, observer=observer, controller=controller, t=g["t"][:, 0], x=g["x"],
                     y=g["y"], f=g["f"], f_hat=g["f_hat"], flags=g["flags"], rho=g["rho"], u=g["u"], r=g["r"],
                     xs=g["xs"], sigma=g["sigma"], nu=g["nu"], flag_times=ft, status=STATUS_NAMES[int(status)],
                     final_state=final, log_every=log_every, J=g["J"], f_obs=g["f_obs"])


def check_engine(engine) -> str:
    """``engine`` if it names a single-run engine ("scalar", "simd" or "c"), else ParameterError."""
    if not isinstance(engine, str) or engine not in ("scalar", "simd", "c"):
        raise ParameterError(f"engine must be 'scalar', 'simd' or 'c', got {engine!r}")
    return engine


def simulate(scenario: Scenario, *, observer: ObserverDesign | None = None,
             controller: ControllerDesign | None = None, log_every: int = 1,
             t_end: float | None = None, initial_state: SimState | None = None,
             observe: bool = True, engine: str = "scalar") -> SimResult:
    """Simulate a scenario with fixed-step forward Euler (theory §6).

    Parameters
    ----------
    scenario : Scenario
    observer : ObserverDesign, optional
        Default: ``design_observer(scenario.plant, scenario.monitored, dt=scenario.dt,
        **scenario.observer_options)``, deciding with ``scenario.calibration`` where it has one
        (theory §4.14).
    controller : ControllerDesign, optional
        Default: designed from ``scenario.controller_options`` with the scenario's variant and
        ``T_r``; ignored (open loop) when ``scenario.controller is None``.
    log_every : int
        Log decimation: record every k-th step (1 = every step).
    t_end : float, optional
        Stop at this time instead of the horizon (for split runs).
    initial_state : SimState, optional
        Continue from a previous run's ``final_state``.
    observe : bool
        False: do not evaluate the observer (``f_hat`` and ``nu`` are 0, no flag latches, the
        observer states and gains stay at their initial values).  Only for runs whose loop does not use it -- open loop, or ``"noftc"`` -- e.g.
        fault-free reference trajectories, which it gives at a fraction of the cost; the plant
        trajectory is then the same as with the observer.
    engine : {"scalar", "simd", "c"}
        ``"c"``: the scalar kernel's step printed as C and compiled (theory §6.1,
        :mod:`..runtime.ckernel`; needs a C compiler).  ``"scalar"`` (default): the kernel of
        :mod:`..runtime.kernel`.  ``"simd"``: the kernel generated for this run's layout and
        parameters (:mod:`..runtime.batch_kernel` with one lane: dimensions unrolled, the
        structural zeros and ones of the matrices compiled in), about 4x faster per step.  All
        three give the same bits: each computes the step in the definition's order with IEEE
        rounding and the step's own sine and tanh (theory §6.1).  The simd engine's first use for
        a new structure compiles the kernel
        (about 4 s, cached on disk).  Whole runs only (no ``t_end`` / ``initial_state``).

    Returns
    -------
    SimResult
    """
    if not isinstance(scenario, Scenario):
        raise ArgumentTypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    log_every = as_int("log_every", log_every, low=1)
    check_engine(engine)
    observer, controller = resolve_designs(scenario, observer, controller, observe=observe is not False)
    check_observe(observe, scenario, controller)
    if engine == "simd":
        if t_end is not None or initial_state is not None:
            raise ParameterError("engine='simd' runs whole runs; t_end and initial_state need engine='scalar'")
        from .batch import simulate_batch

        return simulate_batch([scenario], observers=[observer], controllers=[controller], log_every=log_every,
                              engine="simd", observe=observe, lanes=1)[0]
    dt = scenario.dt
    if t_end is not None:
        t_end = as_float("t_end", t_end, low=0.0)
    k1 = scenario.n_steps if t_end is None else int(round(min(t_end, scenario.horizon) / dt))
    spec = pack_run(scenario, observer, controller, observe=observe)
    lay = spec.layout
    dims = tuple(lay.dims[k] for k in ("n", "m", "p", "q"))
    if initial_state is None:
        state = SimState(0, initial_state_vector(lay, observer.rho0), dims)
    else:
        if not isinstance(initial_state, SimState):
            raise ArgumentTypeError(f"initial_state must be a SimState, got {type(initial_state).__name__}")
        initial_state.check(lay)
        state = initial_state.copy()
    k0 = state.k
    if k1 < k0:
        raise ParameterError(f"t_end = {t_end} lies before the initial state's time {k0 * dt}")
    first, n_rows = log_rows(k0, k1, log_every)
    width = record_columns(*dims)["_width"]
    if n_rows * width > MAX_LOG_ENTRIES:
        raise ParameterError(f"the log would hold {n_rows} rows x {width} columns ({n_rows * width * 8 / 1e9:.1f} GB) "
                             f"for horizon = {scenario.horizon} s at dt = {dt} s; raise log_every or shorten the horizon")
    noise = noise_block(spec.noise_faults, k0, k1, lay.dims["nn"])
    rec = np.full((n_rows, width), np.nan)
    W = np.zeros(lay.nW)
    X = state.X
    if engine == "c":                              # the same step printed as C (theory §6.1)
        from ..runtime.ckernel import kernel_c

        k_end, rows, status = kernel_c().run(k0, k1, dt, X, spec.P, lay.I, W, noise, k0, log_every, rec, 0)
    else:
        k_end, rows, status = K.run(k0, k1, dt, X, spec.P, lay.I, W, noise, k0, log_every, rec, 0)
    final = SimState(int(k_end), X, dims)
    return result_from_record(scenario, observer, controller, rec[:rows], final, log_every, status, lay)
