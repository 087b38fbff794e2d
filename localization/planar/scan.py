"""Scan extraction: depth in the base frame → a 2-D scan of vertical-surface cells (points,
normals, inverse-variance weights), and merging scans on a grid."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.planar.params import PlanarParams

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Scan2D:
    """A merged planar scan: points (N, 2) and unit normals (N, 2) in the base frame, and the
    summed point weights (N,) (inverse variances, 1/m²)."""

    points: FloatArray
    normals: FloatArray
    weights: FloatArray

    def __len__(self) -> int:
        return len(self.points)


def _grid_merge(p: FloatArray, n: FloatArray, w: FloatArray, voxel: float) -> Scan2D:
    return _grid_merge_labelled(p, n, w, voxel, None)[0]


def _grid_merge_labelled(
    p: FloatArray, n: FloatArray, w: FloatArray, voxel: float, labels: NDArray[np.int64] | None
) -> tuple[Scan2D, NDArray[np.int64]]:
    """:func:`_grid_merge`, and per merged point the label (M,) of its heaviest input point
    (``labels`` (N,) per input point; None: an empty array)."""
    if len(p) == 0:
        return Scan2D(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)), np.zeros(0, np.int64)
    _, inv, sw, sp, sn = _cell_sums(p, n, w, voxel)
    merged, ok = _cell_scan(sw, sp, sn)
    if labels is None:
        return merged, np.zeros(0, np.int64)
    order = np.lexsort((w, inv))  # by cell, then by weight: each cell's heaviest point last
    last = np.searchsorted(inv[order], np.arange(len(sw)), side="right") - 1
    return merged, np.asarray(labels)[order[last]][ok]


def _cell_sums(
    p: FloatArray, n: FloatArray, w: FloatArray, voxel: float
) -> tuple[NDArray[np.int64], NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
    """Points (N, 2), normals (N, 2) and weights (N,) summed per cell of a ``voxel`` grid →
    (the cells' keys (M,), sorted; each input's cell (N,); Σw (M,); Σw·p (M, 2); Σw·n (M, 2))."""
    k = np.floor(p / voxel).astype(np.int64)
    keys, inv = np.unique(k[:, 0] * 2_000_003 + k[:, 1], return_inverse=True)
    m = len(keys)
    # weighted bincounts are float64; astype(copy=False) only says so to the type checker
    sw = np.bincount(inv, w, m).astype(np.float64, copy=False)
    sp = np.stack([np.bincount(inv, w * p[:, 0], m), np.bincount(inv, w * p[:, 1], m)], 1)
    sn = np.stack([np.bincount(inv, w * n[:, 0], m), np.bincount(inv, w * n[:, 1], m)], 1)
    return keys, inv, sw, sp.astype(np.float64, copy=False), sn.astype(np.float64, copy=False)


def _cell_scan(sw: FloatArray, sp: FloatArray, sn: FloatArray) -> tuple[Scan2D, NDArray[np.bool_]]:
    """Cell sums (:func:`_cell_sums`) → the cells' weighted means of points and unit normals
    with their summed weights, and which cells they are (M,): a cell whose normals disagree
    (a corner, both sides of a thin board) has no line and is left out."""
    ln = _length(sn)
    ok = ln > 0.5 * sw
    return Scan2D(sp[ok] / sw[ok, None], sn[ok] / ln[ok, None], sw[ok]), ok


def _placed(scan: Scan2D, pose: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``scan``'s points and normals (N, 2) moved from its base frame to ``pose`` (3,)."""
    q = np.asarray(pose, float)
    r = _rot(float(q[2]))
    return scan.points @ r.T + q[:2], scan.normals @ r.T


def merge_scans(scans: list[Scan2D], poses: list[FloatArray], voxel: float) -> Scan2D:
    """Scans (each in its own base frame) placed at ``poses`` (3,) in a common frame and
    merged on a ``voxel`` grid (weighted means of points and normals; cells whose normals
    disagree are dropped) → one :class:`Scan2D` in that frame."""
    return merge_scans_labelled(scans, poses, voxel, None)[0]


def merge_scans_labelled(
    scans: list[Scan2D], poses: list[FloatArray], voxel: float, labels: list[int] | None
) -> tuple[Scan2D, NDArray[np.int64]]:
    """:func:`merge_scans`, and per merged point the label (M,) of the scan whose point
    weighs most in its cell (``labels``: one int per scan; None: an empty array)."""
    if not scans:
        return Scan2D(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)), np.zeros(0, np.int64)
    placed = [_placed(s, pose) for pose, s in zip(poses, scans, strict=True)]
    pts, nrm = [q for q, _ in placed], [v for _, v in placed]
    wts = [s.weights for s in scans]
    lab = None
    if labels is not None:
        lab = np.repeat(np.asarray(labels, np.int64), [len(s) for s in scans])
    return _grid_merge_labelled(
        np.concatenate(pts), np.concatenate(nrm), np.concatenate(wts), voxel, lab
    )


def _length(v: FloatArray) -> FloatArray:
    """Euclidean length over the last axis of 2-vectors (..., 2): the sum ``x² + y²`` that
    ``np.linalg.norm(v, axis=-1)`` forms, so the same bits, without its slow length-2
    reduction (a third of :func:`vertical_scan`'s time)."""
    x, y = v[..., 0], v[..., 1]
    return np.sqrt(x * x + y * y)


def _rot(theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def vertical_scan(
    base: FloatArray,
    valid: NDArray[np.bool_],
    z_band: tuple[float, float],
    params: PlanarParams,
) -> Scan2D:
    """Organised base-frame cloud (h, w, 3) + validity (h, w) → merged planar :class:`Scan2D`
    of the vertical surfaces inside the height band ``z_band`` (m above the floor)."""
    z = base[..., 2]
    xy = base[..., :2]
    band = valid & (z >= z_band[0]) & (z <= z_band[1])
    vert = np.zeros_like(band)
    if base.shape[0] >= 3:
        dz = np.abs(z[2:] - z[:-2])
        dxy = _length(xy[2:] - xy[:-2])
        vert[1:-1] = (dxy < 0.3 * dz) & valid[2:] & valid[:-2]
    ok = band & vert
    b = params.tangent_baseline
    good = np.zeros_like(ok)
    t = np.zeros_like(xy)
    if base.shape[1] > 2 * b:
        t[:, b:-b] = xy[:, 2 * b :] - xy[:, : -2 * b]
        good[:, b:-b] = ok[:, b:-b] & ok[:, 2 * b :] & ok[:, : -2 * b]
    rng = _length(xy)
    lt = _length(t)
    # a tangent much longer than the pixel footprint spans a depth edge, not a surface
    good &= (lt > 1e-9) & (lt < (0.1 * rng + 0.02) * b)
    p = xy[good]
    tt = t[good] / lt[good, None]
    n = np.stack([-tt[:, 1], tt[:, 0]], axis=1)
    n[np.einsum("ij,ij->i", n, p) > 0] *= -1.0  # face the sensor
    a, c = params.range_sigma
    w = 1.0 / (a + c * rng[good] ** 2) ** 2
    return _grid_merge(p, n, w, params.voxel)


def _normal_spread(scan: Scan2D) -> float:
    """Ratio of the smaller to the larger eigenvalue of the weighted normal scatter: ~0 for
    one wall or a corridor, ~1 for well-spread surfaces (as in the KISS-ICP health check)."""
    if len(scan) < 3:
        return 0.0
    w = scan.weights / scan.weights.sum()
    ev = np.linalg.eigvalsh((scan.normals * w[:, None]).T @ scan.normals)
    return float(ev[0] / max(ev[1], 1e-12))
