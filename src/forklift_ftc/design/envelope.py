"""Certificates of a gain-scheduled design over an operating envelope (theory §6.2).

:func:`envelope_certificate` checks a family of designs (an object with ``plant_at(**point)``
and ``at(**point)``, the protocol of :mod:`forklift_ftc.sim.envelope`) on a lattice of check
points ``p`` spanning the envelope, and for the rates the operating point may change at:

1. **frozen points**: at every check point the designs meet their own contract (every check of
   the observer's and the controller's reports passes), and their model is the truth there
   (``at(p).plant`` is ``plant_at(p)``: not so where a schedule fell back to another point's design);
2. **the loop on the truth**: at every check point the linear observer-controller loop
   (:func:`~forklift_ftc.design.loop.loop_matrix`, the switching terms left out) with the truth
   ``plant_at(p)`` and the designs ``at(p)`` is stable, in continuous time (max Re eig < 0) and
   sampled at the observers' ``dt`` (spectral radius < 1): where the schedule fell back to
   another point's design this is the loop with that model error;
3. **variation** (where ``rates`` are given): the observer's own Lyapunov function
   ``V = e^T P(p) e`` (theory §4.3: ``P Fb = Cb^T D^T``, ``Q(p) = -(Ao^T P + P Ao) > 0``,
   ``Ao = Ab - L Cb``) still decreases while ``p`` moves: along a trajectory
   ``dV/dt = -e^T (Q - dP/dt) e`` + the injection's terms (<= 0 for rho >= |f|, as at a frozen
   point, because the structure ``P Fb = Cb^T D^T`` holds pointwise), so ``V`` decreases where
   ``dP/dt < Q``.  With ``dP/dt = sum_k pdot_k dP/dp_k`` and ``|pdot_k| <= r_k`` the worst case is

       kappa(p) = max over signs s_k = +-1 of  lambda_max(Q^-1/2 (sum_k s_k r_k dP/dp_k) Q^-1/2)

   and the check passes where ``kappa(p) < 1`` at every check point.  ``dP/dp_k`` is a central
   difference of the designs at ``p +- h_k e_k`` (``h_k`` = 1e-3 of the channel's range,
   one-sided at the envelope's edge).  The report also gives, per channel alone, the largest rate
   the function certifies, ``1 / max_p rho(Q^-1/2 dP/dp_k Q^-1/2)``.

What this is not: a proof between the check points (a gridding certificate, the usual practice
for LPV designs: refine the lattice to tighten it), a certificate of the scheduling period's
jumps (an envelope run holds each design for one period; the run changes ``P`` in steps) or of
the controller's switching terms.  Condition 3 is sufficient, and conservative: the observer's
``P`` is chosen for the structure ``P Fb = Cb^T D^T`` at a frozen point, not for a fast decay of
``V``.

No file I/O or plotting here.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..errors import ArgumentTypeError, ParameterError
from .loop import loop_eigenvalues, loop_matrix
from .report import Check, DesignReport

__all__ = ["envelope_certificate", "rate_ratio", "check_family", "memoised", "FamilyMemo"]

#: relative step of the central differences of P(p) (of each channel's range)
DIFF_STEP = 1e-3


def check_family(family) -> None:
    """ArgumentTypeError unless ``family`` has the protocol's ``plant_at`` and ``at`` (module text)."""
    for attr in ("plant_at", "at"):
        if not callable(getattr(family, attr, None)):
            raise ArgumentTypeError(f"family must have methods plant_at(**point) and at(**point) (e.g. a "
                                    f"forklift ScheduledDesign); {type(family).__name__} has no {attr}()")


class FamilyMemo:
    """A family whose ``at`` and ``plant_at`` are computed once per operating point (the runs of
    a study and the certificate share one)."""

    def __init__(self, family):
        check_family(family)
        self.family, self._at, self._plant = family, {}, {}

    def at(self, **point):
        key = tuple(sorted(point.items()))
        if key not in self._at:
            self._at[key] = self.family.at(**point)
        return self._at[key]

    def plant_at(self, **point):
        key = tuple(sorted(point.items()))
        if key not in self._plant:
            self._plant[key] = self.family.plant_at(**point)
        return self._plant[key]


def memoised(family) -> FamilyMemo:
    """``family`` as a :class:`FamilyMemo` (itself where it is one)."""
    return family if isinstance(family, FamilyMemo) else FamilyMemo(family)


def _grid(name, values) -> tuple:
    arr = np.asarray(values, dtype=float).ravel()
    if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(np.diff(arr) <= 0):
        raise ParameterError(f"check grid {name!r} must be finite, non-empty and strictly increasing, got "
                             f"{arr.tolist()}")
    return tuple(float(x) for x in arr)


