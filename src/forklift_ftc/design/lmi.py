"""Observer gain synthesis by LMI, Algorithm B (theory §4.3), and the A/B comparison.

The LMI of theory §4.3, Algorithm B, in the augmented coordinates of §3 (``N = n + p``)::

    find      P = P^T (N x N), Y (N x p), D (q x p), t
    minimise  t
    s.t.      P >= I
              P Ab + Ab^T P - Y Cb - Cb^T Y^T + 2 alpha P <= -eps I
              P Fb = Cb^T D^T
              [[t I, Y], [Y^T, t I]] >= 0            (i.e. ||Y|| <= t)

and ``L = P^-1 Y``.  With ``Ao = Ab - L Cb`` the second constraint reads
``Ao^T P + P Ao <= -2 alpha P - eps I``: P is a Lyapunov certificate of the error system with
decay rate alpha, and the equality makes ``e^T P Fb (f - nu) = (D e_y)^T (f - nu)`` computable
from the outputs (Edwards-Spurgeon).  Because ``P >= I``, ``||L|| <= ||Y|| <= t``.

The problem is solved with Clarabel (interior point); if Clarabel errors, returns no
solution, an inaccurate verdict, or a solution that fails the numerical contract check, it is
retried once with a stronger regularisation, then SCS is tried.  A clear ``infeasible`` / ``unbounded`` verdict is final.  Every returned
solution is verified numerically (:func:`lmi_contract`), independently of the solver status.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass

import numpy as np

from .._validate import as_float, as_matrix
from ..errors import ArgumentTypeError, DesignError, DimensionError, ParameterError
from .report import Check, DesignReport

#: Solvers tried in order (theory §4.3: an open solver; Clarabel, SCS as fallback).
LMI_SOLVERS = ("CLARABEL", "SCS")
#: Option sets tried per solver, in order.  Clarabel: its defaults, then (only if that attempt
#: errors or its answer fails the contract) a stronger static regularisation, which cures the
#: sporadic "Solver 'CLARABEL' failed" on these problems (the minimum of t is approached with
#: ||P|| -> large, which makes the KKT systems ill-conditioned).  SCS: tightened from its 1e-4
#: default so that the fallback answer usually passes the contract check.
SOLVER_OPTIONS = {"CLARABEL": ({}, {"static_regularization_constant": 1e-7}),
                  "SCS": ({"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iters": 20000},)}
#: Statuses whose (primal) answer is taken and then verified.
SOLVED = ("optimal", "optimal_inaccurate")
#: Statuses that are a final verdict (no fallback).
VERDICTS = ("infeasible", "unbounded")
#: Tolerances of the numerical contract check.
EQ_RTOL = 1e-6          # ||P Fb - Cb^T D^T|| <= EQ_RTOL * max(1, ||P||)
DECAY_RTOL = 1e-2       # max Re eig(Ab - L Cb) <= -alpha (1 - DECAY_RTOL)


@dataclass(frozen=True, eq=False)
class LMISolution:
    """A verified solution of the Algorithm-B LMI (theory §4.3).

    Attributes
    ----------
    L : ndarray (N, p)        observer gain ``P^-1 Y``
    P : ndarray (N, N)        symmetrised Lyapunov certificate
    Y : ndarray (N, p)        ``P L``
    D : ndarray (q, p)        switching matrix of ``P Fb = Cb^T D^T``
    t : float                 optimal bound ``||Y|| <= t``
    alpha, eps : float        requested decay rate [1/s] and strictness margin
    solver : str              the solver whose answer was taken
    status : str              its cvxpy status (``optimal`` or ``optimal_inaccurate``)
    solve_time : float        solver-reported solve time [s] (NaN if not reported)
    wall_time : float         wall time of all attempts including problem set-up [s]
    attempts : tuple of (solver [with retry options], outcome) pairs, in order
    contract : dict           the measured contract quantities (see :func:`lmi_contract`)
    """

    L: np.ndarray
    P: np.ndarray
    Y: np.ndarray
    D: np.ndarray
    t: float
    alpha: float
    eps: float
    solver: str
    status: str
    solve_time: float
    wall_time: float
    attempts: tuple
    contract: dict


def lmi_contract(Ab: np.ndarray, Fb: np.ndarray, Cb: np.ndarray, P: np.ndarray, L: np.ndarray, D: np.ndarray,
                 alpha: float) -> tuple[dict, list[str]]:
    """Measure the contract of an Algorithm-B solution and list what fails.

    Parameters
    ----------
    Ab : (N, N), Fb : (N, q), Cb : (p, N)
        Augmented system (§3).
    P : (N, N)
        Certificate (symmetric).
    L : (N, p)
        Observer gain.
    D : (q, p)
        Switching matrix.
    alpha : float
        Requested decay rate [1/s].

    Returns
    -------
    values : dict
        ``eq_residual`` (||P Fb - Cb^T D^T||), ``norm_P``, ``lambda_min_P``, ``lambda_min_Q``
        (of ``Q = -(Ao^T P + P Ao)``, ``Ao = Ab - L Cb``), ``max_re_eig`` (of Ao),
        ``certified_decay`` (largest a with ``Ao^T P + P Ao + 2 a P <= 0``), ``poles`` (eig Ao).
    failures : list of str
        One line per violated condition (empty when the contract holds).
    """
    Ao = Ab - L @ Cb
    norm_P = float(np.linalg.norm(P, 2))
    eq_res = float(np.linalg.norm(P @ Fb - Cb.T @ D.T))
    lam_P = np.linalg.eigvalsh(P)
    lam_min_P = float(lam_P.min())
    M = Ao.T @ P + P @ Ao
    M = 0.5 * (M + M.T)
    lam_min_Q = float(-np.linalg.eigvalsh(M).max())
    poles = np.linalg.eigvals(Ao)
    max_re = float(poles.real.max())
    if lam_min_P > 0:
        # a_cert = -lambda_max(P^-1/2 M P^-1/2) / 2
        Pi = np.linalg.cholesky(P)
        Wm = np.linalg.solve(Pi, np.linalg.solve(Pi, M).T)
        certified = float(-np.linalg.eigvalsh(0.5 * (Wm + Wm.T)).max() / 2)
    else:
        certified = float("nan")
    values = {"eq_residual": eq_res, "norm_P": norm_P, "lambda_min_P": lam_min_P, "lambda_min_Q": lam_min_Q,
              "max_re_eig": max_re, "certified_decay": certified, "poles": poles}
    failures = []
    if not np.all(np.isfinite(P)) or not np.all(np.isfinite(L)):
        failures.append("the solution holds non-finite numbers")
        return values, failures
    if eq_res > EQ_RTOL * max(1.0, norm_P):
        failures.append(f"P Fb = Cb^T D^T misses by {eq_res:.3g} > {EQ_RTOL:g} ||P|| = {EQ_RTOL * norm_P:.3g}")
    if lam_min_P <= 0:
        failures.append(f"P is not positive definite (lambda_min(P) = {lam_min_P:.3g})")
    if lam_min_Q <= 0:
        failures.append(f"Lyapunov inequality fails: lambda_min(Q) = {lam_min_Q:.3g} <= 0")
    if max_re > -alpha * (1.0 - DECAY_RTOL):
        failures.append(f"decay rate missed: max Re eig(Ab - L Cb) = {max_re:.4g} > -alpha = {-alpha:.4g} "
                        f"(tolerance {DECAY_RTOL:.0%})")
    return values, failures


_CAPTURE_LOCK = threading.Lock()


def _flush_c_stdio() -> None:
    """Flush the C library's buffered streams (where a solver's ``printf`` waits), where ctypes
    can reach the C library."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):
        pass


