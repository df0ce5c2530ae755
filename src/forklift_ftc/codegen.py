"""C code for a vehicle ECU from a design, and a Python wrapper that runs it (theory §6.1).

``generate_c`` prints the run-time step of a design (observer, thresholds, decisions, ISMC: the
numba kernel's ``theta_eval`` / ``process`` / ``advance_algorithm``, from their one definition in
:mod:`forklift_ftc.runtime.step`) as a C99 project: ``ftc.h`` (the state and workspace structures,
``ftc_init / ftc_step / ftc_reset``), ``ftc.c`` (the specialised step; the gains as ``const``
data), ``main.c`` (streams a CSV log through the step) and a ``Makefile``.  :class:`CStep` builds
the shared library and calls it through ctypes on the kernel's own flat arrays, so a scenario, a
log or a campaign run can go through the C step.

Everything here sits at the edge (files, a compiler): the printer itself is
:mod:`forklift_ftc.runtime.print_c`.

Signal names: the generated C indexes the sensors and inputs by position (no C identifier is made
from a name); the names appear only in comments (written through
:func:`~forklift_ftc.runtime.print_c.c_comment`, so ``*/`` or a trigraph in a name cannot end or
change one) and in the CSV header ``main.c`` prints (a C string literal,
:func:`~forklift_ftc.runtime.print_c.c_string`).  A name that would corrupt that header (a comma,
a double quote, a control character such as a line break) is refused (:data:`CSV_UNSAFE`), not
escaped: a quoted or altered column name would not be the name the plant file gives.
"""

from __future__ import annotations

import ctypes
import datetime
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .errors import ArgumentTypeError, ParameterError
from .realtime import pack_realtime
from .runtime.ckernel import CFLAGS, CompilerError, compile_c, find_compiler  # noqa: F401 (re-exported)
from .runtime.print_c import CPrinter, c_comment, c_string

#: characters a sensor or input name cannot hold in the CSV header of ``main.c``: the separator,
#: the double quote and the control characters (line breaks, tab; C0, DEL, C1, U+2028/2029)
CSV_UNSAFE = re.compile(r'[,"\x00-\x1f\x7f-\x9f\u2028\u2029]')

