"""Design defaults sized to the plant, named design presets, and state balancing (theory §4.7, §5.7).

When the user leaves the observer poles, the filter bandwidth ``a_f``, ``kappa`` or the
controller's reference / error poles unset (``None`` in
:class:`~forklift_ftc.design.options.ObserverOptions` / ``ControllerOptions``), they come from

* the plant's **named preset**, if it carries one (``LinearPlant.design_preset``, registered by
  the package that builds the plant with :func:`register_design_preset`; the forklift and paper
  builders set ``"forklift"``, the tuned values of theory §4.3 and §5.5), or
* the **rule** below, from the plant's own dynamics and the sample time, for any n, m, p.

The rule (theory §4.7 and §5.7).  ``omega_p = max |eig(A)|`` is the plant's fastest natural
frequency [rad/s] (1 rad/s where every eigenvalue is 0: an integrator chain has no time scale of
its own).  It is invariant under a change of state units, as everything below is.

Observer (Algorithm A)::

    omega_o = min(3 omega_p, omega_cap(dt))
    Lambda_o = spread(omega_o, n)          (n distinct poles, real parts about -omega_o; see spread)
    a_f      = omega_o                     (the filter passes what the observer must follow)
    kappa    = 5 omega_o                   (the filtered-output error settles 5x faster than the state error)

``omega_cap(dt) = min(0.04 / dt, 1.8 delta / (dt (1 + 5 delta / rho_ref)) / rho_ref)`` with
``rho_ref = max(1, rho_min)``: the fastest observer eigenvalue (``kappa``) takes at most 0.2 of
the sample rate, and the injection keeps ``rho_max >= rho_ref`` at the loop gain ``g = 1.8`` of
§4.4 (so ``g <= 2`` always holds at ``rho_min``).  If the sampled error system
``I + dt (Ab_e - L Cb)`` is still unstable at ``dt`` (fast lightly damped modes), ``omega_o`` is
halved, up to 8 times, and the report says so; where none holds, Algorithm A designs on the sampled
model ``(A_e, B_e, C)`` the kernel integrates (``design.observer._sampled_model_design``; report
``observer_model = "zoh"``); where that fails too because the sample time capped ``omega_o`` below
``3 omega_p``, the refusal names the first of ``dt/2, dt/4, ...`` at which the rule's observer holds.  Where the poles are given explicitly
(Algorithm A) and ``a_f`` / ``kappa`` are not, these keep the fixed 10 rad/s and 50 1/s
(:data:`LEGACY_OBSERVER`) that pole-tuned designs were made with.  Three times the plant's speed keeps the
observer faster than the loop (below).

Controller::

    reference poles = spread(omega_p, n)
    error poles     = 2 x reference poles
    surface Ss      = pinv(B)              (Ss B = I: tau, kappa_th, ... are in the input's units)
    tracked states  = the first m

The reference model is as fast as the plant's fastest mode: unstable modes are mirrored and slow
ones sped up to it, no mode is made faster than it needs; the tracking error settles twice as
fast, and the observer (3 omega_p) is faster again.  Given the sample time ``dt``,
``design_controller`` caps ``omega_p`` at ``omega_c = 0.04 / (3 dt)``, so the fastest error pole (radius
``3 omega_c``) stays at the observer's cap of 0.04 of the sample rate.

Balancing (:func:`balance`): a diagonal state scaling by powers of two (exact in floating point)
that equalises the row and column norms of ``[[A, B], [C, 0]]`` state by state (Osborne's
iteration restricted to the states); the designs run on the balanced plant where the plant is
badly scaled and map their gains back.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError

#: Named design presets a plant can carry (``LinearPlant.design_preset``): the values taken for
#: the options left ``None``.  Packages on top of the core register theirs with
#: :func:`register_design_preset` (the forklift's ``"forklift"``: :mod:`forklift_ftc.forklift.model`).
DESIGN_PRESETS: dict = {}


def register_design_preset(name: str, *, observer: dict, controller: dict) -> None:
    """Register the values a plant with ``design_preset=name`` gets for the options left None.

    Parameters
    ----------
    name : str
    observer : dict
        Values of the :data:`OBSERVER_DERIVED` options (``a_f``, ``poles``, ``kappa``).
    controller : dict
        Values of the :data:`CONTROLLER_DERIVED` options (``reference_poles``, ``error_poles``,
        ``Ss``, ``tracked``).
    """
    if not isinstance(name, str) or not name:
        raise ParameterError(f"a design preset needs a non-empty name, got {name!r}")
    bad = sorted(set(observer) - set(OBSERVER_DERIVED)) + sorted(set(controller) - set(CONTROLLER_DERIVED))
    if bad:
        raise ParameterError(f"design preset {name!r}: {bad} are not preset options; known: "
                             f"{list(OBSERVER_DERIVED) + list(CONTROLLER_DERIVED)}")
    DESIGN_PRESETS[name] = {"observer": dict(observer), "controller": dict(controller)}

#: ``a_f`` and ``kappa`` where the user gives Algorithm A's poles but not these (the fixed values
#: every pole-tuned design was made with before defaults were sized to the plant).
LEGACY_OBSERVER = {"a_f": 10.0, "kappa": 50.0}

#: Observer options sized to the plant when left None; controller likewise.
OBSERVER_DERIVED = ("a_f", "poles", "kappa")
CONTROLLER_DERIVED = ("reference_poles", "error_poles", "Ss", "tracked")


def preset_values(plant, part: str) -> dict:
    """The preset's values for ``part`` ("observer" or "controller"), or {} if the plant has none."""
    name = getattr(plant, "design_preset", None)
    if name is None:
        return {}
    if name not in DESIGN_PRESETS:
        raise ParameterError(f"plant {plant.name!r} names the unknown design preset {name!r}; "
                             f"known: {sorted(DESIGN_PRESETS)}")
    return dict(DESIGN_PRESETS[name][part])


