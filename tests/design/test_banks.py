"""Observer banks for sensor-fault isolation: joint, dedicated (DOS) and generalised (GOS).

Existence of every member, the signature tables against the theory of design/banks.py, the
isolation logic on hand-made patterns, and the simulated isolation on the forklift at dt = 1e-3
(closed loop with the "noftc" controller, so every member sees the same trajectory).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import forklift_ftc as ff
from forklift_ftc.design.banks import UNEXPLAINED, design_bank, fault_sensitivity
from forklift_ftc.errors import ArgumentTypeError, DesignError, DimensionError, ParameterError
from forklift_ftc.paper.isolation import STUDY_PATTERNS, forklift_scenario, isolation_study, study_faults
from forklift_ftc.sim.banks import run_bank
from forklift_ftc.sim.diagnose import diagnose

from tests.helpers import DT, MON

SINGLES = [("gamma",), ("p",), ("delta",)]
PAIRS = [("gamma", "p"), ("gamma", "delta"), ("p", "delta")]


@pytest.fixture(scope="module")
def banks(paper):
    return {s: design_bank(paper, MON, scheme=s, dt=DT) for s in ("joint", "dedicated", "generalised")}


@pytest.fixture(scope="module")
def study():
    """The isolation study over every STUDY_PATTERNS entry at dt = 1e-3."""
    return isolation_study(dt=DT)


@pytest.fixture(scope="module")
def toy():
    """Two decoupled modes (-1 stable, +1 unstable); y3 duplicates x1, so x2 is seen by y2 only."""
    return ff.LinearPlant(A=np.diag([-1.0, 1.0]), B=[[1.0], [1.0]], C=[[1, 0], [0, 1], [1, 0]],
                          sensor_names=["y1", "y2", "y3"], name="toy")


def _dc_by_equilibrium(member):
    """DC gain (q, len(MON)) of a member from the sliding equilibrium, solved as one square system."""
    o = member.observer
    aug, n, p = o.aug, o.plant.n_states, o.plant.n_sensors
    N, q = n + p, aug.Fb.shape[1]
    Ao = aug.Ab - o.L @ aug.Cb
    Eb = np.vstack([np.zeros((n, p)), aug.a_f * np.eye(p)])
    K = np.block([[Ao, aug.Fb], [o.Dt @ aug.Cb, np.zeros((q, q))]])
    out = np.zeros((q, len(MON)))
    for j, c in enumerate(MON):
        if c not in member.sensors:
            continue
        f = np.zeros(p)
        f[member.plant.sensor_index(c)] = 1.0
        sol = np.linalg.solve(K, np.concatenate([-Eb @ f, np.zeros(q)]))
        e, W = sol[:N], sol[N:]
        out[:, j] = -W + o.Wf @ aug.Cb @ e
    return out


# ----------------------------------------------------------------------------------------------
# existence of the members
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("scheme, names", [
    ("joint", ["joint"]),
    ("dedicated", ["DOS[gamma]", "DOS[p]", "DOS[delta]"]),
    ("generalised", ["GOS[-gamma]", "GOS[-p]", "GOS[-delta]"]),
])
def test_members_exist_on_forklift(banks, scheme, names):
    bank = banks[scheme]
    assert bank.report.passed, bank.report.to_text()
    assert list(bank.member_names) == names
    assert all(m.exists and m.error is None for m in bank.members)
    assert bank.report.quantities["failed_members"] == []
    # each member's existence conditions are in the bank report, by name
    for m in bank.members:
        got = [c.name for c in bank.report.checks if c.name.startswith(m.name + ":")]
        assert any("invariant zeros" in g for g in got) and any("observable" in g for g in got)
        assert m.observer.report.passed


def test_member_structure(banks, paper):
    dos = banks["dedicated"]
    for m, c in zip(dos.members, MON):
        assert m.channels == (c,) and m.sensors == paper.sensor_names and m.left_out == ()
        assert m.observer.monitored_names == (c,)
    gos = banks["generalised"]
    for m, c in zip(gos.members, MON):
        keep = [i for i, s in enumerate(paper.sensor_names) if s != c]
        assert m.left_out == (c,) and m.channels == tuple(x for x in MON if x != c)
        assert m.plant.sensor_names == tuple(paper.sensor_names[i] for i in keep)
        assert m.sensor_indices == tuple(keep)
        np.testing.assert_array_equal(m.plant.C, paper.C[keep])
        np.testing.assert_array_equal(m.plant.H, paper.H[keep])
        np.testing.assert_array_equal(m.plant.A, paper.A)
    assert banks["joint"].members[0].channels == MON


def test_failed_member_is_reported_not_dropped(toy):
    bank = design_bank(toy, ["y1", "y2"], scheme="dedicated", dt=DT, poles=(-8.0, -9.0))
    ok, bad = bank.members
    assert ok.exists and not bad.exists
    assert isinstance(bad.error, DesignError) and "invariant zeros" in bad.error.condition
    assert not bank.report.passed
    fails = [c for c in bank.report.failed() if c.name.startswith("DOS[y2]")]
    assert any("design" in c.name and "does not exist" in c.detail and "(1+0j)" in c.detail for c in fails)
    assert bank.report.quantities["failed_members"] == ["DOS[y2]: invariant zeros of (Ab, Fb, Cb) stable"]
    # the failed member is "don't care" everywhere; a fault on y2 can no longer be isolated
    assert all(sig[1] == (None,) for _, sig in bank.signature_table(level="channel"))
    assert ("y2",) not in bank.isolable()["nominal"]
    assert ("y1",) in bank.isolable()["parsimonious"] and bank.isolable()["strict"] == []
    # its pattern entry is ignored; running the bank skips it
    assert bank.isolate([True, None]) == bank.isolate([True, False])
    K = 500
    run = run_bank(bank, {"y": np.zeros((K, 3)), "u": np.zeros((K, 1))})
    assert run.diagnoses[1] is None and run.diagnoses[0] is not None and run.status == "no fault"
    # joint and generalised members all lose x2: reported for each member
    for scheme in ("joint", "generalised"):
        b = design_bank(toy, ["y1", "y2"], scheme=scheme, dt=DT, poles=(-8.0, -9.0))
        assert not any(m.exists for m in b.members) and len(b.report.quantities["failed_members"]) == len(b.members)


def test_generalised_with_one_candidate_reports_no_channel(paper):
    bank = design_bank(paper, ["gamma"], scheme="generalised", dt=DT)
    (m,) = bank.members
    assert not m.exists and m.error.condition == "no fault channel"
    assert not bank.report.passed


def test_design_bank_errors(paper):
    with pytest.raises(ParameterError, match="scheme must be one of"):
        design_bank(paper, MON, scheme="voting", dt=DT)
    with pytest.raises(ParameterError, match="candidates is empty"):
        design_bank(paper, [], scheme="joint", dt=DT)
    with pytest.raises(ParameterError, match="twice"):
        design_bank(paper, ["p", "p"], scheme="joint", dt=DT)
    with pytest.raises(ff.UnknownNameError, match="unknown sensor 'q'"):
        design_bank(paper, ["q"], scheme="joint", dt=DT)
    with pytest.raises(ParameterError, match=r"unknown option\(s\) \['monitored'\]"):
        design_bank(paper, MON, scheme="joint", dt=DT, monitored=["p"])
    with pytest.raises(ParameterError, match="max_faults must be an integer in 1..3"):
        design_bank(paper, MON, scheme="joint", dt=DT, max_faults=4)
    with pytest.raises(ParameterError, match="dt must be"):
        design_bank(paper, MON, scheme="joint", dt=0.0)
    with pytest.raises(ParameterError, match="signature must be one of"):
        design_bank(paper, MON, scheme="joint", dt=DT, signature="exact")
    with pytest.raises(ArgumentTypeError, match="LinearPlant"):
        design_bank("paper", MON, scheme="joint", dt=DT)
    b = design_bank(paper, MON, scheme="GOS", dt=DT, max_faults=1)
    assert b.scheme == "generalised" and b.hypotheses == ((),) + tuple(SINGLES)


# ----------------------------------------------------------------------------------------------
# signature tables against the theory (module docstring of design/banks.py)
# ----------------------------------------------------------------------------------------------

def test_sensitivity_structure(banks):
    """Faults on other monitored channels never reach f_hat; faults on assumed-healthy ones do."""
    (joint,) = banks["joint"].members
    np.testing.assert_allclose(joint.peak_gain, np.eye(3), atol=1e-9)
    for m in banks["generalised"].members:
        for ci, c in enumerate(m.channels):
            for j, k in enumerate(MON):
                assert m.peak_gain[ci, j] == pytest.approx(1.0 if k == c else 0.0, abs=1e-9)
    dos = banks["dedicated"].members
    for i, m in enumerate(dos):
        assert m.dc_gain[0, i] == pytest.approx(1.0, abs=1e-9)
        for j in range(3):
            if j != i:
                assert m.peak_gain[0, j] > 1e-2          # cross-coupling through the healthy set
    # DC gains against an independent derivation from the member's own matrices: the ideal
    # sliding equilibrium  Ao e + Fb W + Eb f = 0,  Dt Cb e = 0,  f_hat = -W + Wf Cb e
    for m in banks["dedicated"].members + banks["generalised"].members + banks["joint"].members:
        np.testing.assert_allclose(m.dc_gain, _dc_by_equilibrium(m), rtol=1e-9, atol=1e-9)
    # fault_sensitivity: the monitored columns are the identity
    dc, peak = fault_sensitivity(joint.observer)
    np.testing.assert_allclose(dc[:, [0, 3, 4]], np.eye(3), atol=1e-9)
    assert dc.shape == peak.shape == (3, 6) and np.all(peak >= np.abs(dc) - 1e-12)


def test_signature_table_dedicated(banks):
    b = banks["dedicated"]
    assert b.signature((), level="member") == (0, 0, 0)
    for i, h in enumerate(SINGLES):
        assert b.signature(h, level="member") == tuple(1 if j == i else None for j in range(3))
    for h in PAIRS + [MON]:
        assert b.signature(h, level="member") == (None, None, None)
    nominal = design_bank(b.plant, MON, scheme="dedicated", dt=DT, signature="nominal")
    for h in b.hypotheses:
        assert nominal.signature(h, level="member") == tuple(int(c in h) for c in MON)


def test_signature_table_generalised(banks):
    b = banks["generalised"]
    for h in b.hypotheses:
        # member i is silent iff no faulty sensor is among its channels
        assert b.signature(h, level="member") == tuple(int(bool(set(h) - {c})) for c in MON)
        assert b.signature(h, level="channel") == tuple(tuple(int(x in h) for x in m.channels) for m in b.members)
    assert b.signature(("gamma",), level="member") == (0, 1, 1)
    assert b.signature(("p",), level="member") == (1, 0, 1)
    assert b.signature(("delta",), level="member") == (1, 1, 0)
    nominal = design_bank(b.plant, MON, scheme="generalised", dt=DT, signature="nominal")
    assert dict(nominal.signatures) == dict(b.signatures)
    q = b.report.quantities
    assert q["isolable_strict_member"] == ["none", "gamma", "p", "delta"]
    assert len(q["isolable_strict_channel"]) == 8


def test_signature_table_joint(banks):
    b = banks["joint"]
    for h in b.hypotheses:
        assert b.signature(h) == (tuple(int(c in h) for c in MON),)
    assert len(b.report.quantities["isolable_strict_channel"]) == 8
    assert "joint" in b.signature_text(level="member") and "joint:delta" in b.signature_text(level="channel")


def test_dc_isolation_ranges(banks):
    """DOS isolates a p fault only for J < |f_p| < J / 0.032; gamma and delta faults never (cross gain > 1)."""
    dos = banks["dedicated"]
    J = 0.02
    # a DOS decides "c" while only DOS[c] fires: from J up to J / (largest cross gain from c)
    for j, c in enumerate(MON):
        cross = max(abs(m.dc_gain[0, j]) for i, m in enumerate(dos.members) if i != j)
        if cross < 1.0:
            (lo, hi), = dos.single_fault_range(c)
            assert lo == pytest.approx(J) and hi == pytest.approx(J / cross, rel=1e-9)
        else:
            assert dos.single_fault_range(c) == []
    # on the forklift, DOS[p] sees gamma and delta faults more strongly than their own members
    assert abs(dos.members[1].dc_gain[0, 0]) > 2 and abs(dos.members[1].dc_gain[0, 2]) > 2
    assert dos.single_fault_range("gamma") == [] and dos.single_fault_range("delta") == []
    assert len(dos.single_fault_range("p")) == 1
    for scheme in ("joint", "generalised"):
        for c in MON:
            assert banks[scheme].single_fault_range(c) == [(pytest.approx(0.02), math.inf)]
    pat, fh = dos.predict({"delta": 0.09}, level="member")
    assert pat == (True, True, True)
    np.testing.assert_allclose([x[0] for x in fh], [m.dc_gain[0, 2] * 0.09 for m in dos.members], rtol=1e-12)
    assert fh[2][0] == pytest.approx(0.09, rel=1e-9)             # its own member reconstructs it exactly
    with pytest.raises(ParameterError, match="not a candidate"):
        dos.predict({"beta": 0.1})


# ----------------------------------------------------------------------------------------------
# isolation logic on hand-made patterns
# ----------------------------------------------------------------------------------------------

def test_isolate_generalised_member_level(banks):
    b = banks["generalised"]
    assert b.isolate([False, False, False]) == [()]
    assert b.isolate([False, True, True]) == [("gamma",)]
    assert b.isolate([True, False, True]) == [("p",)]
    assert b.isolate(np.array([True, True, False])) == [("delta",)]
    assert b.isolate([1, 1, 1]) == PAIRS + [MON]
    assert b.isolate([True, False, False]) == [UNEXPLAINED]
    assert b.decide([True, True, True]).status == "ambiguous" and b.decide([True, True, True]).decision is None
    assert b.decide([True, False, False]).status == UNEXPLAINED
    assert b.decide([False, True, True]).decision == ("gamma",)
    assert b.decide([False, False, False]).status == "no fault"


def test_isolate_generalised_channel_level(banks):
    b = banks["generalised"]          # channels: [-gamma]: (p, delta), [-p]: (gamma, delta), [-delta]: (gamma, p)
    assert b.isolate([[True, False], [True, False], [True, True]]) == [("gamma", "p")]
    assert b.isolate([[True, True], [False, True], [False, True]]) == [("p", "delta")]
    assert b.isolate([[True, True], [True, True], [True, True]]) == [MON]
    # p flagged by GOS[-gamma] but not by GOS[-delta]: contradicts every hypothesis
    assert b.isolate([[True, False], [False, False], [False, False]]) == [UNEXPLAINED]


def test_isolate_joint_and_dedicated(banks):
    j = banks["joint"]
    assert j.isolate([[True, False, True]]) == [("gamma", "delta")]
    assert j.decide([[False, True, False]]).decision == ("p",)
    assert j.isolate([True]) == SINGLES + PAIRS + [MON]          # member level: detection only
    d = banks["dedicated"]
    assert d.decide([False, True, False]).decision == ("p",)      # parsimony: the single fault
    assert ("gamma", "p") in d.isolate([False, True, False])      # ... but a pair is not excluded
    assert d.decide([True, True, False]).status == "ambiguous"
    assert d.isolate([[True], [False], [False]]) == d.isolate([True, False, False])


def test_isolate_pattern_errors(banks):
    b = banks["generalised"]
    with pytest.raises(DimensionError, match="expected 3"):
        b.isolate([True, False])
    with pytest.raises(DimensionError, match="has 1 flags, expected 2"):
        b.isolate([[True], [True, False], [True, False]])
    with pytest.raises(ArgumentTypeError, match="must be a bool"):
        b.isolate([True, "yes", False])
    with pytest.raises(ArgumentTypeError, match="sequence"):
        b.isolate(True)
    with pytest.raises(ParameterError, match="level must be one of"):
        b.signature((), level="sensor")


# ----------------------------------------------------------------------------------------------
# simulation on the forklift (dt = 1e-3, noftc)
# ----------------------------------------------------------------------------------------------

def _entry(study, pattern, column):
    row = next(r for r in study.rows if r["pattern"] == pattern)
    return row, row[column]


@pytest.mark.parametrize("pattern", list(STUDY_PATTERNS))
def test_joint_and_gos_channels_isolate_every_pattern(study, pattern):
    for col in ("joint/channel", "generalised/channel"):
        _, e = _entry(study, pattern, col)
        assert e["correct"], (pattern, col, e)
        if pattern == "none":
            assert e["status"] == "no fault" and math.isnan(e["decision_time"])
        else:
            assert 4.0 < e["decision_time"] < 4.05 and e["latency"] < 0.05


def test_gos_member_flags_isolate_single_faults_only(study):
    for p in ("none", "S1", "S2", "S3"):
        assert _entry(study, p, "generalised/member")[1]["correct"], p
    for p in ("S1+S2", "S2+S3", "S1+S3", "S8"):
        e = _entry(study, p, "generalised/member")[1]
        assert e["status"] == "ambiguous" and e["pattern"] == (True, True, True)


def test_dos_isolates_only_the_p_fault(study, banks):
    """Simulation confirms the DC theory: DOS[p] fires on gamma/delta faults, so only S2 isolates."""
    assert _entry(study, "S2", "dedicated/member")[1]["correct"]
    assert _entry(study, "none", "dedicated/member")[1]["correct"]
    for p in ("S1", "S3", "S1+S2", "S2+S3", "S1+S3", "S8"):
        e = _entry(study, p, "dedicated/member")[1]
        assert not e["correct"] and e["status"] == "ambiguous" and e["pattern"] == (True, True, True)
    # predicted pattern from the DC gains and the simulated joint reconstruction size
    for p, sensor in (("S1", "gamma"), ("S2", "p"), ("S3", "delta")):
        _, j = _entry(study, p, "joint/channel")
        size = float(j["max_abs_fhat"][0][MON.index(sensor)])
        pat, _ = banks["dedicated"].predict({sensor: size}, level="member")
        assert pat == _entry(study, p, "dedicated/member")[1]["pattern"], p


def test_simulated_patterns_match_the_structural_signature(study):
    """Every observed pattern is explained by the true hypothesis (theory verified by simulation)."""
    for row in study.rows:
        for col in study.columns:
            bank = study.banks[col.split("/")[0]]
            assert tuple(row["truth"]) in bank.isolate(row[col]["pattern"]), (row["pattern"], col)


def test_gos_member_reproduces_joint_channels(paper):
    """GOS[-i] channels equal the joint observer's channels (Algorithm A decouples them)."""
    scn = forklift_scenario(study_faults("S2+S3"), dt=DT, name="S2+S3")
    res = ff.simulate(scn)
    joint = design_bank(paper, MON, scheme="joint", dt=DT).members[0]
    gos = design_bank(paper, MON, scheme="generalised", dt=DT)
    dj = diagnose(joint.observer, res.y, res.u, theta=scn.theta)
    for m in gos.members:
        dm = diagnose(m.observer, res.y[:, list(m.sensor_indices)], res.u, theta=scn.theta)
        cols = [MON.index(c) for c in m.channels]
        np.testing.assert_allclose(dm.f_hat, dj.f_hat[:, cols], atol=1e-6)
    # run_bank on a mapping log gives the same decision as on the SimResult
    a = run_bank(gos, res)
    b = run_bank(gos, {"y": res.y, "u": res.u, "theta": scn.theta, "truth": ["p", "delta"]})
    assert a.decision == b.decision == ("p", "delta") and a.correct and b.correct
    assert a.decision_time == pytest.approx(b.decision_time)
    assert a.history[0][2] == "no fault" and a.history[-1][2] == "isolated"
    assert run_bank(gos, res, t_end=3.9).status == "no fault"
    assert run_bank(gos, res, level="member").status == "ambiguous"
    assert a.member_pattern == (True, True, True)


