"""Numba kernels of the fused map step (imported only when numba is available).

Two kernels, both ``@numba.njit(cache=True)`` without fastmath or parallelism (deterministic,
IEEE float32 arithmetic in the same order as the numpy reference path):

* :func:`prepare_padded` — the ego map ``(2 + C, L, L)`` to the zero-padded channels-last
  product grid ``(P, P, 2 + C)`` the warp samples (``[e·o, e, e·p'_1 … e·p'_C]``, ``p'`` the
  region distribution renormalised on the ego grid), exactly as ``Warp.apply`` builds it.
* :func:`fused_step` — for every cell of the window: inverse-map to the ego frame (float64,
  the separable form of ``compute_warp``, in lattice coordinates), bilinear gather of all
  channels, weight / occupancy / distribution, then the occupancy layer and the fusion update
  in place on the tiled state (pools of tiles, one slot table per window). One pass over the
  window, tile by tile; the strategy is a kernel argument (``KIND_*``).

Frames and formulas are those of :mod:`semreg.maps.registration`, :mod:`~semreg.maps.occupancy`
and the strategy modules; the numpy implementation is the reference the tests compare with.
"""

from __future__ import annotations

import math

import numba
import numpy as np

KIND_MOMENTUM = 0
KIND_COUNT = 1
KIND_BAYESIAN = 2
KIND_DIRICHLET = 3

OCC_MOVING_AVERAGE = 0
OCC_LOG_ODDS = 1

#: Slot-table entry of an unallocated tile (``fused_step`` flags it if it would be written).
MISSING = -2


@numba.njit(cache=True)
def prepare_padded(
    ego: np.ndarray, out: np.ndarray, scale: np.ndarray, tol: np.float32
) -> bool:  # pragma: no cover (compiled)
    """Fill ``out (L + 3, L + 3, K)`` float32 from ``ego (K, L, L)`` float32.

    ``out`` is the zero-padded channels-last product grid of ``Warp.apply`` (ego cell
    ``(i, j)`` at ``(i + 1, j + 1)``): ``[e·o, e, p_1·s, …, p_C·s]`` with the renormalising
    scale ``s = e / Σ_k p_k`` (0 where the sum is 0), same float32 operations in the same
    order. ``scale (L, L)`` float32 is scratch.

    Returns True when the values *may* be invalid (a superset of what
    :func:`~semreg.maps.registration.validate_ego_map` rejects: NaN/inf, any value outside
    ``[0, 1]``, or a region sum off one by more than about ``tol`` where explored > 0); the
    caller then runs that validator, which decides and names the problem.
    """
    k, size, _ = ego.shape
    side = out.shape[0]
    zero = np.float32(0.0)
    for a in range(side):
        if a == 0 or a > size:
            for b in range(side):
                for ch in range(k):
                    out[a, b, ch] = zero
        else:
            for b in (0, size + 1, size + 2):
                for ch in range(k):
                    out[a, b, ch] = zero
    one = np.float32(1.0)
    suspect = False
    # Row by row: the reads run along ego rows, the strided writes stay in one output row.
    # The screens are branch-free ORs of comparisons (no short-circuit): the compiler then
    # vectorises them, which halves this pass (docs/results/maps.md, "Tile side").
    for a in range(size):
        for b in range(size):
            scale[a, b] = ego[2, a, b]
        for ch in range(3, k):
            for b in range(size):
                scale[a, b] = np.float32(scale[a, b] + ego[ch, a, b])
        for ch in range(k):
            for b in range(size):
                v = ego[ch, a, b]
                suspect |= (v < zero) | (v > one) | (v != v)  # out of [0, 1], inf or NaN
        for b in range(size):
            total = scale[a, b]
            e = ego[1, a, b]
            suspect |= (e > zero) & (not abs(np.float32(total - one)) <= tol)
            scale[a, b] = np.float32(e / total) if total > zero else zero
            out[a + 1, b + 1, 0] = np.float32(ego[0, a, b] * e)
            out[a + 1, b + 1, 1] = e
        for ch in range(2, k):
            for b in range(size):
                out[a + 1, b + 1, ch] = np.float32(ego[ch, a, b] * scale[a, b])
    return suspect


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
def _weight(x: np.ndarray, i: float, j: float, lim: float) -> np.float32:  # pragma: no cover
    """The visibility weight :func:`fused_step` computes at fractional ego cell ``(i, j)``
    (same float32 operations)."""
    zero = np.float32(0.0)
    if not (i > -1.0 and i < lim and j > -1.0 and j < lim):
        return zero
    one = np.float32(1.0)
    i0 = math.floor(i)
    j0 = math.floor(j)
    fi = np.float32(i - i0)
    fj = np.float32(j - j0)
    gi = np.float32(one - fi)
    gj = np.float32(one - fj)
    a = int(i0) + 1
    b = int(j0) + 1
    acc = np.float32(np.float32(gi * gj) * x[a, b, 1])
    acc = np.float32(acc + np.float32(np.float32(gi * fj) * x[a, b + 1, 1]))
    acc = np.float32(acc + np.float32(np.float32(fi * gj) * x[a + 1, b, 1]))
    acc = np.float32(acc + np.float32(np.float32(fi * fj) * x[a + 1, b + 1, 1]))
    return acc if acc < one else one


