"""Run-time loop of the exact parity relations (theory §4.12): multiplies and adds only, no
allocation per sample; compiled once (numba, cached)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def parity_loop(F0, F1, G, coef, used, sens, Y, U, w, t, out, flag_t):
    """Run ``R`` relations over ``Y`` (N, p) / ``U`` (N, m); write their ``f_hat`` (N, R) to
    ``out`` and the latched flag times (R,) to ``flag_t`` (NaN stays where never flagged).

    Relation r: ``e_k = F0[r] . y_k + F1[r] . y_{k-1} + G[r] . u_{k-1}``; ``g = lam g + gain e``
    (``coef[r] = [gain, lam, eps, h, warm]``); two low-pass stages ``v = eps v + (1 - eps) in``;
    the decision ``|f_hat| > h`` held for ``w`` further samples, once ``warm`` samples have been
    run since the last (re)start.  A sample where a sensor of the relation (``used[r]``) reads
    NaN now or before leaves its states as they are and restarts the warm-up; a NaN reading of
    its monitored sensor ``sens[r]`` counts as above the threshold.
    """
    N, p = Y.shape
    R = F0.shape[0]
    m = U.shape[1]
    g = np.zeros(R)
    v1 = np.zeros(R)
    v2 = np.zeros(R)
    cnt = np.zeros(R, dtype=np.int64)
    age = np.zeros(R)
    for k in range(N):
        for r in range(R):
            gain = coef[r, 0]
            lam = coef[r, 1]
            eps = coef[r, 2]
            ok = k > 0
            if ok:
                for i in range(p):
                    if used[r, i] and (Y[k, i] != Y[k, i] or Y[k - 1, i] != Y[k - 1, i]):
                        ok = False
            if ok:
                e = 0.0
                for i in range(p):
                    if used[r, i]:
                        e += F0[r, i] * Y[k, i] + F1[r, i] * Y[k - 1, i]
                for i in range(m):
                    e += G[r, i] * U[k - 1, i]
                g[r] = lam * g[r] + gain * e
                v1[r] = eps * v1[r] + (1.0 - eps) * g[r]
                v2[r] = eps * v2[r] + (1.0 - eps) * v1[r]
                age[r] += 1.0
            else:
                age[r] = 0.0
            out[k, r] = v2[r]
            miss = Y[k, sens[r]] != Y[k, sens[r]]
            if miss or (abs(v2[r]) > coef[r, 3] and age[r] >= coef[r, 4]):
                cnt[r] += 1
            else:
                cnt[r] = 0
            if cnt[r] > w and flag_t[r] != flag_t[r]:
                flag_t[r] = t[k]
