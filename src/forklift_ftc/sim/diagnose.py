"""Diagnosis of recorded logs: run a designed observer over measured (y, u) data (theory §4)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .._validate import as_float, as_int
from ..design.observer import ObserverDesign, check_observer_model
from ..errors import ArgumentTypeError, DimensionError, ParameterError
from ..models.discrete import INPUT_HOLDS, check_discretisation, increment_form, input_increments
from ..runtime import kernel as K
from ..runtime.events import timeline_rule
from ..runtime.layout import initial_state, make_layout, pack_parameters, record_columns
from .scenario import Theta


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """Observer outputs over a log of K samples.

    Attributes
    ----------
    t : (K,) time [s]
    f_hat : (K, q) reconstructed faults of the monitored sensors, the ones the flags test (a
                   channel's exact parity relation where the observer has one, theory §4.12)
    flags : (K, q) latched detection flags
    rho : (K, q) adaptive gains
    flag_times : (q,) latch time of each flag [s] (NaN: never)
    sensors : tuple[str]  monitored sensor names
    J : (K, q) detection threshold J_i(t) per sample (theory §4.8)
    missing : (K, p) bool, the sensors' samples that were missing (NaN) in the log
    rule : TimelineRule, the event timeline's rules (theory §4.6.1)
    f_obs : (K, q) the observer's own reconstruction (before a channel's relation or smoothing), which
                   a sequential decision accumulates (theory §4.13)
    events : list[TimelineEvent]  every event of every monitored sensor, by onset
        (:func:`forklift_ftc.runtime.events.timeline` over the samples, computed when first read):
        the flags latch at their first event, the timeline goes on (exact with ``log_every = 1``;
        with a decimated record it runs on the recorded rows)
    """

    t: np.ndarray
    f_hat: np.ndarray
    flags: np.ndarray
    rho: np.ndarray
    flag_times: np.ndarray
    sensors: tuple
    J: np.ndarray | None = None
    missing: np.ndarray | None = None
    rule: object = None
    f_obs: np.ndarray | None = None

    def faulty(self) -> list[str]:
        """Names of the sensors whose flag latched."""
        return [s for s, ft in zip(self.sensors, self.flag_times) if np.isfinite(ft)]

    @cached_property
    def events(self) -> list:
        """The event timeline (theory §4.6.1): a list of :class:`~forklift_ftc.runtime.events.TimelineEvent`."""
        from ..runtime.events import timeline

        if self.rule is None or self.J is None or self.missing is None:
            raise ParameterError("this Diagnosis has no timeline rule (build it with forklift_ftc.diagnose)")
        return timeline(self.rule, self.t, self.f_hat, self.J, self.missing, self.f_obs)

    def to_dataframe(self):
        """A pandas DataFrame indexed by t with ``fhat_<sensor>``, ``flag_<sensor>`` (latched),
        ``active_<sensor>`` (an event of the timeline active, where it has one), ``rho_<sensor>``
        and ``J_<sensor>`` columns."""
        import pandas as pd

        from ..runtime.events import active_mask

        timed = self.rule is not None and self.J is not None and self.missing is not None
        act = active_mask(self.events, self.sensors, self.t) if timed else None
        cols = {}
        for j, s in enumerate(self.sensors):
            cols[f"fhat_{s}"] = self.f_hat[:, j]
            cols[f"flag_{s}"] = self.flags[:, j].astype(bool)
            if act is not None:
                cols[f"active_{s}"] = act[:, j]
            cols[f"rho_{s}"] = self.rho[:, j]
            if self.J is not None:
                cols[f"J_{s}"] = self.J[:, j]
        return pd.DataFrame(cols, index=pd.Index(self.t, name="t"))


def diagnose(observer: ObserverDesign, y, u, *, theta: Theta | None = None, t0: float = 0.0,
             log_every: int = 1, discretisation: str = "zoh", input_hold: str = "zoh",
             engine: str = "scalar") -> Diagnosis:
    """Run ``observer`` over recorded measurements and inputs sampled every ``observer.dt``.

    Parameters
    ----------
    observer : ObserverDesign
        Designed for the plant that produced the log, at the log's sample time ``dt``.
    y : array_like, shape (K, p)
        Measured sensors, in the plant's sensor order and units; NaN marks a dropped sample
        (held and flagged, §2).
    u : array_like, shape (K, m)
        Inputs applied to the plant at the same samples.
    theta : Theta, optional
        The known output disturbance (theta mode 0/1); None when there is none.
    t0 : float
        Time of the first sample [s] (a multiple of dt).
    log_every : int
        Decimation of the returned signals.
    discretisation : {"zoh", "euler"}
        How the observer's model of the plant advances over a sample: ``"zoh"`` (default) exactly
        for an input held over the sample, which is what a sampled log of a real plant needs;
        ``"euler"`` for logs of runs simulated with ``discretisation="euler"``.
    input_hold : {"zoh", "foh"}
        How ``u`` moved between the samples: ``"zoh"`` (default) held, as an actuator commanded at
        the log's rate; ``"foh"`` linear from one sample to the next, for a log recorded slower
        than the loop that computed the input (:func:`forklift_ftc.models.discrete.input_increments`).
        Only with ``discretisation="zoh"``.
    engine : {"scalar", "c"}
        ``"scalar"`` (default): the numba kernel's replay; ``"c"``: the same step printed as C
        (theory §6.1, :mod:`..runtime.ckernel`; needs a C compiler): the same bits.
    """
    if engine not in ("scalar", "c"):
        raise ParameterError(f"engine must be 'scalar' or 'c', got {engine!r}")
    if not isinstance(observer, ObserverDesign):
        raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    plant = observer.plant
    n, m, p, q, d = plant.n_states, plant.n_inputs, plant.n_sensors, len(observer.monitored), plant.n_disturbances
    try:
        Y = np.array(y, dtype=float)
        Uin = np.array(u, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"y and u must be numeric arrays: {exc}") from None
    if Uin.ndim == 1 and m == 1:
        Uin = Uin[:, None]
    if Y.ndim != 2 or Y.shape[1] != p:
        raise DimensionError(f"y has shape {Y.shape}, expected (K, {p}) (one column per sensor "
                             f"{list(plant.sensor_names)})")
    if Uin.shape != (Y.shape[0], m):
        raise DimensionError(f"u has shape {Uin.shape}, expected ({Y.shape[0]}, {m}) to match y")
    if np.isinf(Y).any() or not np.isfinite(Uin).all():
        raise DimensionError("y may hold NaN (dropouts) but no Inf; u must be finite")
    if theta is not None and not isinstance(theta, Theta):
        raise ArgumentTypeError(f"theta must be a Theta or None, got {type(theta).__name__}")
    log_every = as_int("log_every", log_every, low=1)
    dt = observer.dt
    t0 = as_float("t0", t0, low=0.0)
    k0 = int(round(t0 / dt))
    check_discretisation(discretisation)
    check_observer_model(observer, discretisation, "the log diagnosis")
    if input_hold not in INPUT_HOLDS:
        raise ParameterError(f"input_hold must be one of {INPUT_HOLDS}, got {input_hold!r}")
    An, Bn = increment_form(plant.A, plant.B, dt, discretisation=discretisation)
    Un = np.sqrt(np.sum(Uin * Uin, axis=1))          # ||u|| per sample: the adaptive threshold's input
    par_in = None
    if discretisation == "zoh":
        # the input's exact contribution per sample, w_k (K, n): the observer's model then steps
        # x += dt (A_e x + I w_k), the sampled-data form of x' = A x + B u for the chosen hold;
        # the parity relations' input term reads u back as pinv(B_e) w (exact for a held input)
        Uin = input_increments(plant.A, plant.B, dt, Uin, hold=input_hold)
        par_in = np.linalg.pinv(Bn) if observer.parity is not None else None
        m, Bn = n, np.eye(n)
    elif input_hold != "zoh":
        raise ParameterError("input_hold 'foh' needs discretisation 'zoh' (forward Euler has no input hold)")
    lay = make_layout(n=n, m=m, p=p, q=q, d=d, nf=0, ns=0, nn=0, monitored=list(observer.monitored))
    th = theta.table(d) if theta is not None else np.zeros((d, 4))
    P = pack_parameters(lay, Ap=An, Bp=Bn, An=An, Bn=Bn, plant=plant, theta_table=th, observer=observer,
                        controller=None, sig_tab=np.zeros((0, 4)), ftab=np.zeros((0, 6)), dt=dt, parity_input=par_in)
    X = initial_state(lay, observer.rho0)
    W = np.zeros(lay.nW)
    cols = record_columns(n, m, p, q)
    first = -(-k0 // log_every) * log_every
    rows = max(0, -(-(k0 + Y.shape[0] - first) // log_every))
    rec = np.full((rows, cols["_width"]), np.nan)
    if engine == "c":
        from ..runtime.ckernel import kernel_c

        replay = kernel_c().replay
    else:
        replay = K.replay
    rows = replay(k0, dt, np.ascontiguousarray(Y), np.ascontiguousarray(Uin), np.ascontiguousarray(Un), X, P, lay.I, W,
                  log_every, rec, 0)
    rec = rec[:rows]
    ft = lay.view(X, "dstate", "flag_time").copy()
    ft[ft < 0] = np.nan
    kept = np.flatnonzero((k0 + np.arange(Y.shape[0])) % log_every == 0)[:rows]
    return Diagnosis(t=rec[:, 0], f_hat=rec[:, cols["f_hat"]], flags=rec[:, cols["flags"]], rho=rec[:, cols["rho"]],
                     flag_times=ft, sensors=observer.monitored_names, J=rec[:, cols["J"]],
                     missing=np.isnan(Y[kept]), rule=timeline_rule(observer, dt=dt * log_every),
                     f_obs=rec[:, cols["f_obs"]])


# ----------------------------------------------------------------------------------------------
# the default design of a recorded log (theory §4.13)

#: the decision smoothing's widest bandwidth [rad/s] per unit 1/dt (as the parity relations', §4.12)
SMOOTH_CAP = 0.25
#: a channel whose raw noise response (n_sigma sd) stays below this share of J is not smoothed
SMOOTH_GATE = 0.5
#: the noise estimate: windows of this length [s] (at least 200 samples), the quietest fraction of them
#: (a window's MAD estimate scatters by about 6 % at 200 samples: the 20 % quantile reads that much low)
NOISE_WINDOW_S, NOISE_QUANTILE = 1.0, 0.2
#: the sequential decision of a noisy channel (theory §4.13): its threshold is CUSUM_MARGIN times the
#: largest value its statistic reaches on the measured noise response (of at least CUSUM_REPLAY
#: samples), at least CUSUM_MIN_TD T_d / dt (a reconstruction at 2 J then flags after 2 T_d at the
#: latest: the noise response lacks the log's model error, a slow bias of the healthy f_hat)
CUSUM_MARGIN, CUSUM_REPLAY, CUSUM_MIN_TD = 2.0, 20000, 2.0
#: ... and is set only where the raw reconstruction's noise (n_sigma sd) stays within CUSUM_MAX_NOISE J
#: (its increments |f_hat| / J - 1 then drift down by at least 0.6 per sample: the margin holds)
CUSUM_MAX_NOISE = 2.0
#: the noise response is measured along a log of at least this many samples (else on a noise-only replay)
REPLAY_MIN_LOG = 200
#: the weights of the input directions tried for a log's robust gain without a model-error ball
#: (theory §4.13): the unit state rows beside them keep the gain regular (the input directions
#: alone drive the eigenvalues to the disk's edge, too fast for the sample times of logs)
LOG_INPUT_WEIGHTS = (100.0, 10.0, 1.0)


def estimate_noise(y, dt: float) -> np.ndarray:
    """Each sensor's white-noise standard deviation [sensor unit], estimated from a log.

    The second difference of a smooth signal sampled every ``dt`` is ``O(dt^2)``, of white noise of
    standard deviation ``sd`` it has ``sd^2 * 6``: per window of ``NOISE_WINDOW_S`` (at least 200
    samples) ``1.4826 MAD(d2 y) / sqrt(6)``, and of the windows the ``NOISE_QUANTILE`` quantile (the
    healthy floor: a noisy fault later in the log does not raise it); a quantised signal at least
    ``lsb / sqrt(12)``, ``lsb`` the smallest step between readings where most steps are multiples
    of it.  NaN readings (dropouts) are skipped.

    Parameters
    ----------
    y : array_like (K, p)   the readings, NaN = dropout
    dt : float              sample time [s]

    Returns
    -------
    ndarray (p,)   [sensor unit]; 0 for a sensor with fewer than 50 readings in a row
    """
    Y = np.asarray(y, dtype=float)
    if Y.ndim != 2:
        raise DimensionError(f"y must have shape (K, p), got {Y.shape}")
    dt = as_float("dt", dt, low=0.0, low_open=True)
    win = max(200, int(round(NOISE_WINDOW_S / dt)))
    out = np.zeros(Y.shape[1])
    for j in range(Y.shape[1]):
        col = Y[:, j]
        d2 = col[2:] - 2.0 * col[1:-1] + col[:-2]
        sds = []
        for a in range(0, d2.size - win + 1, win):
            w = d2[a:a + win]
            w = w[np.isfinite(w)]
            if w.size >= 50:
                sds.append(1.4826 * np.median(np.abs(w - np.median(w))) / np.sqrt(6.0))
        white = float(np.quantile(sds, NOISE_QUANTILE)) if sds else 0.0
        steps = np.abs(np.diff(col))
        steps = steps[np.isfinite(steps) & (steps > 0)]
        quant = 0.0
        if steps.size >= 50:
            lsb = float(np.quantile(steps, 0.01))
            ratio = steps / lsb
            if lsb > 0 and np.mean(np.abs(ratio - np.round(ratio)) < 1e-3) > 0.9:
                quant = lsb / np.sqrt(12.0)
        out[j] = max(white, quant)               # the white estimate sees a moving quantised signal too
    return out


def design_for_log(plant, monitored, *, dt: float, observer_options=None, y=None, u=None, noise_sd=None,
                   loop_dt: float | None = None, n_sigma: float | None = None, seed: int = 0,
                   theta: Theta | None = None, discretisation: str = "zoh"):
    """The default observer for a recorded (or live) log at sample time ``dt`` (theory §4.13).

    What a log brings that a simulation at the loop's own rate does not, made part of the design:

    * **the input moving within a log sample** (a log recorded slower than the loop that computed
      its input): where ``observer_options`` leave ``gain_synthesis`` at ``"auto"`` (method A), the
      healthy-sensor gain is the robust gain of theory §4.9 that keeps the input directions
      ``B_j`` out of the reconstruction (weighted ``LOG_INPUT_WEIGHTS`` against unit state rows,
      the next one where the sampled error system refuses a weight; with a model-error ball
      given, the input directions weighted by the log's own input step
      ``max_k |u_j,k+1 - u_j,k| ||B_j||`` against the ball's ``radius * max ||x||``); a log at
      ``loop_dt`` keeps the options' gain;
    * **the sensors' noise** (white noise, quantisation, timestamp jitter, the steps of a channel
      held between slower records all enter the readings as a high-frequency error): ``noise_sd``
      where given, else estimated from ``y`` (:func:`estimate_noise`); the channels without an
      exact relation are then decided on ``f_hat`` through two low-pass stages, of the widest
      bandwidth (at most ``SMOOTH_CAP / dt``) at which ``n_sigma`` standard deviations of the
      smoothed noise response stay within ``J``, and also by the sequential decision of §4.13 on the raw ``f_hat``
      (a CUSUM of ``|f_hat| / J - 1`` over ``h = max(CUSUM_MIN_TD T_d / dt, CUSUM_MARGIN x``
      its largest value on the noise response``)``; where the raw noise stays within
      ``CUSUM_MAX_NOISE J``), which flags an abrupt fault without the smoothing's
      delay.  The noise response is measured along the log itself (the designed observer over
      ``y`` with seeded noise of the sensors' sd added, less it over ``y``, repeated to at least
      ``CUSUM_REPLAY`` samples: the adaptive gains follow the log's own trajectory), or, without a
      log of ``REPLAY_MIN_LOG`` samples (``monitor``), on a noise-only replay.  Not where
      ``uncertainty`` gives ``noise_sd`` (its threshold of §4.8 then carries the noise).

    Parameters
    ----------
    plant : LinearPlant
    monitored : sequence of sensor names or indices
    dt : float                  the log's sample time [s]
    observer_options : dict or ObserverOptions, optional   the scenario's options (kept where set)
    y : array_like (K, p), optional   the readings (plant units, NaN = dropout): noise estimate
    u : array_like (K, m), optional   the inputs: the input step of a weighted design
    noise_sd : float or array_like (p,), optional   the sensors' noise [sensor unit] (e.g. from the
        signal map); overrides the estimate
    loop_dt : float, optional   the sample time of the loop that computed the input, where known
        (a scenario's ``dt``): a log at that rate holds its input over each sample, and keeps the
        options' gain; None (unknown, a truck's log): the input may move within a sample
    n_sigma : float, optional   default: the options' ``n_sigma`` (4)
    seed : int                  of the noise added to measure the noise response
    theta : Theta, optional     the log's known output disturbance (as :func:`diagnose` takes it)
    discretisation : {"zoh", "euler"}   of the observer's model over a sample (as :func:`diagnose`)

    Returns
    -------
    (ObserverDesign, dict)
        The design, and the report: ``gain`` (what was chosen and why), ``input_step`` (m,),
        ``noise_sd`` (p,), ``noise_source`` ("given", "estimated from the log", "none"),
        ``smoothing_rad_s`` (q,; 0 = none), ``decision_noise`` (q,; n_sigma std of the smoothed
        statistic on noise alone), ``cusum_h`` (q,; the sequential decision's threshold [J x
        samples], 0 = none), ``noise_response`` (where the noise response was measured),
        ``warnings``.
    """
    import dataclasses
    import math

    from scipy.signal import lfilter

    from ..design.observer import _uncertainty_option, design_observer
    from ..design.options import ObserverOptions
    from ..errors import DesignError

    opts = ObserverOptions.build(observer_options, what="observer options")
    dt = as_float("dt", dt, low=0.0, low_open=True)
    p, m = plant.n_sensors, plant.n_inputs
    ns = float(opts.n_sigma if n_sigma is None else as_float("n_sigma", n_sigma, low=0.0, low_open=True))
    if noise_sd is not None:
        sd_given = np.broadcast_to(np.asarray(noise_sd, dtype=float), (p,)).copy()
        if not np.all(np.isfinite(sd_given)) or np.any(sd_given < 0):
            raise ParameterError(f"noise_sd must be >= 0 and finite per sensor, got {noise_sd!r}")
    rep = {"gain": None, "input_step": None, "noise_sd": None, "noise_source": "none", "smoothing_rad_s": None,
           "decision_noise": None, "cusum_h": None, "noise_response": None, "warnings": []}
    Y = None if y is None else np.asarray(y, dtype=float)
    U = None if u is None else np.asarray(u, dtype=float).reshape(-1, m)
    if U is not None and U.shape[0] >= 2:
        rep["input_step"] = np.nanmax(np.abs(np.diff(U, axis=0)), axis=0)
    unc = _uncertainty_option(opts.uncertainty)
    ball = unc is not None and (unc.dA_radius > 0 or unc.dB_radius > 0)
    Bn = np.linalg.norm(np.asarray(plant.B, dtype=float), axis=0)
    weights = ()
    held = loop_dt is not None and math.isclose(float(loop_dt), dt, rel_tol=1e-6)
    if held:
        rep["gain"] = "the options' gain (the log is at the loop's own rate: its input is held over each sample)"
    if (not held and opts.gain_synthesis == "auto" and opts.method == "A" and opts.robust_input_weight == 0
            and np.any(Bn > 0)):
        if not ball:
            weights = LOG_INPUT_WEIGHTS
        elif rep["input_step"] is not None and Y is not None:
            rA, rB = float(unc.dA_radius), float(unc.dB_radius)
            xmax = float(np.nanmax(np.linalg.norm(np.nan_to_num(Y) @ np.linalg.pinv(plant.C).T, axis=1)))
            umax = float(np.nanmax(np.linalg.norm(U, axis=1)))
            w = float(np.max(Bn * rep["input_step"])) / max(rA * xmax + rB * umax, 1e-300)
            weights = (w,) if w > 0 else ()
    obs = None
    tried = []
    for w in weights:
        try:
            obs = design_observer(plant, monitored, dt=dt, **{**opts.to_dict(), "gain_synthesis": "robust",
                                                               "robust_input_weight": w})
            rep["gain"] = f"robust gain of theory §4.9 with the input directions weighted by {w:g}"
            break
        except DesignError as exc:
            tried.append(f"weight {w:g}: {exc}")
    if tried:
        rep["warnings"].append("input-robust gain: " + "; ".join(tried))
    if obs is None:
        obs = design_observer(plant, monitored, dt=dt, **opts.to_dict())
        if not held:                         # "auto" may have taken the robust gain (theory §4.9): its reason
            auto = (obs.report.quantities.get("defaults") or {}).get("gain_synthesis")
            rep["gain"] = f"the options' gain (gain_synthesis = {opts.gain_synthesis!r}" + (f": {auto})" if auto else ")")
    # the sensors' noise
    if noise_sd is not None:
        sd = sd_given
        rep["noise_source"] = "given"
    elif Y is not None:
        sd = estimate_noise(Y, dt)
        rep["noise_source"] = "estimated from the log"
    else:
        sd = np.zeros(p)
    rep["noise_sd"] = sd
    q = len(obs.monitored)
    has_rel = [obs.parity is not None and obs.parity.relations[i] is not None for i in range(q)]
    thr_noise = obs.threshold is not None and unc.noise_sd > 0
    if not np.any(sd > 0) or thr_noise or all(has_rel):
        rep["smoothing_rad_s"], rep["cusum_h"] = np.zeros(q), np.zeros(q)
        return obs, rep
    rng = np.random.default_rng(seed)
    noise_only = dataclasses.replace(obs, parity=None, decision_eps=None, decision_cusum=None)
    if Y is not None and U is not None and Y.shape[0] >= REPLAY_MIN_LOG and U.shape[0] == Y.shape[0]:
        # the noise response along the log's own trajectory (the adaptive gains follow the log): the
        # designed observer over the log with added noise of the estimated sd, less it over the log
        kw = dict(theta=theta, discretisation=discretisation)
        base = np.nan_to_num(diagnose(noise_only, Y, U, **kw).f_hat)
        parts = []
        for _ in range(max(1, math.ceil(CUSUM_REPLAY / Y.shape[0]))):
            fn = diagnose(noise_only, Y + rng.standard_normal(Y.shape) * sd[None, :], U, **kw).f_hat
            parts.append(np.nan_to_num(fn) - base)
        f_all = np.concatenate(parts)                         # with the observer's start (the CUSUM's maximum)
        f0 = np.concatenate([a[Y.shape[0] // 5:] for a in parts])
        rep["noise_response"] = "the log with added noise, less the log"
    else:                                                     # no log (monitor): a noise-only replay
        K = max(CUSUM_REPLAY, int(round(20.0 / dt)))
        yn = rng.standard_normal((K, p)) * sd[None, :]
        f_all = np.nan_to_num(diagnose(noise_only, yn, np.zeros((K, m))).f_hat)
        f0 = f_all[K // 5:]
        rep["noise_response"] = "a noise-only replay"
    cap = SMOOTH_CAP / dt
    grid = np.logspace(np.log10(cap), np.log10(cap) - 4.0, 81)
    J = float(obs.J)
    n_td = float(obs.T_d) / dt                                   # T_d in samples
    eps, omega, level, hs = np.zeros(q), np.zeros(q), np.zeros(q), np.zeros(q)
    for i in range(q):
        if has_rel[i]:
            continue
        x = np.nan_to_num(f0[:, i])
        level[i] = ns * float(np.std(x))
        if level[i] <= SMOOTH_GATE * J:
            continue                                      # the raw f_hat is quiet enough
        # the sequential decision on the raw reconstruction (abrupt faults, §4.13)
        if level[i] <= CUSUM_MAX_NOISE * J:               # else its increments drift down too slowly
            hs[i] = max(CUSUM_MIN_TD * n_td, CUSUM_MARGIN * _cusum_max(np.abs(f_all[:, i]) / J - 1.0))
        # the persistence rule on the smoothed reconstruction (slow faults)
        for w in grid:
            e = math.exp(-w * dt)
            v = lfilter([1.0 - e], [1.0, -e], lfilter([1.0 - e], [1.0, -e], x))
            eps[i], omega[i], level[i] = e, w, ns * float(np.std(v[v.size // 10:]))
            if level[i] <= J:
                break
        if level[i] > J:
            rep["warnings"].append(f"{obs.monitored_names[i]}: {ns:g} sd of the noise response is {level[i]:.3g} > J = "
                                   f"{J:g} even at {omega[i]:.3g} rad/s: false flags are likely; raise [observer] J")
    rep["smoothing_rad_s"], rep["decision_noise"], rep["cusum_h"] = omega, level, hs
    changes = {}
    if np.any(eps > 0):
        changes["decision_eps"] = tuple(float(e) for e in eps)
    if np.any(hs > 0):
        changes["decision_cusum"] = tuple(float(h) for h in hs)
    return (dataclasses.replace(obs, **changes) if changes else obs), rep


def _cusum(x) -> np.ndarray:
    """``g_k = max(0, g_{k-1} + x_k)`` from ``g = 0``, all k (Lindley's recursion in closed form:
    the partial sums less their running minimum, 0 included)."""
    s = np.cumsum(np.asarray(x, dtype=float))
    return s - np.minimum(np.minimum.accumulate(s), 0.0)


def _cusum_max(x) -> float:
    """The largest value of :func:`_cusum` over ``x`` (0 for an empty ``x``)."""
    return float(np.max(_cusum(x))) if np.size(x) else 0.0


def log_design_json(report: dict | None) -> dict | None:
    """The report of :func:`design_for_log` with its arrays as lists (``verdict.json``'s ``"design"``)."""
    if report is None:
        return None
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in report.items()}


def log_design_summary(report: dict) -> str:
    """One line on the report of :func:`design_for_log`: the gain, the noise and where it came from,
    the decision smoothing and the sequential decision's threshold per channel, the warnings."""
    def per_channel(key, prefix="", unit=""):
        v = report.get(key)
        if v is None or not np.any(np.asarray(v) > 0):
            return "none"
        return prefix + ", ".join(f"{x:.3g}" for x in np.asarray(v, dtype=float)) + unit

    line = (f"design for the log: {report.get('gain')}; noise {per_channel('noise_sd', 'sd ')} "
            f"({report.get('noise_source')}); smoothing {per_channel('smoothing_rad_s', unit=' rad/s')}; "
            f"sequential decision {per_channel('cusum_h', unit=' J samples')}")
    warn = report.get("warnings") or []
    return line + ("" if not warn else "; warnings: " + " | ".join(warn))