@numba.njit(cache=True)
def fused_step(  # pragma: no cover (compiled)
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
    lut: np.ndarray,
    flags: np.ndarray,
    tr0: int,
    tc0: int,
    tile: int,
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
    """One fused registration + occupancy + fusion update over window ``[r0, r1) x [c0, c1)``
    of lattice cells, on tiled state.

    ``x`` is the padded product grid of :func:`prepare_padded`; ``kcos = k cos θ``,
    ``ksin = k sin θ`` (``k`` = global / ego resolution, snapped cos/sin), ``cpx``/``rpy`` the
    pose's fractional lattice column/row. The state is pooled per tile of ``T x T`` cells
    (``T = tile``): ``lut (n_i, n_j)`` is the pool slot of each tile over the window,
    the first one starting at lattice cell ``(tr0, tc0)``; a slot < 0 is skipped (its cells
    are left unchanged), and for a slot :data:`MISSING` (an unallocated tile) the kernel sets
    ``flags[i, j] = 1`` (uint8) when some cell of it would get a visibility weight > 0, so the
    caller can allocate it and run the kernel again on that tile only. ``occ_state`` is
    occupancy (moving average) or log-odds, ``explored`` the explored plane, both
    ``(S, T, T)``; ``state (S, C, T, T)`` / ``weight (S, T, T)`` are the strategy's pools.
    The arithmetic per cell does not depend on the tiling (lattice coordinates throughout).
    Strategy parameters ``f0, f1, f2`` (float32):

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
    # Tile by tile (each cell is updated once per step, so the order does not matter): the
    # per-tile views are made once per tile, not once per row.
    for ti in range(lut.shape[0]):
        rt = tr0 + ti * tile
        ra, rb = max(r0, rt), min(r1, rt + tile)
        for tj in range(lut.shape[1]):
            s = lut[ti, tj]
            if s == -1:
                continue
            ct = tc0 + tj * tile
            cta, ctb = max(c0, ct), min(c1, ct + tile)
            if s < 0:
                # Unallocated tile: note whether this step would write to it.
                for r in range(ra, rb):
                    if flags[ti, tj]:
                        break
                    dv = rpy - float(r)
                    ri = nksin * dv
                    rj = nkcos * dv
                    for c in range(cta, ctb):
                        du = float(c) - cpx
                        if _weight(x, (top - kcos * du) + ri, (mid + ksin * du) + rj, lim) > 0:
                            flags[ti, tj] = 1
                            break
                continue
            # Leading-index views stay C-contiguous (numba then indexes them cheaply).
            et = explored[s]
            ot = occ_state[s]
            wt = weight[s]
            st = state[s]
            for r in range(ra, rb):
                lr = r - rt
                dv = rpy - float(r)
                ri = nksin * dv
                rj = nkcos * dv
                ca, cb = cta, ctb
                if occ_mode == OCC_MOVING_AVERAGE:
                    # Cells outside the ego support change nothing here: visit a conservative
                    # column range around it (the exact per-cell test below still decides).
                    ca, cb = _support_columns(top + ri, -kcos, mid + rj, ksin, lim, cpx, cta, ctb)
                for c in range(ca, cb):
                    lc = c - ct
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
                    e_old = et[lr, lc]
                    if occ_mode == OCC_MOVING_AVERAGE:
                        if w > occ_threshold:
                            g = occ_gain if e_old > zero else one
                            occ = ot[lr, lc]
                            ot[lr, lc] = np.float32(occ + np.float32(g * np.float32(o - occ)))
                            et[lr, lc] = np.float32(e_old + np.float32(g * np.float32(w - e_old)))
                    else:
                        p = o
                        if p < occ_eps:
                            p = occ_eps
                        hi = np.float32(one - occ_eps)
                        if p > hi:
                            p = hi
                        step = np.float32(
                            np.float32(np.log(np.float32(p / np.float32(one - p)))) * w
                        )
                        lo = np.float32(ot[lr, lc] + step)
                        if lo < -occ_clamp:
                            lo = -occ_clamp
                        if lo > occ_clamp:
                            lo = occ_clamp
                        ot[lr, lc] = lo
                        et[lr, lc] = np.float32(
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
                        cnt = wt[lr, lc]
                        if kind == KIND_MOMENTUM:
                            gain = f0 if cnt > zero else one
                            wt[lr, lc] = np.float32(cnt + one)
                        else:
                            total = np.float32(cnt + w)
                            gain = np.float32(w / total) if total > zero else zero
                            wt[lr, lc] = total
                        inv = np.float32(one / w)
                        for k in range(ncls):
                            m = st[k, lr, lc]
                            pk = np.float32(y[2 + k] * inv)
                            st[k, lr, lc] = np.float32(m + np.float32(np.float32(pk - m) * gain))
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
                            v = np.float32(st[k, lr, lc] + d)
                            st[k, lr, lc] = v
                            if v > mx:
                                mx = v
                        for k in range(ncls):
                            v = np.float32(st[k, lr, lc] - mx)
                            if has_clamp and v < f2:
                                v = f2
                            st[k, lr, lc] = v
                        wt[lr, lc] = np.float32(wt[lr, lc] + w)
                    else:
                        for k in range(ncls):
                            st[k, lr, lc] = np.float32(st[k, lr, lc] + np.float32(y[2 + k] * f0))
                        wt[lr, lc] = np.float32(wt[lr, lc] + np.float32(w * f0))