@contextlib.contextmanager
def solver_output():
    """Capture what is written to the process's standard output (file descriptor 1) meanwhile.

    SCS's C code prints lines such as ``Failure:error in project_cones`` to the standard output
    whatever ``verbose`` says; printed there they would corrupt the CLI's JSON and CSV output.
    Yields a list that receives the captured text (one string) when the block ends, so that the
    caller records it (:func:`solve_verified` puts it in the attempt's outcome).  Where file
    descriptor 1 cannot be duplicated (no standard output) nothing is captured.  Captures are
    serialised (a process has one descriptor 1)."""
    out: list = []
    with _CAPTURE_LOCK:
        try:
            sys.stdout.flush()
        except (AttributeError, ValueError, OSError):
            pass
        _flush_c_stdio()
        try:
            saved = os.dup(1)
        except OSError:
            yield out
            return
        try:
            with tempfile.TemporaryFile() as tmp:
                os.dup2(tmp.fileno(), 1)
                try:
                    yield out
                finally:
                    _flush_c_stdio()
                    os.dup2(saved, 1)
                    tmp.seek(0)
                    out.append(tmp.read().decode("utf-8", "replace"))
        finally:
            os.close(saved)


def _solve_once(problem, solver: str, options: dict) -> str:
    """Solve ``problem`` with one solver and option set (module-level so tests can replace it);
    returns what the solver printed to the standard output (:func:`solver_output`), "" if nothing."""
    with warnings.catch_warnings(), solver_output() as printed:
        warnings.simplefilter("ignore")          # "Solution may be inaccurate": the status says it
        problem.solve(solver=solver, **options)
    return "".join(printed).strip()


