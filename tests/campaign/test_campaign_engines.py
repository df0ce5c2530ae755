"""The campaign's lane engine: a run's rows do not depend on its batch, and they equal the scalar
engine's on the same draws.  Split from test_campaign_run.py so that these kernel compiles run on
another worker."""

from __future__ import annotations

import numpy as np
import pytest

from forklift_ftc.campaign import run_chunk
from tests.campaign.test_campaign_run import SMALL, assert_same, small_spec


@pytest.mark.compile
def test_simd_engine_results_do_not_depend_on_the_batch(tmp_path):
    """engine = "auto" picks the lane engine for noise-free runs; a run's rows are the same whatever
    else shares its batch (every batch of a spec has one layout, see runner.fault_table)."""
    import pandas as pd

    text = SMALL.replace("[noise]\nsd = {dist = \"uniform\", low = 0.0, high = 0.001}\n", "")
    text = text.replace('"noise", "dropout"', '"dropout"')
    from forklift_ftc.campaign import campaign_from_toml

    spec = campaign_from_toml(text)
    assert spec.engine == "simd" and small_spec().engine == "scalar"
    whole = run_chunk(spec, 0, 12).to_pandas()
    fives = pd.concat([run_chunk(spec, a, min(12, a + 5)).to_pandas() for a in range(0, 12, 5)], ignore_index=True)
    ones = pd.concat([run_chunk(spec, a, a + 1, threads=1).to_pandas() for a in (0, 5, 11)], ignore_index=True)
    assert_same(whole, fives)
    assert_same(whole[whole["run_id"].isin([0, 5, 11])], ones)


@pytest.mark.compile
def test_simd_and_scalar_engines_give_the_same_rows():
    """The simd campaign (baselines without the observer, spec-fixed kernel structure) against the
    scalar engine on the same draws, noise included: flags and detection exactly, the rest to
    rounding."""
    import dataclasses

    spec = small_spec()
    simd = run_chunk(dataclasses.replace(spec, engine="simd"), 0, 8).to_pandas()
    scal = run_chunk(spec, 0, 8).to_pandas()
    assert spec.engine == "scalar" and (simd["status"] == "ok").all()
    for col in ("status", "detected", "missed", "isolated", "false_alarm", "n_false_flags", "first_flag"):
        assert simd[col].equals(scal[col]), col
    for col in ("t_detect", "detection_delay", "flag_t_gamma", "flag_t_p", "flag_t_delta"):
        np.testing.assert_array_equal(simd[col].to_numpy(), scal[col].to_numpy())
    for col in ("recon_nrmse", "peak_dev_rel", "max_false_fhat", "fa_level", "peak_u"):
        np.testing.assert_allclose(simd[col].to_numpy(float), scal[col].to_numpy(float), rtol=1e-9, atol=1e-12)
    t1, t2 = simd["t_rec"].to_numpy(float), scal["t_rec"].to_numpy(float)
    assert np.array_equal(np.isinf(t1), np.isinf(t2))
    np.testing.assert_allclose(t1[np.isfinite(t1)], t2[np.isfinite(t2)], atol=spec.dt * spec.log_every + 1e-12)
