"""Point-to-line alignment: Gauss–Newton on ``nᵀ(R p + t − q)`` with a Cauchy kernel, a shrinking
correspondence gate and an optional Gaussian prior (the MAP step), and scan-to-scan
registration for loop closures."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from localization.geometry import (
    as_pose,
    wrap_angle_float,
)
from localization.planar.params import PlanarParams
from localization.planar.scan import Scan2D, _rot

FloatArray = NDArray[np.float64]


def _correspondences(
    scan: Scan2D,
    pose: FloatArray,
    target_normals: FloatArray,
    tree: cKDTree,
    gate: float,
    agreement: float,
) -> tuple[FloatArray, NDArray[np.intp], NDArray[np.bool_]]:
    """``scan`` placed at ``pose`` (3,): its points (N, 2) in the target frame, the index (N,)
    of each one's nearest target point (clipped into range), and whether that match is
    within ``gate`` (m) with normals agreeing to a cosine above ``agreement``."""
    r2 = _rot(float(pose[2]))
    w = scan.points @ r2.T + pose[:2]
    d, i = tree.query(w, distance_upper_bound=gate)
    ok = np.isfinite(d)
    idx = np.minimum(i, len(target_normals) - 1)
    ok &= np.einsum("ij,ij->i", scan.normals @ r2.T, target_normals[idx]) > agreement
    return w, idx, ok


def align_point_to_line(
    scan: Scan2D,
    target_points: FloatArray,
    target_normals: FloatArray,
    tree: cKDTree,
    start: FloatArray,
    mu: FloatArray,
    prior_info: FloatArray,
    params: PlanarParams,
) -> tuple[FloatArray, FloatArray, float, float]:
    """Gauss–Newton MAP alignment of ``scan`` (its base frame) onto target lines (M, 2)
    points / (M, 2) unit normals (``tree`` over the points), from ``start`` (3,), with the
    Gaussian prior ``N(mu, prior_info⁻¹)`` on the pose (zero ``prior_info`` = none).

    Returns the pose (3,) mapping scan points into the target frame, the scan's information
    (3, 3) at it (zeros when fewer than ``params.min_points`` correspondences — then the
    pose is ``mu``), the matched fraction, and the RMSE (m) of the matched point-to-line
    residuals.
    """
    p = params
    pose = start.copy()
    gate = p.gate
    info = np.zeros((3, 3))
    frac, rmse = 0.0, math.inf
    k2 = p.info_scale / p.kernel**2
    for _ in range(p.max_iterations):
        w, idx, ok = _correspondences(scan, pose, target_normals, tree, gate, p.normal_agreement)
        # the count and sum that ndarray.mean forms, without its wrapper (same values)
        matched = int(np.count_nonzero(ok))
        frac = matched / len(ok) if len(ok) else 0.0
        if matched < p.min_points:
            return mu.copy(), np.zeros((3, 3)), frac, math.inf
        q, n, pw, ps = target_points[idx[ok]], target_normals[idx[ok]], w[ok], scan.points[ok]
        res = np.einsum("ij,ij->i", n, pw - q)
        rmse = math.sqrt(float(np.sum(res * res)) / len(res))
        c, s = math.cos(pose[2]), math.sin(pose[2])
        # the same arithmetic as stacking the columns, without the per-iteration stacks
        jac = np.empty((len(res), 3))
        jac[:, :2] = n
        jac[:, 2] = n[:, 0] * (-s * ps[:, 0] - c * ps[:, 1]) + n[:, 1] * (
            c * ps[:, 0] - s * ps[:, 1]
        )
        wt = 1.0 / (1.0 + (res / p.kernel) ** 2)
        jw = jac * wt[:, None]
        info = k2 * jw.T @ jac
        grad = k2 * jw.T @ res
        e = pose - mu
        e[2] = wrap_angle_float(float(e[2]))
        step = -np.linalg.lstsq(info + prior_info, grad + prior_info @ e, rcond=None)[0]
        pose = pose + step
        pose[2] = wrap_angle_float(float(pose[2]))
        gate = max(p.min_gate, gate * 0.7)
        if np.abs(step).max() < 1e-6 and gate <= p.min_gate:
            break
    return pose, info, frac, rmse


def register_scans(
    source: Scan2D,
    target: Scan2D,
    initial: ArrayLike,
    params: PlanarParams | None = None,
    target_tree: cKDTree | None = None,
) -> tuple[FloatArray, FloatArray, float, float]:
    """Point-to-line registration of ``source`` onto ``target`` (both base-frame scans, e.g.
    two keyframes of a loop closure) from ``initial`` (3,) = the guessed pose of the source
    frame in the target frame, without a prior. Returns ``(pose (3,), information (3, 3),
    matched fraction, residual RMSE m)``; see :func:`align_point_to_line`. ``target_tree``:
    a cKDTree over ``target.points`` to reuse (built when None)."""
    g = as_pose(initial, "initial").reshape(3)
    if len(target) < 3 or len(source) < 3:
        return g.copy(), np.zeros((3, 3)), 0.0, math.inf
    tree = target_tree if target_tree is not None else cKDTree(target.points)
    return align_point_to_line(
        source,
        target.points,
        target.normals,
        tree,
        g,
        g,
        np.zeros((3, 3)),
        params or PlanarParams(),
    )