@dataclass(frozen=True)
class SolveOutcome:
    """What :func:`solve_verified` got: ``result`` (the accepted answer, None when none was), the
    solver and cvxpy status of the last attempt, its solver-reported solve time [s] (NaN if not
    reported) and every attempt as (solver [with retry options], outcome) pairs, in order."""

    result: object
    solver: str
    status: str
    solve_time: float
    attempts: tuple


def check_solvers(solvers) -> tuple:
    """``solvers`` (a name or a sequence of cvxpy solver names) validated and upper-cased."""
    import cvxpy as cp

    if isinstance(solvers, str):
        solvers = (solvers,)
    solvers = tuple(solvers)
    if not solvers:
        raise ParameterError("solvers must name at least one cvxpy solver, got an empty sequence")
    installed = set(cp.installed_solvers())
    for s in solvers:
        if not isinstance(s, str):
            raise ArgumentTypeError(f"solvers must hold solver names (str), got {type(s).__name__}")
        if s.upper() not in installed:
            raise ParameterError(f"solver {s!r} is not installed; expected one of {sorted(installed)}")
    return tuple(s.upper() for s in solvers)


def solve_verified(problem, accept, solvers=LMI_SOLVERS) -> SolveOutcome:
    """Solve a cvxpy ``problem`` with each solver and option set of :data:`SOLVER_OPTIONS` in
    turn until one answer is accepted (the project's one LMI solver path: Clarabel, its
    regularised retry, then SCS; a clear ``infeasible`` / ``unbounded`` verdict is final).

    ``accept(status)`` is called after a solve with status ``optimal`` / ``optimal_inaccurate``;
    it reads the variables, verifies the answer numerically and returns ``(result, reason,
    contract_failed)``: ``result`` not None accepts it; else ``reason`` (e.g. "optimal but the
    answer fails the contract: ...") is recorded and the next attempt runs.
    """
    import cvxpy as cp

    solvers = check_solvers(solvers)
    attempts: list[tuple[str, str]] = []
    last_status, last_solver = "not solved", ""
    runs = [(s, o, k) for s in solvers for k, o in enumerate(SOLVER_OPTIONS.get(s, ({},)))]
    for solver, options, k in runs:
        last_solver = solver
        label = solver if k == 0 else f"{solver} (retry with {', '.join(f'{a}={b:g}' for a, b in options.items())})"
        try:
            printed = _solve_once(problem, solver, options)
        except cp.error.SolverError as exc:
            last_status = "solver_error"
            attempts.append((label, f"solver_error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"))
            continue
        if printed:                              # the solver's own words, kept in the attempt's label
            label = f"{label} [printed: {' / '.join(ln.strip() for ln in printed.splitlines() if ln.strip())}]"
        status = str(problem.status)
        last_status = status
        if status in VERDICTS:
            attempts.append((label, status))
            break
        if status not in SOLVED:
            attempts.append((label, f"{status}: no usable solution"))
            continue
        result, reason, contract_failed = accept(status)
        if result is None:
            attempts.append((label, reason))
            if contract_failed:
                last_status = f"{status} (contract fails)"
            continue
        attempts.append((label, status))
        st = getattr(problem, "solver_stats", None)
        solve_time = float(st.solve_time) if st is not None and st.solve_time is not None else float("nan")
        return SolveOutcome(result, solver, status, solve_time, tuple(attempts))
    return SolveOutcome(None, last_solver, last_status, float("nan"), tuple(attempts))