@dataclass(frozen=True)
class CProject:
    """A generated C project.

    Attributes
    ----------
    files : dict      file name -> text (ftc.h, ftc.c, main.c, Makefile)
    real : str        "double" or "float"
    dims : dict       n, m, p, q, d of the design
    sensors, monitored, inputs : tuple of str
    dt : float        sample time [s]
    observer_only : bool   no controller: the input is read from the log (main.c) or given
    reference : str   "input": ``ftc_step`` takes the reference (or, observer only, the applied
                      input) as an argument; "table": the scenario's steps compiled in
    """

    files: dict
    real: str
    dims: dict
    sensors: tuple
    monitored: tuple
    inputs: tuple
    dt: float
    observer_only: bool
    layout: object = field(repr=False)
    reference: str = "table"

    def write(self, out) -> Path:
        """Write the files into directory ``out`` (created); return it."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        for name, text in self.files.items():
            (out / name).write_text(text, encoding="utf-8")
        return out


def generate_c(observer, controller=None, *, theta=None, reference=(), discretisation="zoh", real="double",
               description="", reference_source="table") -> CProject:
    """The C99 project of a design's run-time step.

    Parameters
    ----------
    observer : ObserverDesign      its ``dt`` [s] is the step's sample time
    controller : ControllerDesign, optional   None: observer only (the input comes from the caller)
    theta : Theta, optional        the known output disturbance model
    reference : sequence of Step   the commanded reference r(t) (piecewise constant, as const data)
    discretisation : {"zoh", "euler"}   the observer's model over a sample (as :class:`RealtimeFTC`)
    real : {"double", "float"}     the scalar type of the build
    description : str              what produced the design (printed in the files' comment header)
    reference_source : {"table", "input"}
        ``"table"``: ``reference`` compiled in as constants; ``"input"``: ``ftc_step`` takes the
        reference ``r`` (m,) as an argument (an ECU's driver command), and with no controller the
        input applied to the plant (``reference`` must then be empty)

    Returns
    -------
    CProject
    """
    if reference_source not in ("table", "input"):
        raise ParameterError(f"reference_source must be 'table' or 'input', got {reference_source!r}")
    if reference_source == "input" and tuple(reference):
        raise ParameterError("reference_source='input' takes r as the step's argument: give no reference table")
    layout, P, _ = pack_realtime(observer, controller, theta=theta, reference=reference, discretisation=discretisation)
    return generate_c_packed(layout, P, observer=observer, controller=controller, real=real,
                             description=description, discretisation=discretisation,
                             reference_source=reference_source)


def generate_c_packed(layout, P, *, observer, controller=None, real="double", description="",
                      discretisation="zoh", truth=False, reference_source="table") -> CProject:
    """:func:`generate_c` from a run already packed for the kernel (``layout``, ``P`` (nP,), as
    :func:`forklift_ftc.sim.simulate.pack_run` or :class:`RealtimeFTC` make them); the step reads
    the observer's, the controller's and the reference's blocks of P.  ``truth=True`` (a packed
    simulation run) adds the run's simulated truth, specialised too, and ``ftc_simulate`` (a whole
    run in C, for benchmarks and checks; never an ECU's code).

    Raises
    ------
    ParameterError
        A sensor or input name holds a character of :data:`CSV_UNSAFE` (it would corrupt the CSV
        header ``main.c`` prints): the message names it.
    """
    if real not in ("double", "float"):
        raise ParameterError(f"real must be 'double' or 'float', got {real!r}")
    if len(observer.monitored) == 0:
        raise ParameterError("the design monitors no sensor: there is no step to print")
    plant = observer.plant
    sensors = tuple(plant.sensor_names)
    inputs = tuple(getattr(plant, "input_names", None) or [f"u{j + 1}" for j in range(plant.n_inputs)])
    for kind, names in (("sensor", sensors), ("input", inputs)):
        bad = [s for s in names if CSV_UNSAFE.search(s)]
        if bad:
            raise ParameterError(f"{kind} names must hold no comma, double quote or control character (line break, "
                                 f"tab): they are columns of the CSV header main.c prints; got "
                                 f"{', '.join(map(repr, bad))} (rename them in the plant)")
    pr = CPrinter(layout, P, dt=observer.dt, rho0=observer.rho0, real=real, truth=truth, reference=reference_source)
    banner = _banner(observer, controller, real=real, description=description, discretisation=discretisation)
    h, c = pr.sources(header_name="ftc.h", banner=banner)
    monitored = tuple(observer.monitored_names)
    files = {"ftc.h": h, "ftc.c": c,
             "main.c": _main_c(sensors, monitored, inputs, observer_only=controller is None, real=real,
                               reference=reference_source),
             "Makefile": _makefile()}
    return CProject(files, real, dict(layout.dims), sensors, monitored, inputs, float(observer.dt),
                    controller is None, layout, reference_source)


def _banner(observer, controller, *, real, description, discretisation):
    plant = observer.plant
    lines = [f"   forklift-ftc {__version__}, generated {datetime.date.today().isoformat()}",
             f"   design: {description}" if description else "   design: (given objects)",
             f"   sensors {list(plant.sensor_names)}, monitored {list(observer.monitored_names)}, dt = {observer.dt:g} s,"
             f" {real} precision, plant model {discretisation}",
             f"   observer: a_f = {observer.aug.a_f:g}, fhat_mode = {observer.fhat_mode}, T_d = {observer.T_d:g} s,"
             f" threshold {'adaptive' if getattr(observer, 'threshold', None) is not None else 'fixed'}"
             f"{', calibrated' if getattr(observer, 'calibration', None) is not None else ''}"
             f"{', parity relations' if getattr(observer, 'parity', None) is not None else ''}",
             ("   controller: " + (f"{controller.variant}, T_r = {controller.T_r:g} s, x_c from the "
                                   f"{getattr(controller, 'state_source', 'measurement')}")
              if controller is not None else "   controller: none (observer only; the input is given)"),
             "   Do not edit: regenerate with `forklift-ftc codegen`."]
    return "\n".join(lines)


def _main_c(sensors, monitored, inputs, *, observer_only, real, reference="table"):
    p, m, q = len(sensors), len(inputs), len(monitored)
    by_arg = reference == "input"
    cols_in = ["t"] + list(sensors) + (list(inputs) if observer_only else
                                       [f"r_{u}" for u in inputs] if by_arg else [])
    cols_out = (["t"] + [f"u_{u}" for u in inputs] + [f"fhat_{s}" for s in monitored] + [f"J_{s}" for s in monitored]
                + [f"flag_{s}" for s in monitored])
    fmt = "%.17g" if real == "double" else "%.9g"
    header = c_string(",".join(cols_out) + "\n")
    lines = [
        "/* main.c: streams a CSV log through the step (stdin -> stdout). Printed by forklift_ftc.codegen.",
        f"   input  columns: {c_comment(','.join(cols_in))}   (a header line first; an empty field or nan = dropout)",
        f"   output columns: {c_comment(','.join(cols_out))} */",
        "#include <math.h>", "#include <stdio.h>", "#include <stdlib.h>", "#include <string.h>", '#include "ftc.h"', "",
        f"#define N_IN {len(cols_in)}", "",
        "static int parse(char *line, double v[N_IN]) {",
        "    int k = 0;", "    char *s = line;",
        "    while (k < N_IN) {",
        "        char *end;", "        double d = strtod(s, &end);",
        "        if (end == s) {", "            d = NAN;", "        }",
        "        v[k++] = d;",
        "        s = strchr(end, ',');",
        "        if (s == NULL) {", "            break;", "        }",
        "        ++s;", "    }",
        "    return k;", "}", "",
        "int main(void) {",
        "    static ftc_state_t x;", "    static ftc_work_t w;",
        "    char line[8192];", "    double v[N_IN];", "    ftc_real y[FTC_P];", "    long row = 0;", "    int i;",
        "    ftc_init(&x, &w);",
        "    if (fgets(line, sizeof line, stdin) == NULL) {", "        return 1;", "    }",
        f"    fputs({header}, stdout);",
        "    while (fgets(line, sizeof line, stdin) != NULL) {",
        "        ++row;",
        "        if (parse(line, v) != N_IN) {",
        '            fprintf(stderr, "row %ld: expected %d columns\\n", row, N_IN);', "            return 2;", "        }",
        "        if (isnan(v[0])) {",
        '            fprintf(stderr, "row %ld: the time (column 1) is not a number\\n", row);', "            return 2;",
        "        }",
        "        for (i = 0; i < FTC_P; ++i) {", "            y[i] = (ftc_real)v[1 + i];", "        }",
    ]
    if by_arg:                  # the reference (observer only: the applied input) is the step's argument
        lines += [
            "        {", "            ftc_real r[FTC_M];",
            "            for (i = 0; i < FTC_M; ++i) {", "                r[i] = (ftc_real)v[1 + FTC_P + i];", "            }",
            "            ftc_step(&x, &w, y, r, (ftc_real)v[0]);", "        }",
        ]
    elif observer_only:
        lines += [
            "        for (i = 0; i < FTC_P; ++i) {", "            w.y[i] = y[i];", "        }",
            "        ftc_process(&x, &w, (ftc_real)v[0]);",
            "        {", "            double un = 0.0;",
            "            for (i = 0; i < FTC_M; ++i) {",
            f"                w.u[i] = (ftc_real)v[1 + FTC_P + i];", "                un += v[1 + FTC_P + i] * v[1 + FTC_P + i];",
            "            }", "            w.unorm[0] = (ftc_real)sqrt(un);", "        }",
            "        ftc_advance(&x, &w);",
        ]
    else:
        lines += ["        ftc_step(&x, &w, y, (ftc_real)v[0]);"]
    lines += [
        f'        printf("{fmt}", v[0]);',
        f'        for (i = 0; i < FTC_M; ++i) printf(",{fmt}", (double)w.u[i]);',
        f'        for (i = 0; i < FTC_Q; ++i) printf(",{fmt}", (double)w.fd[i]);',
        f'        for (i = 0; i < FTC_Q; ++i) printf(",{fmt}", (double)w.Jt[i]);',
        '        for (i = 0; i < FTC_Q; ++i) printf(",%d", x.flag[i] > 0.5);',
        '        printf("\\n");',
        "    }", "    return 0;", "}", ""]
    del p, m, q
    return "\n".join(lines)


def _makefile():
    flags = " ".join(CFLAGS)
    return "\n".join([
        "# Makefile printed by forklift_ftc.codegen: `make` builds ftc_main and libftc.so; `make stack` the stack use",
        "CC ?= cc", f"CFLAGS ?= {flags}", "", ".PHONY: all stack clean", "", "all: ftc_main libftc.so", "",
        "ftc_main: main.c ftc.c ftc.h", "\t$(CC) $(CFLAGS) -o $@ main.c ftc.c -lm", "",
        "libftc.so: ftc.c ftc.h", "\t$(CC) $(CFLAGS) -fPIC -shared -o $@ ftc.c -lm", "",
        "stack: ftc.c ftc.h", "\t$(CC) $(CFLAGS) -fstack-usage -c -o ftc.o ftc.c && cat ftc.su", "",
        "clean:", "\trm -f ftc_main libftc.so ftc.o ftc.su", ""])


def build(project_dir, *, cc=None, target="libftc.so", extra_flags=()) -> Path:
    """Compile the project in ``project_dir`` (as its Makefile does) into ``target`` (a shared
    library ``libftc.so`` or the program ``ftc_main``); return its path.

    Raises
    ------
    CompilerError   no compiler, or the compiler's message where the code does not compile
    """
    if target == "libftc.so":
        return compile_c(project_dir, ["ftc.c"], target, cc=cc, extra_flags=extra_flags)
    if target == "ftc_main":
        return compile_c(project_dir, ["main.c", "ftc.c"], target, shared=False, cc=cc, extra_flags=extra_flags)
    raise ParameterError(f"target must be 'libftc.so' or 'ftc_main', got {target!r}")


def inspect_build(project_dir, *, cc=None) -> dict:
    """Compile ``ftc.c`` of a written project to an object with ``-fstack-usage`` and read it back:
    the compiler and flags, the stack use of each function [bytes] (from the ``.su`` file), the
    object's undefined symbols (``nm -u``) and which of them are heap calls (malloc, calloc,
    realloc, free).  Also builds ``ftc_main`` (raises :class:`CompilerError` where either fails)."""
    d = Path(project_dir)
    cc = cc or find_compiler()
    compile_c(d, ["ftc.c"], "ftc.o", link=False, cc=cc, extra_flags=("-fstack-usage",))
    build(d, cc=cc, target="ftc_main")
    stack = {}
    su = d / "ftc.su"
    if su.exists():
        for line in su.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[-2].isdigit():
                stack[parts[0].split(":")[-1]] = int(parts[-2])
    undefined = []
    if shutil.which("nm"):
        r = subprocess.run(["nm", "-u", "ftc.o"], cwd=d, capture_output=True, text=True)
        undefined = sorted({ln.split()[-1] for ln in r.stdout.splitlines() if ln.strip()})
    heap = [s for s in undefined if s.split("@")[0] in ("malloc", "calloc", "realloc", "free")]
    return {"compiler": cc, "flags": list(CFLAGS), "stack_bytes": stack, "undefined": undefined, "heap": heap}


class CStep:
    """The generated C step, loaded through ctypes.

    Parameters
    ----------
    project : CProject
    directory : path   where the project is written and built

    The C structures are laid out as the kernel's flat X and W arrays. In a double build they are
    those arrays (float64): :attr:`X`, :attr:`W`. In a single build :attr:`W` is float32 and the
    state is a structured array :attr:`state` (float32 fields, the time-valued ones float64,
    ``print_c.TIME_STATES``); :meth:`load_state` / :meth:`store_state` copy it from / to a flat
    float64 X.  ``u``, ``f_hat`` (the estimates the flags test), ``J``, ``flags`` are views.
    """

    def __init__(self, project: CProject, directory):
        if not isinstance(project, CProject):
            raise ArgumentTypeError(f"project must be a CProject, got {type(project).__name__}")
        self.project = project
        d = project.write(directory)
        self.path = build(d)
        self._lib = ctypes.CDLL(str(self.path.resolve()))
        dtype = np.float64 if project.real == "double" else np.float32
        creal = ctypes.c_double if project.real == "double" else ctypes.c_float
        lay = project.layout
        self.dtype = dtype
        from .runtime.print_c import TIME_STATES, state_fields

        self._fields = [f for f in state_fields(*(lay.dims[c] for c in "nmpq")) if f[1] > 0]
        if project.real == "double":
            self.X = np.zeros(lay.nX, dtype=dtype)
            self.state = None
            px = self.X
        else:                               # the C struct: float32 arrays, the times float64 (C alignment)
            sdt = np.dtype([(nm, np.float64 if nm in TIME_STATES else np.float32, (sz,))
                            for nm, sz, _, _ in self._fields], align=True)
            self.state = np.zeros(1, dtype=sdt)
            self.X = None
            px = self.state
        self.W = np.zeros(lay.nW, dtype=dtype)
        self._y = np.zeros(lay.dims["p"], dtype=dtype)
        vp = ctypes.c_void_p
        by_arg = project.reference == "input"
        self._r = np.zeros(lay.dims["m"], dtype=dtype)
        for name, args in (("ftc_init", [vp, vp]), ("ftc_reset", [vp, vp]),
                           ("ftc_step", [vp, vp, vp] + ([vp] if by_arg else []) + [ctypes.c_double]),
                           ("ftc_process", [vp, vp] + ([vp] if by_arg else []) + [ctypes.c_double]),
                           ("ftc_advance", [vp, vp])):
            f = getattr(self._lib, name)
            f.argtypes = args
            f.restype = None
        self._px = px.ctypes.data
        self._pw = self.W.ctypes.data
        self._py = self._y.ctypes.data
        for name in ("ftc_sizeof_state", "ftc_sizeof_work"):
            getattr(self._lib, name).restype = ctypes.c_ulong
        want = (px.dtype.itemsize * px.size, self.W.nbytes)
        got = (self._lib.ftc_sizeof_state(), self._lib.ftc_sizeof_work())
        if got != want:
            raise CompilerError(f"the compiled structures have {got} bytes, the wrapper expects {want}")
        self.reset()
        self.u = self.W[lay.W_slices["u"]]
        self.f_hat = self.W[lay.W_slices["fd"]]
        self.J = self.W[lay.W_slices["Jt"]]
        self.flags = lay.view(self.X, "dstate", "flag") if self.X is not None else self.state["flag"][0]
        del creal

    def load_state(self, X: np.ndarray):
        """Copy a flat float64 state ``X`` (nX,) of the kernel's layout into the C state."""
        if self.X is not None:
            self.X[:] = X
            return
        lay = self.project.layout
        for nm, sz, blk, start in self._fields:
            o = lay.X_slices[blk].start + start
            self.state[nm][0] = X[o:o + sz]

    def store_state(self, X: np.ndarray):
        """Copy the C state into a flat float64 ``X`` (nX,) of the kernel's layout."""
        if self.X is not None:
            X[:] = self.X
            return
        lay = self.project.layout
        for nm, sz, blk, start in self._fields:
            o = lay.X_slices[blk].start + start
            X[o:o + sz] = self.state[nm][0]

    def reset(self):
        """``ftc_init``: the initial state, a zero workspace."""
        self._lib.ftc_init(self._px, self._pw)

    def step(self, y, t: float, r=None) -> np.ndarray:
        """``ftc_step`` on sample ``y`` (p,) at time ``t`` [s]; returns the command ``u`` (a view).
        ``r`` (m,): the reference (observer only: the applied input) of a build whose reference is
        the step's argument (``reference_source="input"``); None for a build with the table."""
        self._y[:] = y
        if self.project.reference == "input":
            if r is None:
                raise ParameterError("this build takes the reference r (m,) as the step's argument: give r")
            self._r[:] = r
            self._lib.ftc_step(self._px, self._pw, self._py, self._r.ctypes.data, t)
        else:
            if r is not None:
                raise ParameterError("this build has its reference compiled in (reference_source='table'): "
                                     "give no r")
            self._lib.ftc_step(self._px, self._pw, self._py, t)
        return self.u

    def process(self, t: float, r=None):
        """``ftc_process`` on the reading already in W["y"] (the first half of a step); ``r`` as
        for :meth:`step`."""
        if self.project.reference == "input":
            if r is None:
                raise ParameterError("this build takes the reference r (m,) as the step's argument: give r")
            self._r[:] = r
            self._lib.ftc_process(self._px, self._pw, self._r.ctypes.data, t)
        else:
            self._lib.ftc_process(self._px, self._pw, t)

    def advance(self):
        """``ftc_advance`` (the second half of a step)."""
        self._lib.ftc_advance(self._px, self._pw)

    def _check(self, X, W):
        if self.project.real != "double":
            raise ArgumentTypeError("the kernel's flat arrays run through a double build only (a single build's "
                                    "state holds float64 times: use load_state / process / store_state)")
        if X.dtype != self.dtype or W.dtype != self.dtype:
            raise ArgumentTypeError(f"X and W must be {np.dtype(self.dtype).name} arrays for a {self.project.real} "
                                    f"build, got {X.dtype} and {W.dtype}")
        if X.shape != self.X.shape or W.shape != self.W.shape or not (X.flags.c_contiguous and W.flags.c_contiguous):
            raise ArgumentTypeError(f"X, W must be contiguous of shapes {self.X.shape}, {self.W.shape}, got "
                                    f"{X.shape}, {W.shape}")

    def process_arrays(self, X: np.ndarray, W: np.ndarray, t: float):
        """``ftc_process`` in place on flat arrays laid out as the kernel's ``X`` (nX,) and ``W``
        (nW,) (the reading in W["y"], theta in W["theta"]), of the build's type (float64: the kernel's
        own arrays); a build with the reference compiled in."""
        self._check(X, W)
        if self.project.reference != "table":
            raise ParameterError("process_arrays needs a build with the reference compiled in (reference_source='table')")
        self._lib.ftc_process(X.ctypes.data, W.ctypes.data, t)

    def advance_arrays(self, X: np.ndarray, W: np.ndarray):
        """``ftc_advance`` in place on the kernel's own flat arrays."""
        self._check(X, W)
        self._lib.ftc_advance(X.ctypes.data, W.ctypes.data)


