"""Fixtures of the field-log tests: the example logs of scripts/make_example_logs.py, written once
per session into a temporary folder from the S1 run at dt = 1e-3 (the shared ``s1_runs`` fixture)."""

from __future__ import annotations

import importlib.util

import pytest

from tests.helpers import ROOT

#: the maps and the DBC the project ships
LOGS = ROOT / "examples" / "logs"
ALL_FORMATS = ("mf4", "parquet", "csv", "asc", "blf", "candump", "trc")
#: which shipped map reads which example log
MAP_OF = {"mf4": "mf4.toml", "parquet": "mf4.toml", "csv": "csv.toml", "asc": "can.toml", "blf": "can.toml",
          "candump": "can.toml", "trc": "can.toml"}


def load_script():
    """scripts/make_example_logs.py as a module."""
    spec = importlib.util.spec_from_file_location("make_example_logs", ROOT / "scripts" / "make_example_logs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def example_logs(tmp_path_factory, s1_runs):
    """``{"files": {format: path}, "flag_times": {...}, "dt": 1e-3, ...}`` of S1 in every format."""
    out = tmp_path_factory.mktemp("example_logs")
    return load_script().make_example_logs(out, scenario="S1", dt=1e-3, formats=ALL_FORMATS, result=s1_runs[0])
