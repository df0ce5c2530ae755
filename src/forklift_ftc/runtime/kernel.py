"""The step kernel (theory §6), written once over flat float64 arrays and compiled with numba.

One kernel, many uses: the single run, the batch (``run_batch``, parallel over runs) and the
real-time stepper (``rt_step``) all call the same ``process`` / ``advance_*`` functions, so they
give the same numbers.  With ``NUMBA_DISABLE_JIT=1`` the same code runs as plain Python.

Data (laid out as :mod:`forklift_ftc.runtime.schema` defines, packed by :mod:`forklift_ftc.runtime.layout`):

* ``P`` (float64): every parameter block (plant truth, observer and controller gains, tables),
  at the offsets ``I[OFF_P + P_*]``;
* ``I`` (int64): dimensions ``n, m, p, q, d, nf, ns, nn``, the offsets, the monitored indices S
  and, per sensor, its fault-channel slot (-1 if unmonitored);
* ``X`` (float64): the evolving state (plant, filter, observer, rho, reference model, surface
  integral/offset, held samples, discrete state) at ``I[OFF_X + X_*]``;
* ``W`` (float64): the workspace of one step (outputs of the step at ``I[OFF_W + W_*]``).

Order within a step (§6): faults -> y -> dropout hold -> e_y, s, nu, f_hat -> parity relations -> flags ->
x_c, sigma, u -> record -> Euler update of every state.  Nothing allocates inside a step.

The algorithm (``theta_eval``, ``process``, ``advance_algorithm``) is defined once, as an IR program
in :mod:`.step`, and printed into ``_step_numba.py`` (:mod:`.print_numba`), with the record row
of :data:`.schema.RECORD`; this module adds the run loops.  The observer update
uses the structure of the augmentation (§3): ``Ab = [[A, 0], [a_f C, -a_f I]]``, ``Bb = [B; 0]``,
``Hb = [0; a_f H]``, ``Fb = [0; a_f F_S]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# the layouts of P, X, W, I and of their sub-blocks, and the fault codes: all in .schema
from .schema import (  # noqa: F401  (re-exported: the kernel's names of the layout)
    CP_FTC, CP_KAPF, CP_KF, CP_KTH, CP_ON, CP_SIG0, CP_TAU, CP_THKNOWN, CP_TR, CP_USESW, CP_XHAT, DIMS,
    FAULT_COLUMNS, FT_KIND, FT_P1, FT_P2, FT_SENSOR, FT_T0, FT_T1, FaultKind, N_CP, N_OP, OFF_P, OFF_S, OFF_W,
    OFF_X, OP_AF, OP_DELTA, OP_EPSL, OP_ETA, OP_FHMODE, OP_J, OP_JSCALE, OP_LAM, OP_OBS, OP_RHOMAX, OP_RHOMIN,
    OP_TD, OP_THMODE, PAR_CUS, PAR_EPS, PAR_F0, PAR_GAIN, PAR_LAM, PAR_ON, PAR_WARM, P_AN, P_AP, P_AS, P_BN, P_BP, P_BS,
    P_C, P_CINV, P_CP, P_DT, P_FIELDS, P_FTAB, P_H, P_K, P_K0, P_L, P_N0, P_OP, P_PAR, P_SIG, P_SS, P_SSABK,
    P_SSBI, P_TH, P_THR, P_WF, RECORD, SIGNAL_COLUMNS, SIG_CH, SIG_T0, SIG_T1, SIG_VAL, THETA_COLUMNS, THR_ED,
    THR_GD, THR_HU, THR_HX, THR_KX, THR_POLES, WTHR_S, WTHR_SIZE, WTHR_U, WTHR_X, W_CLEAN, W_DX, W_DXH, W_ET,
    W_EY, W_F, W_FD, W_FH, W_FIELDS, W_INV, W_JT, W_NU, W_R, W_S, W_SG, W_TH, W_U, W_UNORM, W_XC, W_Y, W_YM,
    W_YU, X_DSTATE, X_FIELDS, X_INTEG, X_PAR, X_RHO, X_SIGOFF, X_WTHR, X_X, X_XH, X_XS, X_YHOLD, X_Z,
    dstate_offsets, par_size, thr_offsets, xpar_offsets)

# the step (theta, measure, process, fault_equivalent, advance_algorithm, advance_plant): printed
# from its one definition, runtime/step.py, by runtime/print_numba.py (C: runtime/print_c.py); the
# record row from schema.RECORD
from ._step_numba import (advance_algorithm, advance_plant, fault_equivalent, measure,  # noqa: F401,E402
                          process, record, theta_eval)

#: index cast: unsigned indices skip numba's negative-index wrap-around, which blocks vectorisation
U = np.uint64

# fault kinds as plain ints (compile-time constants of the numba code)
_GAIN, _STUCK, _BIAS, _DRIFT, _NOISE, _DROPOUT, _SAT = (int(k) for k in FaultKind)

# status codes (re-exported from .schema)
from .schema import DIVERGENCE_LIMIT, STATUS_DIVERGED, STATUS_OK  # noqa: F401,E402

from .elementary import FASTMATH  # noqa: E402  (IEEE in the definition's order, as every target)


@njit(cache=True, fastmath=FASTMATH)
def run(k0, k1, dt, X, P, I, W, noise, kn0, log_every, rec, row0):
    """Run steps k0 .. k1-1 of one run; record every ``log_every``-th step from row ``row0``.

    ``noise[k - kn0]`` holds the samples of step k.  Returns ``(k_end, next_row, status)``;
    the loop stops after the first diverged step.
    """
    row = row0
    status = STATUS_OK
    k = k0
    while k < k1:
        t = k * dt
        theta_eval(t, P, I, W)
        measure(k - kn0, t, X, P, I, W, noise)
        process(t, dt, X, P, I, W)
        fault_equivalent(I, W)
        if k % log_every == 0 and row < rec.shape[0]:
            record(rec, row, t, X, I, W)
            row += 1
        advance_algorithm(dt, X, P, I, W)
        status = advance_plant(dt, X, P, I, W)
        k += 1
        if status != STATUS_OK:
            break
    return k, row, status


@njit(cache=True, parallel=True)
def run_batch(k0, k1, dt, Xs, Ps, I, Ws, noises, kn0, log_every, recs, rows, status, kend):
    """Run every run r of a batch from its step k0[r] to k1[r], in parallel over runs.

    ``Xs`` (N, nX), ``Ps`` (N, nP), ``Ws`` (N, nW), ``noises`` (N, chunk, nn), ``recs``
    (N, rows, width); ``rows``, ``status``, ``kend`` (N,) are updated in place.  A run whose
    status is not ok is skipped (it stays where it diverged); the others go on.
    """
    N = Xs.shape[0]
    for r in prange(N):
        if status[r] != STATUS_OK or k0[r] >= k1[r]:
            continue
        ke, rw, st = run(k0[r], k1[r], dt, Xs[r], Ps[r], I, Ws[r], noises[r], kn0, log_every, recs[r], rows[r])
        kend[r] = ke
        rows[r] = rw
        status[r] = st


@njit(cache=True, fastmath=FASTMATH)
def rt_step(y, t, dt, X, P, I, W):
    """Real-time step: measured y (p,) at time t -> control in W[U(u)], f_hat, flags; then advance
    the algorithm's states by dt.  Same code as the simulation (``process``, ``advance_algorithm``)."""
    p = I[2]
    w_y = I[U(OFF_W + W_Y)]
    for i in range(p):
        W[U(w_y + i)] = y[i]
    theta_eval(t, P, I, W)
    process(t, dt, X, P, I, W)
    advance_algorithm(dt, X, P, I, W)


