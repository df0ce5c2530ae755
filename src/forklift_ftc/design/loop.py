"""The observer and the controller as one loop: the separation check (theory §5.8).

With the controller fed by the observer's plant-state estimate (``state_source="estimate"``)
the two are no longer separate designs: the loop is plant + output filter + observer +
controller.  :func:`check_loop` computes the eigenvalues of its linear part -- the switching
terms (the observer's injection ``nu`` and the controller's ``u_sw``) left out -- for the nominal
loop and for each monitored sensor failed at each of the controller's ``fault_gains`` before
``T_r`` (the reading ``y_i = g c_i x``), and says which loop fails and with which eigenvalue.

The loop as the kernel runs it at the sample time ``T`` (theory §6), state ``w = [x; z; xh]``
(n + p + n + p), ``E = [I_n, 0]`` the plant block of the observer state::

    u_k     = -K_tot x_c,k   (+ K x_s + N0 r + u_sw: inputs of the loop, left out)
    x_c     = E xh                      (estimate)   or   C^-1 M C x   (measurement)
    x_k+1   = x_k + T (A_e x_k + B_e u_k)                         (truth, the ZOH increment form)
    z_k+1   = z_k + T a_f (M C x_k - z_k)                        (output filter, forward Euler)
    xh_k+1  = xh_k + T (Ab_e xh_k + Bb_e u_k + L (z_k - Cb xh_k))  (observer, §4.1, nu left out)

so ``w_k+1 = Phi_M w_k``; the loop is stable when the spectral radius of ``Phi_M`` is below 1.
``dt=0`` gives the continuous-time loop (``A`` for ``A_e``, max Re eig < 0).  The reference model
``x_s' = A_s x_s + B_s r`` and the surface integral do not feed back through the linear part
(``x_s`` is an input of the loop, the integral enters ``u`` only through ``u_sw``); their
eigenvalues are those of ``A_s`` (checked by the controller design) and 1 (an integrator reset
at every change of the corrected set).

Separation: for ``M = I`` the loop is block-triangular in the coordinates ``[x; z; x - x_hat;
z - z_hat]``; its eigenvalues are those of the state feedback ``Phi - Gamma K_tot``
(``A - B K_tot`` in continuous time), of the observer's sampled error system ``I + T (Ab_e - L Cb)``
(``Ab - L Cb``) and the filter's ``1 - T a_f`` (``-a_f``), p times: the separation principle,
exact in the sampled loop too because the observer's model of the plant is the truth's own
discretisation (for the nominal plant; ``dA``, ``dB`` are not in the check).  For a faulty sensor
it does not hold: the observer sees ``g c_i x`` where its model predicts ``c_i x_hat``.  With
Algorithm A (§4.3) the plant block of ``L`` has zero columns on the monitored sensors, so
``x_hat`` does not depend on them and every faulty loop has the nominal eigenvalues (the faulty
filter states are driven, not fed back); an observer whose plant-state estimate leans on a
monitored sensor (Algorithm B, a hand-made ``L``) can make a faulty loop unstable before the
injection takes the fault up.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ArgumentTypeError, ParameterError
from ..models.discrete import check_discretisation, increment_form, lti_frequency_response, lti_response
from .report import Check, DesignReport

#: what the controller feeds back (ControllerOptions.state_source)
STATE_SOURCES = ("auto", "measurement", "estimate")


def loop_matrix(plant, observer, controller, *, M=None, dt: float | None = None, discretisation: str = "zoh",
                state_source: str | None = None, truth=None) -> np.ndarray:
    """The linear loop matrix of the module text, for the sensor gains ``M`` (p x p, default I).

    Parameters
    ----------
    plant : LinearPlant          the nominal plant (the observer's model; the loop's truth too
                                 unless ``truth`` is given)
    observer : ObserverDesign
    controller : ControllerDesign (supplies K_tot, C^-1 and its state source)
    M : array_like (p, p), optional   sensor gains before T_r (diagonal: ``M_ii = g``)
    dt : float, optional              sample time [s]; default the observer's; 0: continuous time
    discretisation : {"zoh", "euler"}  the truth's and the observer model's discretisation (§6)
    state_source : {"measurement", "estimate"}, optional   default the controller's
    truth : LinearPlant, optional     the plant the loop runs (its A, B in the plant rows ``x``;
                                      same C): a truth other than the observer's model, e.g.
                                      the plant at another operating point (theory §6.2)

    Returns
    -------
    ndarray (2 (n + p), 2 (n + p))   ``Phi_M`` (sampled) or the continuous loop matrix (dt = 0)
    """
    n, p = plant.n_states, plant.n_sensors
    src = controller.state_source if state_source is None else state_source
    if src not in ("measurement", "estimate"):
        raise ParameterError(f"state_source must be 'measurement' or 'estimate', got {src!r}")
    dt = observer.dt if dt is None else float(dt)
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ParameterError(f"dt must be >= 0 (0: continuous time), got {dt!r}")
    M = np.eye(p) if M is None else np.asarray(M, dtype=float)
    A, B, C = plant.A, plant.B, plant.C
    if truth is not None and (truth.A.shape != A.shape or truth.B.shape != B.shape
                              or not np.array_equal(truth.C, C)):
        raise ParameterError(f"truth must have the plant's A {A.shape}, B {B.shape} and C; got A {truth.A.shape}, "
                             f"B {truth.B.shape}")
    a_f = observer.aug.a_f
    if dt > 0.0:
        check_discretisation(discretisation)
        Ae, Be = increment_form(A, B, dt, discretisation=discretisation)
        At, Bt = (Ae, Be) if truth is None else increment_form(truth.A, truth.B, dt, discretisation=discretisation)
    else:
        Ae, Be = A, B
        At, Bt = (A, B) if truth is None else (truth.A, truth.B)
    Ab = np.array(observer.aug.Ab, dtype=float)
    Ab[:n, :n] = Ae
    Bb = np.zeros((n + p, B.shape[1]))
    Bb[:n] = Be
    Cb = observer.aug.Cb
    L = observer.L
    K = controller.K_tot
    N = 2 * (n + p)
    F = np.zeros((N, N))
    ix, iz, ih = slice(0, n), slice(n, n + p), slice(n + p, N)
    F[ix, ix] = At
    F[iz, ix] = a_f * M @ C
    F[iz, iz] = -a_f * np.eye(p)
    F[ih, iz] = L
    F[ih, ih] = Ab - L @ Cb
    if src == "estimate":                                   # u = -K_tot E xh
        F[ix, n + p:n + p + n] -= Bt @ K
        F[ih, n + p:n + p + n] -= Bb @ K
    else:                                                   # u = -K_tot C^-1 M C x
        G = K @ controller.Cinv @ M @ C
        F[ix, ix] -= Bt @ G
        F[ih, ix] -= Bb @ G
    return np.eye(N) + dt * F if dt > 0.0 else F


def loop_eigenvalues(F, na: int) -> np.ndarray:
    """Eigenvalues of a loop matrix ``F`` of :func:`loop_matrix` (``na = n + p``), computed in the
    error coordinates ``[x; z; [x; z] - xh]``, block by block where the loop is block-triangular
    there (up to a permutation).

    The transform ``T = [[I, 0], [I, -I]]`` (``T^-1 = T``) gives ``T F T = [[Faa + Fah, -Fah],
    [Faa + Fah - Fha - Fhh, Fhh - Fah]]``.  An entry that cancels to rounding (below ``1e3 eps``
    times the sum of the magnitudes of its terms) is a structural zero: the separation of the
    module text (the nominal loop, and Algorithm A's faulty loops, whose faulty filter states are
    driven, not fed back).  The eigenvalues are then those of the diagonal blocks of the
    strongly connected components of the matrix's graph, each computed on its own.  On the full
    matrix a gain ``K_tot`` that cancels large entries of ``A`` (a badly non-normal plant:
    ``||K_tot||`` 1e10 with eigenvalues below 20 rad/s) and an observer gain of similar size make
    the computed eigenvalues wrong by far more than the margin (a loop whose blocks have radius
    0.9991 and 0.9945 computed at 1.047); the blocks are the state feedback's and the observer
    error system's, as well conditioned as their own designs.

    Parameters
    ----------
    F : ndarray (2 na, 2 na)
    na : int     size of the plant-and-filter block

    Returns
    -------
    ndarray (2 na,) complex
    """
    from scipy.sparse.csgraph import connected_components

    F = np.asarray(F, dtype=float)
    eps = 1e3 * np.finfo(float).eps
    Faa, Fah, Fha, Fhh = F[:na, :na], F[:na, na:], F[na:, :na], F[na:, na:]
    aa, ah, ha, hh = np.abs(Faa), np.abs(Fah), np.abs(Fha), np.abs(Fhh)

    def cut(X, scale):
        return np.where(np.abs(X) <= eps * scale, 0.0, X)

    Ft = np.block([[cut(Faa + Fah, aa + ah), -Fah],
                   [cut((Faa + Fah) - (Fha + Fhh), aa + ah + ha + hh), cut(Fhh - Fah, hh + ah)]])
    k, labels = connected_components(Ft != 0.0, directed=True, connection="strong")
    if k == 1:
        return np.linalg.eigvals(F)
    return np.concatenate([np.linalg.eigvals(Ft[np.ix_(labels == c, labels == c)]) for c in range(k)])


def check_loop(plant, observer, controller, *, dt: float | None = None, discretisation: str = "zoh",
               fault_gains=None, state_source: str | None = None) -> DesignReport:
    """Eigenvalues of the combined loop (plant, filter, observer, controller; switching terms left
    out), nominal and with each monitored sensor at each fault gain before T_r (theory §5.8).

    Parameters
    ----------
    plant : LinearPlant
    observer : ObserverDesign
    controller : ControllerDesign
    dt : float, optional
        Sample time [s] (default the observer's); 0: the continuous-time loop.
    discretisation : {"zoh", "euler"}
        As the scenario's (§6).
    fault_gains : sequence of float, optional
        Default the controller's (``ControllerOptions.fault_gains``, 0 and 0.3).
    state_source : {"measurement", "estimate"}, optional
        Default the controller's.

    Returns
    -------
    DesignReport
        One check per loop (``"nominal loop stable"``, ``"loop with sensor phi at gain 0 stable"``,
        ...); its value is the worst eigenvalue (sampled: its modulus, the requirement < 1;
        continuous: its real part, < 0); ``quantities``: per loop the worst eigenvalue and its
        continuous-time equivalent ``log(z) / dt`` [1/s], ``dt``, ``discretisation`` and the
        state source.  ``report.passed`` is the verdict; a failed check's ``detail`` names the
        loop and the eigenvalue.
    """
    from .controller import ControllerDesign
    from .observer import ObserverDesign

    if not isinstance(observer, ObserverDesign):
        raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    if not isinstance(controller, ControllerDesign):
        raise ArgumentTypeError(f"controller must be a ControllerDesign, got {type(controller).__name__}")
    if observer.plant.A.shape != plant.A.shape or observer.plant.C.shape != plant.C.shape \
            or controller.K_tot.shape != (plant.n_inputs, plant.n_states):
        raise ParameterError("check_loop: the plant, the observer and the controller have other dimensions")
    dt = observer.dt if dt is None else float(dt)
    src = controller.state_source if state_source is None else state_source
    gains = tuple(getattr(controller, "fault_gains", (0.0, 0.3)) if fault_gains is None else fault_gains)
    sampled = dt > 0.0
    cases = [("nominal", None, None)] + [(plant.sensor_names[i], i, g) for i in observer.monitored for g in gains]
    checks, per_loop = [], {}
    for sensor, i, g in cases:
        M = np.eye(plant.n_sensors)
        if i is not None:
            M[i, i] = g
        ev = loop_eigenvalues(loop_matrix(plant, observer, controller, M=M, dt=dt, discretisation=discretisation,
                                          state_source=src), plant.n_states + plant.n_sensors)
        k = int(np.argmax(np.abs(ev) if sampled else ev.real))
        lam = complex(ev[k])
        worst = abs(lam) if sampled else lam.real
        ok = bool(worst < 1.0) if sampled else bool(worst < 0.0)
        s_eq = complex(np.log(lam) / dt) if sampled and lam != 0 else (lam if not sampled else complex(-math.inf))
        name = "nominal loop" if i is None else f"loop with sensor {sensor} at gain {g:g}"
        key = "nominal" if i is None else f"{sensor} x{g:g}"
        per_loop[key] = {"eigenvalue": lam, "s_equivalent": s_eq, "stable": ok}
        if sampled:
            why = (f"{name} (before T_r, x_c from the {src}) is unstable: eigenvalue {_c(lam)} of the sampled loop, "
                   f"|z| = {abs(lam):.6g} >= 1 (s = log(z)/dt = {_c(s_eq)} 1/s)")
        else:
            why = f"{name} (before T_r, x_c from the {src}) is unstable: eigenvalue {_c(lam)}, Re >= 0"
        checks.append(Check(f"{name} stable", ok, round(worst, 12),
                            "spectral radius < 1" if sampled else "max Re eig < 0", "§5.8",
                            "" if ok else why + (_REMEDY_NOMINAL if i is None else _REMEDY_FAULTY)))
    return DesignReport(title=f"Observer-controller loop of {plant.name} ({src}, "
                              f"{'dt = %g s, %s' % (dt, discretisation) if sampled else 'continuous time'})",
                        checks=tuple(checks),
                        quantities={"loops": per_loop, "dt": dt, "discretisation": discretisation if sampled else None,
                                    "state_source": src, "fault_gains": gains})


_REMEDY_NOMINAL = ("; the state feedback or the observer's error system is unstable at this sample time: "
                   "sample faster or choose slower poles")
_REMEDY_FAULTY = ("; the plant-state estimate (or the measurement) leans on this sensor: use an observer whose "
                  "estimate does not use the monitored sensors (Algorithm A, §4.3), or other error poles")


#: the largest bias amplification (:func:`bias_amplification`) the default controller accepts on the
#: corrected-measurement path before it feeds back the estimate instead (theory §5.9).  Measured on
#: the 168 corrected-measurement designs of the random plants of seeds 0, 12 and 13
#: (``docs/any_plant.md``): median 1.2, 90 % below 66, five at 85-139, then a gap up to 762; the
#: four whose bias transient left the state limit lie at 762 and 4.9e3-8e3 (seed 6's one at
#: 1.0e4), and pass with the estimate fed back.  The literature's 4-mass chain, pole-placed with one
#: input at its end, gives 307 (q1) and 229 (v1) at dt = 1e-2 and passes with the corrected
#: measurement.  The limit sits between, 1.5 times from either side.
BIAS_AMPLIFICATION_LIMIT = 500.0
#: times per decade of :func:`bias_amplification`'s grid (12: a peak between two grid times is
#: missed by at most the transient's change over a factor 1.21 in time)
_BIAS_TIMES_PER_DECADE = 12


def _balanced_sensor_loop(plant, K_tot, Cinv, sensor: int, scale):
    """The corrected-measurement loop of one sensor in the balanced state coordinates ``S x``
    (``scale``, else :func:`~forklift_ftc.design.defaults.balance`): ``A - B K_tot`` (n, n), the
    error a unit error of the sensor puts into ``x_c``, ``S C^-1 e_i`` (n,), its input path
    ``S B K_tot C^-1 e_i`` (n,), and the scale (n,)."""
    from .defaults import balance

    A, B = plant.A, plant.B
    s = balance(A, B, plant.C) if scale is None else np.asarray(scale, dtype=float)
    K, ci = np.asarray(K_tot, dtype=float), np.asarray(Cinv, dtype=float)[:, sensor]
    return (A - B @ K) * s[:, None] / s[None, :], s * ci, (B * s[:, None]) @ (K @ ci), s


def bias_amplification(plant, K_tot, Cinv, sensor: int, *, scale=None) -> float:
    """How far a constant bias on ``sensor`` moves the plant before T_r on the corrected-measurement
    path, relative to the error it puts into ``x_c`` (theory §5.9).

    A bias ``b`` on sensor ``i`` makes ``x_c = C^-1 (y + b e_i)`` wrong by ``d = C^-1 e_i b``; the
    nominal loop ``x' = (A - B K_tot) x - B K_tot d`` then moves the state by ``delta(t)`` from
    ``delta(0) = 0``.  The figure is ``max_t ||S delta(t)||_inf / ||S d||_inf`` with ``S`` the
    state balancing of :func:`~forklift_ftc.design.defaults.balance` (so it does not depend on the
    state units): about 1 where the loop moves the plant by the error it believes (the steady state
    of a unit-DC-gain loop), far above where a large non-normal gain turns the bias into a transient
    far larger than the fault.  ``max_t`` is taken on 12 logarithmically spaced times per decade
    from ``0.01 / rho`` to ``20 / sigma`` (``rho``, ``sigma``: the largest modulus and the slowest
    decay of ``A - B K_tot``) and the steady state.

    Parameters
    ----------
    plant : LinearPlant
    K_tot : ndarray (m, n)      the gain on ``x_c`` before T_r (``ControllerDesign.K_tot``)
    Cinv : ndarray (n, p)       ``C^-1`` (``ControllerDesign.Cinv``)
    sensor : int                the sensor's index
    scale : ndarray (n,), optional   ``balance(A, B, C)`` where the caller has it (computed here if not)

    Returns
    -------
    float   (inf where the nominal loop is not Hurwitz)
    """
    Acl, d, bk, _ = _balanced_sensor_loop(plant, K_tot, Cinv, sensor, scale)
    g = -bk
    ref = float(np.abs(d).max())
    if ref == 0.0:
        return 0.0
    ev = np.linalg.eigvals(Acl)
    sigma, rho = -float(ev.real.max()), float(np.abs(ev).max())
    if not sigma > 0.0:
        return math.inf
    peak = float(np.abs(np.linalg.solve(Acl, -g)).max())
    lo, hi = math.log10(0.01 / rho), math.log10(20.0 / sigma)
    ts = np.logspace(lo, hi, max(2, int(math.ceil(_BIAS_TIMES_PER_DECADE * (hi - lo)))))
    delta = lti_response(Acl, g[:, None], np.eye(Acl.shape[0]), ts, step=True)        # (T, n, 1)
    return max(peak, float(np.abs(delta).max())) / ref


#: the sensor gains over which the default controller's corrected-measurement loop before T_r must
#: stay stable (theory §5.9): from the sensor lost (0) to twice its reading, the classical 6 dB gain
#: margin.  Where a monitored sensor's :func:`sensor_gain_margin` does not cover it, the default
#: design feeds back the estimate (which does not use the monitored sensors, §4.3).
SENSOR_GAIN_RANGE = (0.0, 2.0)
#: frequencies per decade of :func:`sensor_gain_margin`'s grid
_MARGIN_POINTS_PER_DECADE = 60


def sensor_gain_margin(plant, K_tot, Cinv, sensor: int, *, scale=None) -> tuple[float, float]:
    """The sensor gains ``(g_lo, g_hi)`` around 1 between which the corrected-measurement loop
    before T_r stays Hurwitz (theory §5.9).

    With sensor ``i`` read as ``g y_i``, ``x_c = C^-1 M_g C x`` and the loop is
    ``A - B K_tot C^-1 M_g C = A_cl - (g - 1) b c`` (``A_cl = A - B K_tot``, ``b = B K_tot C^-1 e_i``,
    ``c = C_i``), whose characteristic polynomial is that of ``A_cl`` times ``1 + (g - 1) T(s)``
    with ``T(s) = c (s I - A_cl)^-1 b``, the nominal loop's complementary sensitivity at that
    sensor.  An eigenvalue crosses the imaginary axis at ``g = 1 - 1 / T(j w)`` where ``T(j w)`` is
    real: at ``w = 0`` and where ``Im T`` changes sign on a grid of 60 frequencies per decade, three
    decades beyond the loop's eigenvalue moduli (refined by three secant steps).  The nearest
    crossings below and above 1 bound the interval (``-inf``/``inf`` where there is none).  The
    figure does not depend on the state coordinates (taken in the balanced ones, ``scale``).

    Parameters
    ----------
    plant : LinearPlant
    K_tot : ndarray (m, n)      the gain on ``x_c`` before T_r (``ControllerDesign.K_tot``)
    Cinv : ndarray (n, p)       ``C^-1`` (``ControllerDesign.Cinv``)
    sensor : int                the sensor's index
    scale : ndarray (n,), optional   ``balance(A, B, C)`` where the caller has it

    Returns
    -------
    (g_lo, g_hi) : float   ``(nan, nan)`` where the nominal loop is not Hurwitz
    """
    Acl, _, bk, s = _balanced_sensor_loop(plant, K_tot, Cinv, sensor, scale)
    b = bk[:, None]
    c = (plant.C[sensor] / s)[None, :]
    ev = np.linalg.eigvals(Acl)
    if not ev.real.max() < 0.0:
        return math.nan, math.nan
    mags = np.abs(ev)
    lo, hi = math.log10(mags.min() / 1e3), math.log10(mags.max() * 1e3)
    ws = np.logspace(lo, hi, max(2, int(math.ceil(_MARGIN_POINTS_PER_DECADE * (hi - lo)))))
    T = lti_frequency_response(Acl, b, c, ws)[:, 0, 0]
    t0 = float(np.real(lti_frequency_response(Acl, b, c, [0.0])[0, 0, 0]))
    k = np.nonzero(np.sign(T.imag[:-1]) * np.sign(T.imag[1:]) < 0)[0]
    wa, wb, ta, tb = ws[k], ws[k + 1], T.imag[k], T.imag[k + 1]
    for _ in range(3):                               # secant steps on Im T, every bracket at once
        if not k.size:
            break
        wm = wa - ta * (wb - wa) / (tb - ta)
        tm = lti_frequency_response(Acl, b, c, wm)[:, 0, 0].imag
        left = np.sign(tm) == np.sign(ta)
        wa, ta = np.where(left, wm, wa), np.where(left, tm, ta)
        wb, tb = np.where(left, wb, wm), np.where(left, tb, tm)
    wx = wa - ta * (wb - wa) / (tb - ta) if k.size else np.zeros(0)
    re = np.concatenate([[t0], lti_frequency_response(Acl, b, c, wx)[:, 0, 0].real if k.size else []])
    re = re[re != 0.0]
    g = 1.0 - 1.0 / re
    below, above = g[g < 1.0], g[g > 1.0]
    return (float(below.max()) if below.size else -math.inf, float(above.min()) if above.size else math.inf)


def failure_message(report: DesignReport) -> str:
    """The failed loops of a :func:`check_loop` report, one sentence each."""
    return "; ".join(c.detail for c in report.failed())


def _c(z: complex) -> str:
    z = complex(z)
    return f"{z.real:+.6g}{z.imag:+.6g}j" if z.imag else f"{z.real:+.6g}"
