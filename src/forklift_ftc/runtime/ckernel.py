"""The generic C kernel: the whole step printed as C (:class:`.print_c.GenericCPrinter`), compiled
once into a shared library and called through ctypes on the scalar kernel's own arrays.

It runs what :func:`.kernel.run` runs (theta, measure, process, fault_equivalent, record,
advance_algorithm, advance_plant), from the same definition (:mod:`.step`), so a single run, a
batch or a campaign chunk can go through C (``simulate_batch(engine="c")``).  The C keeps the
definition's order of operations (ISO C, ``-ffp-contract=off``), as the numba kernel does (IEEE
arithmetic, :data:`.elementary.FASTMATH`), with the step's own tanh and sine: the two give the
same bits (``scripts/engines_agree.py``).  The library is cached in the kernel directory
(:func:`.batch_kernel.kernel_dir`) under the hash of its source.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from .print_c import GenericCPrinter

#: the compiler flags of every C build of the project (the generated Makefile's too)
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2", "-ffp-contract=off")


class CompilerError(ParameterError):
    """No C compiler, or the generated C did not compile."""


def find_compiler() -> str:
    """The C compiler: ``$CC``, else cc, gcc or clang on the PATH."""
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    raise CompilerError("no C compiler found: set CC or install cc/gcc/clang (the C engine and codegen need one)")


def compile_c(directory, sources, output, *, shared=True, link=True, cc=None, extra_flags=()) -> Path:
    """Compile ``sources`` (file names in ``directory``) with :data:`CFLAGS` into ``output``: a
    shared library, a program (``shared=False``) or an object (``link=False``, one source);
    raises :class:`CompilerError` with the compiler's first message."""
    d = Path(directory)
    cc = cc or find_compiler()
    if link:
        cmd = [cc, *CFLAGS, *extra_flags, *(["-fPIC", "-shared"] if shared else []), "-o", str(output), *sources,
               "-lm"]
    else:
        cmd = [cc, *CFLAGS, *extra_flags, "-c", "-o", str(output), *sources]
    r = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    if r.returncode != 0:
        first = (r.stderr.strip().splitlines() or ["(no message)"])[0]
        raise CompilerError(f"{' '.join(cmd)} failed in {d}: {first}")
    return d / output


class KernelC:
    """The compiled generic C kernel.

    ``run_batch`` has the arguments and the effects of :func:`.kernel.run_batch` (one run after the
    other, on one core).
    """

    def __init__(self):
        pr = GenericCPrinter()
        src = pr.source()
        self.printer = pr
        digest = hashlib.sha256(src.encode()).hexdigest()[:16]
        from .batch_kernel import kernel_dir

        d = kernel_dir()
        lib = d / f"ftc_kernel_{digest}.so"
        if not lib.exists():
            tmp = d / f"ftc_kernel_{digest}.{os.getpid()}"
            tmp.mkdir(parents=True, exist_ok=True)
            (tmp / "ftc_kernel.c").write_text(src)
            compile_c(tmp, ["ftc_kernel.c"], "lib.so")
            os.replace(tmp / "lib.so", lib)
            shutil.rmtree(tmp, ignore_errors=True)
        self.path = lib
        self._lib = ctypes.CDLL(str(lib))
        f = self._lib.ftc_run
        vp, i64, dbl = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
        f.argtypes = [i64, i64, dbl, vp, vp, vp, vp, vp, i64, i64, vp, i64, i64, i64, vp, vp, vp]
        f.restype = i64
        g = self._lib.ftc_replay
        g.argtypes = [i64, dbl, vp, vp, vp, i64, vp, vp, vp, vp, i64, vp, i64, i64, i64, vp]
        g.restype = i64
        self._E = {}

    def _ext(self, I):
        key = tuple(int(v) for v in I[:8])
        if key not in self._E:
            from .schema import DIMS

            self._E[key] = self.printer.ext_values(dict(zip(DIMS, key)))
        return self._E[key]

    def run(self, k0, k1, dt, X, P, I, W, noise, kn0, log_every, rec, row0):
        """:func:`.kernel.run` in C: returns ``(k_end, next_row, status)``."""
        for name, a, dt_ in (("X", X, np.float64), ("P", P, np.float64), ("W", W, np.float64),
                             ("noise", noise, np.float64), ("rec", rec, np.float64), ("I", I, np.int64)):
            if a.dtype != dt_ or not a.flags.c_contiguous:
                raise ParameterError(f"{name} must be a C-contiguous {np.dtype(dt_).name} array")
        E = self._ext(I)
        k_end = ctypes.c_int64(0)
        status = ctypes.c_int64(0)
        row = self._lib.ftc_run(int(k0), int(k1), float(dt), X.ctypes.data, P.ctypes.data, I.ctypes.data,
                                W.ctypes.data, noise.ctypes.data, int(kn0), int(log_every), rec.ctypes.data,
                                rec.shape[0], rec.shape[1], int(row0), E.ctypes.data, ctypes.byref(k_end),
                                ctypes.byref(status))
        return int(k_end.value), int(row), int(status.value)

    def replay(self, k0, dt, Y, Uin, Un, X, P, I, W, log_every, rec, row0):
        """:func:`.kernel.replay` in C: returns the next row."""
        arrs = (("Y", Y, np.float64), ("Uin", Uin, np.float64), ("Un", Un, np.float64), ("X", X, np.float64),
                ("P", P, np.float64), ("W", W, np.float64), ("rec", rec, np.float64), ("I", I, np.int64))
        for name, a, dt_ in arrs:
            if a.dtype != dt_ or not a.flags.c_contiguous:
                raise ParameterError(f"{name} must be a C-contiguous {np.dtype(dt_).name} array")
        return int(self._lib.ftc_replay(int(k0), float(dt), Y.ctypes.data, Uin.ctypes.data, Un.ctypes.data, Y.shape[0],
                                        X.ctypes.data, P.ctypes.data, I.ctypes.data, W.ctypes.data, int(log_every),
                                        rec.ctypes.data, rec.shape[0], rec.shape[1], int(row0),
                                        self._ext(I).ctypes.data))

    def run_batch(self, k0, k1, dt, Xs, Ps, I, Ws, noises, kn0, log_every, recs, rows, status, kend):
        """:func:`.kernel.run_batch` in C, one run after the other."""
        I = np.ascontiguousarray(I, dtype=np.int64)
        for r in range(Xs.shape[0]):
            if status[r] != 0 or k0[r] >= k1[r]:
                continue
            ke, rw, st = self.run(k0[r], k1[r], dt, Xs[r], Ps[r], I, Ws[r], np.ascontiguousarray(noises[r]), kn0,
                                  log_every, recs[r], rows[r])
            kend[r] = ke
            rows[r] = rw
            status[r] = st


@functools.lru_cache(maxsize=1)
def kernel_c() -> KernelC:
    """The generic C kernel of this process (compiled on first use, about 1 s; cached on disk)."""
    return KernelC()
