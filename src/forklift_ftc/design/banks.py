"""Observer banks for sensor-fault isolation: joint, dedicated (DOS) and generalised (GOS) schemes.

Every member of a bank is a joint adaptive SMO (:func:`~forklift_ftc.design.observer.design_observer`,
theory §4) designed for a chosen set of fault channels; the sensors without a fault channel are
*assumed healthy* by that member and carry the information it reconstructs the faults from.

=============  ==========================================  ======================================
scheme         member i                                    uses
=============  ==========================================  ======================================
joint          one member, channels = all candidates       every sensor
dedicated      channel = candidate i only                  every sensor (the other candidates
                                                           are assumed healthy)
generalised    channels = every candidate except i         every sensor except candidate i
=============  ==========================================  ======================================

Isolation logic
---------------
For a hypothesis ``H`` (a set of faulty candidate sensors) the *signature* gives, for every
member and fault channel ``c``, what its latched flag does (theory §4.6):

* ``1``: it must fire; ``0``: it must stay silent; ``None``: it may fire (magnitude dependent).

The structural table follows from the error dynamics of Algorithm A.  The reconstruction of
channel ``c`` is ``f_hat_c = f_c + G_c(s) f_H`` where ``f_H`` are the faults of the sensors the
member assumes healthy and ``G`` is the ideal-sliding transfer of :func:`fault_sensitivity`.
Algorithm A puts no injection of a monitored channel into the plant-state estimate (columns S of
the upper block of ``L`` are zero), so a fault on another *monitored* sensor never reaches
``f_hat_c``, while a fault on an *assumed-healthy* sensor biases the state estimate and through it
every channel (``G != 0``).  Hence

* joint and GOS: channel ``c`` fires iff ``c`` is in ``H`` (exact, ``G`` is structurally zero for
  the other candidates; GOS member i does not measure sensor i at all);
* DOS: member i fires if ``H = {i}``; for ``H`` with a candidate ``j != i`` (which member i
  assumes healthy) its flag is *magnitude dependent* (``None``), because ``f_hat_i`` is biased by
  ``G_ij f_j``.

The ``"nominal"`` table is the textbook one that ignores the cross-coupling of DOS (member i
fires iff ``i`` is in ``H``); for joint and GOS it equals the structural table.

An observed pattern is explained by every hypothesis whose signature it matches (``None``
matches both); :meth:`ObserverBank.decide` applies parsimony (the unique explanation of
minimal cardinality).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .._validate import as_float
from ..errors import ArgumentTypeError, DesignError, DimensionError, ParameterError
from ..models.plant import LinearPlant
from .augment import augment
from .checks import smo_existence_checks
from .observer import ObserverDesign, design_observer
from .options import ObserverOptions
from .report import Check, DesignReport

SCHEMES = ("joint", "dedicated", "generalised")
SIGNATURE_KINDS = ("structural", "nominal")
LEVELS = ("channel", "member")
#: returned by :meth:`ObserverBank.isolate` when no hypothesis fits the pattern
UNEXPLAINED = "unexplained"
#: default frequency grid [rad/s] of :func:`fault_sensitivity` (plus s = 0)
DEFAULT_OMEGAS = tuple(np.logspace(-2, 3, 61))
#: relative size below which a sensitivity counts as structurally zero
STRUCTURAL_TOL = 1e-7

_SCHEME_ALIASES = {"joint": "joint", "dedicated": "dedicated", "dos": "dedicated", "generalised": "generalised",
                   "generalized": "generalised", "gos": "generalised"}


# ------------------------------------------------------------------------------------------------
# sensitivity of a member's reconstruction to faults on its assumed-healthy sensors
# ------------------------------------------------------------------------------------------------

def fault_sensitivity(observer: ObserverDesign, *, omegas=DEFAULT_OMEGAS) -> tuple[np.ndarray, np.ndarray]:
    """Ideal-sliding transfer from a fault on each sensor to the reconstructed faults.

    With the sliding motion ``Dt e_y = 0`` enforced (equivalent injection), a fault ``f`` (p,)
    on the sensors enters the filtered-output error as ``Eb f`` with ``Eb = [0; a_f I_p]`` and

        E(s) = (sI - Ao)^-1 (Fb W + Eb f),  Dt Cb E = 0,  f_hat = -W + Wf Cb E

    (``Ao = Ab - L Cb``, ``W = -nu``).  The columns of the monitored sensors are the identity
    (exact reconstruction); the others give the bias a fault on an assumed-healthy sensor puts
    into ``f_hat``.

    Parameters
    ----------
    observer : ObserverDesign
        A designed member (q channels, p sensors).
    omegas : sequence of float
        Frequencies [rad/s] for the peak gain (s = 0 is always included).

    Returns
    -------
    dc : ndarray, shape (q, p)
        ``G(0)``: bias of ``f_hat`` per unit constant fault on each sensor.
    peak : ndarray, shape (q, p)
        ``max |G(j omega)|`` over ``{0} + omegas``.
    """
    if not isinstance(observer, ObserverDesign):
        raise ArgumentTypeError(f"observer must be an ObserverDesign, got {type(observer).__name__}")
    om = np.asarray(omegas, dtype=float).ravel()
    if om.size and (not np.all(np.isfinite(om)) or np.any(om < 0)):
        raise ParameterError(f"omegas must be finite and >= 0 [rad/s], got {om.tolist()}")
    aug = observer.aug
    n, p = observer.plant.n_states, observer.plant.n_sensors
    N = n + p
    Ao = aug.Ab - observer.L @ aug.Cb
    Eb = np.vstack([np.zeros((n, p)), aug.a_f * np.eye(p)])
    DC = observer.Dt @ aug.Cb

    def G(s):
        R = np.linalg.solve(s * np.eye(N) - Ao, np.hstack([aug.Fb, Eb]))
        RF, RE = R[:, :aug.Fb.shape[1]], R[:, aug.Fb.shape[1]:]
        W = -np.linalg.lstsq(DC @ RF, DC @ RE, rcond=None)[0]
        return -W + observer.Wf @ aug.Cb @ (RF @ W + RE)

    dc = np.real_if_close(G(0.0)).real
    peak = np.abs(dc)
    for w in om:
        peak = np.maximum(peak, np.abs(G(1j * w)))
    return dc, peak


# ------------------------------------------------------------------------------------------------
# bank data
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BankMember:
    """One observer of a bank.

    Attributes
    ----------
    name : str
        ``"joint"``, ``"DOS[gamma]"`` (channel gamma) or ``"GOS[-gamma]"`` (gamma left out).
    channels : tuple of str
        Sensors with a fault channel (q_i of them, in candidate order).
    sensors : tuple of str
        Sensors the member reads (its plant's sensor order).
    sensor_indices : tuple of int
        0-based indices of ``sensors`` in the bank's full plant (columns of y to feed it).
    left_out : tuple of str
        Candidates the member does not read (GOS).
    plant : LinearPlant
        The member's design plant (the full plant, or the reduced one for GOS).
    observer : ObserverDesign or None
        None when the design failed.
    error : DesignError or None
        Why the design failed (``error.condition`` names the condition).
    dc_gain, peak_gain : ndarray, shape (q_i, n_candidates), or None
        :func:`fault_sensitivity` restricted to the candidates (0 for a candidate not read).
    """

    name: str
    channels: tuple
    sensors: tuple
    sensor_indices: tuple
    left_out: tuple
    plant: LinearPlant
    observer: ObserverDesign | None
    error: DesignError | None
    dc_gain: np.ndarray | None
    peak_gain: np.ndarray | None

    @property
    def exists(self) -> bool:
        """True when the member was designed."""
        return self.observer is not None


@dataclass(frozen=True)
class Isolation:
    """Isolation decision for one flag pattern.

    Attributes
    ----------
    explanations : tuple of tuple of str
        Every hypothesis consistent with the pattern, by cardinality (``()`` = no fault).
    decision : tuple of str or None
        The unique consistent hypothesis of minimal cardinality; None if ambiguous/unexplained.
    status : str
        ``"no fault"``, ``"isolated"``, ``"ambiguous"`` or ``"unexplained"``.
    """

    explanations: tuple
    decision: tuple | None
    status: str


@dataclass(frozen=True, eq=False)
class ObserverBank:
    """A frozen bank of observers with its signature table (see module docstring).

    Attributes
    ----------
    scheme : {"joint", "dedicated", "generalised"}
    plant : LinearPlant
        The full design plant.
    candidates : tuple of str
        Sensors that may be faulty (the hypotheses range over their subsets).
    members : tuple of BankMember
    hypotheses : tuple of tuple of str
        ``()``, the single faults, then pairs, ... up to ``max_faults`` sensors.
    signature_kind : {"structural", "nominal"}
    signatures : mapping hypothesis -> tuple (per member) of tuple (per channel) of {1, 0, None}
        Channel-level signature table; a failed member has ``None`` everywhere.
    dt : float
        Sample step the members were designed for [s].
    report : DesignReport
        Existence of every member and the isolability of the hypotheses.
    """

    scheme: str
    plant: LinearPlant
    candidates: tuple
    members: tuple
    hypotheses: tuple
    signature_kind: str
    signatures: MappingProxyType
    dt: float
    report: DesignReport

    # -- signatures ---------------------------------------------------------------------------
    @property
    def member_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.members)

    def hypothesis(self, sensors) -> tuple[str, ...]:
        """Normalise a set of sensor names/indices to a hypothesis key (candidate order)."""
        if isinstance(sensors, (str, int, np.integer)):
            sensors = [sensors]
        names = set()
        for s in sensors:
            name = self.plant.sensor_names[self.plant.sensor_index(s)]
            if name not in self.candidates:
                raise ParameterError(f"sensor {name!r} is not a candidate of this bank; candidates: "
                                     f"{list(self.candidates)}")
            names.add(name)
        return tuple(c for c in self.candidates if c in names)

    def signature(self, hypothesis, *, level: str = "channel") -> tuple:
        """The expected flag pattern of a hypothesis.

        Parameters
        ----------
        hypothesis : sequence of sensor names/indices (empty: no fault)
        level : {"channel", "member"}
            ``"channel"``: tuple per member of tuple per channel; ``"member"``: one entry per
            member (fires if any channel must fire, silent if all must stay silent, else None).

        Returns
        -------
        tuple of {1, 0, None} (member level) or tuple of such tuples (channel level)
        """
        h = self.hypothesis(hypothesis)
        if h not in self.signatures:
            raise ParameterError(f"hypothesis {list(h)} has more than the bank's max_faults = "
                                 f"{max(len(x) for x in self.hypotheses)} faulty sensors")
        sig = self.signatures[h]
        level = _check_level(level)
        return sig if level == "channel" else tuple(_member_entry(s) for s in sig)

    def signature_table(self, *, level: str = "member") -> list[tuple[tuple, tuple]]:
        """``[(hypothesis, signature), ...]`` for every hypothesis of the bank."""
        return [(h, self.signature(h, level=level)) for h in self.hypotheses]

    def signature_text(self, *, level: str = "member") -> str:
        """The signature table as text (``1`` fires, ``0`` silent, ``x`` magnitude dependent)."""
        level = _check_level(level)
        if level == "member":
            heads = list(self.member_names)
        else:
            heads = [f"{m.name}:{c}" for m in self.members for c in m.channels]
        rows = []
        for h, sig in self.signature_table(level=level):
            flat = sig if level == "member" else [e for s in sig for e in s]
            rows.append(["+".join(h) or "none"] + [_sym(e) for e in flat])
        w0 = max(len("hypothesis"), *(len(r[0]) for r in rows))
        ws = [max(len(hd), 1) for hd in heads]
        out = ["hypothesis".ljust(w0) + "  " + "  ".join(hd.rjust(w) for hd, w in zip(heads, ws))]
        out += [r[0].ljust(w0) + "  " + "  ".join(e.rjust(w) for e, w in zip(r[1:], ws)) for r in rows]
        return "\n".join(out)

    def predict(self, amplitudes, *, level: str = "channel") -> tuple[tuple, tuple]:
        """Flags predicted for constant faults of given sizes from the DC gains of the members.

        ``f_hat = G(0) a`` (ideal sliding, no model error, see :func:`fault_sensitivity`); a
        channel is predicted to fire when ``|f_hat| > J`` of its member.

        Parameters
        ----------
        amplitudes : mapping sensor -> float
            Constant additive-equivalent fault per candidate (missing: 0) [sensor unit].
        level : {"channel", "member"}

        Returns
        -------
        pattern : tuple
            As accepted by :meth:`isolate` (None for a failed member).
        f_hat : tuple of (ndarray (q_i,) or None)
            Predicted reconstruction per member.
        """
        level = _check_level(level)
        if not isinstance(amplitudes, dict):
            raise ArgumentTypeError(f"amplitudes must be a dict sensor -> fault size, got {type(amplitudes).__name__}")
        a = np.zeros(len(self.candidates))
        for s, v in amplitudes.items():
            h = self.hypothesis([s])
            if not isinstance(v, (int, float, np.integer, np.floating)) or isinstance(v, bool) or not np.isfinite(v):
                raise ParameterError(f"amplitude of sensor {h[0]!r} must be a finite number, got {v!r}")
            a[self.candidates.index(h[0])] = float(v)
        pats, fh = [], []
        for m in self.members:
            if not m.exists:
                pats.append(None)
                fh.append(None)
                continue
            f = m.dc_gain @ a
            fired = tuple(bool(abs(x) > m.observer.J) for x in f)
            pats.append(fired if level == "channel" else any(fired))
            fh.append(f)
        return tuple(pats), tuple(fh)

    def single_fault_range(self, sensor, *, level: str = "channel") -> list[tuple[float, float]]:
        """Sizes ``|a|`` of a constant fault on one sensor that :meth:`decide` isolates (DC theory).

        Uses :meth:`predict`: the flags change where ``|G_ci| |a| = J``; the decision is
        evaluated on every interval between those thresholds.

        Parameters
        ----------
        sensor : str or int
            A candidate.
        level : {"channel", "member"}

        Returns
        -------
        list of (low, high)
            Intervals of ``|a|`` [sensor unit] (``high`` may be inf); empty if never isolated.
        """
        h = self.hypothesis([sensor])
        j = self.candidates.index(h[0])
        cuts = {0.0}
        for m in self.members:
            if m.exists:
                for g in np.abs(m.dc_gain[:, j]):
                    if g > STRUCTURAL_TOL:
                        cuts.add(float(m.observer.J / g))
        cuts = sorted(cuts) + [math.inf]
        out = []
        for lo, hi in itertools.pairwise(cuts):
            mid = 2 * lo + 1.0 if math.isinf(hi) else 0.5 * (lo + hi)
            pat, _ = self.predict({h[0]: mid}, level=level)
            if self.decide(pat).decision == h:
                if out and out[-1][1] == lo:
                    out[-1] = (out[-1][0], hi)
                else:
                    out.append((lo, hi))
        return out

    # -- isolation ----------------------------------------------------------------------------
    def isolate(self, pattern) -> list:
        """Hypotheses that explain an observed flag pattern.

        Parameters
        ----------
        pattern : sequence
            Member level: one bool per member, shape (n_members,).  Channel level: one sequence
            of bools per member (its channels, in ``member.channels`` order).  Entries of failed
            members are ignored (may be None).

        Returns
        -------
        list of tuple of str
            The consistent hypotheses sorted by cardinality (``()`` = no fault), or
            ``["unexplained"]`` when none fits.
        """
        level, pat = self._parse_pattern(pattern)
        out = []
        for h in self.hypotheses:
            sig = self.signature(h, level=level)
            if _consistent(sig, pat, level):
                out.append(h)
        return out if out else [UNEXPLAINED]

    def decide(self, pattern) -> Isolation:
        """Isolation decision by parsimony: the unique consistent hypothesis of minimal size.

        Parameters
        ----------
        pattern : see :meth:`isolate`

        Returns
        -------
        Isolation
        """
        expl = self.isolate(pattern)
        if expl == [UNEXPLAINED]:
            return Isolation((), None, UNEXPLAINED)
        kmin = min(len(h) for h in expl)
        best = [h for h in expl if len(h) == kmin]
        if len(best) > 1:
            return Isolation(tuple(expl), None, "ambiguous")
        return Isolation(tuple(expl), best[0], "no fault" if not best[0] else "isolated")

    def isolable(self, *, level: str = "channel") -> dict:
        """Which hypotheses the bank isolates, by three standards.

        Parameters
        ----------
        level : {"channel", "member"}

        Returns
        -------
        dict with lists of hypotheses:
            ``"strict"``: every pattern the signature allows is explained by this hypothesis
            alone; ``"parsimonious"``: :meth:`decide` (minimal cardinality) returns it for every
            such pattern; ``"nominal"``: :meth:`decide` returns it when the magnitude-dependent
            flags stay silent.
        """
        level = _check_level(level)
        exists = [m.exists for m in self.members]
        out = {"strict": [], "parsimonious": [], "nominal": []}
        for h in self.hypotheses:
            pats = _completions(self.signature(h, level=level), level, exists)
            isos = [self.decide(p) for p in pats]
            if all(iso.explanations == (h,) for iso in isos):
                out["strict"].append(h)
            if all(iso.decision == h for iso in isos):
                out["parsimonious"].append(h)
            if isos[0].decision == h:
                out["nominal"].append(h)
        return out

    def _parse_pattern(self, pattern):
        if isinstance(pattern, np.ndarray):
            pattern = pattern.tolist()
        if isinstance(pattern, (str, bytes)) or not hasattr(pattern, "__len__"):
            raise ArgumentTypeError(f"pattern must be a sequence with one entry per member, got "
                                    f"{type(pattern).__name__}")
        nm = len(self.members)
        if len(pattern) != nm:
            raise DimensionError(f"pattern has {len(pattern)} entries, expected {nm} (one per member "
                                 f"{list(self.member_names)})")
        nested = [hasattr(e, "__len__") and not isinstance(e, str) for e in pattern]
        level = "channel" if any(nested) else "member"
        out = []
        for m, e, is_seq in zip(self.members, pattern, nested):
            if not m.exists:
                out.append(None)
                continue
            if level == "channel":
                if not is_seq:
                    raise DimensionError(f"channel-level pattern: entry of member {m.name} must be a sequence "
                                         f"of {len(m.channels)} bools, got {e!r}")
                e = list(e)
                if len(e) != len(m.channels):
                    raise DimensionError(f"pattern entry of member {m.name} has {len(e)} flags, expected "
                                         f"{len(m.channels)} (channels {list(m.channels)})")
                out.append(tuple(_as_flag(m.name, v) for v in e))
            else:
                out.append(_as_flag(m.name, e))
        return level, tuple(out)


# ------------------------------------------------------------------------------------------------
# design
# ------------------------------------------------------------------------------------------------

def design_bank(plant: LinearPlant, candidates, *, scheme: str, dt: float, max_faults: int | None = None,
                signature: str = "structural", omegas=DEFAULT_OMEGAS, **observer_options) -> ObserverBank:
    """Design an observer bank for isolating faults of the candidate sensors.

    Parameters
    ----------
    plant : LinearPlant
        Nominal plant (n states, p sensors).
    candidates : sequence of str or int
        Sensors that may be faulty (k of them, distinct; kept in the plant's sensor order).  The
        other sensors are assumed healthy by every member.
    scheme : {"joint", "dedicated", "generalised"}
        ``"joint"``: one member with a channel per candidate; ``"dedicated"`` (DOS): member i has
        the channel of candidate i only and reads every sensor; ``"generalised"`` (GOS): member i
        reads every sensor except candidate i and has the channels of the other candidates.
        Aliases ``"dos"``, ``"gos"``, ``"generalized"``.
    dt : float
        Sample step [s] (the members' loop gains are checked for it).
    max_faults : int, optional
        Largest number of simultaneously faulty candidates in the hypotheses (default k).
    signature : {"structural", "nominal"}
        Signature table used for isolation (see module docstring).
    omegas : sequence of float
        Frequency grid [rad/s] for the structural-zero test of :func:`fault_sensitivity`.
    **observer_options
        Keyword options of :func:`design_observer` (poles, kappa, delta, J, ...), same for all.

    Returns
    -------
    ObserverBank
        A member whose design fails is kept with its :class:`DesignError`; the report names the
        failed condition and the hypotheses the remaining members still isolate.

    Raises
    ------
    ParameterError
        Unknown scheme, signature or observer option; empty or repeated candidates; bad max_faults.
    """
    if not isinstance(plant, LinearPlant):
        raise ArgumentTypeError(f"plant must be a LinearPlant, got {type(plant).__name__}")
    if not isinstance(scheme, str) or scheme.lower() not in _SCHEME_ALIASES:
        raise ParameterError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    scheme = _SCHEME_ALIASES[scheme.lower()]
    if signature not in SIGNATURE_KINDS:
        raise ParameterError(f"signature must be one of {SIGNATURE_KINDS}, got {signature!r}")
    cand = _resolve_candidates(plant, candidates)
    k = len(cand)
    if max_faults is None:
        max_faults = k
    if isinstance(max_faults, bool) or not isinstance(max_faults, (int, np.integer)) or not 1 <= max_faults <= k:
        raise ParameterError(f"max_faults must be an integer in 1..{k} (number of candidates), got {max_faults!r}")
    ObserverOptions.check_keys(observer_options, what="observer options", reserved_by="design_bank itself")
    dt = as_float("dt", dt, low=0.0, low_open=True)

    names = plant.sensor_names
    specs = []  # (name, channels, sensors read, left out)
    if scheme == "joint":
        specs.append(("joint", cand, names, ()))
    elif scheme == "dedicated":
        for c in cand:
            specs.append((f"DOS[{c}]", (c,), names, ()))
    else:
        for c in cand:
            specs.append((f"GOS[-{c}]", tuple(x for x in cand if x != c), tuple(s for s in names if s != c), (c,)))

    members, checks = [], []
    for name, channels, sensors, left_out in specs:
        m, mchecks = _design_member(plant, name, channels, sensors, left_out, cand, dt, omegas, observer_options)
        members.append(m)
        checks.extend(mchecks)

    hyps = [()]
    for r in range(1, max_faults + 1):
        hyps += list(itertools.combinations(cand, r))
    sigs = {h: _signature(members, h, signature, cand) for h in hyps}
    bank = ObserverBank(scheme=scheme, plant=plant, candidates=cand, members=tuple(members),
                        hypotheses=tuple(hyps), signature_kind=signature, signatures=MappingProxyType(sigs),
                        dt=dt, report=DesignReport("(pending)", ()))
    quantities = {"scheme": scheme, "candidates": list(cand), "members": [m.name for m in members],
                  "failed_members": [f"{m.name}: {m.error.condition}" for m in members if not m.exists],
                  "signature": signature}
    for level in LEVELS:
        if level == "member" and scheme == "joint":
            continue
        for kind, hs in bank.isolable(level=level).items():
            quantities[f"isolable_{kind}_{level}"] = [_hname(h) for h in hs]
    for c in cand:
        quantities[f"single_fault_dc_range[{c}]"] = bank.single_fault_range(c)
    for m in members:
        if m.exists:
            quantities[f"dc_gain[{m.name}] (rows {list(m.channels)}, cols {list(cand)})"] = m.dc_gain
    report = DesignReport(title=f"Observer bank ({scheme}) for {plant.name}, candidates {list(cand)}",
                          checks=tuple(checks), quantities=quantities)
    object.__setattr__(bank, "report", report)
    return bank


def _design_member(plant, name, channels, sensors, left_out, cand, dt, omegas, options):
    """Design one member; never raises a DesignError (it is recorded instead)."""
    idx = tuple(plant.sensor_index(s) for s in sensors)
    if left_out:
        keep = list(idx)
        mplant = plant.replace(C=plant.C[keep, :], H=plant.H[keep, :], sensor_names=tuple(sensors),
                               name=f"{plant.name} without {'+'.join(left_out)}")
    else:
        mplant = plant
    checks = []
    observer, error = None, None
    if not channels:
        error = DesignError(f"member {name}: no fault channel is left (the bank has a single candidate, "
                            f"which this member leaves out); give at least 2 candidates for a generalised bank",
                            condition="no fault channel")
    else:
        aug = augment(mplant, channels, a_f=options.get("a_f", 10.0))   # bad options raise here
        C_h = mplant.C[list(aug.healthy), :]
        # observability of (A, C_healthy) is a requirement of Algorithm A only
        obs_kw = {"A": mplant.A, "C_healthy": C_h} if options.get("method", "A") == "A" else {}
        for c in smo_existence_checks(aug.Ab, aug.Fb, aug.Cb, **obs_kw):
            checks.append(Check(f"{name}: {c.name}", c.passed, c.value, c.requirement, c.section, c.detail))
        try:
            observer = design_observer(mplant, channels, dt=dt, **options)
        except DesignError as exc:
            error = exc
    if observer is not None:
        dc_all, pk_all = fault_sensitivity(observer, omegas=omegas)
        dc = np.zeros((len(channels), len(cand)))
        pk = np.zeros_like(dc)
        for j, c in enumerate(cand):
            if c in sensors:
                col = mplant.sensor_index(c)
                dc[:, j], pk[:, j] = dc_all[:, col], pk_all[:, col]
        for arr in (dc, pk):
            arr.setflags(write=False)
        checks.append(Check(f"{name}: design (Algorithm A)", True,
                            {"norm_L": observer.report.quantities["norm_L"],
                             "loop_gain_g": observer.report.quantities["loop_gain_g"]},
                            "design_observer succeeds", "§4.2-§4.4"))
    else:
        dc = pk = None
        checks.append(Check(f"{name}: design (Algorithm A)", False, {"condition": error.condition, **error.details},
                            "design_observer succeeds", "§4.2-§4.4",
                            f"member {name} (channels {list(channels)}, reads {list(sensors)}) does not exist: "
                            f"{error}"))
    member = BankMember(name=name, channels=tuple(channels), sensors=tuple(sensors), sensor_indices=idx,
                        left_out=tuple(left_out), plant=mplant, observer=observer, error=error,
                        dc_gain=dc, peak_gain=pk)
    return member, checks


def _signature(members, h, kind, cand):
    """Channel-level signature of hypothesis ``h`` (see module docstring)."""
    hs = set(h)
    out = []
    for m in members:
        if not m.exists:
            out.append(tuple(None for _ in m.channels))
            continue
        row = []
        for ci, c in enumerate(m.channels):
            own = c in hs
            if kind == "nominal":
                row.append(1 if own else 0)
                continue
            scale = max(1.0, float(np.abs(m.peak_gain[ci]).max()))
            cross = any(k in hs and k != c and m.peak_gain[ci, j] > STRUCTURAL_TOL * scale
                        for j, k in enumerate(cand))
            row.append(None if cross else (1 if own else 0))
        out.append(tuple(row))
    return tuple(out)


def _resolve_candidates(plant, candidates) -> tuple[str, ...]:
    if candidates is None:
        raise ParameterError("candidates must name at least one sensor, got None")
    if isinstance(candidates, (str, int, np.integer)):
        candidates = [candidates]
    try:
        idx = [plant.sensor_index(s) for s in candidates]
    except TypeError:
        raise ArgumentTypeError(f"candidates must be a sequence of sensor names/indices, got "
                                f"{type(candidates).__name__}") from None
    if not idx:
        raise ParameterError("candidates is empty: name at least one sensor that may be faulty")
    if len(set(idx)) != len(idx):
        raise ParameterError(f"candidates names a sensor twice: {list(candidates)}")
    return tuple(plant.sensor_names[i] for i in sorted(idx))


def _check_level(level):
    if level not in LEVELS:
        raise ParameterError(f"level must be one of {LEVELS}, got {level!r}")
    return level


def _member_entry(chs):
    if any(e == 1 for e in chs):
        return 1
    if all(e == 0 for e in chs):
        return 0
    return None


def _as_flag(name, v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer, float, np.floating)) and v in (0, 1):
        return bool(v)
    raise ArgumentTypeError(f"pattern entry of member {name} must be a bool (or 0/1), got {v!r}")


def _consistent(sig, pat, level):
    for s, o in zip(sig, pat):
        if o is None:           # failed member: no information
            continue
        if level == "member":
            if s is not None and bool(s) != o:
                return False
        else:
            for se, oe in zip(s, o):
                if se is not None and bool(se) != oe:
                    return False
    return True


def _completions(sig, level, exists):
    """Patterns a signature allows (failed members: None); the first takes every None as silent."""
    if level == "member":
        cells = [(i,) for i in range(len(sig))]
    else:
        cells = [(i, j) for i, s in enumerate(sig) for j in range(len(s))]
    get = (lambda c: sig[c[0]]) if level == "member" else (lambda c: sig[c[0]][c[1]])
    free = [c for c in cells if exists[c[0]] and get(c) is None]
    out = []
    for bits in itertools.product([False, True], repeat=len(free)):
        val = {c: (bool(get(c)) if get(c) is not None else False) for c in cells}
        val.update(zip(free, bits))
        if level == "member":
            out.append(tuple(val[(i,)] if exists[i] else None for i in range(len(sig))))
        else:
            out.append(tuple(tuple(val[(i, j)] for j in range(len(s))) if exists[i] else None
                             for i, s in enumerate(sig)))
    return out


def _sym(e):
    return "x" if e is None else str(int(e))


def _hname(h):
    return "+".join(h) if h else "none"
