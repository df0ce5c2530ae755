"""Benchmarks (``make bench``): the paper's S1 closed loop, side by side.

(a) python-control ``NonlinearIOSystem`` with a discrete-time update (the NumPy reference step
    inside), (b) the plain NumPy reference loop, (c) the compiled engine, single run (the generated one-lane kernel, and the scalar kernel),
(d) the engine, batch of 1000 runs (the simd lane engine, and the scalar batch beside it), (e) the real-time stepper's latency per call from Python.
(a), (b), (c) are first checked to agree on the trajectories.  The floor is the kernel's own
multiply-add count divided by the machine's measured FMA throughput.  Writes
``benchmarks/results.md`` and prints it.

Run: ``make bench`` (or ``.venv/bin/python benchmarks/bench.py [--quick]``).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

import forklift_ftc as ff
from forklift_ftc.realtime import RealtimeFTC
from forklift_ftc.reference import NumpyLoop
from forklift_ftc.runtime.batch_kernel import LANES
from forklift_ftc.sim.batch import simulate_batch

DT = 1e-4


def kernel_macs(n, m, p, q, d) -> int:
    """Multiply-adds per step of the dense kernel (runtime/kernel.py), counted loop by loop for
    a closed loop after T_r with theta mode 0 (each product, and each dt * rate of an Euler
    update, is one multiply-add; a division counts as one)."""
    N = n + p
    theta = 2 * d                                   # omega t + phase, bias + amplitude sin
    measure = p * (n + d)                           # C x + H theta
    process = (2 * q * p                            # s = Dt e_y, Wf e_y
               + q                                  # nu = rho s / (|s| + delta)
               + p * d                              # y - H theta (theta known)
               + n * p                              # x_c = C^-1 y_m
               + m * n + m                          # sigma = Ss e_t - ..., ||sigma||
               + q + 1                              # ||f_hat||, k_f ||f_hat||
               + m * (2 * n + 2 * m))               # u = -K0 x_c - K e_t + N0 r - (Ss B)^-1 gain sigma / den
    algorithm = (m * n + m                          # surface integral and its Euler update
                 + n * (n + m) + n                  # reference model and its Euler update
                 + n * (n + m + p)                  # observer rows of the plant: A xh + B u + L e_y
                 + p * (n + d + 2 + p)              # filter rows: a_f (C xh + H theta - z + nu) + L e_y
                 + N                                # observer Euler update
                 + 3 * q                            # rho += dt eta |s| tanh(...)
                 + 2 * p)                           # z += dt a_f (y - z)
    plant = n * (n + m) + n                         # x += dt ((A + dA) x + (B + dB) u)
    return theta + measure + process + algorithm + plant


def _step_bodies(I, shared, lanes) -> list:
    """The lane kernel's step bodies as printed from the step's definition (runtime.print_lanes):
    the per-step values before the lane loops, then the lane loops of a step that is not logged
    (99 of 100 in the benchmark), as source text."""
    from forklift_ftc.runtime.print_lanes import LanePrinter

    pr = LanePrinter(np.asarray(I), lanes, dict(shared)).print_all()
    return ["\n".join(pr.step)] + ["\n".join(pr.bodies[k]) for k in ("theta", "output", "update", "gains")]


def generated_multiplies(I, shared, lanes) -> int:
    """Multiplications per step in the generated kernel's step bodies (after the batch's
    structural zeros and ones are compiled out); sin/tanh internals are not counted."""
    return sum(b.count(" * ") for b in _step_bodies(I, shared, lanes))


def _avx512() -> bool:
    try:
        return "avx512f" in Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False


def fma_throughput() -> tuple[float, str]:
    """Measured peak multiply-adds per second of ONE core: a single-threaded BLAS dgemm
    (n^3 multiply-adds for n x n), run in a subprocess with the BLAS thread count set to 1.

    OpenBLAS picks its kernels by the CPU it recognises: on an AMD Zen 5 (AVX-512) it picks its
    AVX2 "Haswell" kernels, which reach about 60 % of the core's peak (32 against 53 G/s
    measured, 2026-12-24).  Where the CPU has AVX-512, the dgemm is also run with OpenBLAS's
    AVX-512 kernels (``OPENBLAS_CORETYPE=SkylakeX``) and the faster of the two is the peak, so
    that the floor is the machine's and not the BLAS build's.

    Returns
    -------
    (rate in multiply-adds per second, the OpenBLAS core type that reached it)
    """
    import subprocess
    import sys

    code = ("import numpy as np, time\n"
            "n = 768\n"
            "a = np.random.rand(n, n); b = np.random.rand(n, n); a @ b\n"
            "best = min((lambda t: (a @ b, time.perf_counter() - t)[1])(time.perf_counter()) for _ in range(5))\n"
            "print(n ** 3 / best)\n")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    best = (0.0, "")
    for core in ([None, "SkylakeX"] if _avx512() else [None]):
        e = dict(env, OPENBLAS_CORETYPE=core) if core else env
        out = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, check=True)
        best = max(best, (float(out.stdout.strip()), core or "the BLAS's own choice"))
    return best


def cpu_name() -> str:
    """The CPU as /proc/cpuinfo names it (model name, family/model, AVX-512 or AVX2), where there
    is one; else the platform's machine name."""
    try:
        info = {}
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            k, _, v = line.partition(":")
            info.setdefault(k.strip(), v.strip())
            if not line.strip() and info:
                break
        flags = info.get("flags", "").split()
        simd = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
        return f"{info['model name']} (family {info['cpu family']}, model {info['model']}, {simd})"
    except (OSError, KeyError):
        return platform.processor() or platform.machine()


