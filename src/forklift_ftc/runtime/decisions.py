"""Run-time loop of the CUSUM decision (theory §4.11): multiplies and adds only, no allocation;
compiled once (numba, cached)."""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def cusum_loop(F, J, kappa, h, w, t, g, cnt, G, out):
    """The CUSUM of ``r = |F| / J`` per channel over ``F``, ``J`` (N, q).

    ``g``, ``cnt`` (q,): the statistic and the persistence counters, updated in place (zeros for
    a fresh start); ``G`` (N, q) receives the statistic; ``out`` (2,): ``[alarm time or NaN,
    isolated channel or -1]``, written once (latched).

    Per sample k and channel i: ``g_i = max(0, g_i + |F_ki| / J_ki - kappa)``; a NaN ``F_ki`` (a
    dropout) sets ``g_i = max(g_i, 2 h)``.  The channel is above when ``g_i > h``; the alarm is
    raised once some channel has been above for ``w`` further samples (the persistence ``T_d``),
    and the isolated channel is the one with the largest ``g_i`` among those.
    """
    N, q = F.shape
    for k in range(N):
        for i in range(q):
            f = F[k, i]
            if f != f:
                g[i] = max(g[i], 2.0 * h)
            else:
                v = g[i] + abs(f) / J[k, i] - kappa
                g[i] = v if v > 0.0 else 0.0
            G[k, i] = g[i]
            cnt[i] = cnt[i] + 1 if g[i] > h else 0
        if out[0] != out[0]:
            best = -1
            for i in range(q):
                if cnt[i] > w and (best < 0 or g[i] > g[best]):
                    best = i
            if best >= 0:
                out[0] = t[k]
                out[1] = best
