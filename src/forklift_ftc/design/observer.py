"""Adaptive-gain sliding mode observer design, Algorithms A and B (theory §4.1, §4.3-§4.6).

Algorithm A (default, ``method="A"``) is constructive; Algorithm B (``method="B"``) solves the
LMI of theory §4.3 with decay rate ``alpha`` and minimum ``||Y||`` (see :mod:`.lmi`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import math

import numpy as np
import scipy.linalg as sla

from .._validate import as_float, as_matrix
from ..errors import ArgumentTypeError, DesignError, ParameterError
from ..models.plant import LinearPlant
from ..models.discrete import increment_form
from .augment import AugmentedSystem, augment
from .checks import smo_existence_checks
from .defaults import (LEGACY_OBSERVER, OBSERVER_DERIVED, balance, needs_balancing, observer_candidates, observer_cap,
                       observer_values, plant_frequency, preset_values)
from .options import ObserverOptions
from .placement import place, place_default
from .report import Check, DesignReport

THETA_MODES = {0: "known: fed to the observer (default)", 1: "paper-literal: subtract F_S^T H theta from f_hat",
               2: "unknown: f_hat estimates f + F_S^T H theta"}
FHAT_MODES = ("full", "dc", "nu")
GAIN_SYNTHESES = ("auto", "place", "robust")
#: Gain-design methods: "A" constructive (theory §4.3, default), "B" LMI (theory §4.3, optional).
METHODS = {"A": "constructive (Edwards-Spurgeon canonical form)", "B": "LMI (decay rate alpha, minimum ||Y||)"}


@dataclass(frozen=True, eq=False)
class ObserverDesign:
    """Frozen gains of the joint adaptive SMO plus its design report.

    Attributes
    ----------
    plant : LinearPlant       the nominal design plant
    aug : AugmentedSystem     Ab, Bb, Hb, Fb, Cb (§3)
    L : ndarray (n+p, p)      linear output-injection gain
    P : ndarray (n+p, n+p)    Lyapunov certificate, ``P Fb = Cb^T D^T``
    D : ndarray (q, p)        switching matrix (``D = Fb^T P Cb^T``)
    Dt : ndarray (q, p)       normalised switching matrix, ``s = Dt e_y`` (§4.3 step 7)
    Wf : ndarray (q, p)       equivalent-injection weight, ``f_hat = nu + Wf e_y`` (§4.5)
    delta, lam, eps_l, eta, rho0, rho_min, rho_max : float   adaptive injection (§4.4)
    J, T_d : float            detection threshold [sensor unit] and persistence [s] (§4.6)
    theta_mode : int          0, 1 or 2 (§4.5)
    fhat_mode : str           "full" (§4.5), "dc" (steady-state exact) or "nu" (eq. 19 literal)
    dt : float                step the loop gain was checked for [s]
    kappa : float             output-error decay rate used in the loop gain [1/s]; Algorithm A:
                              the design parameter kappa; Algorithm B: ``kappa_eff``, the spectral
                              radius of the e_y block ``Cb (Ab - L Cb) Cb^T`` of the error system
    report : DesignReport
    method : str              "A" (constructive) or "B" (LMI)
    threshold : AdaptiveThreshold or None
        The uncertainty-aware threshold J_i(t) the flags are tested against (theory §4.8; see
        :func:`forklift_ftc.design.thresholds.with_threshold`); None: the fixed ``J``.
    parity : ParityDiagnoser or None
        The exact parity relations (theory §4.12, designed for ``dt``): a monitored channel that
        has one is flagged by its relation (``|f_hat| > h``) instead of by the observer; None: none.
    decision_eps : tuple of q floats or None
        The decision smoothing of theory §4.13 (a log's noise): the channels without a relation
        are flagged by ``f_hat`` through two low-pass stages ``v = eps v + (1 - eps) in`` per
        sample (0: unsmoothed); None: none.  Set by
        :func:`forklift_ftc.sim.diagnose.design_for_log`, for the ``dt`` of the design.
    decision_cusum : tuple of q floats or None
        The sequential decision of theory §4.13 (a log's noise): a channel with a value ``h > 0``
        is also flagged (beside the persistence rule on its statistic) once the CUSUM of the
        observer's own reconstruction, ``g = max(0, g + |f_hat| / J - 1)`` per sample, exceeds
        ``h`` [units of J x samples] (0: the persistence rule alone); None: none.  Set by
        :func:`forklift_ftc.sim.diagnose.design_for_log`, for the ``dt`` of the design.
    calibration : ThresholdCalibration or None
        A threshold calibrated on healthy data (theory §4.14,
        :func:`forklift_ftc.design.calibration.with_calibration`): every threshold the decision
        tests (``J_i(t)`` or ``J``, and the relations' ``h``) is multiplied by its ``scale``;
        None: the design's own threshold.
    """

    plant: LinearPlant
    aug: AugmentedSystem
    L: np.ndarray
    P: np.ndarray
    D: np.ndarray
    Dt: np.ndarray
    Wf: np.ndarray
    delta: float
    lam: float
    eps_l: float
    eta: float
    rho0: float
    rho_min: float
    rho_max: float
    J: float
    T_d: float
    theta_mode: int
    fhat_mode: str
    dt: float
    kappa: float
    report: DesignReport
    method: str = "A"
    threshold: object = None
    parity: object = None
    decision_eps: tuple | None = None
    decision_cusum: tuple | None = None
    calibration: object = None

    @property
    def monitored(self) -> tuple[int, ...]:
        """0-based indices of the monitored sensors (S)."""
        return self.aug.monitored

    @property
    def monitored_names(self) -> tuple[str, ...]:
        return tuple(self.plant.sensor_names[i] for i in self.aug.monitored)

    @property
    def loop_gain(self) -> float:
        """``g = dt (kappa + a_f rho_max / delta)`` (§4.4)."""
        return self.dt * (self.kappa + self.aug.a_f * self.rho_max / self.delta)


def _rho_max_for(g: float, dt: float, kappa: float, a_f: float, delta: float) -> float:
    return (g / dt - kappa) * delta / a_f


def design_observer(plant: LinearPlant, monitored, *, dt: float, options: ObserverOptions | dict | None = None,
                    Lo=None, **overrides) -> ObserverDesign:
    """Design the joint adaptive SMO by Algorithm A or B (theory §4.3) and verify its contract.

    Parameters
    ----------
    plant : LinearPlant
        Nominal plant (n states, p sensors).
    monitored : sequence of str or int
        Sensors with a fault channel (S, q of them); the rest (Hs) must observe the plant.
    dt : float
        Simulation / sample step [s]; the discrete loop gain ``g`` is checked for it.
    options : ObserverOptions or dict, optional
        The design options (filter bandwidth, poles, kappa, adaptive law, threshold, method, ...;
        see :class:`~forklift_ftc.design.options.ObserverOptions` for each and its default).
        ``a_f``, ``poles`` and ``kappa`` left ``None`` come from the plant's design preset (the
        forklift's tuned values) or else from the plant and ``dt`` (theory §4.7,
        :mod:`forklift_ftc.design.defaults`): ``omega_o = min(3 max|eig(A)|, omega_cap(dt))``,
        ``a_f = omega_o``, ``poles = spread(omega_o, n)`` (radius omega_o .. 1.5 omega_o, damping >= 0.707), ``kappa = 5 omega_o``, halved while
        the sampled error system is unstable at ``dt``; where ``poles`` are given (Algorithm A)
        and ``a_f`` / ``kappa`` are not, those keep the fixed 10 rad/s and 50 1/s that
        pole-tuned designs were made with.  The report's ``defaults`` quantity
        says which values were chosen and why.  A badly scaled plant (a state rescaled by more
        than 2^10 by :func:`~forklift_ftc.design.defaults.balance`) is designed on its balanced
        form and the gains mapped back (quantity ``balanced_state_scaling``).
    Lo : array_like, shape (n, |Hs|), optional
        Algorithm A's healthy-sensor gain given (e.g. interpolated between the designs of a gain
        schedule, :mod:`forklift_ftc.forklift.schedule`): step 2 (placement, or the robust gain of
        ``gain_synthesis``) is skipped, so ``poles`` and ``gain_synthesis`` choose nothing (they are
        still validated), and ``Lambda_o`` of the pole check is ``eig(A + a_f Lo C_h)``, which must
        be Hurwitz.  Steps 3-7, ``fhat_mode``, every check, the threshold and the parity relations
        are those of a placed gain (one function, :func:`_algorithm_a_steps`).  Method A only.
    **overrides
        Single options by name (``poles=...``, ``kappa=...``), applied over ``options``.

    ``fhat_mode``: ``f_hat = nu + Wf e_y`` with ``"full"``: the equivalent output injection of
    §4.5, ``Wf = (Cb Fb)^+ Cb (L - Ab Cb^T)``, exact when the plant-state estimate converges (it
    does for Algorithm A, whose monitored outputs never enter the state estimate); ``"dc"``:
    ``Wf = G^+`` with ``G = -Cb (Ab - L Cb)^-1 Fb``, the DC gain from ``f - nu`` to ``e_y``, exact in
    steady state for any L; ``"nu"``: eq. (19) literal, ``f_hat = nu``.  Default: "full" for
    method A, "dc" for method B (the §4.5 form leaves a bias proportional to delta with the LMI
    gain, theory §8's "B reconstructs worse").

    Returns
    -------
    ObserverDesign

    Raises
    ------
    ParameterError
        An unknown option name or an option value out of range; ``Lo`` with method B.
    DimensionError
        ``Lo`` not of shape (n, |Hs|).
    DesignError
        If ``A + a_f Lo C_h`` (a given ``Lo``) is not Hurwitz, rank(Cb Fb) != q, an invariant zero is unstable, (A, C_healthy) is unobservable
        (Algorithm A; Algorithm B needs only stable invariant zeros), pole placement fails, the
        LMI is infeasible or its answer fails the numerical check (Algorithm B,
        ``condition = "LMI feasibility"``, ``details["status"]`` = the solver's verdict), the
        achieved poles or the certificate miss their contract, ``D Cb Fb`` has a non-positive
        diagonal entry, or the loop gain ``g > 2`` for this ``dt``.
    """
    o = ObserverOptions.build(options, overrides, what="observer options")
    if not isinstance(plant, LinearPlant):
        raise ArgumentTypeError(f"plant must be a LinearPlant, got {type(plant).__name__}")
    unc = _uncertainty_option(o.uncertainty)
    sampled = unc is not None and bool(unc.plants)
    auto = o.gain_synthesis == "auto"
    method_a = isinstance(o.method, str) and o.method.upper() == "A"
    if auto:                                       # the min-max gain where the set holds sampled plants
        o = dataclasses.replace(o, gain_synthesis="robust" if sampled and method_a else "place")
    if not (o.parity is True or o.parity is False or o.parity == "auto"):
        raise ParameterError(f"observer option parity must be 'auto', True or False, got {o.parity!r}")
    if Lo is not None:
        Lo = as_matrix("Lo", Lo, shape=(plant.n_states, None))
    sc = balance(plant.A, plant.B, plant.C)

    def build(o):
        if needs_balancing(sc):                    # a given Lo in the balanced states diag(sc) x
            d = _unbalance(_design_with_defaults(_scaled_plant(plant, sc), monitored, dt, o,
                                                 None if Lo is None else Lo * sc[:, None]), plant, sc)
        else:
            d = _design_with_defaults(plant, monitored, dt, o, Lo)
        if unc is not None:
            from .thresholds import design_threshold, with_threshold

            d = with_threshold(d, design_threshold(d, unc, n_sigma=o.n_sigma))
        return d
    try:
        d = build(o)
    except DesignError as exc:
        # "auto": where the pole-placed gain's error bound does not hold for the stated model error,
        # the robust gain of §4.9 (the least H-infinity gain from that error to the reconstruction)
        if not (auto and method_a and Lo is None and o.gain_synthesis == "place"
                and exc.condition == "state bound loop stable"):
            raise
        try:
            d = build(dataclasses.replace(o, gain_synthesis="robust"))
        except DesignError as exc2:
            raise DesignError(f"{exc}; the robust gain of theory §4.9 too: {' '.join(str(exc2).split())}",
                              condition=exc.condition, details=exc.details) from None
        q = dict(d.report.quantities)
        q["defaults"] = {**q.get("defaults", {}), "gain_synthesis": (
            f"robust (theory §4.9): the pole-placed gain's bound of the estimation error is unstable for the "
            f"stated model error ({' '.join(str(exc).split())})")}
        d = dataclasses.replace(d, report=DesignReport(title=d.report.title, checks=d.report.checks, quantities=q))
    if o.parity is True or (o.parity == "auto" and sampled):
        from .parity import design_parity

        try:
            par = design_parity(plant, d.monitored, dt=dt, uncertainty=unc, J=o.J, T_d=o.T_d, n_sigma=o.n_sigma)
        except DesignError:
            if o.parity is True:
                raise
            par = None                             # "auto": no exact relation in this set
        d = dataclasses.replace(d, parity=par)
    return d


def _uncertainty_option(v):
    """The ``uncertainty`` option as an UncertaintySet (or None)."""
    from .thresholds import UncertaintySet

    if v is None or isinstance(v, UncertaintySet):
        return v
    if isinstance(v, dict):
        known = {f.name for f in dataclasses.fields(UncertaintySet)}
        bad = sorted(set(v) - known)
        if bad:
            raise ParameterError(f"observer option uncertainty has unknown key(s) {bad}; known: {sorted(known)}")
        return UncertaintySet(**v)
    raise ArgumentTypeError(f"observer option uncertainty must be an UncertaintySet, a dict or None, "
                            f"got {type(v).__name__}")


def _scaled_plant(plant: LinearPlant, sc: np.ndarray) -> LinearPlant:
    """The plant in the states ``diag(sc) x`` (same names, preset, sensors and inputs)."""
    return plant.replace(A=plant.A * sc[:, None] / sc[None, :], B=plant.B * sc[:, None], C=plant.C / sc[None, :])


def _unbalance(d: "ObserverDesign", plant: LinearPlant, sc: np.ndarray) -> "ObserverDesign":
    """An observer designed on the balanced plant, in the original states (``L``, ``P`` mapped back;
    ``D``, ``Dt``, ``Wf`` act on the filter block only and are unchanged)."""
    import dataclasses

    p = plant.n_sensors
    sb = np.concatenate([sc, np.ones(p)])
    L = d.L / sb[:, None]
    P = d.P * sb[:, None] * sb[None, :]
    aug = augment(plant, d.monitored, a_f=d.aug.a_f)
    q = dict(d.report.quantities)
    if "Lo_columns_healthy" in q:
        q["Lo_columns_healthy"] = q["Lo_columns_healthy"] / sc[:, None]
    q["norm_L"] = float(np.linalg.norm(L, 2))
    q["balanced_state_scaling"] = sc.copy()
    q["balancing"] = ("designed on the balanced plant diag(s) x (s = balanced_state_scaling, powers of 2); "
                      "L and P mapped back; the checks were evaluated on the balanced plant")
    report = DesignReport(title=d.report.title, checks=d.report.checks, quantities=q)
    for arr in (L, P):
        arr.setflags(write=False)
    return dataclasses.replace(d, plant=plant, aug=aug, L=L, P=P, report=report)


def _design_with_defaults(plant, monitored, dt, o: ObserverOptions, Lo=None) -> "ObserverDesign":
    """Fill the options left None (preset or rule, theory §4.7) and design (with the given ``Lo``)."""
    method = o.method.upper() if isinstance(o.method, str) else o.method
    wanted = ("a_f",) if method == "B" else OBSERVER_DERIVED
    missing = [k for k in wanted if getattr(o, k) is None]
    if not missing:
        return _design(plant, monitored, dt, o, {"source": "none: every sized option was given"}, Lo)
    preset = preset_values(plant, "observer")
    if not preset and method != "B" and o.poles is not None:
        # explicit poles: a design tuned by its poles keeps the fixed a_f = 10, kappa = 50 it was tuned with
        filled = {k: LEGACY_OBSERVER[k] for k in missing}
        return _design(plant, monitored, dt, o.replace(**filled),
                       {**filled, "source": "fixed values a_f = 10 rad/s, kappa = 50 1/s kept with explicit poles "
                                            "(theory §4.7)"}, Lo)
    if preset:
        filled = {k: preset[k] for k in missing}
        return _design(plant, monitored, dt, o.replace(**filled),
                       {**filled, "source": f"design preset {plant.design_preset!r} of the plant (theory §4.3)"}, Lo)
    dt = as_float("dt", dt, low=0.0, low_open=True)
    delta = as_float("delta", o.delta, low=0.0, low_open=True)
    rho_min = as_float("rho_min", o.rho_min, low=0.0)
    d, last = _rule_candidates(plant, monitored, dt, o, missing, delta=delta, rho_min=rho_min, Lo=Lo)
    if d is not None:
        return d
    if method != "B":
        d = _sampled_model_design(plant, monitored, dt, o, missing, delta=delta, rho_min=rho_min, Lo=Lo)
        if d is not None:
            return d
    wp, _ = plant_frequency(plant.A)
    cap = observer_cap(dt, delta, rho_min)
    if 3.0 * wp <= cap:
        raise last
    # the sample time capped the rule's observer below the plant's own speed: halving cannot help,
    # a faster sample (or explicit options) can
    grow = float(np.linalg.eigvals(np.asarray(plant.A, dtype=float)).real.max())
    dt_ok = None                         # the first of dt/2, dt/4, ... where the rule's own observer holds
    for k in range(1, 13):
        w, _ = next(iter(observer_candidates(plant, dt / 2 ** k, delta=delta, rho_min=rho_min)))
        filled = {kk: v for kk, v in observer_values(plant, w).items() if kk in missing}
        try:
            _design(plant, monitored, dt / 2 ** k, o.replace(**filled), {"source": "probe"}, Lo)
        except DesignError:
            continue
        dt_ok = dt / 2 ** k
        break
    advice = (f"sample at dt <= {dt_ok:.3g} s (the rule's observer holds there)" if dt_ok is not None
              else f"sample at dt <= {dt * cap / (3.0 * wp):.3g} s (where the rule's poles are not capped)")
    raise DesignError(
        f"observer design with derived defaults: no observer the rule gives at dt = {dt:g} s has a stable sampled "
        f"error system; the sample time caps the observer at omega_cap = {cap:.3g} rad/s, below 3 x the plant's "
        f"fastest mode ({wp:.3g} rad/s" + (f", unstable at +{grow:.3g} 1/s" if grow > 0 else "") + f"): {advice}, "
        f"or give poles, a_f and kappa (theory §4.7); the spectral radius of I + dt (Ab_e - L Cb) is "
        f"{_short(last.details.get('value'))} at the slowest candidate",
        condition=last.condition, details={**last.details, "omega_cap": cap, "omega_p": wp, "dt_suggested": dt_ok})


#: the report's ``observer_model`` of a design made on the sampled model (:func:`_sampled_model_design`)
SAMPLED_MODEL = "zoh"


def check_observer_model(observer: "ObserverDesign", discretisation: str, where: str) -> None:
    """Raise ParameterError where ``observer`` was designed on the sampled model
    (:func:`_sampled_model_design`, which holds with the exact discretisation only) and ``where``
    (a scenario, the real-time step, a log diagnosis) runs another ``discretisation``."""
    if discretisation != SAMPLED_MODEL and observer.report.quantities.get("observer_model") == SAMPLED_MODEL:
        raise ParameterError(f"{where}: the observer was designed on the sampled model (the increment form of the "
                             f"zero-order hold at dt = {observer.dt:g} s, theory §4.7), which holds with the exact "
                             f"discretisation only; {where} runs discretisation={discretisation!r}: run it with "
                             "'zoh' or give the observer poles, a_f and kappa")


def _sampled_model_design(plant, monitored, dt, o: ObserverOptions, missing, *, delta, rho_min, Lo=None):
    """The rule's observer designed on the sampled model, where no candidate designed on ``A``
    holds at ``dt`` (theory §4.7), or None.

    The kernel integrates ``x += dt (A_e x + B_e u)`` with ``A_e, B_e`` the increment form of the
    zero-order hold (:func:`~forklift_ftc.models.discrete.increment_form`), so the sampled error
    system is ``I + dt (Ab_e - L Cb)``.  Where the plant is fast for ``dt`` (``A_e`` far from A) or
    the gain is large against A (a badly conditioned plant), the poles placed for ``Ab - L Cb``
    move far when A_e replaces A, and none of the rule's candidates is stable at ``dt``.  Algorithm A on the plant ``(A_e, B_e, C)`` places the poles of
    ``Ab_e - L Cb`` itself: the sampled error system has the radius ``max |1 + dt lambda|`` of the
    rule's poles, and the contract (P, the Lyapunov inequality) holds for the model the kernel
    runs.  The design holds at this ``dt`` with the exact (ZOH) discretisation only: its report
    says ``observer_model = "zoh"``, and a run with ``discretisation="euler"`` refuses it.
    """
    try:
        A_e, B_e = increment_form(plant.A, plant.B, dt)
    except ParameterError:
        return None
    note = ("; every candidate designed on A was unstable at dt (the kernel integrates the increment form A_e of "
            "the hold, A + O(dt |A|^2), and the poles placed for A moved): designed on the sampled model (A_e, B_e)")
    try:
        d, _ = _rule_candidates(plant, monitored, dt, o, missing, delta=delta, rho_min=rho_min, Lo=Lo,
                                model=plant.replace(A=A_e, B=B_e), note=note)
    except DesignError:                   # another check fails there: the refusal of the design on A stands
        return None
    if d is None:
        return None
    q = dict(d.report.quantities)
    q["observer_model"] = SAMPLED_MODEL
    report = DesignReport(title=d.report.title, checks=d.report.checks, quantities=q)
    return dataclasses.replace(d, plant=plant, aug=augment(plant, d.monitored, a_f=d.aug.a_f), report=report)


def _rule_candidates(plant, monitored, dt, o: ObserverOptions, missing, *, delta, rho_min, Lo=None, model=None,
                     note: str = ""):
    """The first of the rule's candidates (:func:`~.defaults.observer_candidates` of ``plant``)
    whose design holds at ``dt``, designed on ``model`` (default ``plant``; given: the sampled
    model, :func:`_sampled_model_design`), with ``note`` added to the report's reason.

    Returns ``(design or None, the last "sampled error system stable at dt" refusal)``; any
    other refusal is raised."""
    last = None
    for w, why in observer_candidates(plant, dt, delta=delta, rho_min=rho_min):
        filled = {k: v for k, v in observer_values(plant, w).items() if k in missing}
        try:
            return _design(plant if model is None else model, monitored, dt, o.replace(**filled),
                           {**filled, "source": "derived from the plant and dt (theory §4.7)", "why": why + note},
                           Lo, sampled=model is not None), last
        except DesignError as exc:
            if exc.condition != "sampled error system stable at dt":
                raise
            last = exc
    return None, last


def _design(plant: LinearPlant, monitored, dt, o: ObserverOptions, defaults: dict, Lo=None,
            sampled: bool = False) -> "ObserverDesign":
    """Algorithm A or B with every sized option set (``poles``/``kappa`` may be None for B); a given
    ``Lo`` replaces Algorithm A's step 2.  ``sampled``: ``plant`` is already the sampled model
    (:func:`_sampled_model_design`): the rate check takes its A as the kernel's."""
    a_f, poles, kappa, delta, lam, eps_l, eta = o.a_f, o.poles, o.kappa, o.delta, o.lam, o.eps_l, o.eta
    rho0, rho_min, rho_max, J, T_d = o.rho0, o.rho_min, o.rho_max, o.J, o.T_d
    theta_mode, fhat_mode, method, alpha, check_rate = o.theta_mode, o.fhat_mode, o.method, o.alpha, o.check_rate
    dt = as_float("dt", dt, low=0.0, low_open=True)
    if kappa is not None or str(method).upper() != "B":
        kappa = as_float("kappa", kappa, low=0.0, low_open=True)
    delta = as_float("delta", delta, low=0.0, low_open=True)
    lam = delta / 2 if lam is None else as_float("lam", lam, low=0.0, low_open=True)
    eps_l = as_float("eps_l", eps_l, low=0.0)
    eta = as_float("eta", eta)
    rho_min = as_float("rho_min", rho_min, low=0.0)
    J = as_float("J", J, low=0.0)
    T_d = as_float("T_d", T_d, low=0.0)
    if theta_mode not in THETA_MODES:
        raise ParameterError(f"theta_mode must be one of {sorted(THETA_MODES)}, got {theta_mode!r}")
    if fhat_mode is None:
        fhat_mode = "dc" if str(method).upper() == "B" else "full"
    if fhat_mode not in FHAT_MODES:
        raise ParameterError(f"fhat_mode must be one of {FHAT_MODES}, got {fhat_mode!r}")
    if not isinstance(method, str) or method.upper() not in METHODS:
        raise ParameterError(f"method must be one of {sorted(METHODS)} (A: constructive, B: LMI), got {method!r}")
    method = method.upper()
    alpha = as_float("alpha", alpha, low=0.0, low_open=True)
    if o.gain_synthesis not in GAIN_SYNTHESES:
        raise ParameterError(f"gain_synthesis must be one of {GAIN_SYNTHESES}, got {o.gain_synthesis!r}")
    if as_float("robust_input_weight", o.robust_input_weight, low=0.0) > 0 and o.gain_synthesis != "robust":
        raise ParameterError("robust_input_weight weighs the input directions of the robust gain: it needs "
                             "gain_synthesis='robust'")
    if o.gain_synthesis != "place" and method == "B":
        raise ParameterError(f"gain_synthesis={o.gain_synthesis!r} chooses Algorithm A's gain Lo (theory §4.9); "
                             "method B computes its gain by its own LMI")
    aug = augment(plant, monitored, a_f=a_f)
    a_f = aug.a_f
    if method == "B":
        if Lo is not None:
            raise ParameterError("observer option Lo (a given healthy-sensor gain) replaces step 2 of Algorithm A "
                                 "(theory §4.3); method B computes its gain by its own LMI: use method 'A'")
        return _design_observer_B(plant, aug, dt=dt, alpha=alpha, delta=delta, lam=lam, eps_l=eps_l, eta=eta,
                                  rho0=rho0, rho_min=rho_min, rho_max=rho_max, J=J, T_d=T_d,
                                  theta_mode=theta_mode, fhat_mode=fhat_mode, check_rate=check_rate,
                                  defaults=defaults)
    n, p = plant.n_states, plant.n_sensors
    poles = np.asarray(poles)
    if poles.ndim != 1 or poles.size != n:
        raise ParameterError(f"poles must hold n = {n} observer poles, got {poles.size}")
    if not np.all(np.isfinite(poles)) or np.any(np.real(poles) >= 0):
        raise ParameterError(f"poles must be finite with negative real parts, got {poles.tolist()}")
    if rho_max is None:
        rho_max = min(10.0, _rho_max_for(1.8, dt, kappa, a_f, delta))
        if rho_max <= rho_min:
            raise DesignError(f"dt = {dt} is too large for delta = {delta}: even rho_max = rho_min = {rho_min} "
                              f"gives a loop gain g > 1.8 (the slowest sample time is "
                              f"{1.8 / (kappa + a_f * rho_min / delta):.3g} s); lower dt or raise delta",
                              condition="loop gain")
    rho_max = as_float("rho_max", rho_max, low=0.0, low_open=True)
    if rho_max < rho_min:
        raise ParameterError(f"rho_max must be >= rho_min = {rho_min}, got {rho_max}")
    rho0 = min(1.0, rho_max) if rho0 is None else as_float("rho0", rho0)
    if not rho_min <= rho0 <= rho_max:
        raise ParameterError(f"rho0 must lie in [rho_min, rho_max] = [{rho_min}, {rho_max}], got {rho0}")

    # --- existence (§4.2) -------------------------------------------------------------------
    C_h = plant.C[list(aug.healthy), :]
    if not aug.healthy:
        raise DesignError("monitored holds every sensor: no healthy sensor is left to reconstruct the faults "
                          "(the invariant zeros of (Ab, Fb, Cb) are then eig(A)); leave at least one sensor "
                          "out of the monitored set", condition="healthy set empty")
    checks = smo_existence_checks(aug.Ab, aug.Fb, aug.Cb, A=plant.A, C_healthy=C_h)
    for c in checks:
        if not c.passed:
            raise DesignError(f"observer design: {c.name} fails ({c.section}): {c.detail}; got {c.value}",
                              condition=c.name, details={"value": c.value})

    # --- Algorithm A (§4.3) -----------------------------------------------------------------
    robust, given = None, Lo is not None
    if not given:
        Lo, poles, defaults, robust = _healthy_gain(plant, aug, C_h, poles, o, defaults)
    else:                                                     # step 2 given (a gain schedule)
        Lo = as_matrix("Lo", Lo, shape=(n, len(aug.healthy)))
        poles = np.linalg.eigvals(plant.A + a_f * Lo @ C_h)
        if not np.all(poles.real < 0):
            raise DesignError(f"observer design with the given Lo: A + a_f Lo C_h is not Hurwitz (max Re eig "
                              f"{poles.real.max():+.4g}); this gain does not stabilise the plant's error system "
                              "(theory §4.3 step 2)", condition="eig(A + a_f Lo C_h) Hurwitz",
                              details={"value": float(poles.real.max())})
    return _algorithm_a_steps(plant, aug, Lo, poles=poles, existence=checks, dt=dt, kappa=kappa, delta=delta,
                             lam=lam, eps_l=eps_l, eta=eta, rho0=rho0, rho_min=rho_min, rho_max=rho_max, J=J,
                             T_d=T_d, theta_mode=theta_mode, fhat_mode=fhat_mode, check_rate=check_rate,
                             defaults=defaults, robust=robust, given=given, sampled=sampled)


def _healthy_gain(plant, aug, C_h, poles, o: ObserverOptions, defaults: dict):
    """Algorithm A step 2 (theory §4.3): ``(Lo, Lambda_o, defaults, robust report entry or None)``,
    ``Lo`` (n, |Hs|) by canonical placement of ``poles`` (Riccati where placing the derived default
    poles fails), or by the robust LMI of §4.9 (``gain_synthesis="robust"``)."""
    a_f = aug.a_f
    derived = "poles" in defaults and str(defaults.get("source", "")).startswith("derived")
    try:
        if derived:                                           # default poles: Riccati where placing fails
            res = place_default(plant.A.T, a_f * C_h.T, poles, name="observer pole placement")
            if res.method != "pole placement":
                poles = np.asarray(res.poles)
                defaults = {**defaults, "poles": tuple(np.sort_complex(poles).tolist()), "placement": res.why}
        else:
            res = place(plant.A.T, a_f * C_h.T, poles, name="observer pole placement")
    except DesignError as exc:
        raise DesignError(f"observer pole placement failed for poles {poles.tolist()}: {exc}",
                          condition="pole placement") from None
    Lo = -res.K.T                                             # (n, |Hs|)
    robust = None
    if o.gain_synthesis == "robust":                          # step 2 by the LMI of §4.9
        Lo, robust, poles = _robust_lo(plant, aug, C_h, Lo, poles, o.uncertainty, float(o.robust_input_weight))
    return Lo, poles, defaults, robust


def _algorithm_a_steps(plant: LinearPlant, aug: AugmentedSystem, Lo: np.ndarray, *, poles, existence, dt: float,
                      kappa: float, delta: float, lam: float, eps_l: float, eta: float, rho0: float, rho_min: float,
                      rho_max: float, J: float, T_d: float, theta_mode: int, fhat_mode: str, check_rate: bool = True,
                      defaults: dict | None = None, robust: dict | None = None, given: bool = False,
                      sampled: bool = False) -> ObserverDesign:
    """Algorithm A steps 3-7 (theory §4.3) once the healthy-sensor gain ``Lo`` is known, with the
    contract, the rate and tuning checks and the report: the one place where ``L``, ``P``, ``D``,
    ``Dt`` and ``Wf`` (per ``fhat_mode``, §4.5) are computed from ``Lo``.

    Called by :func:`design_observer` for a placed, robust or given ``Lo``; use
    ``design_observer(..., Lo=Lo)`` rather than this function, which takes its options already
    validated (the threshold and the parity relations are added by ``design_observer``).

    Parameters
    ----------
    plant : LinearPlant
        The (possibly balanced) design plant, n states, p sensors.
    aug : AugmentedSystem
        ``augment(plant, monitored, a_f=a_f)``.
    Lo : ndarray, shape (n, |Hs|)
        Gain on the healthy filtered outputs (step 2).
    poles : array_like, shape (n,)
        ``Lambda_o = eig(A + a_f Lo C_h)`` as requested [rad/s] (checked against the achieved poles).
    existence : list of Check
        The existence checks of §4.2, already passed (head of the report).
    dt, kappa, delta, lam, eps_l, eta, rho0, rho_min, rho_max, J, T_d, theta_mode, fhat_mode, check_rate
        The validated options (see :class:`~forklift_ftc.design.options.ObserverOptions`).
    defaults : dict
        The report's ``defaults`` quantity (which sized options were filled, and how).
    robust : dict or None
        The report entry of the robust gain (``gain_synthesis="robust"``).
    given : bool
        ``Lo`` was given by the caller (report quantity ``Lo_source``).
    sampled : bool
        ``plant.A`` is the increment form of the zero-order hold at ``dt`` (the sampled model the
        kernel runs, :func:`_sampled_model_design`): the rate check takes it as it is.

    Returns
    -------
    ObserverDesign

    Raises
    ------
    DesignError
        A hard check fails (poles, certificate, sampled error system, loop gain).
    """
    n, p = plant.n_states, plant.n_sensors
    a_f = aug.a_f
    checks = list(existence)
    poles = np.asarray(poles)
    L_ES = np.zeros((n, p))                                   # step 3
    L_ES[:, list(aug.healthy)] = Lo
    T = np.block([[np.eye(n), L_ES], [np.zeros((p, n)), np.eye(p)]])
    A11 = plant.A + a_f * L_ES @ plant.C                      # step 4
    A12 = -(A11 + a_f * np.eye(n)) @ L_ES
    A22 = -a_f * (np.eye(p) + plant.C @ L_ES)
    G2 = A22 + kappa * np.eye(p)                              # step 5
    G1 = A12
    L = np.vstack([G1 - L_ES @ G2, G2])                       # (n+p, p)
    P2 = np.eye(p) / (2 * kappa)                              # step 6
    Q1 = 2 * a_f ** 2 * plant.C.T @ P2 @ P2 @ plant.C + np.eye(n)
    P1 = lyapunov_balanced(A11, Q1)                           # A11^T P1 + P1 A11 = -Q1
    P = T.T @ sla.block_diag(P1, P2) @ T
    P = 0.5 * (P + P.T)
    D = aug.Fb.T @ P @ aug.Cb.T                               # (q, p)
    Gam = D @ aug.Cb @ aug.Fb                                 # step 7
    Dt = a_f * np.diag(1.0 / np.diag(Gam)) @ D
    Wf = injection_weight(aug, L, fhat_mode)

    # --- contract ---------------------------------------------------------------------------
    Ao = aug.Ab - L @ aug.Cb
    achieved = np.linalg.eigvals(Ao)
    wanted = np.concatenate([poles.astype(complex), -kappa * np.ones(p)])
    pole_err = _pole_mismatch(achieved, wanted)
    cert = np.linalg.norm(P @ aug.Fb - aug.Cb.T @ D.T)
    Qm = -(Ao.T @ P + P @ Ao)
    lam_min_Q = float(np.linalg.eigvalsh(0.5 * (Qm + Qm.T)).min())
    margin_P, margin_Q = certificate_margins(A11, P1, P2, plant.C, a_f=a_f, kappa=kappa, Q1=Q1)
    g = dt * (kappa + a_f * rho_max / delta)
    scale = max(1.0, np.abs(wanted).max())
    backward = _pole_backward_error(Ao, wanted) if pole_err > 1e-6 * scale else 0.0
    checks += [
        Check("eig(Ab - L Cb) = Lambda_o + {-kappa}", pole_err <= 1e-6 * scale or backward <= 1e-9, pole_err,
              "max |achieved - requested| <= 1e-6 |pole|, or each requested pole an eigenvalue of Ab - L Cb + E "
              "with ||E|| <= 1e-9 ||Ab - L Cb|| (where the eigenvalues are too ill-conditioned to be computed "
              "to 1e-6)", "§4.3 step 6", f"backward error {backward:.3g}"),
        Check("P Fb = Cb^T D^T", cert <= 1e-8 * max(1.0, np.linalg.norm(P)), cert, "norm <= 1e-8 ||P||", "§4.3 step 6"),
        Check("P > 0", margin_P > 0, margin_P, "> 0 (lambda_min of diag(P1, P2) equilibrated, T^-T P T^-1)",
              "§4.3 step 6"),
        Check("Lyapunov: (Ab-LCb)^T P + P (Ab-LCb) < 0", margin_Q > 0, margin_Q,
              "lambda_min(Q) > 0 (of T^-T Q T^-1 equilibrated)", "§4.3 step 6"),
    ]
    rate_check, max_dt = _rate_check(plant, aug, L, dt=dt, kappa=kappa, rho_min=rho_min, delta=delta,
                                     hard=check_rate, sampled=sampled)
    checks += [rate_check]
    checks += _tuning_checks(dt=dt, kappa=kappa, a_f=a_f, rho_max=rho_max, delta=delta, eta=eta, lam=lam)
    _raise_failed(checks[-8:-2])
    report = DesignReport(
        title=f"Observer design (Algorithm A) for {plant.name}, monitored {[plant.sensor_names[i] for i in aug.monitored]}",
        checks=tuple(checks),
        quantities={"achieved_poles": np.sort_complex(achieved), "requested_poles": wanted,
                    "norm_L": float(np.linalg.norm(L, 2)), "lambda_min_Q": lam_min_Q, "loop_gain_g": g,
                    "rho_max": rho_max, "rho0": rho0, "Lo_columns_healthy": Lo, "max_sample_time_s": max_dt,
                    "healthy_sensors": [plant.sensor_names[i] for i in aug.healthy],
                    "theta_mode": f"{theta_mode}: {THETA_MODES[theta_mode]}", "fhat_mode": fhat_mode,
                    "method": "A", "defaults": defaults or {}, **({"gain_synthesis": robust} if robust else {}),
                    **({"Lo_source": "given (step 2 skipped: poles and gain_synthesis chose nothing)"} if given else {})})
    for arr in (L, P, D, Dt, Wf):
        arr.setflags(write=False)
    return ObserverDesign(plant=plant, aug=aug, L=L, P=P, D=D, Dt=Dt, Wf=Wf, delta=delta, lam=lam,
                          eps_l=eps_l, eta=eta, rho0=rho0, rho_min=rho_min, rho_max=rho_max, J=J, T_d=T_d,
                          theta_mode=int(theta_mode), fhat_mode=fhat_mode, dt=dt, kappa=kappa, report=report,
                          method="A")


def _robust_lo(plant, aug, C_h, Lo_placed, poles, uncertainty, input_weight: float = 0.0):
    """``(Lo, report entry, eig(A11))`` of the robust gain of theory §4.9, compared with the
    pole-placed ``Lo_placed`` on the same directions (the model error's rows, and the input
    directions ``B_j / ||B_j||`` weighted by ``input_weight``)."""
    from .robust import ROBUST_DECAY, ROBUST_RADIUS, hinf_norm, robust_healthy_gain

    n = plant.n_states
    unc = _uncertainty_option(uncertainty)
    sampled = [] if unc is None else unc.plant_errors()
    if sampled:                                          # min-max over the sampled plants, with their ball
        unc = dataclasses.replace(unc, plants=())
    if unc is None:
        rows, why = list(range(n)), "every row (no uncertainty set given)"
    else:
        ra = unc.rows(plant, "A") if unc.dA_radius > 0 else []
        rb = unc.rows(plant, "B") if unc.dB_radius > 0 else []
        rows = sorted(set(ra) | set(rb)) or list(range(n))
        why = "the rows of the uncertainty set's dA and dB"
    E = np.eye(n)[:, rows]
    if sampled and unc.dA_radius == 0 and unc.dB_radius == 0:
        E, why = np.zeros((n, 0)), "none (no ball)"
    if input_weight > 0:
        Bn = np.linalg.norm(plant.B, axis=0)
        cols = [j for j in range(plant.n_inputs) if Bn[j] > 0]
        E = np.hstack([E, input_weight * plant.B[:, cols] / Bn[cols]])
        why += f", and the input directions B_j / ||B_j|| weighted by {input_weight:g}"
    # each sampled plant: its own A_k, the inputs x_hat (through dA_k) and u (through dB_k), and the ball
    per_plant = [(dA, np.hstack([dA, dB[:, np.any(dB != 0.0, axis=0)], E])) for dA, dB in sampled]
    if sampled:
        why += f"; min-max over {len(sampled)} sampled plants (inputs dA_k x_hat, dB_k u and the ball)"
    C_S = plant.C[list(aug.monitored), :]
    pa = np.asarray(poles, dtype=complex)
    # the disk: the speed class of the poles it replaces and of the sampled plants it must cover
    speed = max([float(np.abs(pa).max())] + [float(np.abs(np.linalg.eigvals(plant.A + dA)).max()) for dA, _ in sampled])
    alpha, radius = ROBUST_DECAY * float(np.abs(pa.real).min()), ROBUST_RADIUS * speed
    rg = robust_healthy_gain(plant.A, C_h, C_S, E, a_f=aug.a_f, alpha=alpha, radius=radius, plants=per_plant)

    def worst_hinf(Lo):
        """The largest H-infinity gain over the model (with the ball) and the sampled plants;
        inf where the error dynamics are unstable."""
        cases = ([(np.zeros((n, n)), E)] if E.shape[1] else []) + per_plant
        worst = 0.0
        for dA, Ek in cases:
            A11 = plant.A + dA + aug.a_f * Lo @ C_h
            if np.linalg.eigvals(A11).real.max() >= 0:
                return float("inf")
            worst = max(worst, hinf_norm(A11, Ek, C_S, np.zeros((C_S.shape[0], Ek.shape[1])))[0])
        return float(worst)

    h_rob, h_pl = worst_hinf(rg.Lo), worst_hinf(Lo_placed)
    entry = {"method": "robust: H-infinity LMI (theory §4.9)", "directions": why, "rows": rows,
             "input_weight": input_weight,
             "gamma_bound": rg.gamma, "hinf_robust": float(h_rob), "hinf_pole_placed": float(h_pl),
             "region": f"Re <= -{alpha:.4g}, |s| <= {radius:.4g}", "eigenvalues": rg.eigenvalues,
             "norm_Lo_robust": float(np.linalg.norm(rg.Lo, 2)), "norm_Lo_pole_placed": float(np.linalg.norm(Lo_placed, 2)),
             "solver": rg.solver, "status": rg.status, "solve_time_s": rg.solve_time, "wall_time_s": rg.wall_time}
    return np.array(rg.Lo), entry, rg.eigenvalues


def _design_observer_B(plant: LinearPlant, aug: AugmentedSystem, *, dt, alpha, delta, lam, eps_l, eta, rho0,
                       rho_min, rho_max, J, T_d, theta_mode, fhat_mode, check_rate=True,
                       defaults=None) -> ObserverDesign:
    """Algorithm B of theory §4.3 (LMI), with the same existence checks, Dt, Wf and loop-gain rule as A.

    The scalar arguments are already validated (except ``rho_max`` / ``rho0``); see
    :func:`design_observer`.
    """
    from .lmi import DECAY_RTOL, EQ_RTOL, solve_observer_lmi

    a_f = aug.a_f
    if rho_max is not None:
        rho_max = as_float("rho_max", rho_max, low=0.0, low_open=True)
        if rho_max < rho_min:
            raise ParameterError(f"rho_max must be >= rho_min = {rho_min}, got {rho_max}")
    if rho0 is not None:
        rho0 = as_float("rho0", rho0)

    # --- existence (§4.2): rank and stable invariant zeros.  Unlike A, B does not need
    # (A, C_healthy) observable: its unobservable modes are the invariant zeros, and the LMI
    # decides whether alpha is compatible with them.
    if not aug.healthy:
        raise DesignError("monitored holds every sensor: no healthy sensor is left to reconstruct the faults "
                          "(the invariant zeros of (Ab, Fb, Cb) are then eig(A)); leave at least one sensor "
                          "out of the monitored set", condition="healthy set empty")
    checks = smo_existence_checks(aug.Ab, aug.Fb, aug.Cb)
    for c in checks:
        if not c.passed:
            raise DesignError(f"observer design: {c.name} fails ({c.section}): {c.detail}; got {c.value}",
                              condition=c.name, details={"value": c.value})
    zeros = next((c.value for c in checks if c.name.startswith("invariant zeros")), None)

    # --- Algorithm B (§4.3): LMI, L = P^-1 Y, verified inside solve_observer_lmi -------------
    sol = solve_observer_lmi(aug.Ab, aug.Fb, aug.Cb, alpha=alpha, zeros=zeros)
    L, P, D = sol.L, sol.P, sol.D
    Gam = D @ aug.Cb @ aug.Fb                                 # step 7
    gdiag = np.diag(Gam).copy()
    if np.any(gdiag <= 0):
        raise DesignError(f"observer design (Algorithm B): Gamma = D Cb Fb must have a positive diagonal to "
                          f"normalise the switching function (theory §4.3 step 7), got diag(Gamma) = "
                          f"{np.round(gdiag, 6).tolist()}", condition="diag(D Cb Fb) > 0",
                          details={"value": gdiag})
    Dt = a_f * np.diag(1.0 / gdiag) @ D
    Wf = injection_weight(aug, L, fhat_mode)
    Ao = aug.Ab - L @ aug.Cb
    # output-error rate standing in for kappa in g (B has no kappa): spectral radius of the
    # e_y block of the error system, Cb Ao Cb^T = -(a_f I + L_z)
    kappa_eff = float(np.abs(np.linalg.eigvals(aug.Cb @ Ao @ aug.Cb.T)).max())

    # --- injection bounds and loop gain (§4.4), as for A but with kappa_eff -----------------
    if rho_max is None:
        rho_max = min(10.0, _rho_max_for(1.8, dt, kappa_eff, a_f, delta))
        if rho_max <= rho_min:
            raise DesignError(f"dt = {dt} is too large for delta = {delta} with Algorithm B (kappa_eff = "
                              f"{kappa_eff:.4g}): even rho_max = rho_min = {rho_min} gives a loop gain g > 1.8; "
                              "lower dt, raise delta or lower alpha", condition="loop gain")
    rho0 = min(1.0, rho_max) if rho0 is None else rho0
    if not rho_min <= rho0 <= rho_max:
        raise ParameterError(f"rho0 must lie in [rho_min, rho_max] = [{rho_min}, {rho_max}], got {rho0}")
    g = dt * (kappa_eff + a_f * rho_max / delta)

    # --- contract (re-measured here for the report) ------------------------------------------
    c = sol.contract
    achieved = np.asarray(c["poles"])
    norm_P = c["norm_P"]
    checks += [
        Check("LMI solver status", sol.status in ("optimal", "optimal_inaccurate"), sol.status,
              "optimal (optimal_inaccurate accepted once the contract below is verified)", "§4.3 Algorithm B",
              f"solver {sol.solver}; attempts: {list(sol.attempts)}"),
        Check("P Fb = Cb^T D^T", c["eq_residual"] <= EQ_RTOL * max(1.0, norm_P), c["eq_residual"],
              f"norm <= {EQ_RTOL:g} ||P||", "§4.3 Algorithm B"),
        Check("P > 0", c["lambda_min_P"] > 0, c["lambda_min_P"], "> 0 (LMI: P >= I)", "§4.3 Algorithm B"),
        Check("Lyapunov: (Ab-LCb)^T P + P (Ab-LCb) < 0", c["lambda_min_Q"] > 0, c["lambda_min_Q"],
              "lambda_min(Q) > 0", "§4.3 Algorithm B"),
        Check("decay rate: max Re eig(Ab - L Cb) <= -alpha", c["max_re_eig"] <= -alpha * (1 - DECAY_RTOL),
              c["max_re_eig"], f"<= -alpha = {-alpha:g} (tolerance {DECAY_RTOL:.0%})", "§4.3 Algorithm B"),
        Check("diag(D Cb Fb) > 0", bool(np.all(gdiag > 0)), gdiag, "every entry > 0 (normalises Dt)",
              "§4.3 step 7"),
    ]
    rate_check, max_dt = _rate_check(plant, aug, L, dt=dt, kappa=kappa_eff, rho_min=rho_min, delta=delta,
                                     hard=check_rate)
    checks += [rate_check]
    checks += _tuning_checks(dt=dt, kappa=kappa_eff, a_f=a_f, rho_max=rho_max, delta=delta, eta=eta, lam=lam,
                             note="; kappa = kappa_eff for Algorithm B")
    _raise_failed(checks[-10:-2])
    report = DesignReport(
        title=f"Observer design (Algorithm B, LMI, alpha = {alpha:g}) for {plant.name}, "
              f"monitored {[plant.sensor_names[i] for i in aug.monitored]}",
        checks=tuple(checks),
        quantities={"achieved_poles": np.sort_complex(achieved), "alpha": alpha,
                    "max_re_pole": c["max_re_eig"], "certified_decay": c["certified_decay"],
                    "norm_L": float(np.linalg.norm(L, 2)), "lmi_t": sol.t,
                    "lambda_min_Q": c["lambda_min_Q"], "lambda_min_Q_over_norm_P": c["lambda_min_Q"] / norm_P,
                    "lambda_min_P": c["lambda_min_P"], "norm_P": norm_P, "eq_residual": c["eq_residual"],
                    "kappa_eff": kappa_eff, "loop_gain_g": g, "rho_max": rho_max, "rho0": rho0,
                    "max_sample_time_s": max_dt,
                    "solver": sol.solver, "solver_status": sol.status, "solve_time_s": sol.solve_time,
                    "wall_time_s": sol.wall_time, "solver_attempts": [f"{s}: {o}" for s, o in sol.attempts],
                    "Gamma_diag": gdiag, "cond_Gamma": float(np.linalg.cond(Gam)),
                    "healthy_sensors": [plant.sensor_names[i] for i in aug.healthy],
                    "theta_mode": f"{theta_mode}: {THETA_MODES[theta_mode]}", "fhat_mode": fhat_mode,
                    "method": "B", "defaults": defaults or {}})
    for arr in (Dt, Wf):
        arr.setflags(write=False)
    return ObserverDesign(plant=plant, aug=aug, L=L, P=P, D=D, Dt=Dt, Wf=Wf, delta=delta, lam=lam,
                          eps_l=eps_l, eta=eta, rho0=rho0, rho_min=rho_min, rho_max=rho_max, J=J, T_d=T_d,
                          theta_mode=int(theta_mode), fhat_mode=fhat_mode, dt=dt, kappa=kappa_eff, report=report,
                          method="B")


def lyapunov_balanced(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``P`` with ``A^T P + P A = -Q``, solved on the balanced ``A_b = T^-1 A T`` (``T`` diagonal,
    powers of two, LAPACK's balancing without permutation) and mapped back, ``P = T^-1 P_b T^-1``
    (exact scalings).  Bartels-Stewart is accurate relative to ``||P||``: on a badly scaled ``A``
    (states 2^10 apart) the small diagonal entries of ``P`` came out negative, here they do not."""
    _, (t, _) = sla.matrix_balance(A, permute=False, separate=True)   # A_b = T^-1 A T, T = diag(t)
    Ab = A * t[None, :] / t[:, None]
    Pb = sla.solve_continuous_lyapunov(Ab.T, -(Q * t[:, None] * t[None, :]))   # P_b = T P T
    P = Pb / t[:, None] / t[None, :]
    return 0.5 * (P + P.T)


def _equilibrated_min(M: np.ndarray) -> float:
    """``lambda_min`` of the symmetric ``M`` scaled to a unit diagonal (``D^-1/2 M D^-1/2``, D = diag M):
    its sign is that of ``lambda_min(M)`` (a congruence), its size does not depend on the units of
    the states; -1 where a diagonal entry is not positive."""
    M = 0.5 * (M + M.T)
    d = np.diag(M)
    if not np.all(d > 0):
        return -1.0
    r = 1.0 / np.sqrt(d)
    return float(np.linalg.eigvalsh(M * r[:, None] * r[None, :]).min())


def certificate_margins(A11, P1, P2, C, *, a_f: float, kappa: float, Q1=None) -> tuple[float, float]:
    """The margins of Algorithm A's certificate, ``P > 0`` and ``Q = -(Ao^T P + P Ao) > 0``, in the
    coordinates of step 3 (theory §4.3), where ``P`` is ``diag(P1, P2)`` and the error system
    ``[[A11, 0], [a_f C, -kappa I]]``; each is ``lambda_min`` of the matrix equilibrated to a unit
    diagonal, so positive exactly where the certificate holds (a congruence by the unit triangular
    ``T`` keeps the inertia, Sylvester) and independent of the state units.

    Why not in the original coordinates: ``P = T^T diag(P1, P2) T`` has a condition number of order
    ``||L_ES||^2 cond(P1)``, and where ``L_ES`` is large its computed smallest eigenvalue is rounding
    (a 3-state plant with modes from 0.05 to 28 rad/s and states 1e4 apart: ``-1.5e-10`` for a ``P``
    positive definite by construction).
    """
    n, p = P1.shape[0], P2.shape[0]
    PT = sla.block_diag(P1, P2)
    AT = np.block([[A11, np.zeros((n, p))], [a_f * C, -kappa * np.eye(p)]])
    QT = -(AT.T @ PT + PT @ AT)
    if Q1 is not None:
        # the plant block of Q_T is Q1 wherever P1 solves its Lyapunov equation to rounding (a
        # backward-stable solve: the equation of a nearby A11); with a large gain the product
        # A11^T P1 + P1 A11 itself is all rounding and can come out indefinite
        R = A11.T @ P1 + P1 @ A11 + Q1
        rel = np.linalg.norm(R, 2) / (2 * np.linalg.norm(A11, 2) * np.linalg.norm(P1, 2) + np.linalg.norm(Q1, 2))
        if rel <= 1e-10:
            QT[:n, :n] = Q1
    return _equilibrated_min(PT), _equilibrated_min(QT)


def discrete_error_radius(plant: LinearPlant, aug: AugmentedSystem, L: np.ndarray, dt: float, *,
                          sampled: bool = False) -> float:
    """Spectral radius of the sampled error system ``I + dt (Ab_e - L Cb)`` (theory §4.4, §6).

    ``Ab_e`` is ``Ab`` with the plant block in the increment form of the zero-order hold
    (:func:`forklift_ftc.models.discrete.increment_form`): the observer as the kernel runs it at
    the sample time ``dt``.  Below 1: the linear part of the observer converges at that rate.
    ``sampled``: ``aug`` was built on the sampled model already (``Ab_e = Ab``).
    """
    n = plant.n_states
    Ab = np.array(aug.Ab, dtype=float)
    if not sampled:
        try:
            A_e, _ = increment_form(plant.A, plant.B, dt)
        except ParameterError:          # the hold overflows double (a fast unstable plant at a long dt):
            return math.inf             # the sampled error grows without bound
        Ab[:n, :n] = A_e
    with np.errstate(over="ignore", invalid="ignore"):
        M = np.eye(Ab.shape[0]) + dt * (Ab - L @ aug.Cb)
    if not np.isfinite(M).all():
        return math.inf
    return float(np.abs(np.linalg.eigvals(M)).max())


def _rounded_decay(plant: LinearPlant, aug: AugmentedSystem, L: np.ndarray, dt: float):
    """``(Re lambda, dt |Re lambda|)`` of the slowest mode of the error system ``Ab_e - L Cb`` where
    every mode decays but ``dt`` is so small that ``1 + dt lambda`` cannot be told from 1 in double
    precision (``dt |Re lambda|`` below ``1e3 eps``): the sampled spectral radius rounds to 1 there
    although the sampled system is stable; None otherwise."""
    n = plant.n_states
    Ab = np.array(aug.Ab, dtype=float)
    try:
        Ab[:n, :n], _ = increment_form(plant.A, plant.B, dt)
    except ParameterError:
        return None
    lam = np.linalg.eigvals(Ab - L @ aug.Cb)
    if not np.isfinite(lam).all() or lam.real.max() >= 0.0:
        return None
    slow = float(lam.real.max())
    res = dt * abs(slow)
    return (slow, res) if res < 1e3 * np.finfo(float).eps else None


def _rate_check(plant, aug, L, *, dt, kappa, rho_min, delta, hard: bool = True,
                sampled: bool = False) -> tuple[Check, float]:
    """The sampled error system is stable at ``dt``; and the slowest sample time that keeps both it
    and the loop gain at ``rho_min`` (``g <= 2``) valid [s].  ``hard=False``: the check is reported
    as passed-by-request (the run will not evaluate the observer).  ``sampled``: ``aug.Ab`` holds
    the sampled model of ``dt`` already (the design holds at that ``dt`` only: it is the slowest)."""
    if sampled:
        radius = discrete_error_radius(plant, aug, L, dt, sampled=True)
        check = Check("sampled error system stable at dt", radius < 1.0 or not hard, radius,
                      "spectral radius of I + dt (Ab_e - L Cb) < 1", "§4.4, §6",
                      f"the observer designed on the sampled model of dt = {dt:g} s is unstable there")
        return check, float(dt)
    radius = discrete_error_radius(plant, aug, L, dt)
    dt_g = 2.0 / (kappa + aug.a_f * rho_min / delta)            # g(rho_min) = 2
    lo, hi = 0.0, dt_g
    if discrete_error_radius(plant, aug, L, hi) >= 1.0:         # bisect the first loss of stability
        lo = 0.0 if radius >= 1.0 else dt
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if mid <= 0.0:
                break
            if discrete_error_radius(plant, aug, L, mid) < 1.0:
                lo = mid
            else:
                hi = mid
        max_dt = lo
    else:
        max_dt = dt_g
    why = (f"dt = {dt:g} s is too slow for this observer: the slowest valid sample time is {max_dt:.3g} s "
           "(stable sampled error system, loop gain g <= 2 at rho_min); sample faster or choose slower "
           "observer poles and kappa")
    tiny = _rounded_decay(plant, aug, L, dt) if radius >= 1.0 else None
    if tiny is not None:
        eps = np.finfo(float).eps
        why = (f"dt = {dt:g} s is too small to represent this observer's dynamics in double precision: dt |Re lambda| "
               f"= {tiny[1]:.2g} for its slowest error mode (Re lambda = {tiny[0]:.4g} 1/s) is below the rounding of "
               f"1 + dt lambda (eps = {eps:.2g}), so the sampled spectral radius rounds to 1; sample slower: dt >= "
               f"about {eps / abs(tiny[0]):.2g} s resolves it (the slowest valid sample time is {max_dt:.3g} s)")
    check = Check("sampled error system stable at dt", radius < 1.0 or not hard, radius,
                  "spectral radius of I + dt (Ab_e - L Cb) < 1", "§4.4, §6", why)
    return check, float(max_dt)


def _tuning_checks(*, dt, kappa, a_f, rho_max, delta, eta, lam, note: str = "") -> list[Check]:
    """The discrete loop gain (a hard limit) and the two adaptive-law settings (reported only) of §4.4."""
    g = dt * (kappa + a_f * rho_max / delta)
    return [
        Check("discrete loop gain g = dt (kappa + a_f rho_max / delta)", g <= 2.0, g,
              "<= 2 (about 1 or less is best)" + note, "§4.4",
              f"g = {g:.3g} > 2: nu will chatter between +/-rho and rho runs up to rho_max; "
              f"lower dt, raise delta or lower rho_max (<= {max(_rho_max_for(2.0, dt, kappa, a_f, delta), 0):.3g})"),
        Check("adaptation rate eta > 0 (Plestan)", eta > 0, eta, "> 0", "§4.4, §10.9",
              "eta <= 0 reverses the adaptive law (gain shrinks while off the surface); paper-literal setting"),
        Check("adaptation band lam < delta", lam < delta, lam, f"< delta = {delta}", "§4.4",
              "lam >= delta: the gain decays before the boundary layer is reached; paper-literal setting"),
    ]


def _raise_failed(checks) -> None:
    """Raise DesignError for the first failed check of the hard (contract) checks given."""
    for c in checks:
        if not c.passed:
            raise DesignError(f"observer design: {c.name} fails ({c.section}): got {_short(c.value)}, "
                              f"required {c.requirement}. {c.detail}".strip(), condition=c.name,
                              details={"value": c.value})


def injection_weight(aug: AugmentedSystem, L: np.ndarray, fhat_mode: str) -> np.ndarray:
    """``Wf`` (q, p) of ``f_hat = nu + Wf e_y`` for ``fhat_mode`` "full" or "dc" (zeros for "nu",
    whose kernel path ignores Wf).  See :func:`design_observer`."""
    if fhat_mode == "dc":
        G = -aug.Cb @ np.linalg.solve(aug.Ab - L @ aug.Cb, aug.Fb)        # e_y = G (f - nu) at DC
        if np.linalg.matrix_rank(G) < G.shape[1]:
            raise DesignError("fhat_mode 'dc': the DC gain from the faults to e_y is rank deficient "
                              f"(rank {np.linalg.matrix_rank(G)} < q = {G.shape[1]}); use fhat_mode 'full'",
                              condition="DC injection rank")
        return np.linalg.pinv(G)
    return np.linalg.pinv(aug.Cb @ aug.Fb) @ aug.Cb @ (L - aug.Ab @ aug.Cb.T)    # §4.5 general form


def _pole_backward_error(M: np.ndarray, wanted: np.ndarray) -> float:
    """Largest ``sigma_(n-k+1)(M - z I) / max(||M||, |z|)`` over the distinct requested ``z`` of
    multiplicity k: each requested pole is an eigenvalue (k times) of ``M + E`` with ``||E||`` that
    fraction of ``||M||``.  What double precision can verify where the eigenvalues of M are too
    ill-conditioned to be computed close to the requested ones (a large gain)."""
    nrm = float(np.linalg.norm(M, 2))
    w = np.asarray(wanted, dtype=complex)
    done = np.zeros(w.size, dtype=bool)
    worst = 0.0
    for i in range(w.size):
        if done[i]:
            continue
        same = np.abs(w - w[i]) <= 1e-9 * max(1.0, abs(w[i]))
        done |= same
        k = int(same.sum())
        sv = np.linalg.svd(M - w[i] * np.eye(M.shape[0]), compute_uv=False)
        worst = max(worst, float(sv[-k]) / max(nrm, abs(w[i]), 1e-300))
    return worst


def _pole_mismatch(achieved: np.ndarray, wanted: np.ndarray) -> float:
    """Largest distance in an optimal one-to-one matching of two eigenvalue sets."""
    from scipy.optimize import linear_sum_assignment

    cost = np.abs(achieved[:, None] - wanted[None, :])
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].max())


def _short(v) -> str:
    return f"{v:.4g}" if isinstance(v, (float, np.floating)) else str(v)


#: Named option sets for :func:`design_observer` (theory §8 sensitivity rows).
OBSERVER_PRESETS = {
    "default": {},
    # eq. (19) literal: f_hat = nu (biased by the boundary layer)
    "fhat-nu": {"fhat_mode": "nu"},
    # the paper's printed settings: theta mode 1, eq. 19 literal, eta = -100, lambda = 0.5, rho(0) = 10
    "paper-literal": {"theta_mode": 1, "fhat_mode": "nu", "eta": -100.0, "lam": 0.5, "rho0": 10.0, "rho_max": 10.0},
    # the lower-gain set of §4.3
    "low-gain": {"poles": (-3.0, -3.5, -4.0, -4.5, -5.0, -5.5), "kappa": 20.0},
    # Algorithm B of §4.3: LMI, decay rate 2, minimum ||Y|| (S1 RMS 0.039, §4.3)
    "lmi": {"method": "B", "alpha": 2.0},
}


def observer_options(preset: str = "default", **overrides) -> dict:
    """Keyword options for :func:`design_observer` from a named preset plus overrides."""
    if preset not in OBSERVER_PRESETS:
        raise ParameterError(f"unknown observer preset {preset!r}; known: {', '.join(OBSERVER_PRESETS)}")
    out = dict(OBSERVER_PRESETS[preset])
    out.update(overrides)
    return out
