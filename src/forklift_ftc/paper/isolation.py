"""The isolation study of the paper's truck: joint, dedicated and generalised banks over S1-S3 (theory §4.6).

Every bank runs over the same recorded trajectory (the ``"noftc"`` controller, so that no
observer closes the loop) of the paper's scenario with the faults of a pattern.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from ..design.banks import LEVELS, design_bank
from ..errors import ArgumentTypeError, ParameterError
from ..sim.banks import run_bank
from ..sim.scenario import Scenario
from ..sim.simulate import simulate
from .scenarios import PAPER_SCENARIOS, paper_scenario

#: fault patterns of the isolation study on the forklift: name -> (description, Table-1 rows)
STUDY_PATTERNS = {
    "none": ("no fault", ()),
    "S1": ("gamma gain 0.3", ("S1",)),
    "S2": ("p stuck at 0.04", ("S2",)),
    "S3": ("delta intermittent bias", ("S3",)),
    "S1+S2": ("gamma gain + p stuck", ("S1", "S2")),
    "S2+S3": ("p stuck + delta bias", ("S2", "S3")),
    "S1+S3": ("gamma gain + delta bias", ("S1", "S3")),
    "S8": ("S1 + S2 + S3", ("S1", "S2", "S3")),
}

#: (scheme, flag level) columns of the default study
STUDY_SCHEMES = (("joint", "channel"), ("dedicated", "member"), ("generalised", "member"),
                 ("generalised", "channel"))


@dataclass(frozen=True, eq=False)
class IsolationStudy:
    """Result of :func:`isolation_study`.

    Attributes
    ----------
    rows : tuple of dict
        One per fault pattern: ``pattern``, ``description``, ``truth``, ``onset`` [s] and per
        column ``"<scheme>/<level>"`` a dict with ``decision``, ``status``, ``correct``,
        ``decision_time`` [s], ``first_correct`` [s] (first time the decision was right, NaN if
        never), ``latency`` [s after onset], ``pattern`` (final flags), ``explanations``,
        ``flag_times`` (per member) and ``max_abs_fhat`` (per member, per channel).
    columns : tuple of str
        ``"<scheme>/<level>"`` labels in order.
    banks : dict
        Scheme name -> ObserverBank.
    dt : float
    """

    rows: tuple
    columns: tuple
    banks: dict
    dt: float

    def to_dataframe(self):
        """A pandas DataFrame: one row per pattern, ``<column>:correct`` / ``:decision`` / ``:t`` columns."""
        import pandas as pd

        recs = []
        for r in self.rows:
            rec = {"pattern": r["pattern"], "truth": "+".join(r["truth"]) or "none"}
            for c in self.columns:
                e = r[c]
                rec[f"{c}:correct"] = e["correct"]
                rec[f"{c}:decision"] = _dname(e)
                rec[f"{c}:t"] = e["decision_time"]
            recs.append(rec)
        return pd.DataFrame(recs).set_index("pattern")

    def to_text(self) -> str:
        """The table: per pattern and column ``ok``/``NO``, the decision and its time [s]."""
        heads = ["pattern", "truth"] + list(self.columns)
        body = []
        for r in self.rows:
            line = [r["pattern"], "+".join(r["truth"]) or "none"]
            for c in self.columns:
                e = r[c]
                t = e["decision_time"]
                ts = "" if not np.isfinite(t) else f" @{t:.3f}"
                line.append(f"{'ok' if e['correct'] else 'NO'} {_dname(e)}{ts}")
            body.append(line)
        ws = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(heads)]
        out = ["  ".join(h.ljust(w) for h, w in zip(heads, ws))]
        out += ["  ".join(x.ljust(w) for x, w in zip(b, ws)) for b in body]
        return "\n".join(out)

    def __str__(self) -> str:
        return self.to_text()


def forklift_scenario(faults, *, dt: float, name: str = "bank", controller: str | None = "noftc") -> Scenario:
    """The paper scenario (printed A, dA/dB, theta, r = 0.1 rad on [2, 16)) with given faults.

    Parameters
    ----------
    faults : sequence of faults
    dt : float
        Euler step [s].
    name : str
    controller : {"noftc", None}
        ``"noftc"`` (closed loop without correction) or None (open loop).
    """
    if controller not in ("noftc", None):
        raise ParameterError(f"controller must be 'noftc' or None for a bank study (the trajectory must not "
                             f"depend on an observer), got {controller!r}")
    return paper_scenario("S1", dt=dt, controller=controller).replace(
        faults=tuple(faults), name=str(name), description=f"bank study: {name}")


def study_faults(pattern: str) -> tuple:
    """Faults of a :data:`STUDY_PATTERNS` entry (a combination of Table-1 rows)."""
    if pattern not in STUDY_PATTERNS:
        raise ParameterError(f"unknown study pattern {pattern!r}; known: {', '.join(STUDY_PATTERNS)}")
    out = ()
    for row in STUDY_PATTERNS[pattern][1]:
        out += PAPER_SCENARIOS[row][1]
    return out


def isolation_study(scenario_builder: Callable | None = None, schemes=STUDY_SCHEMES, patterns=None, *,
                    dt: float = 1e-3, candidates=("gamma", "p", "delta"), observer_options: dict | None = None,
                    t_end: float | None = None) -> IsolationStudy:
    """Which scheme isolates which fault pattern (decision vs truth, with decision times).

    Parameters
    ----------
    scenario_builder : callable, optional
        ``scenario_builder(faults, dt=dt, name=name) -> Scenario``; default
        :func:`forklift_scenario` (paper scenario, ``"noftc"`` controller).  Its controller must
        not use the observer (``"noftc"`` or open loop), so every bank sees the same trajectory.
    schemes : sequence
        Scheme names or ``(scheme, level)`` pairs (level default ``"channel"``).
    patterns : mapping name -> faults, or sequence of :data:`STUDY_PATTERNS` names, optional
        Default: every :data:`STUDY_PATTERNS` entry.
    dt : float
        Step [s] of the runs and the banks.
    candidates : sequence of sensor names
    observer_options : dict, optional
        Options of :func:`design_observer` for every member.
    t_end : float, optional
        Decide on the flags latched up to this time (default: the horizon).

    Returns
    -------
    IsolationStudy

    Notes
    -----
    The banks are designed once, for the plant of the first pattern's scenario; every pattern
    is simulated once and all banks run over that same log.
    """
    builder = scenario_builder or forklift_scenario
    if not callable(builder):
        raise ArgumentTypeError(f"scenario_builder must be callable, got {type(builder).__name__}")
    if patterns is None:
        patterns = {k: study_faults(k) for k in STUDY_PATTERNS}
    elif not isinstance(patterns, Mapping):
        patterns = {k: study_faults(k) for k in patterns}
    cols = []
    for s in schemes:
        sch, lev = (s, "channel") if isinstance(s, str) else tuple(s)
        if lev not in LEVELS:
            raise ParameterError(f"level must be one of {LEVELS}, got {lev!r} for scheme {sch!r}")
        cols.append((sch, lev))
    opts = dict(observer_options or {})
    banks: dict = {}
    rows = []
    for name, faults in patterns.items():
        scn = builder(tuple(faults), dt=dt, name=name)
        if not isinstance(scn, Scenario):
            raise ArgumentTypeError(f"scenario_builder must return a Scenario, got {type(scn).__name__}")
        if scn.controller not in ("noftc", None):
            raise ParameterError(f"scenario {name!r} uses controller {scn.controller!r}; a bank study needs "
                                 "'noftc' or open loop (None) so that all members see the same trajectory")
        for sch, _ in cols:
            if sch not in banks:
                banks[sch] = design_bank(scn.plant, candidates, scheme=sch, dt=dt, **opts)
        res = simulate(scn)
        if res.status != "ok":
            raise ParameterError(f"the run of pattern {name!r} diverged; the study needs a bounded trajectory")
        wins = [w for w in scn.fault_windows() if scn.plant.sensor_names[w[0]] in banks[cols[0][0]].candidates]
        onset = min((w[1] for w in wins), default=math.nan)
        row = {"pattern": name, "description": STUDY_PATTERNS.get(name, ("", ()))[0], "onset": onset}
        for sch, lev in cols:
            br = run_bank(banks[sch], res, level=lev, t_end=t_end)
            row["truth"] = br.truth
            row[f"{sch}/{lev}"] = {"decision": br.decision, "status": br.status, "correct": br.correct,
                                   "decision_time": br.decision_time,
                                   "first_correct": br.first_time(br.truth) if br.truth else math.nan,
                                   "latency": br.decision_time - onset if np.isfinite(onset) else math.nan,
                                   "pattern": br.pattern, "explanations": br.explanations,
                                   "flag_times": br.flag_times,
                                   "max_abs_fhat": tuple(None if d is None else np.nanmax(np.abs(d.f_hat), axis=0)
                                                         for d in br.diagnoses)}
        rows.append(row)
    return IsolationStudy(rows=tuple(rows), columns=tuple(f"{s}/{lv}" for s, lv in cols), banks=banks, dt=dt)


def _dname(e) -> str:
    if e["decision"] is None:
        return e["status"]
    return "+".join(e["decision"]) or "none"
