"""Pairwise consistency of loop closures (PCM-style) and the largest mutually consistent set.

Two closures ``a = (i1, j1, z1)`` and ``b = (i2, j2, z2)`` (``z`` = pose j seen from pose i)
are *consistent* when the cycle through them and the odometry chain composes to the
identity within a χ² gate:

    C = z1 ⊕ (P_j1⁻¹ P_j2) ⊕ z2⁻¹ ⊕ (P_i2⁻¹ P_i1)

where ``P_k`` are the poses of the dead-reckoned odometry chain (the loop closures play no
part in them). The cycle error is expressed as a world-frame twist at ``P_i1``; its
covariance is, to first order, the sum of the world-frame (adjoint-mapped) covariances of

* every odometry step the cycle traverses — the symmetric difference of the step intervals
  ``(min(i1, i2), max(i1, i2)]`` and ``(min(j1, j2), max(j1, j2)]`` (steps in both intervals
  are traversed once forwards and once backwards and cancel), scaled by ``drift_scale`` as
  the graph's gate is, and
* the two closures (each about its end pose ``P_j``).

The world-frame step covariances are kept as prefix sums, so one pair costs O(1) and all
pairs are computed with numpy at once. :func:`max_consistent_set` then keeps the largest
set of pairwise consistent closures (a greedy max-clique from several start vertices — exact
enough for the few hundred closures of an episode).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.errors import LoopClosureError

FloatArray = NDArray[np.float64]

#: χ² quantile, 3 degrees of freedom, 99 %.
CHI2_3DOF_99 = 11.345
#: χ² quantile, 3 degrees of freedom, 95 %.
CHI2_3DOF_95 = 7.815
#: χ² quantile, 3 degrees of freedom, 99.9 %.
CHI2_3DOF_999 = 16.266


def _wrap(a: FloatArray) -> FloatArray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _compose(a: FloatArray, b: FloatArray) -> FloatArray:
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            a[..., 0] + c * b[..., 0] - s * b[..., 1],
            a[..., 1] + s * b[..., 0] + c * b[..., 1],
            _wrap(a[..., 2] + b[..., 2]),
        ],
        axis=-1,
    )


def _inverse(a: FloatArray) -> FloatArray:
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            -c * a[..., 0] - s * a[..., 1],
            s * a[..., 0] - c * a[..., 1],
            -a[..., 2],
        ],
        axis=-1,
    )


def _adjoint(p: FloatArray) -> FloatArray:
    """SE(2) adjoints (..., 3, 3) of poses (..., 3): body tangent → world twist (v, ω)."""
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    ad = np.zeros((*p.shape[:-1], 3, 3))
    ad[..., 0, 0], ad[..., 0, 1], ad[..., 0, 2] = c, -s, p[..., 1]
    ad[..., 1, 0], ad[..., 1, 1], ad[..., 1, 2] = s, c, -p[..., 0]
    ad[..., 2, 2] = 1.0
    return ad


def chain_poses(initial: ArrayLike, deltas: ArrayLike) -> FloatArray:
    """Poses (N + 1, 3) of the chain ``initial ⊕ delta_1 ⊕ … ⊕ delta_N`` (deltas (N, 3))."""
    d = np.asarray(deltas, dtype=np.float64).reshape(-1, 3)
    out = np.empty((len(d) + 1, 3))
    out[0] = np.asarray(initial, dtype=np.float64).reshape(3)
    for k in range(len(d)):
        out[k + 1] = _compose(out[k], d[k])
    return out


def _chain_arrays(chain: ArrayLike, step_covariances: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``chain`` as (N, 3) and ``step_covariances`` as (N - 1, 3, 3) float arrays;
    :class:`LoopClosureError` when their lengths do not match."""
    p = np.asarray(chain, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(step_covariances, dtype=np.float64).reshape(-1, 3, 3)
    if len(q) != len(p) - 1:
        raise LoopClosureError(
            f"need {len(p) - 1} step covariances for {len(p)} chain poses, got {len(q)}"
        )
    return p, q


def chain_relative_covariance(
    chain: ArrayLike, step_covariances: ArrayLike, i: int, j: int
) -> FloatArray:
    """Covariance (3, 3) of the odometry chain's relative pose ``P_i⁻¹ P_j`` (i < j), in
    ``P_j``'s tangent space (GTSAM convention): the steps i+1 … j carried to ``P_j``,
    ``Ad(P_j)⁻¹ (Σ_k Ad(P_k) Q_k Ad(P_k)ᵀ) Ad(P_j)⁻ᵀ``. ``chain`` (N, 3) world poses,
    ``step_covariances`` (N - 1, 3, 3) as in :func:`pairwise_consistency`. No loop closure
    enters it. Raises :class:`LoopClosureError` for keys outside ``0 <= i < j < N``."""
    p, q = _chain_arrays(chain, step_covariances)
    if not 0 <= i < j < len(p):
        raise LoopClosureError(f"need 0 <= i < j < {len(p)}, got i={i}, j={j}")
    ad = _adjoint(p[i + 1 : j + 1])
    world = np.einsum("kab,kbc,kdc->ad", ad, q[i:j], ad)
    inv = np.linalg.inv(_adjoint(p[j]))
    out = inv @ world @ inv.T
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)


