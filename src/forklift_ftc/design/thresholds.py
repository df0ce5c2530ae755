"""Uncertainty-aware detection thresholds (theory §4.8).

A fixed threshold ``J`` cannot be right everywhere: the model error ``xi = dA x + dB u`` puts a
bias into the fault-free reconstruction that grows with the state and the input.  Here the
designer states what is known -- an :class:`UncertaintySet` (norm bounds of ``dA``, ``dB`` on
named rows, the sensor-noise level) -- and :func:`design_threshold` turns it into a threshold
that follows the operating point and that the fault-free reconstruction provably stays below:

    J_i(t) = J0_i + sum_k kx_ik wx_k(t) + ku_ik wu_k(t) + ks_ik ws_k(t),
    wx_k' = -a_k wx_k + x_bar(t),   wu_k' = -a_k wu_k + ||u(t)||_2,   ws_k' = -a_k ws_k + ||x_hat(t)||,
    x_bar = ||x_hat|| + hx . wx + hu . wu + hs . ws
                                (a bound of ||x||: the estimate plus its error's bound).

Derivation (ideal sliding, ``Dt e_y = 0``): the error system restricted to the sliding manifold,
from an input entering the augmented error as ``E xi``, is linear (:func:`sliding_error_system`),
with impulse response ``g(tau)`` (q x r).  For ``||xi(t)|| <= b(t)``,

    |f_hat_i(t)| <= int_0^t ||g_i(tau)||_2 b(t - tau) dtau       (the peak-to-peak / L1 bound)

and with an envelope ``||g_i(tau)|| <= sum_k c_ik exp(-a_k tau)`` (fitted by a linear programme
on a dense grid, the coefficients may be negative as long as the sum stays above ``||g_i||``) the
right-hand side is ``sum_k c_ik w_k(t)`` with first-order filters of b: an allocation-free
computation in the kernel.  The L1 (peak-to-peak) gain is used rather than the H-infinity norm
because a threshold must exceed the *peak* of the fault-free residual, not bound its energy.

The kernel knows ``x_hat``, not ``x``: ``x_bar`` adds the bound of the estimation error
``||x - x_hat||``, driven by the same model error through the same sliding system (theory §4.8).
The disturbance theta is taken as known to the observer (theta mode 0).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .._validate import as_float
from ..errors import ArgumentTypeError, DesignError, ParameterError
from ..models.discrete import lti_response
from ..models.plant import LinearPlant
from .observer import ObserverDesign
from .report import Check, DesignReport

#: candidate filter-pole sets of the envelope, as multiples of the sliding dynamics' slowest decay
#: rate (slowest below 1, so that the envelope also covers the tail beyond the grid); the design
#: keeps the set whose threshold is lowest at a unit operating level
POLE_SETS = ((0.25, 0.5, 1.0, 2.0), (0.5, 1.0, 2.0, 4.0), (0.7, 1.0, 1.5, 3.0), (0.9, 1.2, 2.0, 5.0),
             (0.9, 1.5, 2.5, 6.0), (0.95, 1.5, 3.0, 8.0))
#: relative margin of the envelope over ||g|| on the grid (covers the gaps between grid points)
ENVELOPE_MARGIN = 0.01


@dataclass(frozen=True)
class UncertaintySet:
    """What the designer knows about the model error and the noise: a bound, never a draw.

    Attributes
    ----------
    dA_radius, dB_radius : float
        Bounds of ``||dA||_2`` and ``||dB||_2`` (spectral norm; a Frobenius-norm bound is also a
        spectral-norm bound).  ``dA`` (n, n) and ``dB`` (n, m) are the truth minus the model.
    dA_rows, dB_rows : tuple of str or None
        State names of the rows of ``dA`` / ``dB`` that may be non-zero; None: every row.
    noise_sd : float
        Upper bound of the standard deviation of the white noise on each sensor in
        ``noise_sensors`` [sensor unit].
    noise_sensors : tuple of str or None
        Sensors the noise is on; None: every sensor.
    plants : tuple of (dA, dB)
        Model errors known exactly, one pair per sampled plant (``dA`` (n, n), ``dB`` (n, m): the
        sampled plant minus the model), such as a plant family over its operating range.  With
        plants the set is their union with the ball around each: ``dA = dA_k + D``,
        ``dB = dB_k + G`` for some k, ``||D|| <= dA_radius``, ``||G|| <= dB_radius`` (the ball's
        rows as above).  The threshold of :func:`design_threshold` then uses each plant's exact
        error dynamics (no small-gain argument for the sampled part, theory §4.8); the
        consumers that only know a ball (robust gains, the Kalman baseline) use :meth:`as_ball`.
        Empty (default): the ball around the model alone.
    """

    dA_radius: float = 0.0
    dB_radius: float = 0.0
    dA_rows: tuple | None = None
    dB_rows: tuple | None = None
    noise_sd: float = 0.0
    noise_sensors: tuple | None = None
    plants: tuple = ()

    def __post_init__(self):
        for k in ("dA_radius", "dB_radius", "noise_sd"):
            object.__setattr__(self, k, as_float(k, getattr(self, k), low=0.0))
        for k in ("dA_rows", "dB_rows", "noise_sensors"):
            v = getattr(self, k)
            if v is None:
                continue
            if isinstance(v, str) or not all(isinstance(s, str) for s in v):
                raise ArgumentTypeError(f"{k} must be a sequence of names or None, got {v!r}")
            object.__setattr__(self, k, tuple(v))
        pl = []
        for j, pair in enumerate(self.plants):
            if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
                raise ArgumentTypeError(f"plants[{j}] must be a pair (dA, dB) of arrays, got {type(pair).__name__}")
            dA, dB = (np.array(v, dtype=float) for v in pair)
            if dA.ndim != 2 or dA.shape[0] != dA.shape[1] or dB.ndim != 2 or dB.shape[0] != dA.shape[0] \
                    or not (np.all(np.isfinite(dA)) and np.all(np.isfinite(dB))):
                raise ParameterError(f"plants[{j}]: dA must be finite (n, n) and dB finite (n, m), "
                                     f"got {dA.shape} and {dB.shape}")
            if pl and (dA.shape != pl[0][0].shape or dB.shape != pl[0][1].shape):
                raise ParameterError(f"plants[{j}]: shapes {dA.shape}, {dB.shape} differ from plants[0]'s "
                                     f"{pl[0][0].shape}, {pl[0][1].shape}")
            pl.append((dA, dB))
        # nested tuples: the set stays hashable and comparable (see :meth:`plant_errors`)
        object.__setattr__(self, "plants", tuple((tuple(map(tuple, a)), tuple(map(tuple, b))) for a, b in pl))

    def plant_errors(self) -> list:
        """The sampled plants' model errors as arrays: ``[(dA_k (n, n), dB_k (n, m)), ...]``."""
        return [(np.array(a, dtype=float).reshape(len(a), -1), np.array(b, dtype=float).reshape(len(a), -1))
                for a, b in self.plants]

    def rows(self, plant: LinearPlant, which: str) -> list[int]:
        """0-based state indices of the rows of ``dA`` (``which="A"``) or ``dB`` (``"B"``)."""
        names = self.dA_rows if which == "A" else self.dB_rows
        if names is None:
            return list(range(plant.n_states))
        return [plant.state_index(s) for s in names]

    def noise_vector(self, plant: LinearPlant) -> np.ndarray:
        """(p,) noise standard-deviation bound per sensor."""
        out = np.zeros(plant.n_sensors)
        idx = range(plant.n_sensors) if self.noise_sensors is None else \
            [plant.sensor_index(s) for s in self.noise_sensors]
        for i in idx:
            out[i] = self.noise_sd
        return out

    def as_ball(self) -> "UncertaintySet":
        """The ball that covers the set around the model: radii ``max_k ||dA_k|| + dA_radius``
        (B likewise), every row where a sampled plant differs or the ball has rows (the set
        itself when it has no plants)."""
        if not self.plants:
            return self
        pe = self.plant_errors()
        rA = max(float(np.linalg.norm(a, 2)) for a, _ in pe) + self.dA_radius
        rB = max(float(np.linalg.norm(b, 2)) if b.size else 0.0 for _, b in pe) + self.dB_radius
        return dataclasses.replace(self, dA_radius=rA, dB_radius=rB, dA_rows=None, dB_rows=None, plants=())

    def contains(self, plant: LinearPlant, dA, dB, *, rtol: float = 1e-9) -> bool:
        """Whether the model error ``(dA, dB)`` lies in the set (norms and row structure; with
        sampled plants: in the ball around one of them)."""
        dA = np.asarray(dA, dtype=float)
        dB = np.asarray(dB, dtype=float)
        if self.plants:
            ball = dataclasses.replace(self, plants=())
            return any(ball.contains(plant, dA - a, dB - b, rtol=rtol) for a, b in self.plant_errors())
        for M, r, which in ((dA, self.dA_radius, "A"), (dB, self.dB_radius, "B")):
            if np.linalg.norm(M, 2) > r * (1 + rtol) + 1e-300:
                return False
            off = np.ones(M.shape[0], bool)
            off[self.rows(plant, which)] = False
            if np.any(M[off] != 0.0):
                return False
        return True

    @classmethod
    def from_plants(cls, nominal: LinearPlant, plants, *, dA_radius: float = 0.0, dB_radius: float = 0.0,
                    exact: bool = False, **kw) -> "UncertaintySet":
        """The set that covers a family of plants around ``nominal`` plus a ball of model error.

        ``exact=False``: one ball, radii ``max_k ||A_k - A_0||_2 + dA_radius`` (and B likewise);
        the rows are the union of the rows in which some plant differs, or every row when a ball is
        added.  ``exact=True``: the plants' model errors kept as :attr:`plants`, with the ball of
        ``dA_radius``, ``dB_radius`` (every row) around each.
        """
        plants = list(plants)
        if not plants:
            raise ParameterError("from_plants needs at least one plant")
        rA = rB = 0.0
        rowsA, rowsB = set(), set()
        for pl in plants:
            if not isinstance(pl, LinearPlant) or pl.A.shape != nominal.A.shape or pl.B.shape != nominal.B.shape:
                raise ArgumentTypeError("from_plants: every plant must be a LinearPlant of the nominal's dimensions")
            dA, dB = pl.A - nominal.A, pl.B - nominal.B
            rA, rB = max(rA, float(np.linalg.norm(dA, 2))), max(rB, float(np.linalg.norm(dB, 2)))
            rowsA |= set(np.flatnonzero(np.any(dA != 0.0, axis=1)).tolist())
            rowsB |= set(np.flatnonzero(np.any(dB != 0.0, axis=1)).tolist())
        if exact:
            return cls(dA_radius=dA_radius, dB_radius=dB_radius,
                       plants=tuple((pl.A - nominal.A, pl.B - nominal.B) for pl in plants), **kw)
        names = nominal.state_names
        ra = None if dA_radius > 0 else tuple(names[i] for i in sorted(rowsA))
        rb = None if dB_radius > 0 else tuple(names[i] for i in sorted(rowsB))
        return cls(dA_radius=rA + dA_radius, dB_radius=rB + dB_radius, dA_rows=ra, dB_rows=rb, **kw)