def simulate_c(scenario, directory, *, observer=None, controller=None, real="double"):
    """Run a scenario closed loop with the generated C step in place of the kernel's ``process``
    / ``advance_algorithm``; the simulated truth (faults, measurement, plant, in float64) and the
    record are the kernel's own.  Returns the :class:`~forklift_ftc.sim.simulate.SimResult`, as
    :func:`forklift_ftc.simulate` does (every step recorded), and the :class:`CStep`.

    ``real="float"``: the algorithm's states and workspace are held in float32 between steps, as
    on a single-precision ECU (the plant's own state stays float64).
    A Python loop over the steps (about 10 us per step): for checks, not for campaigns.
    """
    from .runtime import kernel as K
    from .sim.simulate import (SimState, initial_state_vector, noise_block, pack_run, record_columns,
                               resolve_designs, result_from_record)

    observer, controller = resolve_designs(scenario, observer, controller)
    spec = pack_run(scenario, observer, controller)
    lay = spec.layout
    cs = CStep(generate_c_packed(lay, spec.P, observer=observer, controller=controller, real=real,
                                 discretisation=scenario.discretisation), directory)
    single = real == "float"
    xs = lay.X_slices["x"]
    dims = tuple(lay.dims[k] for k in ("n", "m", "p", "q"))
    k1 = scenario.n_steps
    X = initial_state_vector(lay, observer.rho0)
    W = np.zeros(lay.nW)
    P, I = spec.P, lay.I
    noise = noise_block(spec.noise_faults, 0, k1, lay.dims["nn"])
    rec = np.full((k1, record_columns(*dims)["_width"]), np.nan)
    dt = scenario.dt
    status = K.STATUS_OK
    k = 0
    while k < k1:
        t = k * dt
        K.theta_eval(t, P, I, W)
        K.measure(k, t, X, P, I, W, noise)
        if single:
            x_plant = X[xs].copy()
            cs.load_state(X)
            cs.W[:] = W
            cs.process(t)
            cs.store_state(X)
            W[:] = cs.W
            X[xs] = x_plant
        else:
            cs.process_arrays(X, W, t)
        K.fault_equivalent(I, W)
        K.record(rec, k, t, X, I, W)
        if single:
            cs.load_state(X)
            cs.W[:] = W
            cs.advance()
            cs.store_state(X)
            W[:] = cs.W
            X[xs] = x_plant
        else:
            cs.advance_arrays(X, W)
        status = K.advance_plant(dt, X, P, I, W)
        k += 1
        if status != K.STATUS_OK:
            break
    final = SimState(k, X, dims)
    return result_from_record(scenario, observer, controller, rec[:k], final, 1, status, lay), cs
