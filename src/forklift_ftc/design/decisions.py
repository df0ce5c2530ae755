"""A sequential decision on the normalised residual: the CUSUM of theory §4.11.

The persistence rule of §4.6 flags channel i once ``|f_hat_i| > J_i(t)`` has held for ``T_d``: a
fault whose reconstruction hovers about the threshold (a noisy or slowly varying one) restarts
the count at every dip.  The CUSUM accumulates the excess instead (Page 1954; Basseville and
Nikiforov 1993, ch. 2):

    r_i = |f_hat_i| / J_i(t),    g_i = max(0, g_i + r_i - kappa),    channel above while g_i > h,

with the alarm once a channel has been above for ``T_d`` (default 0: the accumulation takes the
place of the persistence), latched, never reset within a run; the isolated sensor is the channel with the largest ``g_i`` then (with the joint observer's
identity fault signature at DC, the structure test of a bank reduces to the largest accumulated
excess).  ``kappa = 1`` counts only the excess over the uncertainty-aware bound.

False-alarm model.  On a fault-free run inside the designer's set, ``|f_hat_i| <= B_i + |n_i|``
with ``B_i = J_i - noise_i`` the model-error bound plus the floor and ``n_i`` the reconstruction's
noise, of standard deviation ``sigma_i`` (``noise_i = n_sigma sigma_i``, :func:`.thresholds.noise_std`).
So ``r_i - 1 <= c_i (|N| - n_sigma)`` with ``c_i = sigma_i / J0_i`` (``J0_i``, the smallest
``J_i``) and N standard normal: the increments of ``g_i`` are at most
``X_i = c_i (|N| - n_sigma) + 1 - kappa``.  The mean run length to a false alarm of a CUSUM with
i.i.d. increments ``X_i`` is computed by the Markov-chain method of Brook and Evans (1972): the
statistic on ``[0, h)`` in ``states`` cells, ``ARL = [(I - P)^-1 1]_0``.  ``h`` is the smallest
value at least ``h_min`` whose ARL (the smallest over the channels) reaches the stated one.  The
reconstruction's noise is correlated from sample to sample, which the i.i.d. model leaves out:
the false-alarm rate is measured on campaigns (docs/campaigns.md), not claimed from the ARL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from .._validate import as_float
from ..errors import ArgumentTypeError, DesignError, ParameterError
from .observer import ObserverDesign
from .report import Check, DesignReport

#: cells of the Markov chain of the ARL computation
ARL_STATES = 200


@dataclass(frozen=True, eq=False)
class CusumDecision:
    """Frozen CUSUM parameters for one observer (see the module docstring).

    Attributes
    ----------
    kappa : float        reference value of ``r = |f_hat| / J`` (1: the excess over the bound)
    h : float            decision threshold of the accumulated excess [units of J x samples]
    T_d : float          persistence of ``g > h`` [s]
    dt : float           sample time the decision runs at [s]
    c : ndarray (q,)     ``sigma_i / J0_i`` of the false-alarm model
    n_sigma : float      the threshold's noise level in standard deviations
    arl0 : float         mean run length to a false alarm of the i.i.d. model [s] (inf: none possible)
    monitored : tuple    the observer's monitored sensor names
    report : DesignReport
    """

    kappa: float
    h: float
    T_d: float
    dt: float
    c: np.ndarray
    n_sigma: float
    arl0: float
    monitored: tuple
    report: DesignReport


def cusum_arl(c: float, n_sigma: float, kappa: float, h: float, *, states: int = ARL_STATES) -> float:
    """Mean run length [samples] to ``g > h`` of the CUSUM with i.i.d. increments
    ``X = c (|N| - n_sigma) + 1 - kappa`` from ``g = 0`` (Brook and Evans 1972); inf where the
    increments cannot be positive."""
    c = as_float("c", c, low=0.0)
    h = as_float("h", h, low=0.0, low_open=True)
    if c == 0 and kappa >= 1.0:                           # X <= 0: g never leaves 0
        return math.inf
    edges = np.arange(states + 1) * (h / states)          # cell j: [edges[j], edges[j+1])

    def cdf(x):
        """P(X <= x), vectorised."""
        if c == 0:
            return (x >= 1.0 - kappa).astype(float)
        tt = (x - (1.0 - kappa)) / c + n_sigma
        return np.where(tt <= 0, 0.0, 2.0 * ndtr(np.maximum(tt, 0.0)) - 1.0)
    g0 = np.concatenate([[0.0], (edges[1:-1] + edges[2:]) / 2])     # state 0: g = 0 exactly, then cell centres
    Fe = cdf(edges[None, 1:] - g0[:, None])               # P(g + X < upper edge of each cell), (states, states)
    P = np.diff(Fe, axis=1, prepend=0.0)                  # cell 0 also takes g + X <= 0 (the reset)
    try:
        arl = np.linalg.solve(np.eye(states) - P, np.ones(states))[0]
    except np.linalg.LinAlgError:
        return math.inf
    return float(arl) if np.isfinite(arl) and arl > 0 else math.inf


def design_cusum(observer: ObserverDesign, *, dt: float, arl0: float = 3.6e6, kappa: float = 1.0,
                 h_min: float = 0.1, T_d: float = 0.0, states: int = ARL_STATES) -> CusumDecision:
    """Design the CUSUM decision of ``observer`` (which must carry the uncertainty-aware threshold
    of theory §4.8: the false-alarm model rests on its bound).

    Parameters
    ----------
    observer : ObserverDesign
        With ``observer.threshold`` set.
    dt : float
        Sample time the decision runs at [s] (a log's, or the observer's).
    arl0 : float
        Stated mean run length to a false alarm per channel [s] of operation (default 3.6e6 s,
        1000 h), under the i.i.d. model of the module docstring.
    kappa : float
        Reference value of ``r = |f_hat| / J`` (>= 1: below it the bound is never passed).
    h_min : float
        Smallest decision threshold [units of J x samples].
    T_d : float
        Persistence of ``g > h`` [s]; default 0: the accumulation takes the place of the
        persistence rule (which the observer's own flags keep).

    Returns
    -------
    CusumDecision
    """
    from .thresholds import noise_std

    if not isinstance(observer, ObserverDesign):
        raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    th = observer.threshold
    if th is None:
        raise DesignError("CUSUM: the observer has no uncertainty-aware threshold (theory §4.8); its false-alarm "
                          "model rests on that bound (design the observer with uncertainty=...)",
                          condition="CUSUM threshold model")
    dt = as_float("dt", dt, low=0.0, low_open=True)
    arl0 = as_float("arl0", arl0, low=0.0, low_open=True)
    kappa = as_float("kappa", kappa, low=1.0)
    h_min = as_float("h_min", h_min, low=0.0, low_open=True)
    T_d = as_float("T_d", T_d, low=0.0)
    if int(states) < 10:
        raise ParameterError(f"states must be >= 10, got {states}")
    sigma = noise_std(observer, th.uncertainty.noise_vector(observer.plant))
    c = np.where(th.J0 > 0, sigma / np.maximum(th.J0, 1e-300), 0.0)
    n_sigma = th.n_sigma
    target = arl0 / dt

    def arl(h):
        return min(cusum_arl(ci, n_sigma, kappa, h, states=int(states)) for ci in c)
    h = h_min
    a = arl(h)
    while a < target and h < 1e6:
        h *= 1.25
        a = arl(h)
    ok = a >= target
    checks = (Check("mean run length to a false alarm", ok, a * dt, f">= {arl0:g} s (i.i.d. model)", "§4.11",
                    "" if ok else "no threshold up to 1e6 reaches it"),)
    if not ok:
        raise DesignError(f"CUSUM: no decision threshold reaches a mean run length of {arl0:g} s",
                          condition="mean run length to a false alarm")
    names = observer.monitored_names
    quantities = {"kappa": kappa, "h [J x samples]": h, "T_d [s]": T_d, "dt [s]": dt,
                  "c = sigma / J0": {k: float(v) for k, v in zip(names, c)}, "n_sigma": n_sigma,
                  "ARL0 [s] (i.i.d. model)": a * dt,
                  "model": "g_i = max(0, g_i + |f_hat_i| / J_i - kappa); alarm when some g_i > h for T_d; "
                           "the channel with the largest g_i is isolated"}
    report = DesignReport("CUSUM decision (theory §4.11)", checks, quantities)
    return CusumDecision(kappa=kappa, h=h, T_d=T_d, dt=dt, c=c, n_sigma=n_sigma, arl0=a * dt,
                         monitored=tuple(names), report=report)


from .._deprecated import renamed as _renamed  # noqa: E402  (the run over a log moved to the run-time side)

__getattr__ = _renamed(__name__, {k: "forklift_ftc.sim.diagnosers" for k in (
    "CusumRun", "run_cusum")})