@dataclass(frozen=True, eq=False)
class AdaptiveThreshold:
    """Frozen threshold gains for one observer (see the module docstring).

    Attributes
    ----------
    poles : ndarray (K,)      filter poles a_k [1/s]
    kx, ku : ndarray (q, K)   filter weights (the uncertainty radii included)
    ks : ndarray (q, K)       weights of the sampled plants' exact part, on ``ws`` (driven by ``||x_hat||``)
    hx, hu : ndarray (K,)     weights of the estimation-error bound:
                              ``||x|| <= x_bar = ||x_hat|| + hx . wx + hu . wu + hs . ws``
    hs : ndarray (K,)         weights of its part that sampled plants drive by ``||x_hat||``
                              (filters ``ws`` outside the loop; zero without plants or without a ball)
    J0 : ndarray (q,)         constant part: the floor plus the noise level [sensor unit]
    J_floor : float           the observer's fixed ``J`` kept as the floor [sensor unit]
    noise_level : ndarray (q,)  ``n_sigma`` x the noise's standard deviation in f_hat
    n_sigma : float             that noise level in standard deviations
    l1_x, l1_u : ndarray (q,)   exact L1 gains from ``||x||``, ``||u||`` to f_hat_i (radii included)
    uncertainty : UncertaintySet
    report : DesignReport
    """

    poles: np.ndarray
    kx: np.ndarray
    ks: np.ndarray
    ku: np.ndarray
    hx: np.ndarray
    hu: np.ndarray
    hs: np.ndarray
    J0: np.ndarray
    J_floor: float
    noise_level: np.ndarray
    n_sigma: float
    l1_x: np.ndarray
    l1_u: np.ndarray
    uncertainty: UncertaintySet
    report: DesignReport

    def level(self, x_norm: float, u_norm: float) -> np.ndarray:
        """(q,) steady-state threshold for constant ``||x_hat|| = x_norm``, ``||u|| = u_norm``."""
        a = self.poles
        bx = (x_norm * (1.0 + (self.hs / a).sum()) + (self.hu / a).sum() * u_norm) / (1.0 - (self.hx / a).sum())
        return self.J0 + (self.kx / a).sum(axis=1) * bx + (self.ks / a).sum(axis=1) * x_norm \
            + (self.ku / a).sum(axis=1) * u_norm

    def min_detectable(self, x_norm: float, u_norm: float) -> np.ndarray:
        """(q,) smallest constant additive fault on each channel whose detection the bound
        guarantees at that operating level: ``2 J - J_floor`` (the fault must exceed the
        threshold plus the largest fault-free part ``J - J_floor``)."""
        return 2.0 * self.level(x_norm, u_norm) - self.J_floor

    def evaluate(self, dt: float, x_hat, u) -> np.ndarray:
        """(K, q) the threshold along a trajectory ``x_hat`` (K, n), ``u`` (K, m) sampled every
        ``dt`` [s], with the kernel's discretisation (the filters see sample k after step k)."""
        X = np.asarray(x_hat, dtype=float)
        Uu = np.asarray(u, dtype=float)
        if X.ndim != 2 or Uu.ndim != 2 or X.shape[0] != Uu.shape[0]:
            raise ParameterError(f"x_hat (K, n) and u (K, m) must share K, got {X.shape} and {Uu.shape}")
        bx, bu = np.linalg.norm(X, axis=1), np.linalg.norm(Uu, axis=1)
        ed = np.exp(-self.poles * dt)
        gd = -np.expm1(-self.poles * dt) / self.poles
        wx = np.zeros(self.poles.size)
        wu = np.zeros(self.poles.size)
        ws = np.zeros(self.poles.size)
        out = np.empty((X.shape[0], self.J0.size))
        for k in range(X.shape[0]):
            out[k] = self.J0 + np.maximum(self.kx @ wx + self.ku @ wu + self.ks @ ws, 0.0)   # clamped as in the kernels
            b = bx[k] + self.hx @ wx + self.hu @ wu + self.hs @ ws
            wx = ed * wx + gd * b
            wu = ed * wu + gd * bu[k]
            ws = ed * ws + gd * bx[k]
        return out


