"""The dense map step as it was before the tiled storage, kept to measure the tiled kernel
against (``benchmarks/fusion.py``): the same fused pass over a window of one dense
``(C, G, G)`` state. Not used by the library; :mod:`semreg.maps._kernels` is the live code.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from semreg.maps._kernels import (
    KIND_BAYESIAN,
    KIND_COUNT,
    KIND_DIRICHLET,
    KIND_MOMENTUM,
    OCC_MOVING_AVERAGE,
)

__all__ = ["KIND_BAYESIAN", "KIND_COUNT", "KIND_DIRICHLET", "KIND_MOMENTUM", "dense_fused_step"]


@numba.njit(cache=True)
def _support_columns(
    fi0: float, si: float, fj0: float, sj: float, lim: float, cpx: float, c0: int, c1: int
) -> tuple[int, int]:  # pragma: no cover (compiled)
    """Columns ``[ca, cb) ⊆ [c0, c1)`` of a row that may hold cells with ``-1 < i, j < lim``,
    ``i = fi0 + si · (c - cpx)``, ``j = fj0 + sj · (c - cpx)``; widened by 2 cells."""
    lo = -np.inf
    hi = np.inf
    for f0, sl in ((fi0, si), (fj0, sj)):
        if abs(sl) < 1e-12:
            if not (f0 > -1.0 and f0 < lim):
                return c0, c0
        else:
            u = (-1.0 - f0) / sl
            v = (lim - f0) / sl
            if u > v:
                u, v = v, u
            lo = max(lo, u)
            hi = min(hi, v)
    if not lo <= hi:
        return c0, c0
    ca = max(c0, math.floor(cpx + lo) - 2)
    cb = min(c1, math.ceil(cpx + hi) + 3)
    if cb < ca:
        cb = ca
    return ca, cb


@numba.njit(cache=True)
def dense_fused_step(  # pragma: no cover (compiled)
    x: np.ndarray,
    ego_size: int,
    r0: int,
    r1: int,
    c0: int,
    c1: int,
    kcos: float,
    ksin: float,
    cpx: float,
    rpy: float,
    occ_mode: int,
    occ_state: np.ndarray,
    explored: np.ndarray,
    occ_gain: np.float32,
    occ_threshold: np.float32,
    occ_eps: np.float32,
    occ_clamp: np.float32,
    kind: int,
    state: np.ndarray,
    weight: np.ndarray,
    f0: np.float32,
    f1: np.float32,
    f2: np.float32,
    has_clamp: bool,
) -> None:
    """One fused registration + occupancy + fusion update over window ``[r0, r1) x [c0, c1)``.

    ``x`` is the padded product grid of :func:`prepare_padded`; ``kcos = k cos θ``,
    ``ksin = k sin θ`` (``k`` = global / ego resolution, snapped cos/sin), ``cpx``/``rpy`` the
    pose's fractional column/row. ``occ_state`` is occupancy (moving average) or log-odds,
    ``explored`` the explored plane, both ``(G, G)``. ``state (C, G, G)`` / ``weight (G, G)``
    are the strategy's arrays. Strategy parameters ``f0, f1, f2`` (float32):

    * momentum: ``f0 = 1 - β``, ``f1`` = explored threshold;
    * count: unused;
    * Bayesian: ``f0`` = probability floor, ``f1 = 1 / T``, ``f2 = -max_log_ratio`` (if
      ``has_clamp``);
    * Dirichlet: ``f0`` = evidence weight ``s``.
    """
    kch = x.shape[2]
    ncls = kch - 2
    lim = float(ego_size)
    top = float(ego_size - 1)
    mid = float(ego_size // 2)
    nksin = -ksin
    nkcos = -kcos
    one = np.float32(1.0)
    zero = np.float32(0.0)
    tiny = np.float32(np.finfo(np.float32).tiny)
    y = np.empty(kch, dtype=np.float32)
    ll = np.empty(max(ncls, 1), dtype=np.float32)
    for r in range(r0, r1):
        dv = rpy - float(r)
        ri = nksin * dv
        rj = nkcos * dv
        ca, cb = c0, c1
        if occ_mode == OCC_MOVING_AVERAGE:
            # Cells outside the ego support change nothing here: visit a conservative column
            # range around it (the exact per-cell test below still decides).
            ca, cb = _support_columns(top + ri, -kcos, mid + rj, ksin, lim, cpx, c0, c1)
        for c in range(ca, cb):
            du = float(c) - cpx
            i = (top - kcos * du) + ri
            j = (mid + ksin * du) + rj
            w = zero
            o = zero
            a = 0
            b = 0
            d0 = d1 = d2 = d3 = zero
            if i > -1.0 and i < lim and j > -1.0 and j < lim:
                i0 = math.floor(i)
                j0 = math.floor(j)
                fi = np.float32(i - i0)
                fj = np.float32(j - j0)
                gi = np.float32(one - fi)
                gj = np.float32(one - fj)
                d0 = np.float32(gi * gj)
                d1 = np.float32(gi * fj)
                d2 = np.float32(fi * gj)
                d3 = np.float32(fi * fj)
                a = int(i0) + 1  # padded row of the top-left corner, in [0, L]
                b = int(j0) + 1
                for ch in range(2):
                    acc = np.float32(d0 * x[a, b, ch])
                    acc = np.float32(acc + np.float32(d1 * x[a, b + 1, ch]))
                    acc = np.float32(acc + np.float32(d2 * x[a + 1, b, ch]))
                    acc = np.float32(acc + np.float32(d3 * x[a + 1, b + 1, ch]))
                    y[ch] = acc
                w = y[1] if y[1] < one else one
                if w > zero:
                    o = np.float32(y[0] / w)
                    if o > one:
                        o = one
            # ---- occupancy / explored layer (every window cell, like the numpy path)
            e_old = explored[r, c]
            if occ_mode == OCC_MOVING_AVERAGE:
                if w > occ_threshold:
                    g = occ_gain if e_old > zero else one
                    occ = occ_state[r, c]
                    occ_state[r, c] = np.float32(occ + np.float32(g * np.float32(o - occ)))
                    explored[r, c] = np.float32(e_old + np.float32(g * np.float32(w - e_old)))
            else:
                p = o
                if p < occ_eps:
                    p = occ_eps
                hi = np.float32(one - occ_eps)
                if p > hi:
                    p = hi
                step = np.float32(np.float32(np.log(np.float32(p / np.float32(one - p)))) * w)
                lo = np.float32(occ_state[r, c] + step)
                if lo < -occ_clamp:
                    lo = -occ_clamp
                if lo > occ_clamp:
                    lo = occ_clamp
                occ_state[r, c] = lo
                explored[r, c] = np.float32(
                    one - np.float32(np.float32(one - e_old) * np.float32(one - w))
                )
            # ---- fusion (weight 0 leaves every built-in strategy's cell unchanged)
            if not w > zero:
                continue
            if kind == KIND_MOMENTUM and not w > f1:
                continue
            # Region channels, only for cells the strategy updates.
            for ch in range(2, kch):
                acc = np.float32(d0 * x[a, b, ch])
                acc = np.float32(acc + np.float32(d1 * x[a, b + 1, ch]))
                acc = np.float32(acc + np.float32(d2 * x[a + 1, b, ch]))
                acc = np.float32(acc + np.float32(d3 * x[a + 1, b + 1, ch]))
                y[ch] = acc
            if kind == KIND_MOMENTUM or kind == KIND_COUNT:
                cnt = weight[r, c]
                if kind == KIND_MOMENTUM:
                    gain = f0 if cnt > zero else one
                    weight[r, c] = np.float32(cnt + one)
                else:
                    total = np.float32(cnt + w)
                    gain = np.float32(w / total) if total > zero else zero
                    weight[r, c] = total
                inv = np.float32(one / w)
                for k in range(ncls):
                    m = state[k, r, c]
                    pk = np.float32(y[2 + k] * inv)
                    state[k, r, c] = np.float32(m + np.float32(np.float32(pk - m) * gain))
            elif kind == KIND_BAYESIAN:
                floor = np.float32(w * f0)
                if floor < tiny:
                    floor = tiny
                for k in range(ncls):
                    v = y[2 + k]
                    if v < floor:
                        v = floor
                    ll[k] = np.float32(np.log(v))
                l0 = ll[0]
                scale = np.float32(w * f1)
                mx = np.float32(-np.inf)
                for k in range(ncls):
                    d = np.float32(np.float32(ll[k] - l0) * scale)
                    v = np.float32(state[k, r, c] + d)
                    state[k, r, c] = v
                    if v > mx:
                        mx = v
                for k in range(ncls):
                    v = np.float32(state[k, r, c] - mx)
                    if has_clamp and v < f2:
                        v = f2
                    state[k, r, c] = v
                weight[r, c] = np.float32(weight[r, c] + w)
            else:
                for k in range(ncls):
                    state[k, r, c] = np.float32(state[k, r, c] + np.float32(y[2 + k] * f0))
                weight[r, c] = np.float32(weight[r, c] + np.float32(w * f0))
