"""The step's elementary functions (runtime/elementary.py): accurate, and the same bits in numba
and in their C spelling, so that every target of the step computes the same numbers."""

import ctypes
import math
import shutil

import numpy as np
import pytest

from forklift_ftc import codegen
from forklift_ftc.runtime import elementary as EL

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                              reason="no C compiler")


def _inputs():
    rng = np.random.default_rng(17)
    tanh_x = np.concatenate([rng.uniform(-1, 1, 20000), rng.uniform(-25, 25, 20000), rng.uniform(-1e-6, 1e-6, 2000),
                             np.linspace(0.17, 0.18, 2001), np.linspace(0.545, 0.552, 2001),     # k = 0 -> 1
                             np.linspace(0.86, 0.88, 2001),                                        # the formulas' switch
                             [0.0, -0.0, 1e-300, -1e-300, 19.0, 20.0, 21.0, -30.0, math.nan]])
    sin_x = np.concatenate([rng.uniform(-4, 4, 20000), rng.uniform(-2e3, 2e3, 20000), rng.uniform(-1e6, 1e6, 2000),
                            rng.uniform(1e6, 1e9, 2000),                                           # beyond SIN_LIMIT
                            [0.0, math.pi, -math.pi / 2, 1e-300, EL.SIN_LIMIT, -EL.SIN_LIMIT, math.nan]])
    return tanh_x, sin_x


def test_the_step_sine_and_tanh_are_accurate():
    tanh_x, sin_x = _inputs()
    t = np.array([EL.lane_tanh(v) for v in tanh_x])
    ok = ~np.isnan(tanh_x)
    ref = np.tanh(tanh_x[ok])
    assert float(np.max(np.abs(t[ok] - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300)))) <= 3.0
    s = np.array([EL.ftc_sin(v) for v in sin_x])
    ok = ~np.isnan(sin_x)
    assert float(np.max(np.abs(s[ok] - np.sin(sin_x[ok])))) <= 2.3e-16
    beyond = np.abs(sin_x) > EL.SIN_LIMIT
    np.testing.assert_array_equal(s[beyond], np.sin(sin_x[beyond]))     # the C library's, exactly
    assert math.isnan(t[-1]) and math.isnan(s[-1])


@needs_cc
def test_the_c_spelling_computes_the_same_bits(tmp_path):
    """c_source() compiled with the project's flags (ISO C99, no contraction) against the numba
    functions, bit for bit over the accuracy test's inputs (NaN for NaN)."""
    src = "\n".join(["#include <math.h>", "#include <stdint.h>", "#include <string.h>", "", EL.c_source(), "",
                     "void tanh_v(const double *x, double *y, long n) { long i; for (i = 0; i < n; ++i) y[i] = ftc_tanh(x[i]); }",
                     "void sin_v(const double *x, double *y, long n) { long i; for (i = 0; i < n; ++i) y[i] = ftc_sin(x[i]); }",
                     ""])
    (tmp_path / "el.c").write_text(src)
    lib = ctypes.CDLL(str(codegen.compile_c(tmp_path, ["el.c"], "libel.so")))
    tanh_x, sin_x = _inputs()
    for name, xs, fn in (("tanh_v", tanh_x, EL.lane_tanh), ("sin_v", sin_x, EL.ftc_sin)):
        x = np.ascontiguousarray(xs)
        out = np.empty_like(x)
        f = getattr(lib, name)
        f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long]
        f(x.ctypes.data, out.ctypes.data, x.size)
        ref = np.array([fn(v) for v in x])
        np.testing.assert_array_equal(out.view(np.int64)[~np.isnan(ref)], ref.view(np.int64)[~np.isnan(ref)], err_msg=name)
        assert np.array_equal(np.isnan(out), np.isnan(ref)), name
