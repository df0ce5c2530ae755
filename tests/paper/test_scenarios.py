"""Paper scenarios S1-S3 at dt = 1e-3 against theory §8: detection at 4.02 s, isolation of the
faulty channel only, the reconstruction, false-estimate and recovery numbers (the whole S1-S8 set
at the acceptance step: test_acceptance.py)."""

from __future__ import annotations

import numpy as np
import pytest

import forklift_ftc as ff

from tests.helpers import MON, paper_case

# theory §8: RMS(f_hat - f) per window, max false f_hat, T_rec
REFERENCE = {"S1": ([0.0066], 0.0036, 1.24, 0), "S2": ([0.0014], 0.0087, 1.28, 1),
             "S3": ([0.0020, 0.0026], 0.0095, 1.50, 2)}


@pytest.fixture(scope="module")
def paper_runs(s1_runs):
    out = {"S1": s1_runs}
    for name in ("S2", "S3"):
        scn = paper_case(name)
        out[name] = (ff.simulate(scn), ff.simulate(scn.fault_free()))
    return out


@pytest.mark.parametrize("name", ["S1", "S2", "S3"])
def test_paper_scenarios_detect_isolate_reconstruct(paper_runs, name):
    res, base = paper_runs[name]
    rms_ref, false_ref, trec_ref, channel = REFERENCE[name]
    assert res.status == base.status == "ok"
    # theory §8: detection at 4.02 s, isolation of the faulty channel only
    assert res.flag_times[channel] == pytest.approx(4.02, abs=0.05)
    others = [j for j in range(3) if j != channel]
    assert np.isnan(res.flag_times[others]).all()
    assert np.all(res.flags[:, others] == 0)
    # latched: once set, stays set (S3 has a zero-bias window on [10, 12))
    fl = res.flags[:, channel]
    assert np.all(np.diff(fl) >= 0) and fl[-1] == 1
    m = ff.evaluate(res, base)
    assert m.t_detect_s == pytest.approx(4.02, abs=0.05)
    assert len(m.windows) == len(rms_ref)
    for w, ref in zip(m.windows, rms_ref):
        assert w["sensor"] == MON[channel]
        assert abs(w["rms_error"] - ref) <= max(0.25 * ref, 0.002), (w, ref)
    assert m.max_false_fhat < res.observer.J                   # theory §4.6: below J
    assert abs(m.max_false_fhat - false_ref) <= max(0.25 * false_ref, 0.002)
    # theory §8: T_rec changes by <= 0.01 s at dt = 1e-3
    assert m.t_recover_s == pytest.approx(trec_ref, abs=0.05)
    assert m.false_flags == []