def _lyapunov_pair(observer):
    """``(P, Q)`` of the observer's certificate: ``Q = -(Ao^T P + P Ao)``, ``Ao = Ab - L Cb``."""
    Ao = observer.aug.Ab - observer.L @ observer.aug.Cb
    P = observer.P
    Q = -(Ao.T @ P + P @ Ao)
    return P, 0.5 * (Q + Q.T)


def _inv_sqrt(Q):
    w, V = np.linalg.eigh(Q)
    if w.min() <= 0.0:
        return None
    return (V / np.sqrt(w)) @ V.T


def rate_ratio(Q, dP: dict, rates: dict) -> float:
    """``kappa`` of the module text at one point: the worst ``lambda_max(Q^-1/2 dP/dt Q^-1/2)`` for
    ``|pdot_k| <= rates[k]`` (``dP[k]`` = dP/dp_k); ``inf`` where ``Q`` is not positive definite."""
    S = _inv_sqrt(Q)
    if S is None:
        return float("inf")
    names = [k for k in rates if rates[k] > 0.0]
    if not names:
        return 0.0
    mats = [rates[k] * (S @ dP[k] @ S) for k in names]
    worst = -np.inf
    for signs in itertools.product((1.0, -1.0), repeat=len(mats) - 1):
        M = mats[0] + sum(s * m for s, m in zip(signs, mats[1:]))
        ev = np.linalg.eigvalsh(0.5 * (M + M.T))
        worst = max(worst, abs(ev[0]), abs(ev[-1]))          # +-signs of the first term: both ends
    return float(worst)