def _closure_inputs(
    closures_i: ArrayLike,
    closures_j: ArrayLike,
    measured: ArrayLike,
    covariances: ArrayLike,
    chain: ArrayLike,
    step_covariances: ArrayLike,
    drift_scale: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray, FloatArray, FloatArray, FloatArray]:
    """Closures and chain as arrays ``(ii, jj, z, cz, p, q)``, checked: equal lengths, keys
    on the chain, a positive ``drift_scale`` (:class:`LoopClosureError` otherwise)."""
    ii = np.asarray(closures_i, dtype=np.int64).ravel()
    jj = np.asarray(closures_j, dtype=np.int64).ravel()
    z = np.asarray(measured, dtype=np.float64).reshape(-1, 3)
    cz = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
    if not (len(jj) == len(ii) and len(z) == len(ii) and len(cz) == len(ii)):
        raise LoopClosureError("closure keys, measurements and covariances differ in length")
    p, q = _chain_arrays(chain, step_covariances)
    n = len(p)
    if len(ii) and (min(ii.min(), jj.min()) < 0 or max(ii.max(), jj.max()) >= n):
        raise LoopClosureError(f"closure keys outside the chain's 0..{n - 1}")
    if not drift_scale > 0:
        raise LoopClosureError(f"drift_scale must be positive, got {drift_scale}")
    return ii, jj, z, cz, p, q


def _world_prefix(p: FloatArray, q: FloatArray) -> FloatArray:
    """Prefix sums (N, 3, 3) of the world-frame step covariances:
    ``S[k] = Σ_{s=1..k} Ad_s Q_s Ad_sᵀ``, so the steps (lo, hi] sum to ``S[hi] - S[lo]``."""
    ad = _adjoint(p[1:])
    return np.concatenate(
        [np.zeros((1, 3, 3)), np.cumsum(ad @ q @ np.swapaxes(ad, -1, -2), axis=0)]
    )


def _closures_about_j(p: FloatArray, jj: NDArray[np.int64], cz: FloatArray) -> FloatArray:
    """(M, 3, 3) closure covariances carried to the world frame about their j poses."""
    adz = _adjoint(p[jj])
    return np.asarray(adz @ cz @ np.swapaxes(adz, -1, -2), dtype=np.float64)


def _mahalanobis2(w: FloatArray, total: FloatArray) -> FloatArray:
    """``wᵀ total⁻¹ w`` over the leading axes, ``total`` symmetrised and kept regular."""
    total = 0.5 * (total + np.swapaxes(total, -1, -2)) + 1e-12 * np.eye(3)
    d2 = np.einsum("...i,...i->...", w, np.linalg.solve(total, w[..., None])[..., 0])
    return np.asarray(d2, dtype=np.float64)