def plant_frequency(A) -> tuple[float, str]:
    """``omega_p = max |eig(A)|`` [rad/s] and a sentence saying where it came from."""
    ev = np.linalg.eigvals(np.asarray(A, dtype=float))
    w = float(np.abs(ev).max()) if ev.size else 0.0
    if not np.isfinite(w) or w <= 1e-9:                                      # nilpotent A
        return 1.0, "every eigenvalue of A is 0: omega_p = 1 rad/s (no time scale of its own)"
    return w, f"omega_p = max |eig(A)| = {w:.4g} rad/s"


def spread(w: float, n: int) -> tuple:
    """n distinct poles of speed about ``w``: ``-w`` once if n is odd, and n // 2 conjugate pairs
    ``-r_i (cos t_i +/- j sin t_i)`` with radii ``r_i = w (1 + 0.5 i / k)`` and angles
    ``t_i = 45 deg i / k``, i = 1..k = n // 2 (damping >= 0.707, real parts between 1.06 w and
    1.1 w).  Spread in the plane, not on a line, so that a single input or a single healthy
    sensor places them with well-conditioned eigenvectors at any n."""
    w = float(w)
    out = [-w] if n % 2 else []
    k = n // 2
    for i in range(1, k + 1):
        r, t = w * (1.0 + 0.5 * i / k), np.pi / 4 * i / k
        out += [complex(-r * np.cos(t), r * np.sin(t)), complex(-r * np.cos(t), -r * np.sin(t))]
    return tuple(out)


def observer_cap(dt: float, delta: float, rho_min: float) -> float:
    """``omega_cap(dt)`` of the module text [rad/s]."""
    rho_ref = max(1.0, rho_min)
    return min(0.04 / dt, 1.8 * delta / (dt * (1.0 + 5.0 * delta / rho_ref)) / rho_ref)


def observer_candidates(plant, dt: float, *, delta: float, rho_min: float):
    """Yield ``(omega_o, why)`` for the observer rule: the first choice, then halvings (8)."""
    wp, why_p = plant_frequency(plant.A)
    cap = observer_cap(dt, delta, rho_min)
    w = min(3.0 * wp, cap)
    why = (f"{why_p}; omega_o = min(3 omega_p, omega_cap(dt = {dt:g} s) = {cap:.4g}) = {w:.4g} rad/s"
           + (" (capped by the sample time)" if cap < 3.0 * wp else ""))
    yield w, why
    for k in range(1, 9):
        yield w / 2 ** k, why + f"; halved {k} time(s) for a stable sampled error system at dt"


def observer_values(plant, w: float) -> dict:
    """The observer options of the rule for ``omega_o = w``."""
    return {"a_f": float(w), "poles": spread(w, plant.n_states), "kappa": 5.0 * float(w)}


def controller_values(plant, *, dt: float | None = None) -> tuple[dict, str]:
    """The controller options of the rule (poles, surface, tracked states), and why; ``dt`` [s]
    caps the poles' speed at ``omega_c = 0.04 / (3 dt)`` (module text)."""
    wp, why = plant_frequency(plant.A)
    if dt is not None and wp > 0.04 / (3.0 * dt):
        wp = 0.04 / (3.0 * dt)
        why += f"; capped by the sample time dt = {dt:g} s at omega_c = 0.04 / (3 dt) = {wp:.4g} rad/s"
    ref = spread(wp, plant.n_states)
    Ss = np.linalg.pinv(np.asarray(plant.B, dtype=float))
    return ({"reference_poles": ref, "error_poles": tuple(2.0 * r for r in ref), "Ss": Ss,
             "tracked": tuple(range(plant.n_inputs))},
            f"{why}; reference poles spread(omega_p, n), error poles twice those; surface Ss = pinv(B) "
            "(Ss B = I: the switching gains are in the input's units); tracked: the first m states")


# -------------------------------------------------------------------------------------------------
# balancing
# -------------------------------------------------------------------------------------------------

def balance(A, B, C, *, iterations: int = 40) -> np.ndarray:
    """Diagonal state scaling ``s`` (powers of two) with ``x_bal = diag(s) x`` well scaled.

    Osborne's iteration on ``M = [[A, B], [C, 0]]`` over the state indices only: ``s_i`` makes the
    norm of row i of ``[A, B]`` (without the diagonal) equal to that of column i of ``[A; C]``.
    The balanced plant is ``(S A S^-1, S B, C S^-1)``; its eigenvalues, transfer function and
    every design verdict are those of the original.  A state with an empty row or column keeps
    its scale.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    n = A.shape[0]
    s = np.ones(n)
    for _ in range(iterations):
        moved = False
        for i in range(n):
            Ab = A * s[:, None] / s[None, :]
            off = np.delete(Ab[i, :], i)
            r = float(np.linalg.norm(np.concatenate([off, B[i, :] * s[i]])))
            c = float(np.linalg.norm(np.concatenate([np.delete(Ab[:, i], i), C[:, i] / s[i]])))
            if r == 0.0 or c == 0.0:
                continue
            f = 2.0 ** np.round(0.5 * np.log2(c / r))
            if f != 1.0:
                s[i] *= f
                moved = True
        if not moved:
            break
    return s


def needs_balancing(s: np.ndarray, *, threshold: float = 2.0 ** 10) -> bool:
    """Whether some state is rescaled by more than ``threshold`` (a well-scaled plant is designed as given)."""
    return bool(max(s.max(), 1.0 / s.min()) > threshold)
