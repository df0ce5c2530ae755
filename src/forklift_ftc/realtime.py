"""Real-time stepper: the observer and FTC controller one sensor sample at a time.

``RealtimeFTC.step(y, t)`` runs the step printed for its design (theory §6.1): the lane printer
at one lane over theta, ``process``, ``advance_algorithm`` and ``adapt_gains``, with the design's
structure (its zeros, ones, modes and switches) compiled in and every gain a run-time read.  It
computes the simulation kernel's bits in the definition's order, on one preallocated buffer:
after construction nothing is allocated per call.  The kernel is generated and compiled once per
structure (a few seconds) and cached on disk beside the lane kernels, so a second stepper of the
same structure, in this process or a later one, loads it.
"""

from __future__ import annotations

import numpy as np

from .design.controller import ControllerDesign
from .design.observer import ObserverDesign, check_observer_model
from .errors import ArgumentTypeError, DimensionError, ParameterError
from .runtime import batch_kernel as BK
from .runtime import schema as S
from .models.discrete import check_discretisation, increment_form
from .runtime.layout import initial_state, make_layout, pack_parameters
from .sim.scenario import Step, Theta, steps_table


class RealtimeFTC:
    """Observer (+ optional ISMC) as an ECU-style stepper.

    Parameters
    ----------
    observer : ObserverDesign
        Its ``dt`` is the sample period [s] the stepper must be called at.
    controller : ControllerDesign, optional
        None: observer only (``step`` returns the applied input: the reference plus the input
        given to :meth:`set_input`, 0 until then).
    theta : Theta, optional
        The known output disturbance model (None: none).
    reference : sequence of Step
        Commanded reference r(t) (piecewise constant).
    discretisation : {"zoh", "euler"}
        How the observer's model of the plant advances over a sample (default ``"zoh"``: exact
        for the command held over the sample; ``"euler"``: forward Euler, as a simulation with
        ``Scenario(discretisation="euler")``).

    Attributes (views into preallocated arrays, updated in place by ``step``)
    ----------
    u : ndarray (m,)        control command
    f_hat : ndarray (q,)    fault estimates of the monitored sensors, the ones the flags test (a
                            channel's exact parity relation where it has one, theory §4.12)
    flags : ndarray (q,)    latched detection flags (1.0 = faulty; the FTC's decision, theory §4.6:
                            the event timeline of theory §4.6.1 runs beside it on ``f_hat`` and ``J``)
    J : ndarray (q,)        the threshold ``f_hat`` was tested against at the last step (J_i(t),
                            or a parity relation's h_i)
    rho : ndarray (q,)      adaptive gains
    f_obs : ndarray (q,)    the observer's own fault estimates (before a relation or the decision
                            smoothing), which a sequential decision accumulates (theory §4.13)
    """

    def __init__(self, observer: ObserverDesign, controller: ControllerDesign | None = None, *,
                 theta: Theta | None = None, reference=(), discretisation: str = "zoh"):
        self.observer, self.controller, self.dt = observer, controller, observer.dt
        self._layout, self._P, n_ref = pack_realtime(observer, controller, theta=theta, reference=reference,
                                                     discretisation=discretisation)
        lay = self._layout
        # the step printed for this layout and this design's structure (its zeros, ones, modes and
        # switches compiled in, every gain a run-time read): the scalar kernel's arithmetic in the
        # definition's order, specialised (theory §6.1); generated and compiled once per structure
        shared = BK.batch_structure(self._P[None, :], BK.literal_classes(lay.I))
        self._step = BK.realtime_kernel_for(lay.I, shared).rt_step
        rows = BK.buffer_rows(lay.I)
        self._B = BK.realtime_buffer(lay.I, initial_state(lay, observer.rho0), self._P, self.dt)
        self._X = self._B[rows["X"]:rows["X"] + lay.nX]
        self._W = self._B[rows["W"]:rows["W"] + lay.nW]
        Pv = self._B[rows["P"]:rows["P"] + lay.nP]
        self.u = self._W[lay.W_slices["u"]]
        self.f_hat = self._W[lay.W_slices["fd"]]
        self.f_obs = self._W[lay.W_slices["f_hat"]]
        self.J = self._W[lay.W_slices["Jt"]]
        self.flags = lay.view(self._X, "dstate", "flag")
        self.rho = self._X[lay.X_slices["rho"]]
        self._p = lay.dims["p"]
        m = lay.dims["m"]
        if controller is None:
            w = S.SIGNAL_COLUMNS
            o = lay.P_slices["sig"].start + w * n_ref + S.SIG_VAL
            self._u_in = Pv[o:o + w * m:w]            # a view: the value column of the input rows
        else:
            self._u_in = None
        saved = self._B.copy()
        self._step(np.zeros(self._p), 0.0, self._B)          # compile (or load) now, then restore
        self._B[:] = saved

    def step(self, y, t: float) -> np.ndarray:
        """Process one sample ``y`` (p,) measured at time ``t`` [s]; return the command ``u`` (m,).

        NaN entries are dropouts (held and flagged).  ``f_hat``, ``flags``, ``rho`` are updated.
        The states then advance by ``dt`` (call at ``t, t + dt, ...``).  ``y`` must be a
        float64 array of shape (p,) (see :meth:`check_sample`); it is not validated here.
        """
        self._step(y, t, self._B)
        return self.u

    def set_input(self, u) -> None:
        """Observer only (no controller): the input ``u`` (m,) applied to the plant from the next
        :meth:`step` on (held until set again; added to the reference, if any), as a diagnosis of
        measured (y, u) uses it.  Allocates nothing for a float array of shape (m,)."""
        if self._u_in is None:
            raise ParameterError("set_input is for an observer-only stepper; with a controller the stepper "
                                 "computes u itself")
        self._u_in[:] = u

    def check_sample(self, y) -> np.ndarray:
        """Validate a sample once (shape (p,), float64, no Inf) and return it as the array to pass
        to :meth:`step`; ``step`` itself does not validate (it allocates nothing)."""
        arr = np.ascontiguousarray(y, dtype=float)
        if arr.shape != (self._p,):
            raise DimensionError(f"y has shape {arr.shape}, expected ({self._p},)")
        if np.isinf(arr).any():
            raise ParameterError("y holds Inf (NaN marks a dropout, Inf is not a measurement)")
        return arr

    def reset(self) -> None:
        """Back to the initial state (all zero, rho = rho0, no flags)."""
        self._X[:] = initial_state(self._layout, self.observer.rho0)
        self._W[:] = 0.0

    def reset_latches(self) -> None:
        """Clear the latched fault flags (and their timers); estimates and states are kept.

        Corrections then stop, and the sliding surface is re-initialised (bumpless) at the next step.
        """
        lay = self._layout
        lay.view(self._X, "dstate", "flag")[:] = 0.0
        lay.view(self._X, "dstate", "onset")[:] = -1.0
        lay.view(self._X, "dstate", "flag_time")[:] = -1.0

    @property
    def flag_times(self) -> np.ndarray:
        """Latch time of each flag [s] (NaN: not flagged)."""
        ft = self._layout.view(self._X, "dstate", "flag_time").copy()
        ft[ft < 0] = np.nan
        return ft

    @classmethod
    def from_scenario(cls, scenario, observer: ObserverDesign, controller: ControllerDesign | None = None):
        """A stepper with the scenario's theta and reference (for hardware-in-the-loop replays)."""
        return cls(observer, controller, theta=scenario.theta, reference=scenario.reference)

    def __repr__(self) -> str:
        return (f"RealtimeFTC(dt={self.dt}, sensors={list(self.observer.plant.sensor_names)}, "
                f"monitored={list(self.observer.monitored_names)}, controller={self.controller is not None})")