def sliding_error_system(observer: ObserverDesign, E) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ideal-sliding error dynamics from an input ``v`` entering the augmented error as ``E v``.

    With ``e' = Ao e + Fb W + E v`` (``Ao = Ab - L Cb``) and the sliding motion ``M e = 0``
    (``M = Dt Cb``) kept by the equivalent injection ``W = -(M Fb)^-1 M (Ao e + E v)``, the error
    stays on ``ker M``; on an orthonormal basis V of it (``e = V eta``)::

        eta' = V^T Pi Ao V eta + V^T Pi E v,   f_hat = Cs eta + Ds v,

    ``Pi = I - Fb (M Fb)^-1 M``, ``Cs = ((M Fb)^-1 M Ao + Wf Cb) V``, ``Ds = (M Fb)^-1 M E``.

    Parameters
    ----------
    observer : ObserverDesign
    E : ndarray, shape (n + p, r)

    Returns
    -------
    As (N-q, N-q), Bs (N-q, r), Cs (q, N-q), Ds (q, r) : ndarray
    """
    if not isinstance(observer, ObserverDesign):
        raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    aug = observer.aug
    N = aug.Ab.shape[0]
    E = np.asarray(E, dtype=float)
    if E.ndim != 2 or E.shape[0] != N:
        raise ParameterError(f"E must have shape (n + p, r) = ({N}, r), got {E.shape}")
    Ao = aug.Ab - observer.L @ aug.Cb
    M = observer.Dt @ aug.Cb
    MF = M @ aug.Fb
    if np.linalg.matrix_rank(MF) < MF.shape[0]:
        raise DesignError("sliding error system: Dt Cb Fb is singular (no equivalent injection)",
                          condition="rank(Dt Cb Fb) = q")
    Pi = np.eye(N) - aug.Fb @ np.linalg.solve(MF, M)
    V = sla.null_space(M)
    As = V.T @ Pi @ Ao @ V
    Bs = V.T @ Pi @ E
    Cs = (np.linalg.solve(MF, M @ Ao) + observer.Wf @ aug.Cb) @ V
    Ds = np.linalg.solve(MF, M @ E)
    return As, Bs, Cs, Ds


def _impulse_response(As, Bs, Cs, taus) -> np.ndarray:
    """(T, rows of Cs, columns of Bs) ``Cs exp(As tau) Bs`` on the grid ``taus``."""
    return lti_response(As, Bs, Cs, taus)


def _envelope(g: np.ndarray, taus: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """Coefficients c (K,) minimising ``sum c_k / a_k`` (the envelope's L1 norm) subject to
    ``sum c_k exp(-a_k tau_j) >= (1 + margin) g(tau_j)`` and ``c_slowest >= 0``."""
    from scipy.optimize import linprog

    if not np.any(g > 0):
        return np.zeros(poles.size)
    Aub = -np.exp(-np.outer(taus, poles))
    bounds = [(0.0, None)] + [(None, None)] * (poles.size - 1)
    res = linprog(1.0 / poles, A_ub=Aub, b_ub=-(1 + ENVELOPE_MARGIN) * g, bounds=bounds, method="highs")
    if res.status != 0:
        raise DesignError(f"adaptive threshold: no exponential envelope found ({res.message})",
                          condition="threshold envelope")
    return res.x


def noise_std(observer: ObserverDesign, sd) -> np.ndarray:
    """(q,) standard deviation of f_hat from white sensor noise of standard deviation ``sd`` (p,),
    a new sample every ``observer.dt`` held over the step, under ideal sliding.

    To the reconstruction, noise on sensor j is a fault on sensor j: it enters the filtered-output
    error as ``Eb n`` (``Eb = [0; a_f I]``).  With the sliding error system (As, Bs, Cs, Ds) of
    :func:`sliding_error_system` discretised exactly for the held sample (``Phi = exp(As dt)``,
    ``Gam = int_0^dt exp(As s) ds Bs``), the variance is ``diag(Ds S Ds^T + Cs X Cs^T)`` with
    ``S = diag(sd^2)`` and ``X = Phi X Phi^T + Gam S Gam^T`` (discrete Lyapunov equation).
    """
    sd = np.asarray(sd, dtype=float)
    n, p = observer.plant.n_states, observer.plant.n_sensors
    if sd.shape != (p,) or np.any(sd < 0) or not np.all(np.isfinite(sd)):
        raise ParameterError(f"sd must hold p = {p} finite values >= 0, got {sd.tolist()}")
    if not np.any(sd > 0):
        return np.zeros(len(observer.monitored))
    Eb = np.vstack([np.zeros((n, p)), observer.aug.a_f * np.eye(p)])
    As, Bs, Cs, Ds = sliding_error_system(observer, Eb)
    S = np.diag(sd ** 2)
    k = As.shape[0]
    M = sla.expm(np.block([[As, Bs], [np.zeros((p, k + p))]]) * observer.dt)
    Phi, Gam = M[:k, :k], M[:k, k:]
    X = sla.solve_discrete_lyapunov(Phi, Gam @ S @ Gam.T)
    var = np.diag(Ds @ S @ Ds.T + Cs @ X @ Cs.T)
    return np.sqrt(np.maximum(var, 0.0))


def design_threshold(observer: ObserverDesign, uncertainty: UncertaintySet, *, n_sigma: float = 4.0,
                     floor: float | None = None) -> AdaptiveThreshold:
    """Design the uncertainty-aware threshold of ``observer`` for ``uncertainty`` (theory §4.8).

    Parameters
    ----------
    observer : ObserverDesign
    uncertainty : UncertaintySet
        Bounds of the model error and the noise (what the designer knows).
    n_sigma : float
        Noise level in standard deviations: ``J0_i = floor + n_sigma std_i`` with ``std_i`` the
        standard deviation of f_hat_i from the noise (:func:`noise_std`).
    floor : float, optional
        Constant floor [sensor unit]; default ``observer.J``.

    Returns
    -------
    AdaptiveThreshold
        Use it with :func:`with_threshold`.

    Raises
    ------
    DesignError
        The sliding dynamics are not asymptotically stable (no finite bound exists).
    """
    if not isinstance(uncertainty, UncertaintySet):
        raise ArgumentTypeError(f"uncertainty must be an UncertaintySet, got {type(uncertainty).__name__}")
    n_sigma = as_float("n_sigma", n_sigma, low=0.0)
    J_floor = observer.J if floor is None else as_float("floor", floor, low=0.0)
    plant = observer.plant
    n, p = plant.n_states, plant.n_sensors
    N = n + p
    q = len(observer.monitored)
    ra, rb = uncertainty.rows(plant, "A"), uncertainty.rows(plant, "B")

    def E(rows):
        e = np.zeros((N, len(rows)))
        e[rows, np.arange(len(rows))] = 1.0
        return e

    As, BA, Cs, DA = sliding_error_system(observer, E(ra))
    _, BB, _, DB = sliding_error_system(observer, E(rb))
    # the estimation error e_x = x - x_hat, driven by the same model error: ||x|| <= ||x_hat|| + ||e_x||
    V = sla.null_space(observer.Dt @ observer.aug.Cb)
    Ce = V[:n, :]
    # the error dynamics, one system per sampled plant (theory §4.8): its exact model error
    # xi = dA_k x + dB_k u with x = x_hat + e_x moves dA_k Ce into the dynamics and leaves
    # (x_hat, u) as inputs: (A_k, input matrix of x_hat, input matrix of u)
    pe = uncertainty.plant_errors()
    if pe:
        _, Bf, _, Df = sliding_error_system(observer, E(list(range(n))))
        if np.abs(Df).max(initial=0.0) > 1e-12 * max(1.0, np.abs(Cs).max(initial=0.0)):
            raise DesignError("adaptive threshold: the model error reaches f_hat without dynamics (Ds != 0)",
                              condition="threshold feedthrough")
        systems = [(As + Bf @ dAk @ Ce, Bf @ dAk, Bf @ dBk) for dAk, dBk in pe]
    else:
        systems = [(As, None, None)]
    eigs = [np.linalg.eigvals(Ak) if Ak.size else np.zeros(0) for Ak, _, _ in systems]
    abscissae = [float(ev.real.max()) if ev.size else -math.inf for ev in eigs]
    abscissa = max(abscissae)
    stable = abscissa < 0
    where = f" on sampled plant {int(np.argmax(abscissae))}" if pe else ""
    checks = [Check("sliding dynamics stable", stable, abscissa, "max Re eig < 0", "§4.8",
                    "" if stable else f"the reconstruction error does not decay{where}: no finite threshold bound")]
    if not stable:
        hint = " (gain_synthesis='robust' designs the observer gain over the sampled plants, theory §4.9)" \
            if pe else ""
        raise DesignError(f"adaptive threshold: the sliding error dynamics are not stable{where} "
                          f"(max Re eig {abscissa:.4g} >= 0){hint}", condition="sliding dynamics stable",
                          details={"plant": int(np.argmax(abscissae)) if pe else None, "abscissa": abscissa})
    if np.abs(DA).max(initial=0.0) > 1e-12 * max(1.0, np.abs(Cs).max(initial=0.0)) or \
            np.abs(DB).max(initial=0.0) > 1e-12 * max(1.0, np.abs(Cs).max(initial=0.0)):
        raise DesignError("adaptive threshold: the model error reaches f_hat without dynamics (Ds != 0)",
                          condition="threshold feedthrough")
    amin = -abscissa
    rho = max(float(np.abs(ev).max()) for ev in eigs)
    T = 40.0 / amin
    taus = np.unique(np.concatenate([[0.0], np.geomspace(1e-4 / rho, T, 3000), np.linspace(0.0, T, 3000)]))
    # per f_hat channel, the row norms of the response to the model error (T, q), and the spectral
    # norms of the estimation error's (T,); with sampled plants the pointwise largest over them of
    # the sampled part (gS, eS: driven by ||x_hat||; in gB, eB: by ||u||) and of the ball's (gA, eA:
    # driven by x_bar; in gB, eB: by ||u||)
    gA, gB, gS = np.zeros((taus.size, q)), np.zeros((taus.size, q)), np.zeros((taus.size, q))
    eA, eB, eS = np.zeros(taus.size), np.zeros(taus.size), np.zeros(taus.size)
    # without a ball the sampled part is exact in (x_hat, u): no estimation-error bound, no loop
    ball_a, ball_b = bool(ra) and uncertainty.dA_radius > 0, bool(rb) and uncertainty.dB_radius > 0
    ball = ball_a or ball_b
    for Ak, BXk, BUk in systems:
        ga = np.linalg.norm(_impulse_response(Ak, BA, Cs, taus), axis=2) * uncertainty.dA_radius if ball_a \
            else np.zeros((taus.size, q))
        gb = np.linalg.norm(_impulse_response(Ak, BB, Cs, taus), axis=2) * uncertainty.dB_radius if ball_b \
            else np.zeros((taus.size, q))
        ea = np.linalg.norm(_impulse_response(Ak, BA, Ce, taus), 2, axis=(1, 2)) * uncertainty.dA_radius if ball_a \
            else np.zeros(taus.size)
        eb = np.linalg.norm(_impulse_response(Ak, BB, Ce, taus), 2, axis=(1, 2)) * uncertainty.dB_radius if ball_b \
            else np.zeros(taus.size)
        if BXk is not None:
            gS = np.maximum(gS, np.linalg.norm(_impulse_response(Ak, BXk, Cs, taus), axis=2))
            gb = gb + np.linalg.norm(_impulse_response(Ak, BUk, Cs, taus), axis=2)
            if ball:
                # the ball's part needs ||x|| <= x_bar = ||x_hat|| + ||e_x||; e_x's sampled part is
                # driven by ||x_hat|| and ||u||, outside the loop (the filters ws, and wu)
                eS = np.maximum(eS, np.linalg.norm(_impulse_response(Ak, BXk, Ce, taus), 2, axis=(1, 2)))
                eb = eb + np.linalg.norm(_impulse_response(Ak, BUk, Ce, taus), 2, axis=(1, 2))
        gA, gB, eA, eB = np.maximum(gA, ga), np.maximum(gB, gb), np.maximum(eA, ea), np.maximum(eB, eb)
    best, loop = None, math.inf
    for factors in POLE_SETS:
        poles = amin * np.array(factors)
        try:
            kx = np.array([_envelope(gA[:, i], taus, poles) for i in range(q)])
            ku = np.array([_envelope(gB[:, i], taus, poles) for i in range(q)])
            ks = np.array([_envelope(gS[:, i], taus, poles) for i in range(q)])
            hx, hu, hs = _envelope(eA, taus, poles), _envelope(eB, taus, poles), _envelope(eS, taus, poles)
        except DesignError:
            continue
        # the loop wx' = -a wx + ||x_hat|| + hx . wx + ...: stable iff -diag(a) + 1 hx^T is Hurwitz
        lp = float(np.linalg.eigvals(-np.diag(poles) + np.outer(np.ones(poles.size), hx)).real.max())
        if lp >= 0:
            loop = min(loop, lp)
            continue
        gain = (1.0 - (hx / poles).sum())
        score = float(((kx / poles).sum(1) * (1.0 + (hs / poles).sum() + (hu / poles).sum()) / gain
                       + (ks / poles).sum(1) + (ku / poles).sum(1)).sum())
        if best is None or score < best[0]:
            best = (score, poles, kx, ku, ks, hx, hu, hs, lp)
    if best is None and not math.isfinite(loop):
        raise DesignError("adaptive threshold: no exponential envelope found", condition="threshold envelope")
    loop_ok = best is not None
    if loop_ok:
        _, poles, kx, ku, ks, hx, hu, hs, loop = best
    checks.append(Check("state bound loop stable", loop_ok, loop, "max Re eig(-diag(a) + 1 hx^T) < 0", "§4.8",
                        "" if loop_ok else "the model error is too large for this observer: the bound of the "
                        "estimation error grows without limit (reduce dA_radius)"))
    if not loop_ok:
        raise DesignError(f"adaptive threshold: the bound of ||x - x_hat|| is unstable (loop eigenvalue {loop:.4g} "
                          f">= 0; dA_radius {uncertainty.dA_radius:g} is too large for this observer)",
                          condition="state bound loop stable")
    l1_x = np.trapezoid(gA + gS, taus, axis=0)
    l1_u = np.trapezoid(gB, taus, axis=0)
    env_x, env_u = (kx / poles).sum(1) + (ks / poles).sum(1), (ku / poles).sum(1)
    ex = np.exp(-np.outer(taus, poles))
    tol = 1e-9 * max(gA.max(initial=0.0), gB.max(initial=0.0), gS.max(initial=0.0), 1e-300)   # the LP's tolerance
    covered = bool(np.all(ex @ kx.T >= gA - tol) and np.all(ex @ ku.T >= gB - tol) and np.all(ex @ ks.T >= gS - tol))
    checks.append(Check("envelope covers ||g||", covered, None, "sum_k c_k exp(-a_k tau) >= ||g_i(tau)|| on the grid",
                        "§4.8"))
    noise = n_sigma * noise_std(observer, uncertainty.noise_vector(plant))
    J0 = J_floor + noise
    with np.errstate(divide="ignore", invalid="ignore"):
        over = np.where(l1_x + l1_u > 0, (env_x + env_u) / (l1_x + l1_u), 1.0)
    names = observer.monitored_names

    def per(v):
        return {k: float(x) for k, x in zip(names, v)}
    quantities = {
        "poles [1/s]": poles, "floor": J_floor, "noise level": per(noise),
        "kx (q, K)": kx, "ku (q, K)": ku, "ks (q, K)": ks, "hx": hx, "hu": hu, "hs": hs,
        "L1 gain ||x|| -> f_hat": per(l1_x), "L1 gain ||u|| -> f_hat": per(l1_u),
        "envelope / exact L1": per(over),
        "L1 gain ||x|| -> ||x - x_hat||": float(np.trapezoid(eA, taus)),
        "L1 gain ||x_hat|| -> ||x - x_hat|| (sampled plants)": float(np.trapezoid(eS, taus)),
        "bound": "|f_hat_i| <= J_i(t) - floor on fault-free runs with ||dA|| <= "
                 f"{uncertainty.dA_radius:g}, ||dB|| <= {uncertainty.dB_radius:g}, noise sd <= {uncertainty.noise_sd:g} "
                 f"({n_sigma:g} sigma), under ideal sliding",
    }
    report = DesignReport("adaptive threshold (theory §4.8)", tuple(checks), quantities)
    return AdaptiveThreshold(poles=poles, kx=kx, ks=ks, ku=ku, hx=hx, hu=hu, hs=hs, J0=J0, J_floor=J_floor, noise_level=noise,
                             n_sigma=n_sigma, l1_x=l1_x, l1_u=l1_u, uncertainty=uncertainty, report=report)


def with_threshold(observer: ObserverDesign, threshold: AdaptiveThreshold | None) -> ObserverDesign:
    """``observer`` with its detection threshold replaced (None: back to the fixed ``J``)."""
    if threshold is not None and not isinstance(threshold, AdaptiveThreshold):
        raise ArgumentTypeError(f"threshold must be an AdaptiveThreshold or None, got {type(threshold).__name__}")
    if threshold is not None and threshold.J0.size != len(observer.monitored):
        raise ParameterError(f"threshold has {threshold.J0.size} channels, the observer {len(observer.monitored)}")
    return dataclasses.replace(observer, threshold=threshold)
