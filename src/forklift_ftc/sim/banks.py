"""Run observer banks over recorded runs and compare their isolation (joint / DOS / GOS).

Every member of a bank is run over the *same* recorded measurements ``y`` and inputs ``u`` with
:func:`~forklift_ftc.sim.diagnose.diagnose`, so all members see one plant trajectory.  Use open
loop or the ``"noftc"`` controller for such runs: with FTC on, the trajectory would depend on the
observer that closed the loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .._validate import as_float
from ..design.banks import LEVELS, ObserverBank
from ..errors import ArgumentTypeError, DimensionError, ParameterError
from .diagnose import diagnose
from .scenario import Theta
from .simulate import SimResult

@dataclass(frozen=True, eq=False)
class BankRun:
    """A bank run over one log.

    Attributes
    ----------
    bank : ObserverBank
    level : {"channel", "member"}
        Flag level the decision used.
    diagnoses : tuple of (Diagnosis or None)
        One per member (None: the member does not exist).
    flag_times : tuple of ndarray
        Per member, the latch time of each channel [s] (NaN: never; all NaN for a failed member).
    pattern : tuple
        Final latched pattern (member level: one bool per member; channel level: one tuple per
        member; None for a failed member).
    explanations : list
        :meth:`ObserverBank.isolate` of the final pattern.
    decision : tuple of str or None
        Unique minimal explanation (None: ambiguous / unexplained).
    status : str
        ``"no fault"``, ``"isolated"``, ``"ambiguous"`` or ``"unexplained"``.
    decision_time : float
        Time [s] from which the final decision holds (the last flag latch that changed the
        decision); NaN when the decision is "no fault" from the start.
    history : tuple of (t, pattern, status, decision)
        Every change of the latched pattern.
    truth : tuple of str or None
        Faulty candidates of the run (from ``SimResult.f``), when known.
    """

    bank: ObserverBank
    level: str
    diagnoses: tuple
    flag_times: tuple
    pattern: tuple
    explanations: list
    decision: tuple | None
    status: str
    decision_time: float
    history: tuple
    truth: tuple | None

    @property
    def correct(self) -> bool | None:
        """Decision equals the truth (None when the truth is unknown)."""
        if self.truth is None:
            return None
        return self.decision is not None and tuple(self.decision) == tuple(self.truth)

    def first_time(self, decision) -> float:
        """First time [s] the decision equalled ``decision`` (a hypothesis), NaN if never.

        With latched flags a scheme may be right for a while before a late cross-flag makes it
        ambiguous (e.g. DOS on a gamma fault).
        """
        h = self.bank.hypothesis(decision)
        return next((t for t, _, _, dec in self.history if dec is not None and tuple(dec) == h), math.nan)

    @property
    def member_pattern(self) -> tuple:
        """Final pattern at member level (any channel fired; None for a failed member)."""
        return tuple(None if ft is None or not self.bank.members[i].exists else bool(np.isfinite(ft).any())
                     for i, ft in enumerate(self.flag_times))


def run_bank(bank: ObserverBank, result_or_log, *, level: str = "channel", theta: Theta | None = None,
             t0: float | None = None, truth=None, t_end: float | None = None) -> BankRun:
    """Run every member of a bank over a recorded run and isolate.

    Parameters
    ----------
    bank : ObserverBank
        Designed for the plant that produced the log, at the log's sample step.
    result_or_log : SimResult or mapping
        A :class:`SimResult` logged every step (``log_every = 1``), or a mapping with ``"y"``
        (K, p) measured sensors (NaN: dropout), ``"u"`` (K, m) inputs and optionally ``"theta"``
        (Theta), ``"t0"`` [s] and ``"truth"`` (faulty sensor names).
    level : {"channel", "member"}
        Flag level of the isolation logic.
    theta : Theta, optional
        Known output disturbance; default the scenario's (SimResult) or the mapping's.
    t0 : float, optional
        Time of the first sample [s] (default 0, or the SimResult's first time).
    truth : sequence of sensor names, optional
        Faulty candidates; default from ``SimResult.f`` (candidates with a nonzero fault).
    t_end : float, optional
        Decide on the flags latched up to this time [s] (default: end of the log).

    Returns
    -------
    BankRun
    """
    if not isinstance(bank, ObserverBank):
        raise ArgumentTypeError(f"bank must be an ObserverBank, got {type(bank).__name__}")
    if level not in LEVELS:
        raise ParameterError(f"level must be one of {LEVELS}, got {level!r}")
    y, u, theta, t0, truth = _log_arrays(bank, result_or_log, theta, t0, truth)
    # a simulated run: the members model the plant as its truth advanced; a log: exactly (ZOH)
    disc = result_or_log.scenario.discretisation if isinstance(result_or_log, SimResult) else "zoh"
    p = bank.plant.n_sensors
    if y.ndim != 2 or y.shape[1] != p:
        raise DimensionError(f"y has shape {y.shape}, expected (K, {p}) (sensors {list(bank.plant.sensor_names)})")
    if t_end is not None:
        t_end = as_float("t_end", t_end, low=0.0)
    diags, fts = [], []
    for m in bank.members:
        if not m.exists:
            diags.append(None)
            fts.append(np.full(len(m.channels), np.nan))
            continue
        d = diagnose(m.observer, y[:, list(m.sensor_indices)], u, theta=theta, t0=t0, discretisation=disc)
        diags.append(d)
        ft = np.asarray(d.flag_times, dtype=float).copy()
        if t_end is not None:
            ft[ft > t_end] = np.nan
        fts.append(ft)
    # every latch time changes the pattern; replay them in order
    events = sorted({float(t) for ft in fts for t in ft if np.isfinite(t)})

    def pattern_at(t):
        pat = []
        for m, ft in zip(bank.members, fts):
            if not m.exists:
                pat.append(None)
                continue
            fired = tuple(bool(np.isfinite(x) and x <= t) for x in ft)
            pat.append(fired if level == "channel" else any(fired))
        return tuple(pat)

    start = pattern_at(-math.inf)
    iso = bank.decide(start)
    history = [(float(t0), start, iso.status, iso.decision)]
    for t in events:
        pat = pattern_at(t)
        iso = bank.decide(pat)
        history.append((t, pat, iso.status, iso.decision))
    _, final_pat, final_status, final_dec = history[-1]
    # the final decision holds from the first entry of the trailing run with the same decision
    first = len(history) - 1
    while first > 0 and history[first - 1][2:] == (final_status, final_dec):
        first -= 1
    dec_time = history[first][0] if first > 0 else math.nan
    return BankRun(bank=bank, level=level, diagnoses=tuple(diags), flag_times=tuple(fts), pattern=final_pat,
                   explanations=bank.isolate(final_pat), decision=final_dec, status=final_status,
                   decision_time=dec_time, history=tuple(history), truth=truth)


def _log_arrays(bank, log, theta, t0, truth):
    if isinstance(log, SimResult):
        if log.log_every != 1:
            raise ParameterError(f"the SimResult must be logged every step (log_every = 1) to replay it, "
                                 f"got log_every = {log.log_every}")
        if not math.isclose(log.scenario.dt, bank.dt, rel_tol=1e-9):
            raise ParameterError(f"the bank was designed for dt = {bank.dt}, the run used dt = {log.scenario.dt}; "
                                 "design the bank for the run's dt")
        if log.scenario.plant.sensor_names != bank.plant.sensor_names:
            raise ParameterError(f"the run's sensors {list(log.scenario.plant.sensor_names)} differ from the "
                                 f"bank's {list(bank.plant.sensor_names)}")
        y, u = log.y, log.u
        theta = log.scenario.theta if theta is None else theta
        t0 = float(log.t[0]) if t0 is None else t0
        if truth is None:
            truth = _truth_from(bank, log)
    elif isinstance(log, Mapping):
        missing = [k for k in ("y", "u") if k not in log]
        if missing:
            raise ParameterError(f"the log mapping lacks {missing}; expected keys 'y' (K, p) and 'u' (K, m)")
        y, u = log["y"], log["u"]
        theta = log.get("theta") if theta is None else theta
        t0 = log.get("t0", 0.0) if t0 is None else t0
        truth = log.get("truth") if truth is None else truth
    else:
        raise ArgumentTypeError(f"result_or_log must be a SimResult or a mapping with 'y' and 'u', got "
                                f"{type(log).__name__}")
    try:
        y = np.asarray(y, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"y must be a numeric array: {exc}") from None
    t0 = 0.0 if t0 is None else as_float("t0", t0, low=0.0)
    if truth is not None:
        truth = bank.hypothesis(truth)
    return y, u, theta, t0, truth


def _truth_from(bank, res: SimResult) -> tuple:
    out = []
    for c in bank.candidates:
        f = res.f[:, bank.plant.sensor_index(c)]
        if np.isnan(f).any() or np.nanmax(np.abs(f)) > 0:
            out.append(c)
    return tuple(out)


# ------------------------------------------------------------------------------------------------
# isolation study
# ------------------------------------------------------------------------------------------------


from .._deprecated import renamed as _renamed  # noqa: E402  (old paths of the paper's isolation study)

__getattr__ = _renamed(__name__, {k: "forklift_ftc.paper.isolation" for k in (
    "STUDY_PATTERNS", "STUDY_SCHEMES", "IsolationStudy", "forklift_scenario", "study_faults", "isolation_study")})