def solve_observer_lmi(Ab, Fb, Cb, *, alpha: float, eps: float = 1e-6, solvers=LMI_SOLVERS,
                       zeros=None) -> LMISolution:
    """Solve the Algorithm-B LMI (theory §4.3) and verify the answer.

    Parameters
    ----------
    Ab : array_like (N, N)
        Augmented state matrix.
    Fb : array_like (N, q)
        Augmented fault matrix.
    Cb : array_like (p, N)
        Augmented output matrix.
    alpha : float
        Requested decay rate of the estimation error [1/s], > 0.
    eps : float
        Strictness margin of the Lyapunov LMI, > 0.
    solvers : sequence of str
        cvxpy solver names tried in order (default Clarabel, then SCS); each with the option
        sets of ``SOLVER_OPTIONS`` in turn (Clarabel: defaults, then a regularised retry).
    zeros : array_like of complex, optional
        Invariant zeros of ``(Ab, Fb, Cb)``; used only to explain an infeasible ``alpha``
        (a zero at ``z`` is an eigenvalue of ``Ab - L Cb`` for every admissible L, so
        ``alpha < -Re z`` is necessary).

    Returns
    -------
    LMISolution

    Raises
    ------
    DesignError
        ``condition = "LMI feasibility"`` when no solver returns a solution that meets the
        contract (infeasible, unbounded, solver failure, or an answer that fails the numerical
        check); ``details`` holds ``status`` (the last solver's verdict), ``solver``,
        ``attempts`` and ``alpha``.
    ParameterError, DimensionError
        On invalid arguments.
    """
    import cvxpy as cp

    alpha = as_float("alpha", alpha, low=0.0, low_open=True)
    eps = as_float("eps", eps, low=0.0, low_open=True)
    Ab = as_matrix("Ab", Ab)
    N = Ab.shape[0]
    if Ab.shape != (N, N):
        raise DimensionError(f"Ab has shape {Ab.shape}, expected a square (N, N) matrix")
    Fb = as_matrix("Fb", Fb, shape=(N, None))
    Cb = as_matrix("Cb", Cb, shape=(None, N))
    p, q = Cb.shape[0], Fb.shape[1]
    solvers = check_solvers(solvers)

    t_start = time.perf_counter()
    P = cp.Variable((N, N), symmetric=True)
    Y = cp.Variable((N, p))
    D = cp.Variable((q, p))
    t = cp.Variable()
    M = P @ Ab + Ab.T @ P - Y @ Cb - Cb.T @ Y.T + 2 * alpha * P
    constraints = [P >> np.eye(N),
                   0.5 * (M + M.T) << -eps * np.eye(N),
                   P @ Fb == Cb.T @ D.T,
                   cp.bmat([[t * np.eye(N), Y], [Y.T, t * np.eye(p)]]) >> 0]
    problem = cp.Problem(cp.Minimize(t), constraints)

    def accept(status):
        if P.value is None or Y.value is None or D.value is None:
            return None, f"{status}: no usable solution", False
        Pv = 0.5 * (P.value + P.value.T)
        try:
            Lv = np.linalg.solve(Pv, Y.value)
        except np.linalg.LinAlgError:
            return None, f"{status} but P is singular", False
        values, failures = lmi_contract(Ab, Fb, Cb, Pv, Lv, D.value, alpha)
        if failures:
            return None, f"{status} but the answer fails the contract: {'; '.join(failures)}", True
        return (Pv, Lv, values), "", False

    out = solve_verified(problem, accept, solvers)
    if out.result is not None:
        Pv, Lv, values = out.result
        Dv = np.array(D.value, dtype=float)
        Yv = np.array(Y.value, dtype=float)
        for arr in (Lv, Pv, Yv, Dv):
            arr.setflags(write=False)
        return LMISolution(L=Lv, P=Pv, Y=Yv, D=Dv, t=float(t.value), alpha=alpha, eps=eps, solver=out.solver,
                           status=out.status, solve_time=out.solve_time, wall_time=time.perf_counter() - t_start,
                           attempts=out.attempts, contract=values)
    attempts, last_status, last_solver = list(out.attempts), out.status, out.solver

    raise DesignError(_infeasible_message(alpha, attempts, zeros), condition="LMI feasibility",
                      details={"status": last_status, "solver": last_solver, "attempts": list(attempts),
                               "alpha": alpha})