@njit(cache=True, fastmath=FASTMATH)
def replay(k0, dt, Y, Uin, Un, X, P, I, W, log_every, rec, row0):
    """Run the observer over recorded data: ``Y`` (K, p) measurements (NaN = dropout) and ``Uin``
    (K, m) applied inputs (or their increments, see :func:`forklift_ftc.sim.diagnose.diagnose`),
    ``Un`` (K,) the norm ``||u||`` of the applied input (the adaptive threshold's input), sample k
    at time (k0 + k) dt.  Same ``process`` / ``advance_algorithm``
    as the simulation, with the controller off and W[u] taken from the log.  Returns the next row.
    """
    p, m = I[2], I[1]
    w_y, w_u, w_f = I[U(OFF_W + W_Y)], I[U(OFF_W + W_U)], I[U(OFF_W + W_F)]
    row = row0
    for kk in range(Y.shape[0]):
        k = k0 + kk
        t = k * dt
        for i in range(p):
            W[U(w_y + i)] = Y[U(kk), U(i)]
            W[U(w_f + i)] = math.nan         # the true fault is unknown in a log
        theta_eval(t, P, I, W)
        process(t, dt, X, P, I, W)
        for j in range(m):
            W[U(w_u + j)] = Uin[U(kk), U(j)]
        W[U(I[U(OFF_W + W_UNORM)])] = Un[U(kk)]
        if k % log_every == 0 and row < rec.shape[0]:
            record(rec, row, t, X, I, W)
            row += 1
        advance_algorithm(dt, X, P, I, W)
    return row
