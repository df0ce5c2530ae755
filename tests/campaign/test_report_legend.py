"""The campaign report's figures on a small campaign: a figure with no labelled artist (here no
detected faulty run) draws no legend and makes matplotlib warn nothing."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd

from forklift_ftc.campaign import report


def _rows(detected, delay):
    return pd.DataFrame({"variant": ["ismc"] * 2, "status": ["ok"] * 2, "fault_free": [True, False],
                         "detected": detected, "fault_type": ["none", "bias"], "detection_delay": delay})


def test_a_figure_without_labelled_artists_draws_no_legend_and_warns_nothing():
    plt = report._plt()
    with warnings.catch_warnings():
        warnings.simplefilter("error")               # "No artists with labels found to put in legend"
        fig = report._fig_delay(_rows([False, False], [np.nan, np.nan]), "ismc")
    assert fig.axes[0].get_legend() is None
    plt.close(fig)
    fig = report._fig_delay(_rows([False, True], [np.nan, 0.05]), "ismc")     # a detected run: its legend
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["bias (n=1)"]
    plt.close(fig)
