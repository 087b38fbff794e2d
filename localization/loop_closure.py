"""Loop-closure candidates and their geometric verification by planar ICP.

Candidates (:func:`find_candidates`) are earlier poses close to the newest one in the
*current estimate* (distance ≤ ``radius`` m, heading difference ≤ ``max_angle`` rad) but far
from it in time (≥ ``min_gap`` steps). Each candidate is verified by registering the newest
keyframe cloud against the candidate's, starting from the graph's relative guess, with a
small SE(2) point-to-point ICP (:func:`icp_se2`, scipy ``cKDTree``): correspondences in 3-D,
rigid motion about the vertical axis (closed-form 2-D Kabsch on x, y), a shrinking
correspondence gate. It is accepted when the inlier fraction (fitness) and inlier RMSE pass
thresholds and both clouds constrain two horizontal directions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from localization.errors import LocalizationConfigError, LoopClosureError
from localization.geometry import as_pose, se2_between, se2_compose, voxel_downsample, wrap_angle
from localization.planar import Scan2D, merge_scans, register_scans

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class IcpResult:
    """SE(2) ICP result: ``pose`` (3,) maps source points into the target frame, ``fitness``
    the fraction of source points with a target neighbour within ``inlier_dist``, ``rmse`` of
    those inliers (m), ``iterations`` used, ``n_source`` points."""

    pose: FloatArray
    fitness: float
    rmse: float
    iterations: int
    n_source: int


def _as_cloud(points: ArrayLike, name: str) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise LoopClosureError(f"{name} must be an (N, 3) cloud, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise LoopClosureError(f"{name} contains NaN or inf")
    return p


def _apply(pose: FloatArray, pts: FloatArray) -> FloatArray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    out = pts.copy()
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + pose[0]
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + pose[1]
    return out


def icp_se2(
    source: ArrayLike,
    target: ArrayLike,
    initial: ArrayLike = (0.0, 0.0, 0.0),
    max_iterations: int = 30,
    max_dist: float = 0.5,
    min_dist: float = 0.1,
    inlier_dist: float = 0.1,
    tolerance: float = 1e-5,
    target_tree: cKDTree | None = None,
) -> IcpResult:
    """Register ``source`` (N, 3) onto ``target`` (M, 3) (both base-frame clouds, metres) by
    point-to-point ICP restricted to SE(2) (x, y, yaw), starting from ``initial`` (3,).

    The correspondence gate shrinks geometrically from ``max_dist`` to ``min_dist``. Raises
    :class:`LoopClosureError` on malformed or empty clouds.
    """
    src = _as_cloud(source, "source")
    tgt = _as_cloud(target, "target")
    if len(src) < 3 or len(tgt) < 3:
        raise LoopClosureError(f"ICP needs >= 3 points per cloud, got {len(src)}, {len(tgt)}")
    pose = as_pose(initial, "initial").reshape(3).copy()
    tree = target_tree if target_tree is not None else cKDTree(tgt)
    gate = max_dist
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007
        moved = _apply(pose, src)
        dist, idx = tree.query(moved, distance_upper_bound=gate)
        ok = np.isfinite(dist)
        if ok.sum() < 3:
            break
        a = moved[ok, :2]
        b = tgt[idx[ok], :2]
        ma, mb = a.mean(0), b.mean(0)
        h = (a - ma).T @ (b - mb)
        ang = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
        c, s = math.cos(ang), math.sin(ang)
        t = mb - np.array([[c, -s], [s, c]]) @ ma
        step = np.array([t[0], t[1], ang])
        pose = se2_compose(step, pose)
        gate = max(min_dist, gate * 0.7)
        if math.hypot(t[0], t[1]) < tolerance and abs(ang) < tolerance and gate <= min_dist:
            break
    dist, _ = tree.query(_apply(pose, src), distance_upper_bound=inlier_dist)
    inl = np.isfinite(dist)
    fitness = float(inl.mean())
    rmse = float(np.sqrt(np.mean(dist[inl] ** 2))) if inl.any() else math.inf
    return IcpResult(pose, fitness, rmse, it, len(src))


#: grid (m) of a verification submap, the planar backend's scan grid
_SUBMAP_VOXEL = 0.03


@dataclass(frozen=True)
class LoopClosureParams:
    """Candidate search and verification thresholds (metres, radians, steps)."""

    min_gap: int = 20
    radius: float = 1.5
    max_angle: float = 1.0
    check_every: int = 3
    max_candidates: int = 3
    keyframe_voxel: float = 0.08
    min_fitness: float = 0.6
    max_rmse: float = 0.05
    max_correction_m: float = 0.8
    max_correction_rad: float = 0.35
    min_points: int = 150
    min_normal_spread: float = 0.05
    sigma_xy: float = 0.08
    sigma_theta: float = 0.05
    submap: int = 0

    def __post_init__(self) -> None:
        if self.min_gap < 1 or self.check_every < 1 or self.max_candidates < 1:
            raise LocalizationConfigError("min_gap, check_every, max_candidates must be >= 1")
        if not (self.radius > 0 and self.max_angle > 0 and 0 < self.min_fitness <= 1):
            raise LocalizationConfigError("radius, max_angle > 0 and 0 < min_fitness <= 1 needed")
        if self.submap < 0:
            raise LocalizationConfigError(f"submap must be >= 0, got {self.submap}")
        if not (self.sigma_xy > 0 and self.sigma_theta > 0 and self.max_rmse > 0):
            raise LocalizationConfigError("sigma_xy, sigma_theta, max_rmse must be > 0")

    def covariance(self) -> FloatArray:
        """(3, 3) covariance of a verified closure."""
        return np.diag([self.sigma_xy**2, self.sigma_xy**2, self.sigma_theta**2])


def find_candidates(
    estimate: ArrayLike, query: int, params: LoopClosureParams, eligible: ArrayLike | None = None
) -> list[int]:
    """Keys ``j ≤ query - min_gap`` whose estimate is within ``radius`` and ``max_angle`` of
    pose ``query``, nearest first, at most ``max_candidates``. ``eligible`` (N,) bool masks
    keys that may be used (e.g. those with a keyframe)."""
    est = as_pose(estimate, "estimate").reshape(-1, 3)
    if not 0 <= query < len(est):
        raise LoopClosureError(f"query key {query} outside 0..{len(est) - 1}")
    last = query - params.min_gap
    if last < 0:
        return []
    cand = est[: last + 1]
    d = np.linalg.norm(cand[:, :2] - est[query, :2], axis=1)
    da = np.abs(wrap_angle(cand[:, 2] - est[query, 2]))
    ok = (d <= params.radius) & (da <= params.max_angle)
    if eligible is not None:
        ok &= np.asarray(eligible, dtype=bool)[: last + 1]
    keys = np.flatnonzero(ok)
    order = np.argsort(d[keys] + 0.5 * da[keys])
    return [int(k) for k in keys[order][: params.max_candidates]]


@dataclass(frozen=True)
class Verification:
    """Verification of closure ``(i, j)``: ``measured`` relative pose of j in i's frame (3,),
    whether it passed, why, and the ICP result."""

    i: int
    j: int
    measured: FloatArray
    accepted: bool
    reason: str
    icp: IcpResult | None


class KeyframeStore:
    """Per-key downsampled base-frame clouds and their normal spread, for verification."""

    def __init__(self, params: LoopClosureParams) -> None:
        self.params = params
        self._clouds: dict[int, FloatArray] = {}
        self._spread: dict[int, float] = {}
        self._trees: dict[int, cKDTree] = {}
        self._scans: dict[int, Scan2D] = {}
        self._scan_trees: dict[int, cKDTree] = {}

    def __contains__(self, key: int) -> bool:
        return key in self._clouds

    def __len__(self) -> int:
        return len(self._clouds)

    def add(self, key: int, points: ArrayLike, spread: float, scan: Scan2D | None = None) -> None:
        """Store ``points`` (N, 3) base frame for ``key`` (downsampled to ``keyframe_voxel``)
        and, when given, the frame's planar scan: a pair of keys that both have one is
        verified by point-to-line registration (:func:`localization.planar.register_scans`)
        instead of point-to-point ICP on the clouds."""
        p = _as_cloud(points, "points")
        self._clouds[int(key)] = voxel_downsample(p, self.params.keyframe_voxel)
        self._spread[int(key)] = float(spread)
        if scan is not None:
            self._scans[int(key)] = scan

    def eligible(self, n: int) -> NDArray[np.bool_]:
        """(n,) mask of keys with a usable keyframe (enough points, two-direction geometry)."""
        m = np.zeros(n, dtype=bool)
        for k, c in self._clouds.items():
            if k < n and len(c) >= self.params.min_points:
                m[k] = self._spread[k] >= self.params.min_normal_spread
        return m

    def cloud(self, key: int) -> FloatArray:
        """The stored cloud of ``key``; :class:`LoopClosureError` if none."""
        if key not in self._clouds:
            raise LoopClosureError(f"no keyframe cloud for key {key}")
        return self._clouds[key]

    def has_scan(self, key: int) -> bool:
        """Whether ``key`` has a planar scan (verification is point-to-line then)."""
        return key in self._scans

    def verify(
        self,
        i: int,
        j: int,
        guess: ArrayLike,
        neighbours: dict[int, FloatArray] | None = None,
    ) -> Verification:
        """Register cloud j onto cloud i from ``guess`` = estimated pose of j in i's frame.

        ``neighbours``: other keys with scans and their estimated poses (3,) in i's frame;
        when given (and i, j have scans) j's scan is registered onto i's scan merged with
        theirs — a submap whose wider view constrains the heading better than one frame."""
        p = self.params
        ci, cj = self.cloud(i), self.cloud(j)
        g = as_pose(guess, "guess").reshape(3)
        if len(ci) < p.min_points or len(cj) < p.min_points:
            return Verification(i, j, g, False, "too few keyframe points", None)
        if i in self._scans and j in self._scans:
            near = {m: q for m, q in (neighbours or {}).items() if m in self._scans and m != i}
            if near:
                keys = [i, *near]
                target = merge_scans(
                    [self._scans[m] for m in keys],
                    [np.zeros(3), *near.values()],
                    _SUBMAP_VOXEL,
                )
                tree = cKDTree(target.points)
            else:
                if i not in self._scan_trees:
                    self._scan_trees[i] = cKDTree(self._scans[i].points)
                target, tree = self._scans[i], self._scan_trees[i]
            pose, info, frac, rmse = register_scans(self._scans[j], target, g, target_tree=tree)
            res = IcpResult(pose, frac if info.any() else 0.0, rmse, 0, len(self._scans[j]))
        else:
            if i not in self._trees:
                self._trees[i] = cKDTree(ci)
            res = icp_se2(cj, ci, g, target_tree=self._trees[i])
        corr = se2_between(g, res.pose)
        if res.fitness < p.min_fitness:
            return Verification(
                i, j, res.pose, False, f"fitness {res.fitness:.2f} < {p.min_fitness}", res
            )
        if res.rmse > p.max_rmse:
            return Verification(i, j, res.pose, False, f"rmse {res.rmse:.3f} > {p.max_rmse}", res)
        if math.hypot(corr[0], corr[1]) > p.max_correction_m or abs(corr[2]) > p.max_correction_rad:
            return Verification(i, j, res.pose, False, "ICP moved too far from the guess", res)
        return Verification(i, j, res.pose, True, "verified", res)