def time_it(fn, *, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


class _PackedLoop:
    """NumpyLoop's whole state as one vector, for python-control's update function."""

    def __init__(self, loop):
        self.loop = loop
        self.names = ("x", "z", "xh", "rho", "xs", "integ", "sig_off", "yhold", "t_exceed", "flag_time")

    def pack(self):
        L = self.loop
        parts = [np.atleast_1d(getattr(L, k)).astype(float) for k in self.names]
        parts += [L.flags.astype(float), L.corr.astype(float), np.array([float(L.initialised)])]
        return np.concatenate(parts)

    def unpack(self, v):
        L = self.loop
        o = 0
        for k in self.names:
            size = np.atleast_1d(getattr(L, k)).size
            setattr(L, k, v[o:o + size].copy())
            o += size
        q = L.flags.size
        L.flags = v[o:o + q] > 0.5
        L.corr = v[o + q:o + 2 * q] > 0.5
        L.initialised = bool(v[o + 2 * q] > 0.5)


def python_control_run(scn, obs, ctrl, k1):
    import control

    loop = NumpyLoop(scn, obs, ctrl)
    packed = _PackedLoop(loop)
    n = scn.plant.n_states

    def updfcn(t, xv, u, params):
        packed.unpack(xv)
        k = int(round(t / scn.dt))
        loop.step(k)
        return packed.pack()

    def outfcn(t, xv, u, params):
        return xv[:n]

    x0 = packed.pack()
    sys = control.nlsys(updfcn, outfcn, states=x0.size, inputs=0, outputs=n, dt=scn.dt, name="s1-loop")
    T = np.arange(k1) * scn.dt
    t0 = time.perf_counter()
    resp = control.input_output_response(sys, T, 0, x0)
    return time.perf_counter() - t0, resp.outputs.T


def live_latency(seconds: float = 2.0) -> dict:
    """(f) ``forklift_ftc.io.live.Monitor`` on a python-can virtual bus: ``seconds`` of the S1 CAN
    frames (scripts/make_example_logs.py, dt = 1e-3) replayed in real time by a thread; frame
    received -> diagnostic frame sent, p50 / p99 [us] over the samples (Monitor.latency)."""
    import gc
    import importlib.util
    import threading
    import uuid

    import can

    from forklift_ftc.io.live import Monitor

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("make_example_logs", root / "scripts" / "make_example_logs.py")
    mk = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mk)
    res, _ = mk.simulate("S1", 1e-3, 0.5 + seconds)
    frames = [f for f in mk.can_frames(res) if 0.3 <= f.timestamp < 0.3 + seconds]
    channel = f"bench-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    mon = Monitor(bus, root / "examples" / "logs" / "can.toml", dt=1e-3)

    def replay():
        out = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        start = time.time() + 0.05 - frames[0].timestamp
        for f in frames:
            wait = start + f.timestamp - time.time()
            if wait > 0:
                time.sleep(wait)
            out.send(f)
        out.shutdown()

    gc.collect()
    th = threading.Thread(target=replay, daemon=True)
    th.start()
    mon.run(duration=0.05 + seconds + 0.05)
    th.join(5)
    bus.shutdown()
    return mon.latency()


