"""Diagnosis of recorded logs: run a designed observer over measured (y, u) data (theory §4)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .._validate import as_float, as_int
from ..design.observer import ObserverDesign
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

    def faulty(self) -> list[str]:
        """Names of the sensors whose flag latched."""
        return [s for s, ft in zip(self.sensors, self.flag_times) if np.isfinite(ft)]

    @cached_property
    def events(self) -> list:
        """The event timeline (theory §4.6.1): a list of :class:`~forklift_ftc.runtime.events.TimelineEvent`."""
        from ..runtime.events import timeline

        if self.rule is None or self.J is None or self.missing is None:
            raise ParameterError("this Diagnosis has no timeline rule (build it with forklift_ftc.diagnose)")
        return timeline(self.rule, self.t, self.f_hat, self.J, self.missing)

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
             log_every: int = 1, discretisation: str = "zoh", input_hold: str = "zoh") -> Diagnosis:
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
    """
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
    rows = K.replay(k0, dt, np.ascontiguousarray(Y), np.ascontiguousarray(Uin), Un, X, P, lay.I, W, log_every, rec, 0)
    rec = rec[:rows]
    ds = X[lay.X_slices["dstate"]]
    ft = ds[2 * q:3 * q].copy()
    ft[ft < 0] = np.nan
    kept = np.flatnonzero((k0 + np.arange(Y.shape[0])) % log_every == 0)[:rows]
    return Diagnosis(t=rec[:, 0], f_hat=rec[:, cols["f_hat"]], flags=rec[:, cols["flags"]], rho=rec[:, cols["rho"]],
                     flag_times=ft, sensors=observer.monitored_names, J=rec[:, cols["J"]],
                     missing=np.isnan(Y[kept]), rule=timeline_rule(observer, dt=dt * log_every))
