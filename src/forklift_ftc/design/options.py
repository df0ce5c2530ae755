"""Frozen design options: one place that knows which options the observer and controller take.

:class:`ObserverOptions` holds everything :func:`~forklift_ftc.design.observer.design_observer`
takes besides the plant, the monitored sensors and ``dt``; :class:`ControllerOptions` everything
:func:`~forklift_ftc.design.controller.design_controller` takes besides the plant, the monitored
sensors, ``T_r`` and the variant.  Both design functions accept ``options=`` plus keyword
overrides of single fields; scenario option dicts, banks, schedules and campaign specs check
their keys with :meth:`DesignOptions.check_keys` (one message format, one list of names).

The values are validated by the design functions (some checks depend on ``dt`` or the plant);
the option objects check the names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..errors import ArgumentTypeError, ParameterError
from .._deprecated import renamed
from .._validate import as_poles

# The forklift's tuned poles used to be the defaults here; they are its design preset now
# (forklift_ftc.forklift.model).  The option defaults are None: the plant's preset, else derived
# from the plant (theory §4.7, §5.7).  The old names forward, with a DeprecationWarning.
__getattr__ = renamed(__name__, {"DEFAULT_OBSERVER_POLES": "forklift_ftc.forklift.model",
                                 "DEFAULT_REFERENCE_POLES": "forklift_ftc.forklift.model",
                                 "DEFAULT_ERROR_POLES": "forklift_ftc.forklift.model"})


class DesignOptions:
    """Shared behaviour of the option dataclasses (names, key checks, overrides)."""

    @classmethod
    def names(cls) -> frozenset:
        """The option names."""
        return frozenset(f.name for f in dataclasses.fields(cls))

    @classmethod
    def check_keys(cls, keys, *, what: str, reserved=(), reserved_by: str = "the caller") -> None:
        """Raise :class:`ParameterError` naming the keys of ``keys`` that are not options.

        Parameters
        ----------
        keys : iterable of str
            Option names given by the user.
        what : str
            Where they were given (e.g. ``"observer_options"``, ``"[observer]"``), for the message.
        reserved : iterable of str
            Names the caller sets itself (not allowed even where they would be options).
        reserved_by : str
            Who sets the reserved names, for the message.
        """
        reserved = set(reserved)
        allowed = cls.names() - reserved
        bad = sorted(set(keys) - allowed)
        if bad:
            known_reserved = [b for b in bad if b in reserved or b in _CALL_ARGS.get(cls.__name__, ())]
            hint = f" ({', '.join(known_reserved)} come(s) from {reserved_by})" if known_reserved else ""
            raise ParameterError(f"{what} has unknown option(s) {bad}{hint}; known: {sorted(allowed)}")

    @classmethod
    def build(cls, options=None, overrides=None, *, what: str = "options"):
        """``options`` (an instance, a dict or None) with the keyword ``overrides`` applied."""
        if options is None:
            base = cls()
        elif isinstance(options, cls):
            base = options
        elif isinstance(options, dict):
            cls.check_keys(options, what=what)
            base = cls(**options)
        else:
            raise ArgumentTypeError(f"{what} must be a {cls.__name__}, a dict or None, got {type(options).__name__}")
        if overrides:
            cls.check_keys(overrides, what=what)
            base = dataclasses.replace(base, **overrides)
        return base

    #: the options that hold poles: their form (a list of numbers) is checked on construction
    _POLE_OPTIONS = ()

    def __post_init__(self):
        for name in self._POLE_OPTIONS:
            if getattr(self, name) is not None:
                as_poles(name, getattr(self, name))

    def replace(self, **changes):
        """A copy with some options changed (names checked)."""
        type(self).check_keys(changes, what=type(self).__name__)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The options as keyword arguments."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True, eq=False)
class ObserverOptions(DesignOptions):
    """Options of the joint adaptive SMO design (theory §3, §4).

    Attributes
    ----------
    a_f : float or None
        Output filter bandwidth [rad/s] (§3).
    poles : sequence of n floats/complex, or None
        Requested eigenvalues of ``A + a_f Lo C_h`` (Lambda_o), one per plant state.  Algorithm A only.
    kappa : float or None
        Decay rate of the filtered-output error [1/s] (adds -kappa, p times, to eig(Ab - L Cb)).
        Algorithm A only; Algorithm B uses ``kappa_eff = max |eig(Cb (Ab - L Cb) Cb^T)|``.

        ``a_f``, ``poles``, ``kappa`` left ``None`` (the default) come from the plant's design
        preset (``LinearPlant.design_preset``; the forklift's: 10, {-8, ..., -13}, 50) or else
        from the plant and ``dt`` by the rule of theory §4.7
        (:mod:`forklift_ftc.design.defaults`: ``omega_o = min(3 max|eig(A)|, omega_cap(dt))``,
        ``a_f = omega_o``, poles ``spread(omega_o, n)`` (radius omega_o .. 1.5 omega_o, damping >= 0.707),
        ``kappa = 5 omega_o``; with explicit ``poles``, ``a_f`` = 10 and ``kappa`` = 50); the design
        report's ``defaults`` quantity says which were chosen and why.
    delta, lam, eps_l, eta : float
        Boundary layer of ``nu``, adaptation band (default ``delta/2``), tanh smoothing (0: sign
        law) and adaptation rate (§4.4).
    rho0, rho_min, rho_max : float
        Initial value and projection bounds of the adaptive gains.  ``rho_max`` defaults to
        ``min(10, value giving g = 1.8)``; ``rho0`` defaults to ``min(1, rho_max)``.
    J, T_d : float
        Detection threshold on ``|f_hat_i|`` [sensor unit] and its persistence time [s] (§4.6).
    theta_mode : {0, 1, 2}
        Disturbance handling (§4.5).
    fhat_mode : {"full", "dc", "nu"} or None
        Reconstruction form (§4.5); default "full" for method A, "dc" for method B.
    method : {"A", "B"}
        Constructive design (default) or the LMI (Clarabel, SCS fallback) (§4.3).
    alpha : float
        Algorithm B: requested decay rate of the estimation error [1/s], > 0.
    check_rate : bool
        Refuse a ``dt`` at which the sampled error system is unstable (default True; False only
        for runs that never evaluate the observer, e.g. ``simulate(..., observe=False)``).
    uncertainty : UncertaintySet, dict or None
        What the designer knows of the model error and the noise: with it, the observer gets the
        uncertainty-aware threshold J_i(t) of theory §4.8 (``J`` becomes its floor); a dict holds
        :class:`~forklift_ftc.design.thresholds.UncertaintySet` fields (``dA_radius``,
        ``dB_radius``, ``dA_rows``, ``dB_rows``, ``noise_sd``, ``noise_sensors``, ``plants``).  None (the
        default): the fixed ``J``.
    n_sigma : float
        Noise level of that threshold in standard deviations (default 4).
    gain_synthesis : {"auto", "place", "robust"}
        Algorithm A's healthy-sensor gain ``Lo``: ``"place"`` by pole placement at
        ``poles``; ``"auto"`` (the default): ``"robust"`` where ``uncertainty`` holds sampled
        plants (``plants``; method A), else ``"place"``; ``"robust"`` by the LMI of theory §4.9, the gain minimising the H-infinity gain
        from the model error (on the rows of ``uncertainty``, every row without it) to the
        reconstruction, with the eigenvalues kept in ``Re <= -0.5 min|Re poles|``,
        ``|s| <= 1.5 max|poles|``; the report's ``gain_synthesis`` quantity compares it with the
        pole-placed gain.  With sampled plants in ``uncertainty`` (``plants``) the gain is the
        min-max over them (one bounded-real inequality per plant, the disk widened to their
        spectral radii).  Not with method B.
    robust_input_weight : float
        With ``gain_synthesis="robust"``: the weight of the input directions ``B_j / ||B_j||``
        among the robust gain's directions, relative to a unit state row (default 0: none).
        Errors that enter with the input (a log recorded slower than the loop that computed its
        input, whose input moved within each sample; an actuator's error) are then kept out of
        the reconstruction (theory §4.9).
    parity : {"auto", True, False}
        The exact parity relations of theory §4.12 (state rows that no model error of
        ``uncertainty`` reaches, whose states are measured directly): a monitored channel that has
        one is then decided by its relation, in every run, batch, real-time step and diagnosis.
        True: design them (:class:`~forklift_ftc.errors.DesignError` where no channel has one);
        False: none; ``"auto"`` (the default): where ``uncertainty`` holds sampled plants and a
        channel has a relation (there the observer's bound covers the whole family and the
        relations are the only exact test; with a ball alone the adaptive threshold decides).
        Designed at ``dt`` with ``J`` as their floor, ``T_d`` and ``n_sigma``.
    """

    a_f: float | None = None
    poles: tuple | None = None
    kappa: float | None = None
    delta: float = 0.01
    lam: float | None = None
    eps_l: float = 0.002
    eta: float = 200.0
    rho0: float | None = None
    rho_min: float = 0.05
    rho_max: float | None = None
    J: float = 0.02
    T_d: float = 0.02
    theta_mode: int = 0
    fhat_mode: str | None = None
    method: str = "A"
    alpha: float = 2.0
    check_rate: bool = True
    uncertainty: object = None
    n_sigma: float = 4.0
    gain_synthesis: str = "auto"
    robust_input_weight: float = 0.0
    parity: object = "auto"

    _POLE_OPTIONS = ("poles",)


@dataclass(frozen=True, eq=False)
class ControllerOptions(DesignOptions):
    """Options of the integral SMC design (theory §5).

    Attributes
    ----------
    reference_poles, error_poles : sequence of n poles, or None
        ``eig(A - B K0)`` and ``eig(A_s - B K)`` (ignored where K0 / K are given).  ``None`` (the
        default): the plant's design preset (the forklift's, theory §5.5), else the rule of
        theory §5.7 (reference poles ``spread(max|eig(A)|, n)``, error poles twice those); the
        report's ``defaults`` quantity says which.
    K0, K : array_like (m, n) or None
        Explicit gains instead of pole placement (e.g. the paper's printed K to see it fail).
    Ss : array_like (m, n) or None
        Surface matrix.  ``None``: the plant's design preset (the forklift's ``[0 0 0 1 1 1]``),
        else ``pinv(B)`` (``Ss B = I``, so the switching gains are in the input's units; theory §5.7).
    tracked : sequence of state names/indices (m) or None
        States that follow r with unit DC gain.  ``None``: the preset's (``delta`` on the
        forklift), else the first m.
    fault_gains : sequence of float
        Sensor gains tried in the faulty-loop check (0 = signal lost, 0.3 = Table-1 gain).
    tau, kappa_th, kappa_f, sigma0 : float
        Switching-term gains and boundary layer (§5.4), in the input's units where ``Ss B = I``.
    k_f : float or None
        Gain of the fault term ``k_f ||f_hat||`` of the switching gain after ``T_r`` (§5.4): the
        input's unit per unit of ``f_hat``.  ``None`` (the default): 1 where ``x_c`` reads the
        reconstruction after ``T_r`` (the corrected-measurement path with ``corrected_sensor``
        ``"reconstruction"``: the forklift's), else 0 -- where ``x_c`` is the estimate or reads a
        corrected sensor as ``c_i x_hat`` the reconstruction's error does not enter the loop, and the
        term would only scale the switching with the fault's size; the report's
        ``defaults["k_f"]`` says which.
    check_faulty_loops : bool
        Raise :class:`DesignError` if a faulty loop before T_r is not Hurwitz (§5.5).
    reference_lqr, error_lqr : (Q, R) or None
        LQR weights to compute K0 (on (A, B)) or K (on (A_s, B)) instead of pole placement.
    state_source : {"auto", "measurement", "estimate"}
        What the controller feeds back as ``x_c`` (theory §5.1, §5.8).  ``"measurement"``: the
        corrected measurement ``x_c = C^-1 (y - H theta - sum e_S(i) f_hat_i)`` of §5.1 (needs C
        square and invertible; the faulty-loop check of §5.5 applies).  ``"estimate"``: the
        observer's plant-state estimate ``x_c = x_hat`` (the first n entries of the observer
        state), for any C: the controller and the observer are then one loop, and its
        eigenvalues -- plant, output filter, observer and controller, switching terms left out,
        nominal and with each monitored sensor at each of ``fault_gains`` before T_r -- are
        checked by :func:`~forklift_ftc.design.loop.check_loop` (sampled at the observer's dt):
        by ``design_controller(..., observer=obs)``, and by ``simulate`` before a run with a
        controller not yet checked with that observer at the scenario's dt.  ``"auto"`` (the
        default): ``"measurement"`` where C is square and invertible (the forklift, every plant
        that measures its state), else ``"estimate"``; and ``"estimate"`` where the
        corrected-measurement design is refused by the default faulty-loop synthesis (neither the
        search nor the LMI of §5.9 keeps every faulty loop stable), or amplifies a monitored
        sensor's bias more than ``design.loop.BIAS_AMPLIFICATION_LIMIT`` times (the report's
        ``bias_amplification``, §5.9), and an observer exists, the report's
        ``defaults["state_source"]`` saying why (an explicit ``"measurement"`` raises that refusal,
        or keeps the amplifying design).  ``check_faulty_loops=False`` reports a failing loop without raising.
    corrected_sensor : {"auto", "reconstruction", "output_estimate"}
        What a corrected sensor reads after ``T_r`` on the corrected-measurement path (theory
        §5.1).  ``"reconstruction"``: ``y_m,i - H_i theta - f_hat_i``, the paper's law.
        ``"output_estimate"``: ``c_i x_hat``, the observer's estimate of the sensor's fault-free
        reading -- what the reconstruction gives in ideal sliding, without the reconstruction's
        dynamics in the loop.  ``"auto"`` (the default): ``"reconstruction"`` on a plant with a design
        preset (the forklift's, whose acceptance figures are the paper's, theory §8), else
        ``"output_estimate"``; the report's ``defaults["corrected_sensor"]`` says which.
    faulty_loop_synthesis : {"none", "lmi", "search", "auto"} or None
        How ``K = K_tot - K0`` is found on the corrected-measurement path (theory §5.9).
        ``"none"``: pole placement or LQR of the error poles, then the faulty-loop check of §5.5.
        ``"lmi"``: ``K_tot`` from the LMI for simultaneous stabilisation of the nominal loop and
        every monitored sensor at every ``fault_gains`` entry (common Lyapunov matrix
        ``Q = C^-1 D C^-T``, D diagonal on the monitored sensors; a sufficient condition), minimum
        ``||K_tot Q||``.  ``"search"``: local optimisation of ``K_tot`` on the loops' eigenvalues
        from the pole-placed gain, then LQR gains (no certificate, far less conservative).
        ``"auto"``: the pole-placed design, replaced only where it fails the faulty-loop check,
        by the search's answer, else the LMI's; where both fail :class:`DesignError` gives the
        LMI's diagnosis (the loop that makes it infeasible, and whether no controller exists)
        and the search's best point.  Every answer is verified by eigenvalues; ``K0`` stays the
        reference-pole gain and the error poles become ``eig(A - B K_tot)``.  ``None`` (the
        default): ``"auto"`` where it applies (measurement path, no explicit ``K`` /
        ``error_lqr``) and ``check_faulty_loops`` is on, else ``"none"``.  With explicit
        ``"auto"`` and ``check_faulty_loops=False`` a failure keeps the pole-placed design and
        reports the verdict.  Explicit modes refuse ``K`` / ``error_lqr`` and
        ``state_source="estimate"``.
    faulty_loop_alpha : float or None
        Decay rate [1/s] the LMI and the search ask of every loop (max Re eig <= -alpha, 1 % tolerance);
        ``None``: ``0.1 max|eig(A)|`` (0.1 where A has only zero eigenvalues).
    """

    reference_poles: tuple | None = None
    error_poles: tuple | None = None
    K0: object = None
    K: object = None
    Ss: object = None
    tracked: object = None
    fault_gains: tuple = (0.0, 0.3)
    tau: float = 0.5
    kappa_th: float = 0.1
    k_f: float | None = None
    kappa_f: float = 0.1
    sigma0: float = 0.01
    check_faulty_loops: bool = True
    reference_lqr: object = None
    error_lqr: object = None
    state_source: str = "auto"
    corrected_sensor: str = "auto"
    faulty_loop_synthesis: str | None = None
    faulty_loop_alpha: float | None = None

    _POLE_OPTIONS = ("reference_poles", "error_poles")


#: arguments of the design functions that are not options (named in the error hint)
_CALL_ARGS = {"ObserverOptions": ("plant", "monitored", "dt"),
              "ControllerOptions": ("plant", "monitored", "T_r", "variant", "observer", "dt")}