def test_run_bank_errors(banks, paper):
    gos = banks["generalised"]
    scn = forklift_scenario((), dt=DT, name="short").replace(horizon=0.2)
    res = ff.simulate(scn, log_every=2)
    with pytest.raises(ParameterError, match="log_every = 1"):
        run_bank(gos, res)
    with pytest.raises(ParameterError, match="dt = 0.0005"):
        run_bank(design_bank(paper, MON, scheme="joint", dt=5e-4), ff.simulate(scn))
    with pytest.raises(ParameterError, match="lacks \\['u'\\]"):
        run_bank(gos, {"y": np.zeros((10, 6))})
    with pytest.raises(DimensionError, match=r"expected \(K, 6\)"):
        run_bank(gos, {"y": np.zeros((10, 5)), "u": np.zeros((10, 1))})
    with pytest.raises(ArgumentTypeError, match="SimResult or a mapping"):
        run_bank(gos, [1, 2])
    with pytest.raises(ParameterError, match="level must be one of"):
        run_bank(gos, {"y": np.zeros((10, 6)), "u": np.zeros((10, 1))}, level="sensor")
    with pytest.raises(ParameterError, match="'noftc' or None"):
        forklift_scenario((), dt=DT, controller="ismc")
    with pytest.raises(ParameterError, match="unknown study pattern"):
        study_faults("S9")


def test_study_table_renders(study):
    text = study.to_text()
    assert "generalised/channel" in text and "S8" in text
    df = study.to_dataframe()
    assert df.loc["S8", "joint/channel:correct"] and df.loc["S1+S2", "generalised/member:decision"] == "ambiguous"
