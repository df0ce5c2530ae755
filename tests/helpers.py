"""What the tests share: the paper's monitored set and the test step, a paper scenario at that
step, TOML files written for a test, run comparison, eigenvalue matching, a second plant from the
literature, and the in-process command line.

Import from here (``from tests.helpers import DT, MON``) instead of copying a constant or a
helper into a test file; fixtures live in tests/conftest.py.  A value that a file needs different
on purpose stays in that file under a name of its own.
"""

from __future__ import annotations

import contextlib
import io
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

import forklift_ftc as ff

#: the repository root, and its examples/ folder
ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: the monitored set S = {1, 4, 5} of theory §2
MON = ("gamma", "p", "delta")
#: step used by the simulation tests (theory §8: S1-S3 numbers change by <= 1e-4 at dt = 1e-3)
DT = 1e-3
#: rounding-level agreement: two engines (scalar kernel, lane kernel, batch, stepper) on one run,
#: a simulated signal against its formula
TOL = 1e-12
#: every logged signal of a SimResult
RUN_FIELDS = ("t", "x", "y", "f", "f_hat", "flags", "rho", "u", "r", "xs", "sigma", "nu")


def paper_case(name: str, **changes) -> ff.Scenario:
    """Paper scenario ``name`` (S1-S8) at the test step DT; ``changes``: any other Scenario field."""
    return ff.paper.paper_scenario(name, dt=DT, **changes)


def write_toml(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    """``text``, dedented, written as UTF-8 to ``tmp_path / name``; returns the path."""
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


# ----------------------------------------------------------------------------------------------
# comparisons
# ----------------------------------------------------------------------------------------------

def _signal(run, name: str) -> np.ndarray:
    return np.asarray(run[name] if isinstance(run, dict) else getattr(run, name))


def _assert_close(x, y, atol: float, relative: bool, what: str) -> None:
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    assert x.shape == y.shape, (what, x.shape, y.shape)
    nan = np.isnan(x)
    np.testing.assert_array_equal(nan, np.isnan(y), err_msg=f"{what}: NaN pattern")
    bound = atol * (np.maximum(1.0, np.abs(y)) if relative else 1.0)
    with np.errstate(invalid="ignore"):
        bad = ~nan & (x != y) & ~(np.abs(x - y) <= bound)      # x != y: equal infinities pass
    if bad.any():
        err = float(np.nanmax(np.abs(x - y)[bad]))
        raise AssertionError(f"{what}: {int(bad.sum())} entries off by up to {err:.3g} "
                             f"({'relative ' if relative else ''}tolerance {atol:g})")


def assert_same_run(a, b, *, atol: float = TOL, relative: bool = False, fields=RUN_FIELDS) -> None:
    """Run ``a`` equals run ``b`` (two SimResults): the same status, steps and flag times, and in
    each of ``fields`` the same shape and NaN pattern, ``t`` and ``flags`` exactly, the others and
    the final state within ``atol`` (``relative=True``: ``atol * max(1, |b|)``; ``atol=0``: to the
    bit).  A run that did not finish ("diverged") is compared by shapes and NaN pattern only:
    check its values up to the stop in the test.  ``a`` may be a dict of fields (a run joined from
    pieces); then only the fields are compared."""
    whole = not isinstance(a, dict)
    if whole:
        assert a.status == b.status, (a.status, b.status)
        assert a.final_state.k == b.final_state.k, (a.final_state.k, b.final_state.k)
        np.testing.assert_array_equal(a.flag_times, b.flag_times, err_msg="flag_times")
    values = b.status == "ok"
    for name in fields:
        x, y = _signal(a, name), _signal(b, name)
        assert x.shape == y.shape, (name, x.shape, y.shape)
        if name in ("t", "flags"):
            np.testing.assert_array_equal(x, y, err_msg=name)
        elif values:
            _assert_close(x, y, atol, relative, name)
        else:
            np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=f"{name}: NaN pattern")
    if whole and values:
        _assert_close(a.final_state.X, b.final_state.X, atol, relative, "final_state.X")


def eig_distances(got, want) -> np.ndarray:
    """Distances |got_i - want_j| of the best one-to-one matching of two eigenvalue sets, in the
    order of ``got``."""
    got, want = np.asarray(got, dtype=complex).ravel(), np.asarray(want, dtype=complex).ravel()
    assert got.shape == want.shape, (got, want)
    cost = np.abs(got[:, None] - want[None, :])
    r, c = linear_sum_assignment(cost)
    return cost[r, c]


def eig_match(got, want) -> float:
    """Largest distance in the best one-to-one matching of two eigenvalue sets."""
    return float(eig_distances(got, want).max())


# ----------------------------------------------------------------------------------------------
# a second plant
# ----------------------------------------------------------------------------------------------

def quadruple_tank() -> ff.LinearPlant:
    """The quadruple-tank process of Johansson (2000) at P- (``forklift_ftc.models.literature``)
    with the levels themselves as the sensors (C = I, sensors h1..h4)."""
    from forklift_ftc.models.literature import quadruple_tank as qt

    return qt(kc=1.0).replace(sensor_names=("h1", "h2", "h3", "h4"), name="quadruple-tank-levels")


# ----------------------------------------------------------------------------------------------
# the command line, in-process
# ----------------------------------------------------------------------------------------------

def run_cli(argv, capsys=None):
    """(exit code, stdout, stderr) of ``forklift_ftc.cli.main(argv)``; argparse errors arrive as
    SystemExit; any other exception fails the test (the CLI must never let one escape)."""
    from forklift_ftc.cli import main

    buf_out, buf_err = io.StringIO(), io.StringIO()
    ctx = contextlib.nullcontext() if capsys else contextlib.ExitStack()
    with ctx as stack:
        if stack is not None:
            stack.enter_context(contextlib.redirect_stdout(buf_out))
            stack.enter_context(contextlib.redirect_stderr(buf_err))
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
        except Exception as exc:  # noqa: BLE001 - the CLI must never let one escape
            pytest.fail(f"main({argv}) raised {type(exc).__name__}: {exc}")
    if capsys:
        out, err = capsys.readouterr()
    else:
        out, err = buf_out.getvalue(), buf_err.getvalue()
    return code, out, err


def assert_one_line_error(code, out, err, pattern, command=None):
    """Exit code 2 and exactly one ``forklift-ftc [command] ... error: ...`` line on stderr that
    matches ``pattern`` (case-insensitive); no traceback anywhere."""
    assert code == 2, f"exit code {code}; stderr: {err!r}"
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, f"stderr is not one line: {err!r}"
    assert err.endswith("\n")
    assert lines[0].startswith("forklift-ftc") and "error:" in lines[0], lines[0]
    if command:
        assert lines[0].startswith(f"forklift-ftc {command}"), lines[0]
    assert re.search(pattern, lines[0], re.IGNORECASE), f"{pattern!r} not in {lines[0]!r}"
    assert "Traceback" not in out