_C_DRIVER = r"""/* bench driver: the generated step over recorded samples in a C loop (best of 3) */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "ftc.h"

int main(int argc, char **argv) {
    static ftc_state_t x;
    static ftc_work_t w;
    long k, K, rep;
    double dt, best = 1e300, check = 0.0;
    double *Y;
    FILE *f;
    if (argc != 4) {
        return 2;
    }
    K = atol(argv[2]);
    dt = atof(argv[3]);
    Y = malloc(sizeof(double) * (size_t)K * FTC_P);
    f = fopen(argv[1], "rb");
    if (Y == NULL || f == NULL || fread(Y, sizeof(double), (size_t)K * FTC_P, f) != (size_t)K * FTC_P) {
        return 3;
    }
    fclose(f);
    for (rep = 0; rep < 3; ++rep) {
        struct timespec a, b;
        double s;
        ftc_init(&x, &w);
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (k = 0; k < K; ++k) {
            ftc_step(&x, &w, Y + k * FTC_P, (double)k * dt);
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        s = (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
        if (s < best) {
            best = s;
        }
        check += w.u[0];
    }
    printf("%.4f %.17g\n", best * 1e9 / (double)K, check);
    free(Y);
    return 0;
}
"""


def c_step_bench(scn, obs, ctrl, *, quick: bool) -> dict | None:
    """The generated C step (forklift_ftc.codegen) against the numba scalar kernel's algorithm, both
    in a compiled loop over the same recorded samples of S1 (the algorithm only: no plant), and the
    C step called per sample through ctypes beside RealtimeFTC.  None without a C compiler."""
    import subprocess
    import tempfile

    from numba import njit

    from forklift_ftc import codegen
    from forklift_ftc.runtime import kernel as K

    try:
        cc = codegen.find_compiler()
    except codegen.CompilerError:
        return None
    res = ff.simulate(scn)
    Y = np.ascontiguousarray(res.y)
    k = Y.shape[0]
    rt = RealtimeFTC.from_scenario(scn, obs, ctrl)

    @njit(cache=False)
    def numba_loop(Y, dt, X, P, I, W):
        s = 0.0
        w_u = I[K.OFF_W + K.W_U]
        for kk in range(Y.shape[0]):
            K.rt_step(Y[kk], kk * dt, dt, X, P, I, W)
            s += W[w_u]
        return s

    # the whole single run (truth, algorithm, record) in the generic kernels over run-time dimensions:
    # numba's scalar kernel against its C print (runtime/ckernel.py), same packed run
    from forklift_ftc.runtime.ckernel import kernel_c
    from forklift_ftc.runtime.layout import initial_state
    from forklift_ftc.sim.simulate import pack_run, record_columns

    spec = pack_run(scn, obs, ctrl)
    lay = spec.layout
    kc = kernel_c()
    width = record_columns(*(lay.dims[c] for c in "nmpq"))["_width"]
    runs = {}
    for name, fn in (("numba", K.run), ("c", kc.run)):
        best = np.inf
        for _ in range(3):
            X, W = initial_state(lay, obs.rho0), np.zeros(lay.nW)
            rec = np.zeros((k // 100 + 1, width))
            t0 = time.perf_counter()
            fn(0, k, scn.dt, X, spec.P, lay.I, W, np.zeros((1, 1)), 0, 100, rec, 0)
            best = min(best, time.perf_counter() - t0)
        runs[name] = best / k * 1e9
    X0 = rt._X.copy()
    best_nb = np.inf
    for _ in range(3):
        X, W = X0.copy(), np.zeros_like(rt._W)
        t0 = time.perf_counter()
        numba_loop(Y, scn.dt, X, rt._P, rt._layout.I, W)
        best_nb = min(best_nb, time.perf_counter() - t0)
    # RealtimeFTC's own kernel (the step printed for the design, theory §6.1) in a numba loop
    rt_kernel = rt._step
    ju = rt._layout.nX + rt._layout.W_slices["u"].start

    @njit(cache=False)
    def rt_loop(Y, dt, B):
        s = 0.0
        for kk in range(Y.shape[0]):
            rt_kernel(Y[kk], kk * dt, B)
            s += B[ju]
        return s

    B0 = rt._B.copy()
    rt_loop(Y[:10], scn.dt, B0.copy())
    best_rt = np.inf
    for _ in range(3):
        B = B0.copy()
        t0 = time.perf_counter()
        rt_loop(Y, scn.dt, B)
        best_rt = min(best_rt, time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as d:
        proj = codegen.generate_c(obs, ctrl, theta=scn.theta, reference=scn.reference, description="bench S1")
        proj.write(d)
        Path(d, "bench.c").write_text(_C_DRIVER)
        Y.tofile(Path(d, "y.bin"))
        codegen.compile_c(d, ["bench.c", "ftc.c"], "bench", shared=False, cc=cc)
        out = subprocess.run([str(Path(d, "bench")), "y.bin", str(k), repr(scn.dt)], cwd=d, check=True,
                             capture_output=True, text=True).stdout.split()
        ns_c = float(out[0])
        cs = codegen.CStep(proj, Path(d, "lib"))
        calls = min(k, 20000 if quick else 100000)
        lat = np.empty(calls)
        clock = time.perf_counter_ns
        for i in range(calls):
            t0 = clock()
            cs.step(Y[i], i * scn.dt)
            lat[i] = clock() - t0
        overhead = np.median([(lambda a=clock(): clock() - a)() for _ in range(2000)])
        info = codegen.inspect_build(d)
        # a whole simulated run in C, specialised to this run (truth included), beside the numba
        # kernel generated for the same run (engine="simd", one lane), both without design time
        import ctypes

        sim = codegen.generate_c_packed(lay, spec.P, observer=obs, controller=ctrl, truth=True)
        sd = Path(d, "sim")
        sim.write(sd)
        lib = ctypes.CDLL(str(codegen.compile_c(sd, ["ftc.c"], "libsim.so")))
        lib.ftc_simulate.restype = ctypes.c_long
        lib.ftc_simulate.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_long, ctypes.c_void_p]
        Uo = np.zeros((k, lay.dims["m"]))
        Nz = np.zeros((k, max(1, lay.dims["nn"])))
        ff.simulate(scn, observer=obs, controller=ctrl, log_every=100, engine="simd")      # compile
        # the two in turns (5 each, the best of each), so that their ratio sees the same machine
        best_sim = best_lane = np.inf
        for _ in range(5):
            X, W = initial_state(lay, obs.rho0), np.zeros(lay.nW)
            t0 = time.perf_counter()
            lib.ftc_simulate(X.ctypes.data, W.ctypes.data, Nz.ctypes.data, k, Uo.ctypes.data)
            best_sim = min(best_sim, time.perf_counter() - t0)
            t0 = time.perf_counter()
            ff.simulate(scn, observer=obs, controller=ctrl, log_every=100, engine="simd")
            best_lane = min(best_lane, time.perf_counter() - t0)
    return {"ns_sim_c": best_sim / k * 1e9, "ns_sim_lane": best_lane / k * 1e9,"ns_run_numba": runs["numba"], "ns_run_c": runs["c"], "ns_c": ns_c, "ns_numba": best_nb / k * 1e9, "ns_rt_loop": best_rt / k * 1e9, "steps": k, "wrap_med": float(np.median(lat) - overhead),
            "wrap_p99": float(np.percentile(lat, 99) - overhead), "calls": calls, "compiler": cc,
            "stack": info["stack_bytes"].get("ftc_step", 0) + max(info["stack_bytes"].get("ftc_process", 0),
                                                                   info["stack_bytes"].get("ftc_advance", 0)),
            "heap": info["heap"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results.md"))
    args = ap.parse_args()
    quick = args.quick
    scn = ff.paper.paper_scenario("S1", dt=DT)
    obs = ff.design_observer(scn.plant, scn.monitored, dt=DT)
    ctrl = ff.design_controller(scn.plant, monitored=scn.monitored)
    dims = dict(n=6, m=1, p=6, q=3, d=1)
    # warm-up compile
    ff.simulate(scn, observer=obs, controller=ctrl, t_end=0.01)

    # --- agreement of (a), (b), (c) on a short horizon that crosses the fault onset ---------------
    k_short = 400 if quick else 1000
    scn_short = scn.replace(faults=(ff.faults.Gain("gamma", gain=0.3, start=0.02),),
                            reference=(ff.Step(0.0, 1.0, 0.1),))
    eng = ff.simulate(scn_short, observer=obs, controller=ctrl, t_end=k_short * DT)
    ref = NumpyLoop(scn_short, obs, ctrl)
    t_np0 = time.perf_counter()
    _, x_np, _, _ = ref.run(k_short)
    t_np = time.perf_counter() - t_np0
    t_pc, x_pc = python_control_run(scn_short, obs, ctrl, k_short)
    # python-control returns the state after each update at t_k+1 except the first sample (x0)
    err_np = float(np.abs(x_np - eng.x).max())
    err_pc = float(np.abs(x_pc[1:] - eng.x[1:]).max())
    x_scale = float(np.abs(eng.x).max())
    if not (err_np <= 1e-9 * max(1.0, x_scale) and err_pc <= 1e-9 * max(1.0, x_scale)):
        raise SystemExit(f"the paths disagree (numpy {err_np:.3g}, python-control {err_pc:.3g}); not timing them")

    # --- (c) engine, single run: the generated one-lane kernel, and the scalar kernel beside it -----
    one = ff.simulate(scn, observer=obs, controller=ctrl, log_every=100, engine="simd")      # compile
    ref_run = ff.simulate(scn, observer=obs, controller=ctrl, log_every=100)
    err_one = float(np.abs(one.x - ref_run.x).max())
    if not err_one <= 1e-12:
        raise SystemExit(f"the simd single run disagrees with the scalar kernel ({err_one:.3g}); not timing it")
    t_single = time_it(lambda: ff.simulate(scn, observer=obs, controller=ctrl, log_every=100, engine="simd"), repeat=5)
    ns_single = t_single / scn.n_steps * 1e9
    t_single_scalar = time_it(lambda: ff.simulate(scn, observer=obs, controller=ctrl, log_every=100))
    ns_single_scalar = t_single_scalar / scn.n_steps * 1e9

    # --- (d) engine, batch of 1000: the lane (SIMD-across-runs) engine, the scalar batch beside it --
    N = 200 if quick else 1000
    horizon = 1.0 if quick else 20.0           # the runs: 20 s, 200,000 steps
    rng = np.random.default_rng(0)
    scns = [scn.replace(horizon=horizon, faults=(ff.faults.Gain("gamma", gain=float(g), start=0.5),))
            for g in rng.uniform(0.2, 0.9, N)]
    obs_n, ctrl_n = [obs] * N, [ctrl] * N
    for engine in ("simd", "scalar"):                       # warm-up compile
        simulate_batch(scns[:2], observers=[obs] * 2, controllers=[ctrl] * 2, log_every=100, engine=engine)
    # agreement of the engines before timing: a sample of runs against the single-run engine
    k_chk = 2000
    chk = [s.replace(horizon=k_chk * DT) for s in scns[:3]]
    b_simd = simulate_batch(chk, observers=[obs] * 3, controllers=[ctrl] * 3, log_every=10, engine="simd")
    err_simd = max(float(np.abs(b.x - ff.simulate(s, observer=obs, controller=ctrl, log_every=10).x).max())
                   for s, b in zip(chk, b_simd))
    if not err_simd <= 1e-12:
        raise SystemExit(f"the simd batch disagrees with single runs ({err_simd:.3g}); not timing it")
    steps_batch = N * int(round(horizon / DT))
    t_batch_scalar = time_it(lambda: simulate_batch(scns, observers=obs_n, controllers=ctrl_n, log_every=100,
                                                    engine="scalar"), repeat=1)
    ns_batch_scalar = t_batch_scalar / steps_batch * 1e9
    # beside the batch, with the same draws: the earlier forward-Euler truth and observer model (the
    # step before sampled-data truth), white noise on all six sensors (counter-based streams drawn
    # inside the lane kernel, runtime.rng.fill_pair), and the uncertainty-aware threshold (§4.8)
    from forklift_ftc.design.thresholds import UncertaintySet, design_threshold, with_threshold

    scns_e = [s.replace(discretisation="euler") for s in scns]
    sensors = scn.plant.sensor_names
    scns_n = [s.replace(faults=s.faults + tuple(ff.faults.Noise(x, sd=1e-3, seed=7 * r + j)
                                               for j, x in enumerate(sensors))) for r, s in enumerate(scns)]
    obs_t = with_threshold(obs, design_threshold(obs, UncertaintySet(dA_radius=0.1, dB_radius=0.1)))
    variants = {"exact": (scns, obs_n), "euler": (scns_e, obs_n), "noise": (scns_n, obs_n), "thr": (scns, [obs_t] * N)}
    for ss, oo in variants.values():                          # warm-up compile
        simulate_batch(ss[:2], observers=oo[:2], controllers=[ctrl] * 2, log_every=100, engine="simd")
    # all four timed in turns (5 each, the best of each) so that they see the same machine: the
    # ratios, not the times, are the figures (on a shared VM single timings vary by 20-30 %; timed
    # apart, or the best of 3 turns, the noisy ratio moved between 1.3 and 1.6 from run to run)
    # The dense floor's multiply-add rate (dgemm) is measured in the same turns, so that the batch and
    # its floor are the best of the same stretches of machine time (this VM runs in a fast and a
    # slow regime, about 1.7x apart, for minutes at a time)
    best = dict.fromkeys(variants, np.inf)
    fma, fma_core = 0.0, ""
    for _ in range(5):
        for name, (ss, oo) in variants.items():
            best[name] = min(best[name], time_it(lambda: simulate_batch(
                ss, observers=oo, controllers=ctrl_n, log_every=100, engine="simd"), repeat=1))
        fma, fma_core = max((fma, fma_core), fma_throughput())
    ns_batch, ns_batch_euler, ns_batch_noise, ns_batch_thr = (best[k] / steps_batch * 1e9 for k in variants)
    ns_free2 = ns_batch
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()

    # --- (e) real-time stepper ---------------------------------------------------------------------
    rt = RealtimeFTC.from_scenario(scn, obs, ctrl)
    y = rt.check_sample(np.full(6, 0.01))
    calls = 20000 if quick else 100000
    ts = [k * DT for k in range(calls)]
    lat = np.empty(calls)
    clock = time.perf_counter_ns
    for i, t in enumerate(ts):
        t0 = clock()
        rt.step(y, t)
        lat[i] = clock() - t0
    overhead = np.median([(lambda a=clock(): clock() - a)() for _ in range(2000)])
    rt_med, rt_p99 = float(np.median(lat) - overhead), float(np.percentile(lat, 99) - overhead)
    live = live_latency(1.0 if quick else 2.0)
    cb = c_step_bench(scn.replace(horizon=2.0 if quick else scn.horizon), obs, ctrl, quick=quick)

    # --- floor ----------------------------------------------------------------------------------------
    from forklift_ftc.runtime.layout import record_columns

    width = record_columns(dims["n"], dims["m"], dims["p"], dims["q"])["_width"]
    macs = kernel_macs(**dims)
    floor_single = macs / fma * 1e9
    floor_batch = floor_single / cores
    from forklift_ftc.runtime import batch_kernel as BK
    from forklift_ftc.sim.simulate import pack_run

    Ps = np.stack([pack_run(s, obs, ctrl).P for s in scns])
    lay = pack_run(scns[0], obs, ctrl).layout
    muls = generated_multiplies(lay.I, BK.batch_structure(Ps), LANES)
    floor_exec = muls / fma * 1e9 / cores


    ns_np = t_np / k_short * 1e9
    ns_pc = t_pc / k_short * 1e9
    rows = [
        ("(a) python-control NonlinearIOSystem (discrete update)", ns_pc, f"{k_short} steps"),
        ("(b) NumPy fixed-step reference", ns_np, f"{k_short} steps"),
        ("(c) engine, single run, generated kernel (`engine=\"simd\"`, one lane)", ns_single,
         f"{scn.n_steps} steps (20 s)"),
        ("(c') engine, single run, scalar kernel (`engine=\"scalar\"`)", ns_single_scalar, f"{scn.n_steps} steps (20 s)"),
        (f"(d) engine, batch of {N}, {cores} cores, simd lanes (per scenario-step)", ns_batch,
         f"{N} x {int(horizon / DT)} steps, {LANES} lanes"),
        (f"(d') engine, batch of {N}, {cores} cores, scalar per run (per scenario-step)", ns_batch_scalar,
         f"{N} x {int(horizon / DT)} steps"),
        ("(d'') as (d) with the forward-Euler truth and observer model (`discretisation=\"euler\"`)", ns_batch_euler,
         f"{N} x {int(horizon / DT)} steps, {LANES} lanes"),
        ("(e) real-time stepper, median per call from Python", rt_med, f"{calls} calls, p99 {rt_p99:.0f} ns"),
        ("(f) live monitor: frame received -> diagnostic frame sent, median (a latency, not per step)",
         live["p50_us"] * 1e3, f"{live['n']} samples of S1 at 1 kHz on a python-can virtual bus, "
                               f"p99 {live['p99_us']:.0f} us"),
    ]
    if cb is not None:
        rows += [
            ("(g) generated C step (`forklift-ftc codegen`), in a C loop over recorded samples (algorithm only)",
             cb["ns_c"], f"{cb['steps']} samples, {cb['compiler']} {' '.join(ff.codegen.CFLAGS[-2:])}, stack "
                         f"{cb['stack']} B per step, heap calls: {', '.join(cb['heap']) or 'none'}"),
            ("(g') the numba scalar kernel's step (`rt_step`), in a numba loop over the same samples",
             cb["ns_numba"], f"{cb['steps']} samples"),
            ("(g''') `RealtimeFTC`'s kernel (the step printed for the design, IEEE in the definition's order), "
             "in a numba loop over the same samples", cb["ns_rt_loop"], f"{cb['steps']} samples"),
            ("(g'') generated C step per call from Python (ctypes `CStep.step`), median", cb["wrap_med"],
             f"{cb['calls']} calls, p99 {cb['wrap_p99']:.0f} ns"),
            ("(h) single run, the scalar kernel's loop printed as C (`engine=\"c\"`, generic: run-time dimensions)",
             cb["ns_run_c"], f"{cb['steps']} steps, beside (h') in the same process"),
            ("(h') single run, the numba scalar kernel (`kernel.run`), the same packed run", cb["ns_run_numba"],
             f"{cb['steps']} steps"),
            ("(i) single run in C specialised to the run (`generate_c_packed(truth=True)`, `ftc_simulate`)",
             cb["ns_sim_c"], f"{cb['steps']} steps"),
            ("(i') single run, the numba one-lane kernel generated for the run (`engine=\"simd\"`, no design time)",
             cb["ns_sim_lane"], f"{cb['steps']} steps"),
        ]
    lines = ["# Benchmarks", "",
             f"Machine: {cpu_name()}, {cores} cores, Python {platform.python_version()}, "
             f"numba {__import__('numba').__version__}, python-control {__import__('control').__version__}. "
             f"Case: paper S1 closed loop (6-state plant, 12-state observer, ISMC), dt = {DT}.  "
             f"Command: `make bench`{' --quick' if quick else ''}.", "",
             f"Agreement before timing ({k_short} steps with a steering step and a fault onset, max |x| = {x_scale:.3g}): "
             f"max |x_numpy - x_engine| = {err_np:.2e}, max |x_python-control - x_engine| = {err_pc:.2e}; "
             f"simd batch vs single runs ({k_chk} steps, 3 runs): max |dx| = {err_simd:.2e}.", "",
             "| path | ns per (scenario-)step | real-time factor | note |", "|---|---|---|---|"]
    for name, ns, note in rows:
        rtf = DT * 1e9 / ns
        lines.append(f"| {name} | {ns:,.0f} | {rtf:,.0f}x | {note} |")
    lines += ["", "Ratios (same run, same machine):", "",
              f"- engine single vs python-control: **{ns_pc / ns_single:,.0f}x** faster (target >= 1000x); "
              f"scalar kernel {ns_pc / ns_single_scalar:,.0f}x",
              f"- engine single vs NumPy loop: **{ns_np / ns_single:,.0f}x** faster (target >= 300x); "
              f"scalar kernel {ns_np / ns_single_scalar:,.0f}x",
              f"- batch (simd) vs floor: **{ns_batch / floor_batch:.1f}x** the dense floor (target <= 2x), "
              f"{ns_batch / floor_exec:.1f}x the floor of the multiplications the generated kernel executes; "
              f"scalar batch {ns_batch_scalar / floor_batch:.1f}x; simd vs scalar batch **{ns_batch_scalar / ns_batch:.1f}x** faster",
              f"- exact (ZOH) sampled-data step vs the forward-Euler step, simd batch: **{ns_batch / ns_batch_euler:.2f}x** "
              "(the exact truth and observer model make A's structural zeros dense)",
              f"- noisy vs noise-free simd batch (white noise on all six sensors, one counter-based stream each, drawn in the kernel by the ziggurat): "
              f"**{ns_batch_noise / ns_free2:.2f}x** ({ns_batch_noise:.1f} against {ns_free2:.1f} ns per scenario-step, best of 5 in turns; target <= 1.5x)",
              f"- adaptive threshold (theory §4.8) vs fixed J, simd batch: **{ns_batch_thr / ns_batch:.2f}x** "
              f"({ns_batch_thr:.1f} ns per scenario-step)",
              f"- real-time step median: **{rt_med / 1000:.2f} us** (target <= 1 us), p99 {rt_p99 / 1000:.2f} us",
              *([f"- numba scalar step vs generated C step (same samples, compiled loops): "
                 f"**{cb['ns_numba'] / cb['ns_c']:.2f}x** (target <= 1.2x; the C is specialised to the design, the "
                 f"numba step is generic); RealtimeFTC's printed kernel vs the generated C step, both specialised "
                 f"(g''') / (g): **{cb['ns_rt_loop'] / cb['ns_c']:.2f}x**; "
                 f"C through ctypes vs RealtimeFTC per call: {cb['wrap_med'] / rt_med:.2f}x; "
                 f"numba scalar single run vs its generic C print: {cb['ns_run_numba'] / cb['ns_run_c']:.2f}x; "
                 f"numba single run vs the generated C single run, both specialised to the run (i') / (i): "
                 f"**{cb['ns_sim_lane'] / cb['ns_sim_c']:.2f}x** (target <= 1.2x)"] if cb is not None else
                ["- generated C step: no C compiler on this machine"]), "",
              f"Floor: the kernel does {macs} multiply-adds per step (counted loop by loop in `kernel_macs`, dense "
              f"blocks, Euler updates included); measured peak multiply-add rate (single-thread dgemm, the best of five taken in the batch's turns, OpenBLAS kernels: {fma_core}) {fma / 1e9:.2f} G/s per core -> {floor_single:.1f} ns per step on one core, "
              f"{floor_batch:.1f} ns per scenario-step on {cores} cores.  The generated batch kernel compiles out the "
              f"structural zeros and ones the runs share (C = I, C^-1 = I, sparse A, H, ...) and executes {muls} "
              f"multiplications per step: {floor_exec:.1f} ns per scenario-step on {cores} cores.  The kernel also "
              "evaluates per step 3 tanh (one division each), 7 more divisions (3 in nu, 3 tanh arguments, the "
              "switching term), 1 square root (|f_hat|) and theta's sin (once per step for all lanes when the runs "
              "share theta), which both floors leave out.", "",
              f"Campaign extrapolation: 10,000 runs x 20 s at dt = 1e-4 = 2e9 scenario-steps x {ns_batch:.0f} ns = "
              f"{2e9 * ns_batch / 1e9 / 60:.1f} min on {cores} cores for the engine alone (target <= 5 min); memory "
              f"with 100-step decimation: per run 2000 rows x {width} columns x 8 B = {2000 * width * 8 / 1e6:.2f} MB, "
              f"so a batch of 1000 runs logs {2000 * width * 8 / 1e3:.0f} MB (a campaign keeps the metrics and drops "
              "the logs batch by batch).  The measured 10,000-run campaign is in docs/campaigns.md."]
    text = "\n".join(lines) + "\n"
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
