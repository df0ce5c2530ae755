"""Integral sliding mode fault-tolerant controller design (theory §5)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._validate import as_float, as_matrix, as_poles
from ..errors import ArgumentTypeError, DesignError, ParameterError
from ..models.plant import LinearPlant
from .augment import resolve_monitored
from .loop import BIAS_AMPLIFICATION_LIMIT, SENSOR_GAIN_RANGE, bias_amplification, sensor_gain_margin
from .options import ControllerOptions
from .placement import place, place_default
from .report import Check, DesignReport

#: ControllerOptions.faulty_loop_synthesis (theory §5.9)
FAULTY_LOOP_SYNTHESES = ("none", "lmi", "search", "auto")
#: controller variants compared in the paper (theory §5, §8)
VARIANTS = ("ismc", "smc", "noftc")


@dataclass(frozen=True, eq=False)
class ControllerDesign:
    """Frozen gains of the integral SMC plus its report.

    Attributes
    ----------
    K0 : ndarray (m, n)       reference-model gain, ``A_s = A - B K0``
    K : ndarray (m, n)        error gain, ``eig(A_s - B K)`` = error poles
    N0 : ndarray (m, m)       reference feed-forward, unit DC gain to the tracked states
    As : ndarray (n, n), Bs : ndarray (n, m)   reference model ``x_s' = A_s x_s + B_s r``
    Ss : ndarray (m, n)       sliding surface matrix, ``Ss B`` invertible
    SsB_inv : ndarray (m, m)
    Cinv : ndarray (n, p)     maps corrected measurements to states (C square, invertible; zeros
                              where C is not and the state comes from the estimate)
    tracked : tuple[int]      state indices tracked by r (one per input)
    tau, kappa_th, k_f, kappa_f, sigma0 : float   switching-gain terms (§5.4)
    T_r : float               FTC switch-on time [s] (inf: never)
    variant : str             "ismc" (proposed), "smc" (regular: no switching term), "noftc"
    report : DesignReport
    state_source : str        "measurement" (x_c = C^-1 (y_m corrected), §5.1) or "estimate"
                              (x_c = the observer's x_hat, §5.8); "auto" resolved at design time
    corrected_sensor : str    what a corrected sensor reads after T_r (§5.1): "reconstruction"
                              (``y_m - f_hat``) or "output_estimate" (``c_i x_hat``); "auto"
                              resolved at design time
    fault_gains : tuple       sensor gains of the faulty-loop checks (§5.5, §5.8)
    check_faulty_loops : bool whether a failing loop check raises (also in ``simulate``)
    loop_check : DesignReport or None   the observer-controller loop check (§5.8), when the design
                              was given an observer
    loop_observer : ObserverDesign or None   the observer ``loop_check`` was made with
    monitored : tuple[int]    the monitored sensors (indices) the faulty loops were designed for
    error_dt : float or None  the sample time [s] ``K`` was placed for on the ZOH pair (theory §5.8,
                              report ``defaults["sampled_design"]``); None: designed in continuous time
    """

    plant: LinearPlant
    K0: np.ndarray
    K: np.ndarray
    N0: np.ndarray
    As: np.ndarray
    Bs: np.ndarray
    Ss: np.ndarray
    SsB_inv: np.ndarray
    Cinv: np.ndarray
    tracked: tuple[int, ...]
    tau: float
    kappa_th: float
    k_f: float
    kappa_f: float
    sigma0: float
    T_r: float
    variant: str
    report: DesignReport
    state_source: str = "measurement"
    corrected_sensor: str = "reconstruction"
    fault_gains: tuple = (0.0, 0.3)
    check_faulty_loops: bool = True
    loop_check: DesignReport | None = None
    loop_observer: object = None
    monitored: tuple = ()
    error_dt: float | None = None

    @property
    def K_tot(self) -> np.ndarray:
        """``K0 + K``: the gain on the measured state in the loop before T_r."""
        return self.K0 + self.K

    @property
    def surface_rate(self) -> np.ndarray:
        """(m, n) the rate the surface integral of §5.3 integrates, ``Ss (A_s - B K)`` per unit of
        ``e_t``: the error dynamics ``K`` was designed for.  Where ``K`` was placed on the ZOH pair
        (``error_dt`` set, theory §5.8) it is ``Ss (A_e - B_e K_tot)``, the increment form of the
        sampled error system at ``error_dt``: the continuous ``A_s - B K`` of such a gain is not the
        loop the kernel runs (its eigenvalues can be far from the placed ones), and a surface that
        integrates it drifts by far more than the boundary layer ``sigma0`` holds."""
        if self.error_dt is None:
            return self.Ss @ (self.As - self.plant.B @ self.K)
        from ..models.discrete import increment_form

        Ae, Be = increment_form(self.plant.A, self.plant.B, self.error_dt)
        return self.Ss @ (Ae - Be @ self.K_tot)

    def with_variant(self, variant: str) -> "ControllerDesign":
        """The same gains as another comparison variant ("ismc", "smc", "noftc")."""
        if variant not in VARIANTS:
            raise ParameterError(f"variant must be one of {VARIANTS}, got {variant!r}")
        import dataclasses

        return dataclasses.replace(self, variant=variant)


def _place(name: str, A, B, poles, sc=None, notes=None) -> np.ndarray:
    """Pole-placement gain; with a state scaling ``sc`` it is computed on the balanced pair
    ``(S A S^-1, S B)`` and mapped back (``K = K_bal S``).  With ``notes`` (a dict: the poles are
    defaults) the decay-rate Riccati gain replaces an ill-conditioned placement
    (:func:`~forklift_ftc.design.placement.place_default`) and ``notes[name]`` says why."""
    try:
        Ab, Bb = (A, B) if sc is None else (A * sc[:, None] / sc[None, :], B * sc[:, None])
        if notes is None:
            Kb = place(Ab, Bb, poles, name=f"{name} pole placement").K
        else:
            res = place_default(Ab, Bb, poles, name=f"{name} pole placement", rtol=1e-3)
            Kb = res.K
            if res.method != "pole placement":
                notes[name] = res.why
        return Kb if sc is None else Kb * sc[None, :]
    except DesignError as exc:
        raise DesignError(f"{name} pole placement failed for {np.asarray(poles).tolist()}: {exc}",
                          condition=f"{name} pole placement") from None


def design_controller(plant: LinearPlant, *, monitored, T_r: float = 8.0, variant: str = "ismc",
                      options: ControllerOptions | dict | None = None, observer=None, dt: float | None = None,
                      uncertainty=None, **overrides) -> ControllerDesign:
    """Design the integral SMC of theory §5 by pole placement and run the faulty-loop check.

    Parameters
    ----------
    plant : LinearPlant
        Nominal plant.  With ``state_source="measurement"`` the controller needs C square and
        invertible (state from the sensors, §5.1); with ``"estimate"`` it feeds back the
        observer's estimate (§5.8).  The default ``"auto"`` takes the measurement where C is
        square and invertible, else the estimate; and where the corrected-measurement design is
        refused because no gain keeps every faulty loop before T_r stable (the faulty-loop
        synthesis of §5.9 left at its default, condition ``"faulty-loop synthesis"``) and an
        observer exists (``observer`` given, or the existence check passes), the estimate: the
        report's ``defaults["state_source"]`` then says ``"x_c = estimate because: <the
        refusal>"``.  An explicit ``state_source="measurement"`` raises the refusal.  Likewise
        where the corrected-measurement loop turns a monitored sensor's bias into a state
        excursion more than :data:`~forklift_ftc.design.loop.BIAS_AMPLIFICATION_LIMIT` times the
        error it puts into ``x_c`` (the report's ``bias_amplification``, theory §5.9), and where
        that loop does not stay stable for every gain of a monitored sensor in
        :data:`~forklift_ftc.design.loop.SENSOR_GAIN_RANGE` (0 to 2: the sensor lost to twice its
        reading, the report's ``sensor_gain_margin``, theory §5.9); an explicit ``"measurement"``
        keeps that design.
    monitored : sequence of sensor names/indices (required)
        The monitored sensors (S): before T_r the loop runs on their faulty signals, so the
        robustness check fails each of them in turn (theory §5.5).
    T_r : float
        FTC switch-on time [s] (``math.inf``: corrections never applied).
    variant : {"ismc", "smc", "noftc"}
        Proposed ISMC, regular SMC (no switching term) or no FTC (never corrected).
    options : ControllerOptions or dict, optional
        Poles or explicit gains, surface, tracked states, switching gains, the faulty-loop check
        and LQR weights (see :class:`~forklift_ftc.design.options.ControllerOptions`).
        ``reference_poles`` / ``error_poles`` left ``None`` come from the plant's design preset
        (the forklift's, theory §5.5) or else from the plant (theory §5.7): reference poles
        ``spread(omega_p, n)`` (radius omega_p .. 1.5 omega_p, damping >= 0.707) with ``omega_p = max|eig(A)|``, error poles twice those; the
        report's ``defaults`` quantity says which.  The placements run on the balanced plant
        (:func:`~forklift_ftc.design.defaults.balance`) where it is badly scaled, and the
        invertibility tests (C, DC gain, ``Ss B``) are relative to the matrices' own scale.
    observer : ObserverDesign, optional
        The observer the controller will run with: the observer-controller loop of theory §5.8
        (nominal and faulty, sampled at ``observer.dt``, ZOH) is then checked
        (:func:`with_observer_loop`), its report kept as ``loop_check`` and its checks added to
        the report; a failing loop raises :class:`DesignError` naming the loop and the eigenvalue
        (unless ``check_faulty_loops=False``).  The gains do not depend on it.  Without it an
        ``"estimate"`` controller's loop is checked by ``simulate`` (at the scenario's dt and
        discretisation).
    dt : float, optional
        The sample time [s] the controller runs at.  Where the poles come from the rule of theory
        §5.7 it caps their speed (``omega_c = min(omega_p, 0.04 / (3 dt))``: the fastest error pole
        at most 0.04 of the sample rate, the observer's cap of §4.7); the report says so.
    uncertainty : UncertaintySet, optional
        The model error the loop must tolerate (:class:`~forklift_ftc.design.thresholds.UncertaintySet`:
        the ball of ``||dA||``, ``||dB||`` on its rows, and its sampled plants).  The report gets
        ``robust_stability`` (:func:`robust_stability_gain`: gamma < 1 guarantees
        ``A + dA - (B + dB) K_tot`` Hurwitz over the whole set; with ``observer`` given and the
        estimate fed back, :func:`loop_stability_gain` of the whole loop).  Where the gains come from the
        default poles (theory §5.7) and gamma >= 1, LQR gains (theory §5.10: ``Q`` the identity on
        the balanced plant, ``R = r I`` for r in :data:`ROBUST_LQR_R`, for K0 and K) are tried
        and the fastest with gamma < 1 is taken (the least gamma where none reaches 1); the
        report's ``defaults["gains"]`` says which and why.  None (the default): no model error
        is stated and nothing changes.
    **overrides
        Single options by name (``reference_poles=...``, ``check_faulty_loops=False``).

    Returns
    -------
    ControllerDesign
    """
    o = ControllerOptions.build(options, overrides, what="controller options")
    if observer is not None:
        from .observer import ObserverDesign

        if not isinstance(observer, ObserverDesign):
            raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    if uncertainty is not None:
        return _robust_design(plant, o, monitored=monitored, T_r=T_r, variant=variant, dt=dt, observer=observer,
                              uncertainty=uncertainty)
    return _default_design(plant, o, monitored=monitored, T_r=T_r, variant=variant, dt=dt, observer=observer)


def _default_design(plant, o: ControllerOptions, *, monitored, T_r, variant, dt, observer) -> ControllerDesign:
    """:func:`design_controller` for given options, without a stated model error: the design,
    its estimate fallback (theory §5.8, §5.9) and, with ``observer``, its loop check."""
    def estimate(why):
        return _design(plant, o.replace(state_source="estimate"), monitored=monitored, T_r=T_r, variant=variant,
                       dt=dt, fallback=why)

    try:
        ctrl = _design(plant, o, monitored=monitored, T_r=T_r, variant=variant, dt=dt)
    except DesignError as exc:
        why = _estimate_fallback(plant, o, monitored, observer, str(exc)) \
            if exc.condition == "faulty-loop synthesis" else None
        if why is None:
            raise
        try:
            ctrl = estimate(why)
        except DesignError as exc2:
            raise DesignError(f"{exc2} (the default design fed back the estimate, theory §5.8, because: {why})",
                              condition=exc2.condition, details=exc2.details) from None
    else:
        q = ctrl.report.quantities
        amp = q.get("bias_amplification", {})
        over = {k: v for k, v in amp.items() if not v <= BIAS_AMPLIFICATION_LIMIT}
        g_min, g_max = SENSOR_GAIN_RANGE
        short = {k: v for k, v in q.get("sensor_gain_margin", {}).items() if not (v[0] < g_min and v[1] > g_max)}
        reasons = []
        if over:
            name, worst = max(over.items(), key=lambda kv: kv[1])
            reasons.append(f"the corrected measurement turns a bias on sensor {name} into a state excursion {worst:.3g} "
                           f"times the error it puts into x_c before T_r (bias amplification > "
                           f"{BIAS_AMPLIFICATION_LIMIT:g}, theory §5.9)")
        if short:
            name, (lo, hi) = min(short.items(), key=lambda kv: min(kv[1][1] - g_max, g_min - kv[1][0]))
            reasons.append(f"the corrected-measurement loop before T_r is stable only for gains of sensor {name} in "
                           f"({lo:.3g}, {hi:.3g}), not over [{g_min:g}, {g_max:g}] (sensor gain margin, theory §5.9)")
        why = None
        if reasons and ctrl.check_faulty_loops:
            why = _estimate_fallback(plant, o, monitored, observer, "; ".join(reasons))
        if why is not None:
            try:
                est = estimate(why)
                return est if observer is None else with_observer_loop(est, observer)
            except DesignError:          # the estimate's design or loop refused: the corrected measurement stays
                pass
    return ctrl if observer is None else with_observer_loop(ctrl, observer)


#: LQR input weights ``R = r I`` tried where the default gains do not tolerate a stated model error
#: (:func:`design_controller` ``uncertainty``, theory §5.10); ``Q`` is the identity on the balanced plant
ROBUST_LQR_R = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


def robust_stability_gain(plant: LinearPlant, K_tot, uncertainty) -> float:
    """Small-gain bound of the loop ``A + dA - (B + dB) K_tot`` over an uncertainty set.

    With ``dA = P_A D`` (``P_A`` the set's rows of ``dA``, ``||D|| <= dA_radius``) and
    ``dB = P_B G`` (``||G|| <= dB_radius``), the loop is ``A_cl + P_A D - P_B G K_tot`` with
    ``A_cl = A - B K_tot``, i.e. ``A_cl`` closed through ``Delta = diag(D / r_A, G / r_B)``
    (``||Delta|| <= 1``) from ``z = (r_A x, r_B K_tot x)`` to ``w = (P_A, -P_B)``.  The returned
    ``gamma = || diag(r_A I, r_B K_tot) (sI - A_cl)^-1 [P_A, P_B] ||_inf`` (continuous time; the
    peak over frequency, :func:`~forklift_ftc.design.robust.hinf_norm`): ``gamma < 1`` guarantees
    every loop of the set Hurwitz (small gain, complex full-block perturbations: sufficient, not
    necessary).  With sampled plants (``uncertainty.plants``) the bound is the largest over
    them, each with the ball around it; ``inf`` where some loop of the set is not Hurwitz itself.
    0 where the set is empty (no ball, no plants).

    Parameters
    ----------
    plant : LinearPlant, the nominal plant (A (n, n), B (n, m))
    K_tot : array_like (m, n), the state-feedback gain of the loop [input unit / state unit]
    uncertainty : UncertaintySet
    """
    K = np.asarray(K_tot, dtype=float).reshape(plant.n_inputs, plant.n_states)
    return _small_gain(plant.A - plant.B @ K, np.eye(plant.n_states), -K, plant, uncertainty)


def _small_gain(F0, X, U, plant: LinearPlant, uncertainty) -> float:
    """The bound of :func:`robust_stability_gain` for a loop ``w' = F0 w`` whose first n rows are
    the truth's, ``x = X w``, ``u = U w``: the model error enters there as ``dA X + dB U``."""
    from .robust import hinf_norm

    n, m = plant.B.shape
    N = F0.shape[0]
    rA, rB = float(uncertainty.dA_radius), float(uncertainty.dB_radius)
    cols, rows = [], []
    if rA > 0:
        cols.append(np.eye(N, n)[:, uncertainty.rows(plant, "A")])
        rows.append(rA * X)
    if rB > 0:
        cols.append(np.eye(N, n)[:, uncertainty.rows(plant, "B")])
        rows.append(rB * U)
    errors = uncertainty.plant_errors() or [(np.zeros((n, n)), np.zeros((n, m)))]
    worst = 0.0
    for dA, dB in errors:
        F = np.array(F0, dtype=float)
        F[:n] += dA @ X + dB @ U
        if not np.all(np.linalg.eigvals(F).real < 0):
            return math.inf
        if cols:
            Bw, Cz = np.hstack(cols), np.vstack(rows)
            worst = max(worst, hinf_norm(F, Bw, Cz, np.zeros((Cz.shape[0], Bw.shape[1])))[0])
    return float(worst)


def loop_stability_gain(plant: LinearPlant, observer, controller, uncertainty) -> float:
    """:func:`robust_stability_gain` of the whole observer-controller loop of a controller fed by
    the estimate (theory §5.8): the continuous loop matrix ``F`` of
    :func:`~forklift_ftc.design.loop.loop_matrix` (state ``w = [x; z; x_hat]``, switching terms
    left out), the model error entering the truth's rows only (``x' = (A + dA) x + (B + dB) u``,
    ``u = -K_tot x_hat``; the observer keeps the nominal model):
    ``gamma = || diag(r_A [I 0 0], r_B [0 0 -K_tot E]) (sI - F)^-1 [P_A, P_B; 0] ||_inf``,
    the largest over the set's sampled plants (each added to the truth's rows), ``inf`` where one
    of those loops is not Hurwitz.  For a controller fed by the measurement it is
    :func:`robust_stability_gain` of ``K_tot``."""
    from .loop import loop_matrix

    if controller.state_source != "estimate":
        return robust_stability_gain(plant, controller.K_tot, uncertainty)
    n = plant.n_states
    F0 = loop_matrix(plant, observer, controller, dt=0.0)
    h0 = n + plant.n_sensors                         # where x_hat's plant block starts
    U = np.zeros((plant.n_inputs, F0.shape[0]))
    U[:, h0:h0 + n] = -controller.K_tot              # u = -K_tot x_hat
    X = np.eye(n, F0.shape[0])                       # x: the truth's block
    return _small_gain(F0, X, U, plant, uncertainty)


def _robust_design(plant, o: ControllerOptions, *, monitored, T_r, variant, dt, observer, uncertainty):
    """:func:`design_controller` with a stated model error (its ``uncertainty`` text)."""
    from .defaults import balance, needs_balancing

    def gain(c):                 # the whole loop where it runs on the estimate and the observer is known
        if observer is not None and c.state_source == "estimate":
            return loop_stability_gain(plant, observer, c, uncertainty)
        return robust_stability_gain(plant, c.K_tot, uncertainty)
    base = _default_design(plant, o, monitored=monitored, T_r=T_r, variant=variant, dt=dt, observer=None)
    g0 = gain(base)
    d0 = base.report.quantities.get("defaults", {})
    derived = str(d0.get("source", "")).startswith("derived") and \
        all(getattr(o, k) is None for k in ("K0", "K", "reference_lqr", "error_lqr", "reference_poles", "error_poles"))
    chosen, gamma, why = base, g0, None
    if g0 >= 1.0 and derived:
        sc_all = balance(plant.A, plant.B, plant.C)
        sc = sc_all if needs_balancing(sc_all) else np.ones(plant.n_states)
        Q = np.diag(sc ** 2)                  # the identity on the balanced plant x_b = diag(sc) x
        runs, notes = [], []                  # (r, gamma, decay, design) of each design made; what was tried
        for r in ROBUST_LQR_R:
            R = r * np.eye(plant.n_inputs)
            try:
                c = _default_design(plant, o.replace(reference_lqr=(Q, R), error_lqr=(Q, R)), monitored=monitored,
                                    T_r=T_r, variant=variant, dt=dt, observer=None)
            except DesignError as exc:
                notes.append(f"R = {r:g} I: refused ({exc.condition or 'design'})")
                continue
            runs.append((r, gain(c), -float(np.max(np.linalg.eigvals(plant.A - plant.B @ c.K_tot).real)), c))
            notes.append(f"R = {r:g} I: gamma {runs[-1][1]:.3g}, decay {runs[-1][2]:.3g} 1/s")
        ok = [t for t in runs if t[1] < 1.0]
        notes = "; ".join(notes)
        if ok:
            r, gamma, decay, chosen = max(ok, key=lambda t: t[2])
            why = (f"LQR gains (Q = I on the balanced plant, R = {r:g} I; theory §5.10): the default poles' gains give "
                   f"gamma = {g0:.3g} >= 1 for the stated model error, these {gamma:.3g} < 1 with decay {decay:.3g} 1/s, "
                   f"the fastest that tolerates it ({notes})")
        elif runs and min(t[1] for t in runs) < g0:
            r, gamma, decay, chosen = min(runs, key=lambda t: t[1])
            why = (f"LQR gains (Q = I on the balanced plant, R = {r:g} I; theory §5.10): no gain tried tolerates the "
                   f"stated model error (gamma >= 1); the default poles' gamma = {g0:.3g}, these the least, "
                   f"{gamma:.3g} ({notes})")
        else:
            why = (f"the default poles' gains (gamma = {g0:.3g} >= 1 for the stated model error): no LQR gain tried "
                   f"does better ({notes})")
    q = dict(chosen.report.quantities)
    q["robust_stability"] = {"gamma": gamma, "tolerated": bool(gamma < 1.0),
                             "loop": ("observer-controller loop (theory §5.8)" if observer is not None and
                                      chosen.state_source == "estimate" else "state feedback"),
                             "dA_radius": float(uncertainty.dA_radius), "dB_radius": float(uncertainty.dB_radius),
                             "sampled_plants": len(uncertainty.plants)}
    if why is not None:
        q["defaults"] = {**q.get("defaults", {}), "gains": why}
    check = Check("loop tolerates the stated model error", bool(gamma < 1.0), gamma, "gamma < 1", "§5.10",
                  "" if gamma < 1.0 else "some model error of the set may destabilise the loop (small-gain bound "
                                         "gamma >= 1; sufficient, not necessary): state a smaller set or give gains")
    report = DesignReport(title=chosen.report.title, checks=tuple(chosen.report.checks) + (check,), quantities=q)
    chosen = dataclasses.replace(chosen, report=report)
    return chosen if observer is None else with_observer_loop(chosen, observer)


#: what a corrected sensor may read after T_r (ControllerOptions.corrected_sensor)
CORRECTED_SENSORS = ("auto", "reconstruction", "output_estimate")


def _estimate_fallback(plant, o: ControllerOptions, monitored, observer, why: str) -> str | None:
    """``why`` where the default design feeds back the observer's estimate instead (theory §5.8,
    §5.9), else None.

    Only the default path falls back: ``state_source`` left ``"auto"`` (an explicit
    ``"measurement"`` keeps the corrected measurement, or raises its refusal) and
    ``faulty_loop_synthesis`` left ``None``, where an observer exists (``observer`` given, or
    :func:`~forklift_ftc.design.checks.check_existence` passes).  The reasons: the faulty-loop
    synthesis of §5.9 refused (neither the search nor the LMI found a gain keeping every loop with
    a monitored sensor lost or at 0.3 stable, condition ``"faulty-loop synthesis"``), or the
    corrected-measurement loop amplifies a monitored sensor's bias beyond
    :data:`~forklift_ftc.design.loop.BIAS_AMPLIFICATION_LIMIT`
    (:func:`~forklift_ftc.design.loop.bias_amplification`), or loses stability at a monitored
    sensor's gain within :data:`~forklift_ftc.design.loop.SENSOR_GAIN_RANGE`
    (:func:`~forklift_ftc.design.loop.sensor_gain_margin`).  With Algorithm A the estimate does not
    use the monitored sensors (§4.3), so their faults do not reach the loop; that loop is checked
    as one (§5.8)."""
    if o.state_source != "auto" or o.faulty_loop_synthesis is not None:
        return None
    if observer is None:
        from .checks import check_existence

        if not check_existence(plant, monitored).passed:
            return None
    return why


def controller_for_loop(plant, *, observer=None, **options) -> ControllerDesign:
    """The default controller for the loop that runs with ``observer``: ``design_controller(plant,
    **options)``, and where it feeds back the observer's estimate (theory §5.8: ``C`` not
    invertible, or the corrected measurement refused, §5.9) its observer-controller loop checked
    with ``observer`` (:func:`with_observer_loop`; no re-design).  ``observer=None``: no loop check
    here (``simulate`` checks the loop it runs).  The one default path of the scenario recipe, the
    CLI and the live monitor."""
    c = design_controller(plant, **options)
    if c.state_source == "estimate" and observer is not None:
        c = with_observer_loop(c, observer)
    return c


def with_observer_loop(controller: ControllerDesign, observer) -> ControllerDesign:
    """``controller`` with its observer-controller loop (theory §5.8) checked with ``observer``.

    The loop (nominal and each monitored sensor at each of ``controller.fault_gains``, sampled
    at ``observer.dt``, ZOH) is checked by :func:`~forklift_ftc.design.loop.check_loop`; the
    gains are unchanged, the report gets the loop's checks and ``loop_eigenvalues``, and the
    design keeps the loop report as ``loop_check`` and the observer as ``loop_observer``
    (``simulate`` reuses it at the same dt and discretisation).  What
    ``design_controller(..., observer=observer)`` returns.

    Parameters
    ----------
    controller : ControllerDesign
    observer : ObserverDesign      monitoring the controller's monitored sensors

    Returns
    -------
    ControllerDesign

    Raises
    ------
    DesignError
        A loop is unstable (named, with its eigenvalue), unless the controller was designed with
        ``check_faulty_loops=False``.
    """
    import dataclasses

    from .loop import check_loop, failure_message
    from .observer import ObserverDesign

    if not isinstance(controller, ControllerDesign):
        raise ArgumentTypeError(f"controller must be a ControllerDesign, got {type(controller).__name__}")
    if not isinstance(observer, ObserverDesign):
        raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    plant = controller.plant
    if controller.monitored and set(observer.monitored) != set(controller.monitored):
        raise ParameterError(f"the observer monitors {list(observer.monitored_names)}, the controller "
                             f"{[plant.sensor_names[i] for i in controller.monitored]}: they must monitor the same "
                             "sensors")
    loop_check = check_loop(plant, observer, controller)
    if not loop_check.passed and controller.check_faulty_loops:
        why = controller.report.quantities.get("defaults", {}).get("state_source")
        raise DesignError("controller design: the observer-controller loop is unstable: " +
                          failure_message(loop_check) + " (theory §5.8); or pass check_faulty_loops=False" +
                          (f" ({why})" if why else ""),
                          condition=loop_check.failed()[0].name, details={"loops": loop_check.quantities["loops"]})
    q = {k: v for k, v in controller.report.quantities.items() if k != "loop_check"}
    q["loop_eigenvalues"] = {k: v["eigenvalue"] for k, v in loop_check.quantities["loops"].items()}
    report = DesignReport(title=controller.report.title, checks=tuple(controller.report.checks) + loop_check.checks,
                          quantities=q)
    return dataclasses.replace(controller, report=report, loop_check=loop_check, loop_observer=observer)


def _design(plant, o: ControllerOptions, *, monitored, T_r, variant, dt, fallback: str | None = None):
    """:func:`design_controller` without its observer (``with_observer_loop``) and its estimate
    fallback; ``fallback``: the reason the estimate is fed back (recorded in the report)."""
    reference_poles, error_poles, K0, K, Ss, tracked = o.reference_poles, o.error_poles, o.K0, o.K, o.Ss, o.tracked
    fault_gains, tau, kappa_th, k_f, kappa_f, sigma0 = o.fault_gains, o.tau, o.kappa_th, o.k_f, o.kappa_f, o.sigma0
    check_faulty_loops, reference_lqr, error_lqr = o.check_faulty_loops, o.reference_lqr, o.error_lqr
    if not isinstance(plant, LinearPlant):
        raise ArgumentTypeError(f"plant must be a LinearPlant, got {type(plant).__name__}")
    if variant not in VARIANTS:
        raise ParameterError(f"variant must be one of {VARIANTS}, got {variant!r}")
    A, B, C = plant.A, plant.B, plant.C
    n, m, p = plant.n_states, plant.n_inputs, plant.n_sensors
    from .loop import STATE_SOURCES

    source = o.state_source
    if source not in STATE_SOURCES:
        raise ParameterError(f"state_source must be one of {STATE_SOURCES}, got {source!r}")
    invertible = p == n and not _rel_singular(C)
    if source == "auto":
        source = "measurement" if invertible else "estimate"
    if source == "measurement" and not invertible:
        raise DesignError(f"state_source='measurement' needs the state from the sensors: C must be square and "
                          f"invertible, got C with shape {C.shape}; state_source='estimate' (or 'auto') feeds back "
                          "the observer's estimate (theory §5.8)", condition="C invertible")
    Cinv = np.linalg.inv(C) if invertible else np.zeros((n, p))
    corrected = o.corrected_sensor
    if corrected not in CORRECTED_SENSORS:
        raise ParameterError(f"corrected_sensor must be one of {CORRECTED_SENSORS}, got {corrected!r}")
    corrected_why = None
    if corrected == "auto":
        preset = getattr(plant, "design_preset", None)
        corrected = "reconstruction" if preset is not None else "output_estimate"
        corrected_why = (f"{corrected}: " + (f"the design preset {preset!r} keeps the paper's law (theory §5.1, §8)"
                                             if preset is not None else
                                             "c_i x_hat after T_r, no preset (theory §5.1)"))
    from .checks import ctrb_rank, uncontrollable_modes
    from .defaults import CONTROLLER_DERIVED, balance, controller_values, needs_balancing, preset_values

    sc_all = balance(A, B, C)
    sc = sc_all if needs_balancing(sc_all) else None
    Ab, Bb = (A, B) if sc is None else (A * sc[:, None] / sc[None, :], B * sc[:, None])
    if ctrb_rank(Ab, Bb) < n:
        um = uncontrollable_modes(Ab, Bb)
        raise DesignError(f"(A, B) is not controllable: mode(s) {np.round(um, 4).tolist()} cannot be moved by the "
                          "input, so the reference-model and error poles cannot be placed (theory §5.5)",
                          condition="(A, B) controllable", details={"uncontrollable_modes": um})
    tau = as_float("tau", tau, low=0.0)
    kappa_th = as_float("kappa_th", kappa_th, low=0.0)
    k_f_why = None
    if k_f is None:                      # the fault term only where x_c reads f_hat after T_r (§5.4)
        reads_fhat = source == "measurement" and corrected == "reconstruction"
        k_f = 1.0 if reads_fhat else 0.0
        how = "the estimate" if source == "estimate" else "corrected sensors read c_i x_hat"
        k_f_why = f"{k_f:g}: " + ("x_c reads the reconstruction f_hat after T_r" if reads_fhat
                                  else f"x_c does not read f_hat after T_r ({how})") + " (theory §5.4)"
    k_f = as_float("k_f", k_f, low=0.0)
    kappa_f = as_float("kappa_f", kappa_f, low=0.0)
    sigma0 = as_float("sigma0", sigma0, low=0.0)
    T_r = as_float("T_r", T_r, low=0.0, allow_inf=True)
    dt = None if dt is None else as_float("dt", dt, low=0.0, low_open=True)
    # sized defaults (theory §5.7): the options left None that a pole placement will use
    used = [k for k, gain, lqr in (("reference_poles", K0, reference_lqr), ("error_poles", K, error_lqr))
            if gain is None and lqr is None] + ["Ss", "tracked"]
    missing = [k for k in CONTROLLER_DERIVED if k in used and getattr(o, k) is None]
    defaults = {"source": "none: every option used was given"}
    if missing:
        preset = preset_values(plant, "controller")
        if preset:
            filled = {k: preset[k] for k in missing if k in preset}
            defaults = {**filled, "source": f"design preset {plant.design_preset!r} of the plant (theory §5.5)"}
        rest = [k for k in missing if not preset or k not in preset]
        if rest:
            vals, why = controller_values(plant, dt=dt)
            derived = {k: vals[k] for k in rest}
            filled = {**(filled if preset else {}), **derived}
            defaults = ({**derived, "source": "derived from the plant (theory §5.7)", "why": why} if not preset else
                        {**defaults, "derived": derived, "why": why})
        reference_poles = filled.get("reference_poles", reference_poles)
        error_poles = filled.get("error_poles", error_poles)
        Ss = filled.get("Ss", Ss)
        tracked = filled.get("tracked", tracked)
    # gains (default poles: the decay-rate Riccati gain where their placement is ill-conditioned)
    riccati = {}
    derived_keys = (set(defaults) if str(defaults.get("source", "")).startswith("derived") else set()) | \
        set(defaults.get("derived", {}))
    if K0 is None and reference_lqr is not None:
        K0 = _lqr("reference_lqr", A, B, reference_lqr)
    elif K0 is None:
        K0 = _place("reference-model", A, B, _poles("reference_poles", reference_poles, n), sc,
                    riccati if "reference_poles" in derived_keys else None)
    else:
        K0 = _gain("K0", K0, m, n)
    As = A - B @ K0
    if K is None and error_lqr is not None:
        K = _lqr("error_lqr", As, B, error_lqr)
    elif K is None:
        notes = riccati if "error_poles" in derived_keys else None
        try:
            K = _place("error", As, B, _poles("error_poles", error_poles, n), sc, notes)
        except DesignError as exc:
            # where K0 is large (one input moving slow modes far) A_s's entries are large and its
            # placement fails: the total gain K0 + K placed on (A, B), less K0, is the same closed
            # loop A_s - B K = A - B (K0 + K) without A_s's conditioning
            K = _place("error", A, B, _poles("error_poles", error_poles, n), sc, notes) - K0
            if notes is not None:
                notes["error"] = (f"placed as the total gain on (A, B), less K0 (the placement on A_s = A - B K0 "
                                  f"failed: {exc})" + (f"; {notes['error']}" if "error" in notes else ""))
    else:
        K = _gain("K", K, m, n)
    # tracked states and feed-forward
    tracked_derived = "tracked" in defaults and o.tracked is None and defaults["source"].startswith("derived")
    tracked = tuple(plant.state_index(s) for s in (tracked if not isinstance(tracked, (str, int)) else [tracked]))
    if len(tracked) != m:
        raise ParameterError(f"tracked must name m = {m} state(s), got {len(tracked)}")
    eig_As = np.linalg.eigvals(As)
    if np.any(eig_As.real >= 0):
        raise DesignError(f"reference model A - B K0 is not Hurwitz: eig = {np.round(eig_As, 4).tolist()}",
                          condition="reference model Hurwitz")
    G_dc = np.linalg.solve(As, B)                     # x_ss = -G_dc u for constant u
    if tracked_derived and _dc_singular(G_dc[list(tracked)], tracked, As, B, sc_all):
        best = _best_tracked(G_dc, As, B, sc_all, m)
        if best is not None:
            defaults["tracked"] = best
            defaults["why"] += (f"; the first m states have a singular DC gain, so the best-conditioned set "
                                f"{[plant.state_names[i] for i in best]} is tracked")
            tracked = best
    Ct = np.zeros((m, n))
    for j, i in enumerate(tracked):
        Ct[j, i] = 1.0
    dc = Ct @ G_dc
    if _dc_singular(dc, tracked, As, B, sc_all) and _zero_at_dc(A, B, tracked, sc_all):
        raise DesignError(f"the tracked states {[plant.state_names[i] for i in tracked]} have zero DC gain from u "
                          "(a state the loop must hold at 0 in steady state, such as the rate of an integrated "
                          "state): choose other tracked states", condition="DC gain invertible")
    N0 = -np.linalg.inv(dc)
    Bs = B @ N0
    # surface
    Ss = as_matrix("Ss", np.atleast_2d(Ss), shape=(m, n))
    SsB = Ss @ B
    sv_SsB = np.linalg.svd(SsB, compute_uv=False)
    if not sv_SsB.min() > 1e-12 * np.linalg.norm(Ss, 2) * np.linalg.norm(B, 2):
        raise DesignError(f"Ss B must be invertible, got Ss B = {SsB.tolist()}", condition="Ss B invertible")
    SsB_inv = np.linalg.inv(SsB)
    extra = {}
    # faulty-loop synthesis (§5.9): validated here, run after the pole-placed check
    synth = o.faulty_loop_synthesis
    if synth is not None and synth not in FAULTY_LOOP_SYNTHESES:
        raise ParameterError(f"faulty_loop_synthesis must be one of {FAULTY_LOOP_SYNTHESES}, got {synth!r}")
    if synth is None:       # the default: 'auto' where it applies and the check is on, else nothing
        applies = source == "measurement" and o.K is None and error_lqr is None
        synth = "auto" if applies and check_faulty_loops else "none"
    if synth != "none":
        if source != "measurement":
            raise ParameterError(f"faulty_loop_synthesis={synth!r} applies to state_source='measurement' (the "
                                 "corrected-measurement loop of §5.5); with the estimate the loop is checked by "
                                 "design.loop.check_loop (theory §5.8)")
        if o.K is not None or error_lqr is not None:
            raise ParameterError(f"faulty_loop_synthesis={synth!r} computes K itself: do not pass K or error_lqr")
    mon = resolve_monitored(plant, monitored)

    def faulty_loops(K_tot):
        worst = []
        for i in mon:
            for gval in fault_gains:
                Mg = np.eye(p)
                Mg[i, i] = gval
                Acl = A - B @ K_tot @ Cinv @ Mg @ C
                ev, vec = np.linalg.eig(Acl)
                kmax = int(np.argmax(ev.real))
                mode = plant.state_names[int(np.argmax(np.abs(vec[:, kmax])))]
                worst.append((plant.sensor_names[i], gval, float(ev[kmax].real), ev[kmax], mode))
        return worst

    synthesis = {}
    if synth != "none":
        placed = faulty_loops(K0 + K)
        if synth in ("lmi", "search") or any(w[2] >= 0 for w in placed):
            synthesis, K_new = _synthesise(plant, mon, fault_gains, synth, o.faulty_loop_alpha, K0, K, placed,
                                           check_faulty_loops, sc, dt)
            if K_new is not None:
                K = K_new
        else:
            synthesis = {"method": "pole placement (the synthesis not needed: every faulty loop is Hurwitz)"}
    # the sampled state feedback (§5.8): where the continuous design's is unstable at dt, K for the ZOH plant
    sampled = None
    if (dt is not None and source == "estimate" and "error_poles" in derived_keys and o.K is None
            and error_lqr is None):
        sampled, K_new = _sampled_error_gain(A, B, K0, K, dt, error_poles, sc)
        if K_new is not None:
            K = K_new
            defaults = {**defaults, "sampled_design": sampled}
    # contract
    eig_err = np.linalg.eigvals(As - B @ K)
    K_tot = K0 + K
    if sampled is not None and "radius" in sampled:
        z_err = sampled["radius"]
        err_check = Check("A_s - B K stable sampled at dt (ZOH)", bool(z_err < 1.0), round(z_err, 12),
                          "spectral radius < 1", "§5.8",
                          "the sampled error dynamics on the surface are unstable; sample faster")
    else:
        err_check = Check("A_s - B K Hurwitz", bool(np.all(eig_err.real < 0)), np.sort_complex(eig_err), "all Re < 0",
                          "§5.5 (28)", "the error dynamics on the surface are unstable; choose other error poles")
    checks = [
        Check("A_s = A - B K0 Hurwitz", True, np.sort_complex(eig_As), "all Re < 0", "§5.2"),
        err_check,
        Check("Ss B invertible", True, SsB, "det != 0", "§5.3"),
    ]
    # faulty-loop robustness (§5.5): before T_r the loop runs on x_c = C^-1 M C x
    bad = []
    if source == "measurement":
        worst = faulty_loops(K_tot)
        bad = [w for w in worst if w[2] >= 0]
        checks.append(Check("faulty loops before T_r Hurwitz", not bad,
                            {f"{w[0]} x{w[1]:g}": round(w[2], 4) for w in worst}, "max Re eig < 0 for every case",
                            "§5.5", "; ".join(f"sensor {w[0]} at gain {w[1]:g} gives max Re eig {w[2]:+.3f} "
                                              f"(mode {np.round(w[3], 3)}, mostly {w[4]})" for w in bad)))
    if riccati:
        defaults = {**defaults, "placement": riccati}
    if synthesis:
        synthesis["error_poles"] = np.sort_complex(eig_err)
        extra["faulty_loop_synthesis"] = synthesis
    if not checks[1].passed:
        raise DesignError(f"controller design: {checks[1].detail}; eig = {np.round(eig_err, 4).tolist()}",
                          condition=checks[1].name)
    if bad and check_faulty_loops:
        raise DesignError("controller design: faulty loop before T_r is not Hurwitz: " + checks[-1].detail +
                          " (theory §5.5); choose faster error poles, faulty_loop_synthesis='lmi' (§5.9), or pass "
                          "check_faulty_loops=False",
                          condition=checks[-1].name, details={"cases": bad})
    if source == "measurement" and not bad:        # a monitored sensor's bias before T_r (§5.9)
        extra["bias_amplification"] = {plant.sensor_names[i]: bias_amplification(plant, K_tot, Cinv, i, scale=sc_all)
                                       for i in mon}
        extra["sensor_gain_margin"] = {plant.sensor_names[i]: sensor_gain_margin(plant, K_tot, Cinv, i, scale=sc_all)
                                       for i in mon}
    if source == "estimate":
        extra["state_source"] = "estimate (x_c = observer's x_hat, theory §5.8)"
        extra["loop_check"] = ("not run here (no observer given): simulate() checks the observer-controller "
                               "loop, or call design.loop.check_loop (theory §5.8)")
    if corrected_why is not None:
        defaults = {**defaults, "corrected_sensor": corrected_why}
    if k_f_why is not None:
        defaults = {**defaults, "k_f": k_f_why}
    if fallback is not None:             # the default's fallback (design_controller): why x_c is the estimate
        defaults = {**defaults, "state_source": f"x_c = estimate because: {fallback}"}
        extra["state_source"] += ("; the default where the corrected-measurement design (§5.1) is refused: "
                                  "defaults['state_source'] says why")
    report = DesignReport(
        title=f"Integral SMC design for {plant.name} ({variant})", checks=tuple(checks),
        quantities={"K0": K0.ravel() if m == 1 else K0, "K": K.ravel() if m == 1 else K,
                    "K_tot": K_tot.ravel() if m == 1 else K_tot, "N0": N0.ravel() if m == 1 else N0,
                    "tracked_states": [plant.state_names[i] for i in tracked], "T_r": T_r,
                    "switching_gain_before_Tr": tau + kappa_th, "defaults": defaults,
                    **({} if sc is None else {"balanced_state_scaling": sc}), **extra})
    for arr in (K0, K, N0, As, Bs, Ss, SsB_inv, Cinv):
        arr.setflags(write=False)
    return ControllerDesign(plant=plant, K0=K0, K=K, N0=N0, As=As, Bs=Bs, Ss=Ss, SsB_inv=SsB_inv, Cinv=Cinv,
                            tracked=tracked, tau=tau, kappa_th=kappa_th, k_f=k_f, kappa_f=kappa_f, sigma0=sigma0,
                            T_r=T_r, variant=variant, report=report, state_source=source, corrected_sensor=corrected,
                            fault_gains=tuple(fault_gains), check_faulty_loops=bool(check_faulty_loops),
                            monitored=tuple(mon), error_dt=dt if sampled is not None and "radius" in sampled else None)


def _synthesise(plant, mon, fault_gains, synth, alpha, K0, K, placed, check_faulty_loops, sc, dt=None):
    """The faulty-loop synthesis of theory §5.9: ``(report entry, new K or None)``.

    ``"lmi"``: the LMI; ``"search"``: the search from the pole-placed gain, then LQR gains;
    ``"auto"``: the search, then the LMI, and where both fail the LMI's diagnosis (which loop,
    and whether no controller exists) with the search's best point.  With ``"auto"`` and the
    check off a failure keeps the pole-placed gain and reports the verdict.  With ``dt`` an
    answer must also keep every loop stable sampled at dt (ZOH): the search skips the answers
    that do not, and an LMI answer that does not is a failure."""
    from .faulty_lmi import search_faulty_loop_gain, synthesise_faulty_loop_gain

    from .defaults import plant_frequency

    A, B = plant.A, plant.B
    omega = plant_frequency(A)[0]                   # omega_p (1 rad/s where every eigenvalue is 0)
    # the decay rate asked: given, or 0.1 omega_p aimed at and 0.01 omega_p accepted by the search
    accept = None if alpha is not None else 0.01 * omega
    alpha = 0.1 * omega if alpha is None else as_float("faulty_loop_alpha", alpha, low=0.0)
    before = {"nominal": float(np.linalg.eigvals(A - B @ (K0 + K)).real.max()),
              **{f"{w[0]} x{w[1]:g}": round(w[2], 4) for w in placed}}
    head = {"alpha": alpha, "max_re_eig_pole_placed": before}
    search_err = None
    if synth in ("search", "auto"):
        starts = [("pole placement", K0 + K)] + _lqr_starts(A, B, sc)
        try:
            sol = search_faulty_loop_gain(plant, mon, fault_gains, alpha=alpha, starts=starts, accept_alpha=accept,
                                          dt=dt)
        except DesignError as exc:
            if synth == "search":
                raise
            search_err = exc
        else:
            return ({"method": f"search (theory §5.9, {synth!r})", **head, "alpha_accepted": accept or alpha,
                     "decay_reached": -max(sol.loops.values()), "start": sol.start,
                     "iterations": sol.iterations, "wall_time_s": sol.wall_time,
                     "norm_K_tot": float(np.linalg.norm(sol.K_tot, 2)),
                     "max_re_eig_synthesised": {k: round(v, 4) for k, v in sol.loops.items()},
                     "tried": [f"{a}: {b:+.4g}" for a, b in sol.tried]}, np.array(sol.K_tot - K0))
    try:
        sol = synthesise_faulty_loop_gain(plant, mon, fault_gains, alpha=alpha)
    except DesignError as exc:
        if synth == "lmi":
            raise
        best = search_err.details["best"]
        text = (str(exc) + "; the search (theory §5.9) from " + str(len(search_err.details["tried"])) +
                " start(s) reached at best " + ", ".join(f"{k}: {v:+.4g}" for k, v in best.items()))
        if not check_faulty_loops:
            return ({"method": "search and LMI (theory §5.9) failed; the pole-placed K kept", **head,
                     "verdict": text, "blocking": exc.details["blocking"]}, None)
        raise DesignError(text, condition="faulty-loop synthesis",
                          details={**exc.details, "search_best": best}) from None
    if dt is not None:                               # the LMI is continuous-time: its answer checked at dt
        from .faulty_lmi import loop_cases, sampled_loop_radius

        Cinv = np.linalg.inv(plant.C)
        gammas = [Cinv @ M @ plant.C for *_, M in loop_cases(plant, mon, fault_gains)]
        r_dt = sampled_loop_radius(plant, sol.K_tot, gammas, dt)
        if not r_dt < 1.0:
            text = (f"controller design: the LMI of theory §5.9 keeps every faulty loop before T_r Hurwitz, but "
                    f"sampled at dt = {dt:g} s (ZOH) a loop has spectral radius {r_dt:.6g} >= 1" +
                    (f"; {search_err}" if search_err is not None else ""))
            if not check_faulty_loops and synth == "auto":
                return ({"method": "search and LMI (theory §5.9) failed; the pole-placed K kept", **head,
                         "verdict": text}, None)
            raise DesignError(text, condition="faulty-loop synthesis", details={"sampled_radius": r_dt})
    return ({"method": f"LMI (theory §5.9, {synth!r})", **head, "solver": sol.solver, "status": sol.status,
             "solve_time_s": sol.solve_time, "wall_time_s": sol.wall_time, "norm_Y": sol.t,
             "norm_K_tot": float(np.linalg.norm(sol.K_tot, 2)),
             "max_re_eig_synthesised": {k: round(v, 4) for k, v in sol.loops.items()},
             "attempts": [f"{a}: {b}" for a, b in sol.attempts],
             **({"search": str(search_err)} if search_err is not None else {})}, np.array(sol.K_tot - K0))


def _sampled_radius(Ae, Be, K_tot, dt) -> float:
    return float(np.abs(np.linalg.eigvals(np.eye(Ae.shape[0]) + dt * (Ae - Be @ K_tot))).max())


def _sampled_error_gain(A, B, K0, K, dt, error_poles, sc):
    """The error gain for the plant sampled at ``dt`` (ZOH), theory §5.8: ``(report entry or None,
    new K or None)``.

    The continuous design ``K`` is kept where the sampled state feedback ``I + dt (A_e - B_e
    K_tot)`` is stable.  Where it is not (a badly non-normal plant: ``K_tot`` cancels entries of
    ``A`` far larger than its eigenvalues, and the ZOH model differs from ``A`` by more than the
    margin), the error poles mapped by ``z = exp(s dt)`` are placed on the sampled pair
    ``(A_e - B_e K0, B_e)`` (the default-pole placement, with its Riccati fallback); where that is
    refused or not stable, the discrete-time LQR gain of the balanced sampled pair (``Q = I``,
    ``R = I``), stable by construction.  The reference model ``A_s = A - B K0`` is unchanged."""
    import scipy.linalg as sla

    from ..models.discrete import increment_form

    n = A.shape[0]
    Ae, Be = increment_form(A, B, dt)
    before = _sampled_radius(Ae, Be, K0 + K, dt)
    if before < 1.0:
        return None, None
    head = {"why": (f"the continuous design's state feedback sampled at dt = {dt:g} s (ZOH) has spectral radius "
                    f"{before:.6g} >= 1 (theory §5.8)"), "radius_continuous_design": before}
    poles = np.asarray(error_poles, dtype=complex)
    tried = []
    try:
        notes = {}
        Kp = _place("sampled error", Ae - Be @ K0, Be, (np.exp(poles * dt) - 1.0) / dt, sc, notes)
        r = _sampled_radius(Ae, Be, K0 + Kp, dt)
        if r < 1.0:
            return ({**head, "method": "error poles mapped by z = exp(s dt), placed on the ZOH pair"
                     + (" (" + "; ".join(notes.values()) + ")" if notes else ""), "radius": r}, Kp)
        tried.append(f"mapped poles placed: radius {r:.6g}")
    except DesignError as exc:
        tried.append(f"mapped poles refused: {exc}")
    s_ = np.ones(n) if sc is None else np.asarray(sc, dtype=float)
    Phi = (np.eye(n) + dt * Ae) * s_[:, None] / s_[None, :]
    G = dt * Be * s_[:, None]
    m = B.shape[1]
    try:
        X = sla.solve_discrete_are(Phi, G, np.eye(n), np.eye(m))
        Kb = np.linalg.solve(np.eye(m) + G.T @ X @ G, G.T @ X @ Phi)
    except (ValueError, np.linalg.LinAlgError) as exc:
        tried.append(f"discrete LQR failed: {exc}")
        return {**head, "method": "none found; the continuous design kept", "tried": tried}, None
    Kt = Kb * s_[None, :]
    r = _sampled_radius(Ae, Be, Kt, dt)
    if not r < 1.0:
        tried.append(f"discrete LQR: radius {r:.6g}")
        return {**head, "method": "none found; the continuous design kept", "tried": tried}, None
    return ({**head, "method": "discrete-time LQR of the balanced ZOH pair (Q = I, R = I)", "radius": r,
             "tried": tried}, Kt - K0)


#: random-weight LQR starts of the search after the fixed ones (seeded: the design is deterministic)
SEARCH_RANDOM_STARTS = 16


def _lqr_starts(A, B, sc):
    """LQR gains on the balanced plant as search starts: ``Q = I``, ``R = r I`` for r = 0.01, 1,
    100, then :data:`SEARCH_RANDOM_STARTS` with diagonal weights ``10^U(-2, 2)`` drawn from a fixed
    seed."""
    import scipy.linalg as sla

    Ab, Bb = (A, B) if sc is None else (A * sc[:, None] / sc[None, :], B * sc[:, None])
    n, m = Bb.shape
    rng = np.random.default_rng(20261215)
    weights = [(f"LQR (Q = I, R = {r:g} I)", np.eye(n), r * np.eye(m)) for r in (1e-2, 1.0, 1e2)]
    weights += [(f"LQR (random diagonal weights, seed 20261215, #{k + 1})", np.diag(10.0 ** rng.uniform(-2, 2, n)),
                 np.diag(10.0 ** rng.uniform(-2, 2, m))) for k in range(SEARCH_RANDOM_STARTS)]
    out = []
    for name, Q, R in weights:
        try:
            X = sla.solve_continuous_are(Ab, Bb, Q, R)
        except (ValueError, np.linalg.LinAlgError):
            continue
        Kb = np.linalg.solve(R, Bb.T @ X)
        out.append((name, Kb if sc is None else Kb * sc[None, :]))
    return out


def _rel_singular(M, rtol: float = 1e-12) -> bool:
    """``M`` (square) numerically singular, judged on its row- and column-equilibrated form (so a
    change of units of the states or the sensors does not change the verdict)."""
    M = np.asarray(M, dtype=float)
    if not np.all(np.isfinite(M)):
        return True
    r = np.linalg.norm(M, axis=1)
    if np.any(r == 0):
        return True
    Mn = M / r[:, None]
    c = np.linalg.norm(Mn, axis=0)
    if np.any(c == 0):
        return True
    sv = np.linalg.svd(Mn / c[None, :], compute_uv=False)
    return bool(sv.min() <= rtol * sv.max())


def _dc_singular(dc, tracked, As, B, sc, rtol: float = 1e-10) -> bool:
    """The DC gain ``dc = Ct As^-1 B`` (rows: the tracked states) is singular, judged (i) row by row
    relative to its cancellation-free size ``|Ct| |As^-1| |B|`` and (ii) on the balanced plant
    (state scaling ``sc``, :func:`~forklift_ftc.design.defaults.balance`) relative to
    ``||As_b^-1|| ||B_b||``.  Both are invariant under a change of state units; (ii) catches a
    row that is structurally zero (a rate whose integral is a state: its steady state is 0)."""
    Ct = np.zeros((len(tracked), As.shape[0]))
    Ct[np.arange(len(tracked)), list(tracked)] = 1.0
    mag = np.abs(Ct) @ np.abs(np.linalg.inv(As)) @ np.abs(B)
    rows = mag.sum(axis=1)
    if np.any(rows == 0):
        return True
    dn = dc / rows[:, None]
    sv = np.linalg.svd(dn, compute_uv=False)
    if sv.min() <= rtol * max(1.0, float(np.sqrt(dn.shape[1]))) * float(np.abs(mag / rows[:, None]).max()):
        return True
    return _dc_score(dc, tracked, As, B, sc) <= rtol


def _zero_at_dc(A, B, tracked, sc) -> bool:
    """The tracked states have an invariant zero at s = 0: the Rosenbrock matrix ``[[A, B], [Ct,
    0]]`` is singular, judged equilibrated on the balanced plant (:func:`_rel_singular`).  Its
    determinant is ``det(A_s) det(-Ct A_s^-1 B)`` whatever ``K0`` (a column operation), so, unlike
    the DC gain's size next to ``|Ct| |A_s^-1| |B|`` (:func:`_dc_singular`), it does not call a
    DC gain zero because a large ``K0`` cancels large entries of ``A`` (a badly non-normal plant:
    the DC gain 1e-11 of that bound, every state of the plant alike).  A rate whose integral is a
    state makes it exactly singular."""
    n, m = B.shape
    s_ = np.ones(n) if sc is None else np.asarray(sc, dtype=float)
    R = np.zeros((n + len(tracked), n + m))
    R[:n, :n] = A * s_[:, None] / s_[None, :]
    R[:n, n:] = B * s_[:, None]
    for j, i in enumerate(tracked):
        R[n + j, i] = 1.0 / s_[i]
    return _rel_singular(R)


def _dc_score(dc, tracked, As, B, sc) -> float:
    """``sigma_min`` of the balanced DC gain over ``||As_b^-1|| ||B_b||`` (0: singular)."""
    Asb = As * sc[:, None] / sc[None, :]
    Bb = B * sc[:, None]
    dcb = dc * sc[list(tracked)][:, None]
    scale = float(np.linalg.norm(np.linalg.inv(Asb), 2) * np.linalg.norm(Bb, 2))
    return float(np.linalg.svd(dcb, compute_uv=False).min()) / scale if scale > 0 else 0.0


def _best_tracked(G_dc, As, B, sc, m, limit: int = 5000):
    """The m states with the best-conditioned DC gain (:func:`_dc_score`), or None if none is
    regular or there are more than ``limit`` sets to try."""
    from itertools import combinations
    from math import comb

    n = As.shape[0]
    if comb(n, m) > limit:
        return None
    best, score = None, 0.0
    for sub in combinations(range(n), m):
        sc_ = _dc_score(G_dc[list(sub)], sub, As, B, sc)
        if sc_ > score * (1.0 + 1e-9) and not _dc_singular(G_dc[list(sub)], sub, As, B, sc):
            best, score = tuple(sub), sc_
    return best


def _lqr(name, A, B, weights) -> np.ndarray:
    """LQR gain ``R^-1 B^T X`` from the continuous ARE for weights ``(Q, R)``."""
    import scipy.linalg as sla

    try:
        Q, R = weights
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a pair (Q, R), got {weights!r}") from None
    n, m = B.shape
    Q = as_matrix(f"{name} Q", Q, shape=(n, n))
    R = as_matrix(f"{name} R", np.atleast_2d(R), shape=(m, m))
    if np.linalg.eigvalsh(0.5 * (Q + Q.T)).min() < -1e-12 or np.linalg.eigvalsh(0.5 * (R + R.T)).min() <= 0:
        raise ParameterError(f"{name}: Q must be positive semidefinite and R positive definite")
    try:
        X = sla.solve_continuous_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"{name}: the Riccati equation has no stabilising solution: {exc}",
                          condition=f"{name} Riccati") from None
    return np.linalg.solve(R, B.T @ X)


def _gain(name, value, m, n):
    """A gain matrix (m, n); a flat sequence of n numbers is accepted when m = 1."""
    arr = np.asarray(value, dtype=object)
    if arr.ndim == 1 and m == 1:
        value = [list(value)]
    return np.array(as_matrix(name, value, shape=(m, n)))


def _poles(name, poles, n):
    arr = as_poles(name, poles)
    if arr.ndim != 1 or arr.size != n:
        raise ParameterError(f"{name} must hold n = {n} poles, got {arr.size}")
    if not np.all(np.isfinite(arr)) or np.any(arr.real >= 0):
        raise ParameterError(f"{name} must be finite with negative real parts, got {arr.tolist()}")
    return arr if np.any(arr.imag != 0) else arr.real