def pack_realtime(observer: ObserverDesign, controller: ControllerDesign | None = None, *,
                  theta: Theta | None = None, reference=(), discretisation: str = "zoh"):
    """The layout and parameter vector of a real-time step (no simulated plant, no fault table).

    Returns
    -------
    layout : Layout
    P : ndarray (nP,)
    n_ref : int   rows of the reference table; with no controller, ``m`` more rows follow that carry
        the applied input (:meth:`RealtimeFTC.set_input`)
    """
    if not isinstance(observer, ObserverDesign):
        raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    if controller is not None and not isinstance(controller, ControllerDesign):
        raise ArgumentTypeError(f"controller must be a ControllerDesign or None, got {type(controller).__name__}")
    if theta is not None and not isinstance(theta, Theta):
        raise ArgumentTypeError(f"theta must be a Theta or None, got {type(theta).__name__}")
    ref = tuple(reference)
    for s in ref:
        if not isinstance(s, Step):
            raise ArgumentTypeError(f"reference must hold Step objects, got {type(s).__name__}")
    plant = observer.plant
    n, m, p, q, d = plant.n_states, plant.n_inputs, plant.n_sensors, len(observer.monitored), plant.n_disturbances
    sig = steps_table(ref, m)
    n_ref = sig.shape[0]
    if controller is None:
        # observer only: one always-active row per input carries the applied input (set_input)
        sig = np.vstack([sig, [[-np.inf, np.inf, float(j), 0.0] for j in range(m)]])
    layout = make_layout(n=n, m=m, p=p, q=q, d=d, nf=0, ns=sig.shape[0], nn=0, monitored=list(observer.monitored))
    th = theta.table(d) if theta is not None else np.zeros((d, 4))
    An, Bn = increment_form(plant.A, plant.B, observer.dt, discretisation=check_discretisation(discretisation))
    check_observer_model(observer, discretisation, "the real-time step")
    P = pack_parameters(layout, Ap=An, Bp=Bn, An=An, Bn=Bn, plant=plant, theta_table=th, observer=observer,
                        controller=controller, sig_tab=sig, ftab=np.zeros((0, 6)), dt=observer.dt)
    return layout, P, n_ref
