"""Run-time loop of the exact parity relations over a log (theory §4.12): the kernel's own
``parity`` step (printed from runtime/step.py) sample by sample, and the baseline's decision
rule; multiplies and adds only, no allocation per sample; compiled once (numba, cached)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._step_numba import parity
from .schema import OFF_P, OFF_W, OFF_X, PAR_ON, PAR_WARM, P_PAR, W_FD, W_U, W_Y, X_PAR, par_size, xpar_offsets


@njit(cache=True)
def parity_replay(Y, U, X, P, I, W, sens, w, t, out, flag_t):
    """Run the relations packed in P block "par" (one row per monitored channel, :mod:`.schema`)
    over ``Y`` (N, p) (``H theta`` already removed) and ``U`` (N, m); write each channel's
    ``f_hat`` (the relation's second smoothing stage) to ``out`` (N, q) and the latched flag times
    (q,) to ``flag_t`` (NaN stays where never flagged).

    The decision: ``|f_hat| > h`` once ``warm`` samples have run since the relation's last
    (re)start, or a NaN reading of the channel's sensor ``sens[r]``, held for ``w`` further samples.
    """
    N = Y.shape[0]
    m, p, q = I[1], I[2], I[3]
    w_y, w_u, w_fd = I[OFF_W + W_Y], I[OFF_W + W_U], I[OFF_W + W_FD]
    o_par, x_par = I[OFF_P + P_PAR], I[OFF_X + X_PAR]
    npr = par_size(p, m)
    s_age = xpar_offsets(q)[3]
    cnt = np.zeros(q, dtype=np.int64)
    for k in range(N):
        for i in range(p):
            W[w_y + i] = Y[k, i]
        parity(X, P, I, W, True)
        for r in range(q):
            b = o_par + r * npr
            if P[b + PAR_ON] < 0.5:
                continue
            v2 = W[w_fd + r]
            out[k, r] = v2
            miss = math.isnan(Y[k, sens[r]])
            if miss or (abs(v2) > P[b + npr - 1] and X[x_par + s_age + r] >= P[b + PAR_WARM]):
                cnt[r] += 1
            else:
                cnt[r] = 0
            if cnt[r] > w and math.isnan(flag_t[r]):
                flag_t[r] = t[k]
        for j in range(m):                     # the relation reads the previous input at the next sample
            W[w_u + j] = U[k, j]
