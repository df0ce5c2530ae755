"""Run-time loop of the Kalman bias diagnoser (theory §4.10): multiplies and adds only, no
allocation per sample; compiled once (numba, cached)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def kalman_loop(Aa, Ba, Ca, K, Y, U, mon, h, w, t, B_out, flag_t):
    """Filter ``Y`` (N, p) / ``U`` (N, m) from ``x = 0``; write the bias estimates (N, q) to
    ``B_out`` and the latched flag times (q,) to ``flag_t`` (NaN stays where never flagged).

    Per sample k: the update ``x += K (y_k - Ca x)`` on the rows of ``y_k`` that are not NaN (a
    NaN row of a monitored sensor counts as above its threshold), the decision on
    ``|b_i| > h_i`` held for ``w`` further samples (persistence ``T_d``), then the prediction
    ``x = Aa x + Ba u_k``.
    """
    N, p = Y.shape
    na = Aa.shape[0]
    q = mon.shape[0]
    n = na - q
    m = U.shape[1]
    x = np.zeros(na)
    xn = np.zeros(na)
    r = np.zeros(p)
    cnt = np.zeros(q, dtype=np.int64)
    for k in range(N):
        for i in range(p):
            yi = Y[k, i]
            if yi == yi:
                acc = yi
                for j in range(na):
                    acc -= Ca[i, j] * x[j]
                r[i] = acc
            else:
                r[i] = 0.0
        for j in range(na):
            acc = 0.0
            for i in range(p):
                acc += K[j, i] * r[i]
            x[j] += acc
        for c in range(q):
            b = x[n + c]
            B_out[k, c] = b
            miss = Y[k, mon[c]] != Y[k, mon[c]]
            if miss or abs(b) > h[c]:
                cnt[c] += 1
            else:
                cnt[c] = 0
            if cnt[c] > w and flag_t[c] != flag_t[c]:
                flag_t[c] = t[k]
        for j in range(na):
            acc = 0.0
            for i in range(na):
                acc += Aa[j, i] * x[i]
            for i in range(m):
                acc += Ba[j, i] * U[k, i]
            xn[j] = acc
        for j in range(na):
            x[j] = xn[j]