def _infeasible_message(alpha: float, attempts, zeros) -> str:
    verdicts = "; ".join(f"{s}: {o}" for s, o in attempts)
    msg = (f"observer design (Algorithm B): the LMI of theory §4.3 has no verified solution for "
           f"alpha = {alpha:g} (solver verdicts -- {verdicts}). ")
    zeros = np.asarray([] if zeros is None else zeros, dtype=complex)
    if zeros.size and np.all(zeros.real < 0) and alpha >= -zeros.real.max():
        bound = -zeros.real.max()
        msg += (f"alpha is too large: the invariant zero(s) {np.round(zeros, 4).tolist()} of (Ab, Fb, Cb) are "
                f"eigenvalues of Ab - L Cb for every admissible L, so the decay rate must be < {bound:.4g}; "
                f"choose alpha < {bound:.4g}.")
    else:
        msg += ("alpha is probably too large: the gain needed grows very fast with alpha (on the printed model "
                "||L|| = 2.4 / 3.8 / 57 for alpha = 1 / 2 / 3) until the solver fails; choose a smaller alpha, "
                "or use Algorithm A (method='A').")
    return msg


def compare_observer_designs(plant, monitored, *, dt: float, alpha: float = 2.0, **options) -> DesignReport:
    """Design the observer by Algorithm A and by Algorithm B and report them side by side.

    Parameters
    ----------
    plant : LinearPlant
        Nominal plant (n states, p sensors).
    monitored : sequence of str or int
        Monitored sensors (S).
    dt : float
        Step the loop gain of both designs is checked for [s].
    alpha : float
        Decay rate of Algorithm B [1/s].
    **options
        Further keyword options of :func:`~forklift_ftc.design.observer.design_observer`, passed
        to both designs (``poles`` and ``kappa`` only affect A); ``method`` is not allowed.

    Returns
    -------
    DesignReport
        One check per algorithm ("designed and all checks pass"), and quantities per algorithm
        ``"A.<name>"`` / ``"B.<name>"``: ``slowest_pole`` (achieved pole with the largest real
        part), ``achieved_poles`` (eig(Ab - L Cb), sorted), ``norm_L``, ``lambda_min_Q`` (of
        ``Q = -((Ab-LCb)^T P + P (Ab-LCb))``, which scales with P), ``lambda_min_Q_over_norm_P``
        (scale-free), ``loop_gain_g``, ``kappa`` (B: kappa_eff); for B also ``solver``, ``solver_status``, ``solve_time_s``;
        plus ``table``, a plain-text side-by-side summary.  A design that raises
        :class:`DesignError` appears as a failed check naming its condition.
    """
    from .observer import design_observer

    if "method" in options:
        raise ParameterError(f"compare_observer_designs designs both methods; do not pass method "
                             f"(got method={options['method']!r})")
    alpha = as_float("alpha", alpha, low=0.0, low_open=True)
    checks, quantities, designs = [], {}, {}
    for method in ("A", "B"):
        label = "Algorithm A (constructive)" if method == "A" else f"Algorithm B (LMI, alpha = {alpha:g})"
        try:
            obs = design_observer(plant, monitored, dt=dt, method=method, alpha=alpha, **options)
        except DesignError as exc:
            checks.append(Check(f"{label} designed", False, exc.condition, "design succeeds with every check",
                                "§4.3", str(exc)))
            continue
        designs[method] = obs
        checks.append(Check(f"{label} designed", obs.report.passed, f"{len(obs.report.checks)} checks pass",
                            "design succeeds with every check", "§4.3"))
        q = obs.report.quantities
        poles = np.sort_complex(np.asarray(q["achieved_poles"], dtype=complex))
        slowest = poles[np.argmax(poles.real)]
        quantities[f"{method}.slowest_pole"] = complex(slowest) if slowest.imag != 0 else float(slowest.real)
        quantities[f"{method}.achieved_poles"] = poles
        quantities[f"{method}.norm_L"] = float(q["norm_L"])
        quantities[f"{method}.lambda_min_Q"] = float(q["lambda_min_Q"])
        # lambda_min(Q) depends on the scale of P (A: P2 = I/(2 kappa); B: P >= I); this ratio does not
        quantities[f"{method}.lambda_min_Q_over_norm_P"] = float(q["lambda_min_Q"]) / float(np.linalg.norm(obs.P, 2))
        quantities[f"{method}.loop_gain_g"] = float(q["loop_gain_g"])
        quantities[f"{method}.kappa"] = float(obs.kappa)
        if method == "B":
            quantities["B.solver"] = q["solver"]
            quantities["B.solver_status"] = q["solver_status"]
            quantities["B.solve_time_s"] = float(q["solve_time_s"])
    quantities["table"] = _comparison_table(quantities, alpha)
    names = [plant.sensor_names[i] for i in next(iter(designs.values())).monitored] if designs else list(monitored)
    return DesignReport(title=f"Observer comparison, Algorithm A vs B (alpha = {alpha:g}) for {plant.name}, "
                              f"monitored {names}",
                        checks=tuple(checks), quantities=quantities)


def _comparison_table(qd: dict, alpha: float) -> str:
    rows = [("slowest pole", "slowest_pole", "{:.4g}"), ("||L||", "norm_L", "{:.4g}"),
            ("lambda_min(Q)", "lambda_min_Q", "{:.3g}"), ("lam_min(Q)/||P||", "lambda_min_Q_over_norm_P", "{:.3g}"),
            ("loop gain g", "loop_gain_g", "{:.4g}"),
            ("kappa (eff.)", "kappa", "{:.4g}")]
    lines = [f"\n    {'quantity':<16}{'A':>18}{'B (alpha=' + format(alpha, 'g') + ')':>22}"]
    for label, key, fmt in rows:
        cells = []
        for m in ("A", "B"):
            v = qd.get(f"{m}.{key}")
            cells.append("failed" if v is None else fmt.format(v))
        lines.append(f"    {label:<16}{cells[0]:>18}{cells[1]:>22}")
    return "\n".join(lines)