def envelope_certificate(family, grid: dict, *, rates: dict | None = None) -> DesignReport:
    """Certify a family of designs over the envelope ``grid`` (module text).

    Parameters
    ----------
    family : object with ``plant_at(**point)`` and ``at(**point)``
        E.g. a forklift :class:`~forklift_ftc.forklift.schedule.ScheduledDesign`.
    grid : dict of str -> sequence of float
        Check values per channel (the family's keywords), strictly increasing; the check points
        are their product.  A lattice finer than the schedule's grid checks between its points.
    rates : dict of str -> float, optional
        Largest ``|dp_k/dt|`` per channel [unit/s] (e.g. ``OperatingProfile.max_rates()``);
        channels left out do not vary.  Without it, condition 3 is not checked (the per-channel
        certified rates are still reported).

    Returns
    -------
    DesignReport
        Checks 1-3; quantities: ``points`` (the number of check points), ``failures`` (failed
        check name -> number of points; the first points are in the check's detail), ``fallbacks`` (points whose design fell back: a note), ``off_model``
        (points whose designs' model is not the truth there), ``loop_max_re``,
        ``loop_radius``, ``certified_rates`` (per channel), ``rate_ratio`` (the worst kappa)
        and ``worst_rate_point``.

    Raises
    ------
    ParameterError
        A bad grid, or rates for channels the grid does not have / negative rates.
    ArgumentTypeError
        A family without ``plant_at`` and ``at``.
    """
    family = memoised(family)
    if not isinstance(grid, dict) or not grid:
        raise ArgumentTypeError(f"grid must be a non-empty dict of channel -> check values, got {type(grid).__name__}")
    axes = {k: _grid(k, v) for k, v in grid.items()}
    if rates is not None:
        if not isinstance(rates, dict):
            raise ArgumentTypeError(f"rates must be a dict of channel -> max |dp/dt|, got {type(rates).__name__}")
        extra = sorted(set(rates) - set(axes))
        if extra:
            raise ParameterError(f"rates name channels {extra} that the check grid does not have ({sorted(axes)})")
        for k, r in rates.items():
            if not (np.isfinite(r) and r >= 0.0):
                raise ParameterError(f"rates[{k!r}] must be a finite rate >= 0, got {r!r}")
        rates = {k: float(r) for k, r in rates.items()}
    names = list(axes)
    span = {k: (axes[k][-1] - axes[k][0]) for k in names}

    failures, fallbacks, off_model = {}, [], []
    loop_re, loop_rad = -np.inf, 0.0
    worst_loop = None
    dPs, Qs = {}, {}
    cert_rate = {k: np.inf for k in names}
    points = [dict(zip(names, vals)) for vals in itertools.product(*(axes[k] for k in names))]
    for pt in points:
        d = family.at(**pt)
        key = tuple(pt[k] for k in names)
        reps = [d.observer.report] + ([d.controller.report] if d.controller is not None else [])
        bad = [c.name for r in reps for c in r.checks if not c.passed]
        if bad:
            failures[key] = bad
        truth = family.plant_at(**pt)
        if getattr(d, "note", ""):
            fallbacks.append(key)
        if not (np.array_equal(d.plant.A, truth.A) and np.array_equal(d.plant.B, truth.B)):
            off_model.append(key)
        if d.controller is not None:
            na = d.plant.n_states + d.plant.n_sensors
            Fc = loop_matrix(d.plant, d.observer, d.controller, dt=0.0, truth=truth)
            Fd = loop_matrix(d.plant, d.observer, d.controller, truth=truth)
            re = float(np.max(loop_eigenvalues(Fc, na).real))
            rad = float(np.max(np.abs(loop_eigenvalues(Fd, na))))
            if re > loop_re:
                loop_re, worst_loop = re, key
            loop_rad = max(loop_rad, rad)
        P, Q = _lyapunov_pair(d.observer)
        Qs[key] = Q
        S = _inv_sqrt(Q)
        dPs[key] = {}
        for k in names:
            if span[k] == 0.0 or len(axes[k]) == 1:
                dPs[key][k] = np.zeros_like(P)
                continue
            h = DIFF_STEP * span[k]
            lo, hi = max(pt[k] - h, axes[k][0]), min(pt[k] + h, axes[k][-1])
            Plo = _lyapunov_pair(family.at(**{**pt, k: lo}).observer)[0]
            Phi = _lyapunov_pair(family.at(**{**pt, k: hi}).observer)[0]
            dP = (Phi - Plo) / (hi - lo)
            dPs[key][k] = dP
            if S is not None:
                r = float(np.max(np.abs(np.linalg.eigvalsh(S @ (0.5 * (dP + dP.T)) @ S))))
                cert_rate[k] = min(cert_rate[k], 1.0 / r if r > 0 else np.inf)
            else:
                cert_rate[k] = 0.0
    checks = [
        Check("designs meet their contract at every check point", not failures,
              f"{len(failures)} of {len(points)} points fail", "every check of every design passes", "§6.2",
              "" if not failures else "failing points (p -> checks): " + "; ".join(
                  f"{k}: {', '.join(v)}" for k, v in list(failures.items())[:5])),
        Check("designs' model is the truth at every check point", not off_model,
              f"{len(off_model)} of {len(points)} points", "at(p).plant = plant_at(p)", "§6.2",
              "" if not off_model else f"at {off_model[:5]} the designs are another point's (the schedule fell "
              "back to the nearest grid design; fallback='point' designs at the point itself)"),
        Check("loop on the truth stable at every check point", loop_re < 0.0 and loop_rad < 1.0,
              {"max_re": loop_re, "radius": loop_rad}, "max Re eig < 0 and spectral radius < 1", "§5.8, §6.2",
              "" if loop_re < 0.0 and loop_rad < 1.0 else f"the worst loop is at {worst_loop}"),
    ]
    worst, worst_pt = None, None
    if rates is not None:
        r_use = {k: rates.get(k, 0.0) for k in names}
        worst, worst_pt = 0.0, None
        for key, dP in dPs.items():
            kap = rate_ratio(Qs[key], dP, r_use)
            if kap > worst:
                worst, worst_pt = kap, key
        checks.append(Check("observer's Lyapunov function decreases at the stated rates", worst < 1.0, worst,
                            "kappa = max lambda_max(Q^-1/2 dP/dt Q^-1/2) < 1", "§6.2",
                            "" if worst < 1.0 else f"at {worst_pt} the rates {r_use} are above what V = e^T P(p) e "
                            "certifies (certified per channel alone: " + ", ".join(
                                f"{k} {cert_rate[k]:.3g}/s" for k in names) + "); not a proof of instability"))
    return DesignReport(title=f"envelope certificate on {len(points)} check points",
                        checks=tuple(checks),
                        quantities={"points": len(points), "channels": names,
                                    "grid": {k: list(v) for k, v in axes.items()},
                                    "failures": {name: sum(name in v for v in failures.values())
                                                 for name in sorted({c for v in failures.values() for c in v})},
                                    "fallbacks": [list(k) for k in fallbacks],
                                    "off_model": [list(k) for k in off_model],
                                    "loop_max_re": loop_re, "loop_radius": loop_rad,
                                    "certified_rates": {k: float(v) for k, v in cert_rate.items()},
                                    "rates": rates, "rate_ratio": worst,
                                    "worst_rate_point": list(worst_pt) if worst_pt is not None else None})
