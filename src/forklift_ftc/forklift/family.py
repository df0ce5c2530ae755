"""The forklift model family: the paper's truck across speed and cargo load.

:func:`forklift_params` maps an operating point ``(v, load_kg)`` to :class:`ForkliftParams`;
:func:`forklift_family` builds the 6-state steer-by-wire plants (theory §1.3) on a grid of points.
The base truck is the identified paper truck (theory §1.2): ``forklift_params(10/3.6, 0)`` equals
``ForkliftParams()`` exactly, so ``forklift_plant(forklift_params(10/3.6, 0))`` reproduces
``forklift_plant(ForkliftParams())`` (and the printed A to 1e-4).

Frame and sign conventions are those of theory §1.1: x forward, z up; the steered axle is the
front axle, at ``a`` ahead of the CG (the paper's "front wheel steering"; a real counterbalance
truck steers its rear axle, but the identified model, a = 2 b, is the paper's), the other axle
at ``b`` behind it.

Load model (all of it **assumed** unless a source is named)
-----------------------------------------------------------
The cargo is a rigid point mass ``m_L`` [kg] (optionally with a radius of gyration
``load_gyration`` about its own CG) carried on the forks ahead of the steered (front) axle:

* ``load_ahead`` [m] (default 0.95): horizontal distance from the front-axle centre line to the
  load CG = load distance ``x`` (axle centre to fork face; 0.45 m assumed, an order of magnitude
  for 3-3.5 t counterbalance trucks, not taken from a data sheet) + standard load centre
  distance ``D = 0.5 m``.  ``D`` = 500 mm
  for rated loads 1000-5000 kg is the standard load-centre distance of ISO 3691-1 / ISO 22915
  (measured horizontally from the fork-shank face and vertically from the fork-blade top).
* ``load_height`` [m] (default 0.70): load CG above ground = fork-blade top at travel height
  (0.20 m assumed) + ``D = 0.5 m`` (same ISO standard load: a 1 m cube, CG at its centre).
* ``roll_axis_height`` [m] (default 0.30): height of the (horizontal) roll axis above ground,
  assumed; it only sets the lever arm ``h_L = load_height - roll_axis_height`` of the load above
  the roll axis.  With it the identified base sprung CG (``h = 0.287 m`` above the roll axis)
  lies 0.59 m above ground.
* The load is sprung (it rides on the frame and mast), so it adds to both ``M`` and ``Ms``.

With ``x_L = a + load_ahead`` (load position ahead of the base CG) and ``M' = M + m_L``:

``M`` [kg]
    ``M + m_L``
``Ms`` [kg]
    ``Ms + m_L`` (the load is sprung)
``h`` [m]
    ``(Ms h + m_L h_L) / (Ms + m_L)``: the new sprung CG above the roll axis
``a``, ``b`` [m]
    the CG moves forward by ``x_c = m_L x_L / M'``: ``a - x_c`` and ``b + x_c`` (wheelbase kept)
``Ix`` [kg m^2]
    ``Ix + m_L (h_L^2 + r_g^2)``.  Ix is the roll inertia about the roll axis: the roll row of
    M1 (theory §1.1) has no separate ``Ms h^2`` term.  (About the sprung CG plus ``Ms h^2`` gives
    the same update.)
``Iz`` [kg m^2]
    ``Iz + (M m_L / M') x_L^2 + m_L r_g^2``: parallel-axis theorem to the new CG
``Ixz`` [kg m^2]
    ``Ixz + m_L x_L h_L - x_c (Ms h + m_L h_L)``: the product ``int x z dm`` taken about the new
    CG station on the roll axis (the base sprung CG is assumed to lie above the base CG)
``k1``, ``k2`` [N/rad]
    ``k_i (Fz_i / Fz_i0) ** tyre_load_exponent`` with the static axle loads
    ``Fz_1 = M' g b' / l`` and ``Fz_2 = M' g a' / l``.  The default exponent 0 keeps the
    identified per-axle stiffness (assumed, e.g. for solid forklift tyres); with exponent 1
    the understeer gradient does not change with load.
``aligning_gain`` [1/s^2]
    ``t k1 / J`` scales with ``k1`` (pneumatic trail ``t`` and steering inertia ``J``
    unchanged); ``a / v`` enters row 6 through :func:`forklift_plant`
``K_psi``, ``C_psi``, ``R_f``, ``R_r``, ``steer_damping``, ``motor_gain``
    unchanged (assumed: roll stiffness and damping come from tyres and axle mounts; the
    steering actuator does not depend on the load)

Checks (each raises :class:`~forklift_ftc.errors.ParameterError` naming the parameter):
``0 < v <= 6`` m/s, ``0 <= load_kg <= 3500`` kg (the rated capacity assumed for this 5 t
truck), the CG stays between the axles (``a' > 0``: forward tip-over), static roll stability
``Ms' g h' < K_psi`` (the identified ``K_psi`` is low; a load lifted too high diverges in roll),
and ``v`` below the critical speed of an oversteering truck.  The speed check uses the 4-state
lateral/roll model (its eigenvalues must have negative real part) and reports the bicycle-model
critical speed ``v_crit = sqrt(-l / K_us)``; at zero load ``K_us = -0.0715 rad/(m/s^2)`` and
``v_crit = 5.0 m/s`` (theory §1.2), while load moves the CG forward and makes the truck understeer
(``K_us = +0.097`` at 3500 kg).  With roll steer and roll the 4-state model loses stability at
4.98 m/s at zero load (:func:`critical_speed`); ``allow_unstable=True`` turns the speed check
into a warning.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .._validate import as_float, as_vector
from ..errors import ArgumentTypeError, ParameterError
from ..models.plant import LinearPlant
from .model import DEFAULT_H, ForkliftParams, forklift_plant, lateral_model

__all__ = ["forklift_params", "forklift_family", "family_plant", "LoadGeometry", "understeer_gradient",
           "critical_speed", "bicycle_critical_speed", "axle_loads", "UnstableOperatingPointWarning", "V_MAX",
           "LOAD_MAX", "BASE_SPEED"]

#: Operating range of the family.
V_MAX = 6.0            # [m/s] highest speed accepted (about 21.6 km/h)
LOAD_MAX = 3500.0      # [kg] rated capacity assumed for the 5 t base truck
#: The base point of the identified truck (theory §1.2): v = 10 km/h, no load.
BASE_SPEED = 10.0 / 3.6
#: Default load geometry [m] (see the module docstring for the sources and assumptions).
DEFAULT_LOAD_AHEAD = 0.95
DEFAULT_LOAD_HEIGHT = 0.70
DEFAULT_ROLL_AXIS_HEIGHT = 0.30


class UnstableOperatingPointWarning(UserWarning):
    """The lateral/roll model is unstable at the requested speed (``allow_unstable=True``)."""


@dataclass(frozen=True)
class LoadGeometry:
    """Where the cargo sits (all lengths in m, see the module docstring).

    Attributes
    ----------
    ahead : float          load CG ahead of the steered (front) axle centre line [m], >= 0
    height : float         load CG above ground [m], >= 0
    roll_axis_height : float   roll axis above ground [m], >= 0
    gyration : float       radius of gyration of the load about its own CG [m] (0: point mass)
    """

    ahead: float = DEFAULT_LOAD_AHEAD
    height: float = DEFAULT_LOAD_HEIGHT
    roll_axis_height: float = DEFAULT_ROLL_AXIS_HEIGHT
    gyration: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "ahead", as_float("load_ahead", self.ahead, low=0.0))
        object.__setattr__(self, "height", as_float("load_height", self.height, low=0.0))
        object.__setattr__(self, "roll_axis_height", as_float("roll_axis_height", self.roll_axis_height, low=0.0))
        object.__setattr__(self, "gyration", as_float("load_gyration", self.gyration, low=0.0))


def understeer_gradient(params: ForkliftParams) -> float:
    """Bicycle-model understeer gradient ``K_us = (M / l) (b / k1 - a / k2)`` [rad/(m/s^2)].

    ``l = a + b``; the steered axle is at ``a``.  Negative: oversteer (theory §1.2: -0.0715).
    """
    _check_params(params)
    l = params.a + params.b
    return params.M / l * (params.b / params.k1 - params.a / params.k2)


def bicycle_critical_speed(params: ForkliftParams) -> float:
    """Bicycle-model critical speed ``sqrt(-l / K_us)`` [m/s]; ``inf`` for an understeering truck."""
    k = understeer_gradient(params)
    return math.inf if k >= 0 else math.sqrt(-(params.a + params.b) / k)


def _lateral_abscissa(params: ForkliftParams, v: float) -> float:
    return float(np.linalg.eigvals(lateral_model(params.replace(v=v)).A).real.max())


def critical_speed(params: ForkliftParams, *, v_max: float = 50.0, tol: float = 1e-4) -> float:
    """Lowest speed [m/s] at which the 4-state lateral/roll model (theory §1.1) becomes unstable.

    Scans ``v`` in steps of 0.25 m/s up to ``v_max`` and bisects the first crossing of
    ``max Re eig(A4) = 0`` to ``tol``; ``inf`` when it stays stable up to ``v_max``.  Includes roll
    and roll steer, so it differs slightly from :func:`bicycle_critical_speed` (zero load: 4.98
    against 5.02 m/s).  The ``v`` of ``params`` is ignored.
    """
    _check_params(params)
    v_max = as_float("v_max", v_max, low=0.0, low_open=True)
    lo = None
    for v in np.arange(0.25, v_max + 1e-12, 0.25):
        if _lateral_abscissa(params, float(v)) >= 0.0:
            hi = float(v)
            lo = hi - 0.25
            break
    else:
        return math.inf
    if lo <= 0.0:
        lo = 1e-3
        if _lateral_abscissa(params, lo) >= 0.0:
            return 0.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if _lateral_abscissa(params, mid) >= 0.0:
            hi = mid
        else:
            lo = mid
    return hi


def axle_loads(params: ForkliftParams) -> tuple[float, float]:
    """Static vertical loads ``(Fz_1, Fz_2)`` [N] on the steered and the other axle."""
    _check_params(params)
    l = params.a + params.b
    return params.M * params.g * params.b / l, params.M * params.g * params.a / l


def forklift_params(v: float, load_kg: float, *, base: ForkliftParams | None = None,
                    load_ahead: float = DEFAULT_LOAD_AHEAD, load_height: float = DEFAULT_LOAD_HEIGHT,
                    roll_axis_height: float = DEFAULT_ROLL_AXIS_HEIGHT, load_gyration: float = 0.0,
                    tyre_load_exponent: float = 0.0, allow_unstable: bool = False) -> ForkliftParams:
    """Physical parameters of the forklift at speed ``v`` carrying ``load_kg`` on the forks.

    Parameters
    ----------
    v : float
        Forward speed [m/s], ``0 < v <= 6``; must lie below the critical speed (see Raises).
    load_kg : float
        Cargo mass on the forks [kg], ``0 <= load_kg <= 3500``.
    base : ForkliftParams, optional
        The unloaded truck (default: the identified paper truck, theory §1.2).  Its ``v`` is
        replaced by ``v``.
    load_ahead : float
        Load CG ahead of the steered (front) axle [m] (default 0.95: 0.45 m load distance,
        assumed, + the ISO 3691-1 standard load centre 0.5 m).
    load_height : float
        Load CG above ground [m] (default 0.70: forks at 0.20 m, assumed, + 0.5 m).
    roll_axis_height : float
        Roll axis above ground [m] (default 0.30, assumed).
    load_gyration : float
        Radius of gyration of the load about its own CG [m], added to Ix and Iz as
        ``m_L r_g^2`` (default 0: point mass).
    tyre_load_exponent : float
        ``n`` in ``k_i = k_i0 (Fz_i / Fz_i0)^n`` (default 0: per-axle stiffness kept), ``0 <= n <= 1``.
    allow_unstable : bool
        Warn (:class:`UnstableOperatingPointWarning`) instead of raising when the lateral/roll
        model is unstable at ``v`` (above the critical speed).

    Returns
    -------
    ForkliftParams
        With ``M, Ms, h, a, b, Ix, Iz, Ixz, k1, k2, aligning_gain`` updated as tabulated in the
        module docstring and ``v`` set; every other field as in ``base``.

    Raises
    ------
    ParameterError
        ``v`` or ``load_kg`` out of range; the load tips the truck forward (CG ahead of the
        steered axle, ``a' <= 0``); the load makes the roll statically unstable
        (``Ms g h >= K_psi``: lower ``load_height``); ``v`` at or above the critical speed (the
        4-state model has an eigenvalue with Re >= 0), unless ``allow_unstable``.
    ArgumentTypeError
        ``base`` is not a ForkliftParams.
    """
    base = ForkliftParams() if base is None else base
    if not isinstance(base, ForkliftParams):
        raise ArgumentTypeError(f"base must be a ForkliftParams, got {type(base).__name__}")
    v = as_float("v", v, low=0.0, high=V_MAX, low_open=True)
    m_L = as_float("load_kg", load_kg, low=0.0, high=LOAD_MAX)
    geo = LoadGeometry(load_ahead, load_height, roll_axis_height, load_gyration)
    n_t = as_float("tyre_load_exponent", tyre_load_exponent, low=0.0, high=1.0)
    if not isinstance(allow_unstable, bool):
        raise ArgumentTypeError(f"allow_unstable must be a bool, got {type(allow_unstable).__name__}")

    B0 = base
    x_L = B0.a + geo.ahead                    # load ahead of the base CG [m]
    h_L = geo.height - geo.roll_axis_height   # load above the roll axis [m]
    M = B0.M + m_L
    Ms = B0.Ms + m_L
    x_c = m_L * x_L / M                       # forward CG shift [m]; exactly 0 without load
    h = B0.h + m_L * (h_L - B0.h) / Ms        # = (Ms0 h0 + m_L h_L) / Ms, exact at m_L = 0
    a = B0.a - x_c
    b = B0.b + x_c
    if not a > 0.0:
        raise ParameterError(f"load_kg = {m_L:g} kg at load_ahead = {geo.ahead:g} m moves the CG "
                             f"{-a:.3f} m ahead of the steered axle: the truck tips forward; expected a "
                             f"CG between the axles (a > 0), given a = {a:.4f} m")
    Ix = B0.Ix + m_L * (h_L ** 2 + geo.gyration ** 2)
    Iz = B0.Iz + B0.M * m_L / M * x_L ** 2 + m_L * geo.gyration ** 2
    Ixz = B0.Ixz + m_L * x_L * h_L - x_c * (B0.Ms * B0.h + m_L * h_L)
    if Ms * h * B0.g >= B0.K_psi:
        raise ParameterError(f"load_height = {geo.height:g} m with load_kg = {m_L:g} kg makes the roll "
                             f"statically unstable: expected Ms g h < K_psi = {B0.K_psi:.0f} N m/rad, given "
                             f"Ms g h = {Ms * h * B0.g:.0f} N m/rad; lower load_height")
    l = a + b
    fz1_0, fz2_0 = B0.M * B0.g * B0.b / l, B0.M * B0.g * B0.a / l
    fz1, fz2 = M * B0.g * b / l, M * B0.g * a / l
    s1 = (fz1 / fz1_0) ** n_t
    s2 = (fz2 / fz2_0) ** n_t
    out = B0.replace(M=M, Ms=Ms, h=h, a=a, b=b, v=v, Ix=Ix, Iz=Iz, Ixz=Ixz, k1=B0.k1 * s1, k2=B0.k2 * s2,
                     aligning_gain=B0.aligning_gain * s1)
    _check_speed(out, m_L, allow_unstable)
    return out


def _check_speed(params: ForkliftParams, m_L: float, allow_unstable: bool) -> None:
    eig = np.linalg.eigvals(lateral_model(params).A)
    worst = float(eig.real.max())
    if worst < 0.0:
        return
    vc = critical_speed(params)
    msg = (f"v = {params.v:g} m/s is at or above the critical speed of the truck with load_kg = {m_L:g} kg: "
           f"expected v < {vc:.3f} m/s (4-state lateral/roll model; bicycle model "
           f"{bicycle_critical_speed(params):.3f} m/s), given max Re eig(A4) = {worst:+.4f} 1/s")
    if not allow_unstable:
        raise ParameterError(msg + "; lower v or pass allow_unstable=True")
    warnings.warn(msg, UnstableOperatingPointWarning, stacklevel=3)


def _check_params(params) -> None:
    if not isinstance(params, ForkliftParams):
        raise ArgumentTypeError(f"params must be a ForkliftParams, got {type(params).__name__}")


def family_plant(v: float, load_kg: float, *, aligning_sign: float = 1.0, H=DEFAULT_H, **options) -> LinearPlant:
    """The 6-state plant (theory §1.3) at one operating point.

    ``forklift_plant(forklift_params(v, load_kg, **options), aligning_sign=aligning_sign, H=H)``,
    renamed ``"forklift v=<v> m/s load=<load> kg"``.

    Parameters
    ----------
    v : float            speed [m/s]
    load_kg : float      cargo [kg]
    aligning_sign : {+1, -1}   +1 printed (destabilising), -1 physical (theory §1.3)
    H : array_like (6, d), optional   output disturbance (default the paper's)
    **options            keyword options of :func:`forklift_params`

    Returns
    -------
    LinearPlant with n = 6, m = 1, p = 6.
    """
    params = forklift_params(v, load_kg, **options)
    plant = forklift_plant(params, aligning_sign=aligning_sign, H=H)
    return plant.replace(name=f"forklift v={params.v:.3g} m/s load={float(load_kg):.0f} kg"
                              + ("" if aligning_sign > 0 else " (phys)"))


def forklift_family(speeds, loads, *, aligning_sign: float = 1.0, H=DEFAULT_H, **options) -> dict:
    """Plants on the grid ``speeds x loads``.

    Parameters
    ----------
    speeds : sequence of float, shape (nv,)
        Speeds [m/s], each in (0, 6].
    loads : sequence of float, shape (nl,)
        Cargo masses [kg], each in [0, 3500].
    aligning_sign : {+1, -1}
        Aligning-torque sign of the steering row (theory §1.3).
    H : array_like (6, d), optional
        Output disturbance (default the paper's).
    **options
        Keyword options of :func:`forklift_params` (load geometry, tyre exponent, ...).

    Returns
    -------
    dict[(float, float), LinearPlant]
        Keyed by ``(v, load_kg)``, ordered by speed, then load.
    """
    vs = as_vector("speeds", speeds)
    ls = as_vector("loads", loads)
    if vs.size == 0:
        raise ParameterError("speeds is empty: expected at least one speed [m/s]")
    if ls.size == 0:
        raise ParameterError("loads is empty: expected at least one load [kg]")
    return {(float(v), float(lk)): family_plant(float(v), float(lk), aligning_sign=aligning_sign, H=H, **options)
            for v in vs for lk in ls}