def pairwise_consistency(
    closures_i: ArrayLike,
    closures_j: ArrayLike,
    measured: ArrayLike,
    covariances: ArrayLike,
    chain: ArrayLike,
    step_covariances: ArrayLike,
    drift_scale: float = 1.0,
    rows: ArrayLike | None = None,
) -> FloatArray:
    """Squared Mahalanobis distances (M, M) of the cycle through every pair of closures
    (or (R, M) for the closures ``rows`` only).

    Args:
        closures_i, closures_j: (M,) integer keys of the closures' end poses.
        measured: (M, 3) pose j in pose i's frame (x, y m; θ rad).
        covariances: (M, 3, 3) closure covariances (j's tangent space, GTSAM convention).
        chain: (N, 3) odometry-chain poses (world frame), index = key.
        step_covariances: (N - 1, 3, 3) covariance of step ``k`` (pose k-1 → k) at index k-1.
        drift_scale: multiplier on the odometry part of the cycle covariance.
        rows: (R,) closure indices whose rows to compute (default all).

    A closure's distance to itself is 0. Raises :class:`LoopClosureError` on inconsistent
    shapes or keys.
    """
    ii, jj, z, cz, p, q = _closure_inputs(
        closures_i, closures_j, measured, covariances, chain, step_covariances, drift_scale
    )
    m = len(ii)
    if m == 0:
        return np.zeros((0, 0))
    prefix = _world_prefix(p, q)

    def seg(lo: NDArray[np.int64], hi: NDArray[np.int64]) -> FloatArray:
        return prefix[np.maximum(hi, lo)] - prefix[lo]

    r = np.arange(m) if rows is None else np.asarray(rows, dtype=np.int64).ravel()
    if len(r) and (r.min() < 0 or r.max() >= m):
        raise LoopClosureError(f"rows outside 0..{m - 1}")
    a, b = np.meshgrid(r, np.arange(m), indexing="ij")
    i1, j1, i2, j2 = ii[a], jj[a], ii[b], jj[b]
    lo_i, hi_i = np.minimum(i1, i2), np.maximum(i1, i2)
    lo_j, hi_j = np.minimum(j1, j2), np.maximum(j1, j2)
    both_lo, both_hi = np.maximum(lo_i, lo_j), np.minimum(hi_i, hi_j)
    odo = seg(lo_i, hi_i) + seg(lo_j, hi_j) - 2.0 * seg(both_lo, both_hi)
    zw = _closures_about_j(p, jj, cz)
    total = drift_scale * odo + zw[a] + zw[b]
    # cycle error in i1's frame → world twist at P_i1
    rel_j = _compose(_inverse(p[j1]), p[j2])
    rel_i = _compose(_inverse(p[i2]), p[i1])
    cyc = _compose(_compose(_compose(z[a], rel_j), _inverse(z[b])), rel_i)
    w = (_adjoint(p[i1]) @ cyc[..., None])[..., 0]
    d2 = _mahalanobis2(w, total)
    d2[a == b] = 0.0
    return d2


def chain_consistency(
    closures_i: ArrayLike,
    closures_j: ArrayLike,
    measured: ArrayLike,
    covariances: ArrayLike,
    chain: ArrayLike,
    step_covariances: ArrayLike,
    drift_scale: float = 1.0,
) -> FloatArray:
    """Squared Mahalanobis distances (M,) of each closure against the odometry chain alone:
    the cycle ``z ⊕ (P_i⁻¹ P_j)⁻¹`` (identity when the closure agrees with the chain), as a
    world-frame twist at ``P_i``, against ``drift_scale`` × the chain's covariance over the
    steps between i and j plus the closure's own (about ``P_j``). No other closure enters
    it, so it says how far a closure is from dead-reckoned odometry, independent of what
    the graph has accepted. Arguments as in :func:`pairwise_consistency`; raises
    :class:`LoopClosureError` on inconsistent shapes, keys outside the chain, equal keys
    or a drift_scale that is not positive."""
    ii, jj, z, cz, p, q = _closure_inputs(
        closures_i, closures_j, measured, covariances, chain, step_covariances, drift_scale
    )
    if np.any(ii == jj):
        raise LoopClosureError("a closure needs two different keys")
    if len(ii) == 0:
        return np.zeros(0)
    prefix = _world_prefix(p, q)
    lo, hi = np.minimum(ii, jj), np.maximum(ii, jj)
    total = drift_scale * (prefix[hi] - prefix[lo]) + _closures_about_j(p, jj, cz)
    cyc = _compose(z, _inverse(_compose(_inverse(p[ii]), p[jj])))
    w = (_adjoint(p[ii]) @ cyc[..., None])[..., 0]
    return _mahalanobis2(w, total)


def max_consistent_set(consistent: ArrayLike, starts: int = 16) -> list[int]:
    """Indices (sorted) of a largest set of mutually consistent closures.

    ``consistent`` (M, M) bool, symmetric (the diagonal is ignored). Greedy max-clique: from
    each of the ``starts`` highest-degree vertices, add vertices in decreasing degree order
    while they are consistent with every member; the largest clique wins (ties: the one
    whose start has the higher degree, then the lower index).
    """
    adj = np.asarray(consistent, dtype=bool)
    if adj.ndim != 2 or adj.shape[0] != adj.shape[1]:
        raise LoopClosureError(f"consistency matrix must be square, got shape {adj.shape}")
    m = len(adj)
    if m == 0:
        return []
    adj = adj & adj.T
    adj = adj.copy()
    np.fill_diagonal(adj, True)
    deg = adj.sum(1)
    order = np.lexsort((np.arange(m), -deg))
    best: list[int] = []
    for s in order[: max(1, starts)]:
        if deg[s] <= len(best):
            break
        clique = [int(s)]
        cand = adj[s].copy()
        for v in order:
            if v != s and cand[v]:
                clique.append(int(v))
                cand &= adj[v]
        if len(clique) > len(best):
            best = clique
    return sorted(best)
