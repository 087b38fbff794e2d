"""Loop-closure candidates and their geometric verification by planar ICP.

Candidates (:func:`find_candidates`) are earlier poses close to the newest one in the
*current estimate* (distance ≤ ``radius`` m, heading difference ≤ ``max_angle`` rad) but far
from it in time (≥ ``min_gap`` steps). Each candidate is verified by registering the newest
keyframe cloud against the candidate's, starting from the graph's relative guess, with a
small SE(2) point-to-point ICP (:func:`icp_se2`, scipy ``cKDTree``): correspondences in 3-D,
rigid motion about the vertical axis (closed-form 2-D Kabsch on x, y), a shrinking
correspondence gate. It is accepted when the inlier fraction (fitness) and inlier RMSE pass
thresholds; candidates come from keyframes that constrain two horizontal directions (the
eligibility masks of :class:`KeyframeStore`), or from the second tier below.

Partial closures (``partial_ratio`` > 0, planar scans only): a pair of scans that sees one
wall direction (a corridor, a wall close ahead) fixes the heading and the translation across
the wall, but not along it — the registration stays wherever its guess put it there, so the
guess's drift comes back as a measurement. Measured on ten of the localisation
experiment's houses with the keyframe thresholds relaxed: all 41 verified closures more than
10 cm from the truth had their whole error along the weak direction of the registration's
information (at most 2 cm across it, heading within 0.06 rad). Such a closure is still
kept, with ``partial_sigma²`` added to its variance along that direction, so it corrects
the heading — the error that turns into position drift — without asserting the translation
it cannot see. Keyframes that see one wall direction are then worth a second tier
(``partial_min_points``), which fills only the candidate slots that well-spread keyframes
leave.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from localization.errors import LocalizationConfigError, LoopClosureError
from localization.geometry import (
    as_pose,
    se2_between,
    se2_compose,
    se2_rotation_jacobian,
    voxel_downsample,
    wrap_angle,
)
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
    """Candidate search and verification thresholds (metres, radians, steps).

    ``partial_ratio``: a verified planar closure whose registration constrains one
    translation direction less than this fraction of the other (eigenvalue ratio of
    :func:`weak_direction`) is kept with ``partial_sigma`` (m) along that direction
    (0 = off, the closure is kept with the plain covariance). ``partial_min_points`` > 0
    adds a second tier of keyframes: those that fail ``min_points`` / ``min_normal_spread``
    (one wall direction, few points) but have at least this many points (at most
    ``min_points``) and a planar scan; they fill only the candidate slots the first tier
    leaves (:func:`find_candidates`).

    ``restart_below`` > 0: a registration from the guess that matches less than this
    fraction of the scan is repeated from six starts around the guess (± ``restart_xy`` m
    along each axis of its frame, ± ``restart_theta`` rad); the best start's fit (highest
    fitness, then lowest rmse) replaces it when it matches at least ``restart_margin``
    more of the scan within ``max_rmse``. The chosen fit is then checked against the other
    thresholds, the correction bound from the guess included: a better fit beyond the
    bound turns the closure away (0 = off; see :meth:`KeyframeStore.verify`)."""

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
    partial_ratio: float = 0.0
    partial_sigma: float = 5.0
    partial_min_points: int = 0
    restart_below: float = 0.0
    restart_xy: float = 0.3
    restart_theta: float = 0.15
    restart_margin: float = 0.1

    def __post_init__(self) -> None:
        if self.min_gap < 1 or self.check_every < 1 or self.max_candidates < 1:
            raise LocalizationConfigError("min_gap, check_every, max_candidates must be >= 1")
        if not (self.radius > 0 and self.max_angle > 0 and 0 < self.min_fitness <= 1):
            raise LocalizationConfigError("radius, max_angle > 0 and 0 < min_fitness <= 1 needed")
        if self.submap < 0:
            raise LocalizationConfigError(f"submap must be >= 0, got {self.submap}")
        if not (self.sigma_xy > 0 and self.sigma_theta > 0 and self.max_rmse > 0):
            raise LocalizationConfigError("sigma_xy, sigma_theta, max_rmse must be > 0")
        if self.partial_min_points < 0:
            raise LocalizationConfigError(
                f"partial_min_points must be >= 0, got {self.partial_min_points}"
            )
        if self.partial_min_points > self.min_points:
            raise LocalizationConfigError(
                f"partial_min_points ({self.partial_min_points}) must not exceed min_points "
                f"({self.min_points})"
            )
        if self.partial_min_points > 0 and self.partial_ratio == 0:
            raise LocalizationConfigError(
                "partial_min_points > 0 needs partial_ratio > 0: second-tier keyframes "
                "leave a direction open, and only partial closures widen it"
            )
        sigma_ok = math.isfinite(self.partial_sigma) and self.partial_sigma > 0
        if not (0.0 <= self.partial_ratio < 1.0 and sigma_ok):
            raise LocalizationConfigError(
                f"0 <= partial_ratio < 1 and a finite partial_sigma > 0 needed, got "
                f"{self.partial_ratio}, {self.partial_sigma}"
            )

        values = (self.restart_below, self.restart_xy, self.restart_theta, self.restart_margin)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            raise LocalizationConfigError(f"restart settings must be numbers, got {values}")
        restart_ok = (
            0.0 <= self.restart_below <= 1.0
            and 0.0 < self.restart_margin <= 1.0
            and math.isfinite(self.restart_xy)
            and math.isfinite(self.restart_theta)
            and self.restart_xy > 0
            and self.restart_theta > 0
        )
        if not restart_ok:
            raise LocalizationConfigError(
                "need 0 <= restart_below <= 1, 0 < restart_margin <= 1 and finite "
                f"restart_xy, restart_theta > 0, got {self.restart_below}, "
                f"{self.restart_margin}, {self.restart_xy}, {self.restart_theta}"
            )

    def covariance(self) -> FloatArray:
        """(3, 3) covariance of a verified closure (before any partial widening)."""
        return np.diag([self.sigma_xy**2, self.sigma_xy**2, self.sigma_theta**2])


def weak_direction(pose: ArrayLike, information: ArrayLike) -> tuple[FloatArray, float]:
    """The translation direction a registration constrains least, in the registered frame.

    ``pose`` (3,): the registered pose of frame j in frame i; ``information`` (3, 3): the
    registration's information over that pose's parameters (x, y in i's frame, θ), as
    :func:`localization.planar.register_scans` returns it. The information is moved into
    j's frame (where a GTSAM ``BetweenFactorPose2`` measures its error) and the heading
    marginalised out (Schur complement); returns the unit eigenvector (2,) of the smallest
    eigenvalue and the ratio smallest / largest (0 when the translation block is singular or
    no information)."""
    z = as_pose(pose, "pose").reshape(3)
    info = np.asarray(information, dtype=np.float64)
    if info.shape != (3, 3) or not np.all(np.isfinite(info)):
        raise LoopClosureError(f"information must be a finite (3, 3) matrix, got {info.shape}")
    r3 = se2_rotation_jacobian(z)
    local = r3.T @ info @ r3
    tt = local[:2, :2]
    if local[2, 2] > 0:
        tt = tt - np.outer(local[:2, 2], local[2, :2]) / local[2, 2]
    ev, vec = np.linalg.eigh(0.5 * (tt + tt.T))
    ratio = float(max(ev[0], 0.0) / ev[1]) if ev[1] > 0 else 0.0
    return vec[:, 0].copy(), ratio


def closure_covariance(
    pose: ArrayLike, information: ArrayLike | None, params: LoopClosureParams
) -> tuple[FloatArray, FloatArray | None]:
    """(3, 3) covariance of a verified closure in j's frame, and the widened direction (2,)
    (None when not partial): :meth:`LoopClosureParams.covariance`, plus ``partial_sigma²``
    along :func:`weak_direction` when its eigenvalue ratio is below ``partial_ratio`` (see
    the module docstring). Without information (point-to-point ICP) it is not widened."""
    cov = params.covariance()
    if params.partial_ratio <= 0 or information is None:
        return cov, None
    v, ratio = weak_direction(pose, information)
    if ratio >= params.partial_ratio:
        return cov, None
    cov[:2, :2] += params.partial_sigma**2 * np.outer(v, v)
    return cov, v


def find_candidates(
    estimate: ArrayLike,
    query: int,
    params: LoopClosureParams,
    eligible: ArrayLike | None = None,
    second: ArrayLike | None = None,
) -> list[int]:
    """Keys ``j ≤ query - min_gap`` whose estimate is within ``radius`` and ``max_angle`` of
    pose ``query``, nearest first, at most ``max_candidates``. ``eligible`` (N,) bool masks
    keys that may be used (e.g. those with a keyframe); ``second`` (N,) bool masks keys that
    only fill the slots the eligible ones leave (the partial tier of
    :meth:`KeyframeStore.tiers`), so a poorer keyframe nearby never displaces a good one."""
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
    near = ok
    if eligible is not None:
        ok = ok & np.asarray(eligible, dtype=bool)[: last + 1]
    rank = d + 0.5 * da
    keys = np.flatnonzero(ok)
    out = [int(k) for k in keys[np.argsort(rank[keys])][: params.max_candidates]]
    if second is not None and len(out) < params.max_candidates:
        extra = np.flatnonzero(near & ~ok & np.asarray(second, dtype=bool)[: last + 1])
        out += [int(k) for k in extra[np.argsort(rank[extra])][: params.max_candidates - len(out)]]
    return out


def _restart_offsets(xy: float, theta: float) -> list[FloatArray]:
    """The restarts' offsets (3,) in the guess's frame: ±xy along each axis, ±theta."""
    return [
        np.array(d, dtype=np.float64)
        for d in ((xy, 0, 0), (-xy, 0, 0), (0, xy, 0), (0, -xy, 0), (0, 0, theta), (0, 0, -theta))
    ]


@dataclass(frozen=True)
class Verification:
    """Verification of closure ``(i, j)``: ``measured`` relative pose of j in i's frame (3,),
    whether it passed, why, and the ICP result; once accepted, ``covariance`` (3, 3) to add
    it with (j's frame, :func:`closure_covariance`) and ``weak`` the widened translation
    direction (2,) of a partial closure (None otherwise)."""

    i: int
    j: int
    measured: FloatArray
    accepted: bool
    reason: str
    icp: IcpResult | None
    covariance: FloatArray | None = None
    weak: FloatArray | None = None


class KeyframeStore:
    """Per-key downsampled base-frame clouds and their normal spread, for verification."""

    def __init__(self, params: LoopClosureParams) -> None:
        self.params = params
        self._clouds: dict[int, FloatArray] = {}
        self._spread: dict[int, float] = {}
        self._trees: dict[int, cKDTree] = {}
        self._scans: dict[int, Scan2D] = {}
        self._scan_trees: dict[int, cKDTree] = {}
        # tier masks kept per key at add(), so a check costs O(n) numpy, not a loop over
        # every keyframe in Python (10 000-step runs check ~3 300 times)
        self._first = np.zeros(0, dtype=bool)
        self._second = np.zeros(0, dtype=bool)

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
        k = int(key)
        if k < 0:
            raise LoopClosureError(f"keyframe key must be >= 0, got {key}")
        cloud = voxel_downsample(p, self.params.keyframe_voxel)
        self._clouds[k] = cloud
        self._spread[k] = float(spread)
        # a key stored again must not keep the trees built over its old cloud or scan
        self._trees.pop(k, None)
        self._scan_trees.pop(k, None)
        self._scans.pop(k, None)
        if scan is not None:
            self._scans[k] = scan
        if k >= len(self._first):
            grow = max(k + 1, 2 * len(self._first))
            self._first = np.concatenate([self._first, np.zeros(grow - len(self._first), bool)])
            self._second = np.concatenate([self._second, np.zeros(grow - len(self._second), bool)])
        q = self.params
        self._first[k] = len(cloud) >= q.min_points and self._spread[k] >= q.min_normal_spread
        # only a planar scan's registration says which direction is open
        self._second[k] = (
            not self._first[k] and 0 < q.partial_min_points <= len(cloud) and k in self._scans
        )

    def checkpoint(self) -> dict[str, Any]:
        """The store's state now, for :meth:`rollback`: copies of its maps (the clouds, scans
        and trees they hold are never changed in place, so they are shared) and tier masks."""
        return {name: value.copy() for name, value in self._state().items()}

    def rollback(self, saved: dict[str, Any]) -> None:
        """Return to the state of ``saved`` (a :meth:`checkpoint` of this store)."""
        for name, value in saved.items():
            setattr(self, name, value.copy())

    def _state(self) -> dict[str, Any]:
        return {
            "_clouds": self._clouds,
            "_spread": self._spread,
            "_trees": self._trees,
            "_scans": self._scans,
            "_scan_trees": self._scan_trees,
            "_first": self._first,
            "_second": self._second,
        }

    def tiers(self, n: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Two (n,) masks, kept per key as keyframes are added: the first tier — keys with a usable
        keyframe, ≥ ``min_points`` and two-direction geometry (``min_normal_spread``) — and
        the second — keys with a planar scan that fail that test but have ≥
        ``partial_min_points`` (all False when it is 0)."""
        first = np.zeros(n, dtype=bool)
        second = np.zeros(n, dtype=bool)
        m = min(max(n, 0), len(self._first))
        first[:m] = self._first[:m]
        second[:m] = self._second[:m]
        return first, second

    def cloud(self, key: int) -> FloatArray:
        """The stored cloud of ``key``; :class:`LoopClosureError` if none."""
        if key not in self._clouds:
            raise LoopClosureError(f"no keyframe cloud for key {key}")
        return self._clouds[key]

    def _registration(
        self, i: int, j: int, scans: bool, neighbours: dict[int, FloatArray] | None
    ) -> Callable[[FloatArray], tuple[IcpResult, FloatArray | None]]:
        """A function: start pose (3,) of j in i's frame -> (registration, information or
        None), over a target (i's scan, its submap, or i's cloud) built once."""
        if scans:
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
            source = self._scans[j]

            def by_scan(start: FloatArray) -> tuple[IcpResult, FloatArray | None]:
                pose, info, frac, rmse = register_scans(source, target, start, target_tree=tree)
                return IcpResult(pose, frac if info.any() else 0.0, rmse, 0, len(source)), info

            return by_scan
        ci, cj = self.cloud(i), self.cloud(j)
        if i not in self._trees:
            self._trees[i] = cKDTree(ci)
        cloud_tree = self._trees[i]

        def by_cloud(start: FloatArray) -> tuple[IcpResult, FloatArray | None]:
            return icp_se2(cj, ci, start, target_tree=cloud_tree), None

        return by_cloud

    def _restart(
        self,
        register: Callable[[FloatArray], tuple[IcpResult, FloatArray | None]],
        guess: FloatArray,
        res: IcpResult,
        information: FloatArray | None,
    ) -> tuple[IcpResult, FloatArray | None, bool]:
        """The best of the restarts that matches at least ``restart_margin`` more of the scan
        than the guess's fit (highest fitness, then lowest rmse; within ``max_rmse``), with
        its information and True, or the guess's fit, its information and False."""
        # A guess off by a few tenths of a radian can converge to a neighbouring minimum
        # where part of the scan still matches (fitness 0.6-0.8 at rmse < 3 mm, 0.5 m from
        # the truth), where a start on the other side of the truth reaches fitness 1
        # (house 4006, docs/results/localization.md). Fitness is at most 1, so a fit within the
        # margin of it cannot be beaten and is not retried.
        p = self.params
        need = res.fitness + p.restart_margin
        if need > 1.0:
            return res, information, False
        best: tuple[IcpResult, FloatArray | None] | None = None
        for d in _restart_offsets(p.restart_xy, p.restart_theta):
            r2, i2 = register(se2_compose(guess, d))
            if r2.fitness < need or not r2.rmse <= p.max_rmse:
                continue
            if best is None or (r2.fitness, -r2.rmse) > (best[0].fitness, -best[0].rmse):
                best = (r2, i2)
        if best is None:
            return res, information, False
        return best[0], best[1], True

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
        theirs — a submap whose wider view constrains the heading better than one frame.
        With ``restart_below`` a poor fit is retried from starts around the guess
        (:class:`LoopClosureParams`), at up to seven registrations per call."""
        p = self.params
        ci, cj = self.cloud(i), self.cloud(j)
        g = as_pose(guess, "guess").reshape(3)
        least = p.partial_min_points or p.min_points  # validated <= min_points
        scans = i in self._scans and j in self._scans
        # below min_points only a scan registration says which direction is open
        if min(len(ci), len(cj)) < (least if scans else p.min_points):
            return Verification(i, j, g, False, "too few keyframe points", None)
        register = self._registration(i, j, scans, neighbours)
        res, information = register(g)
        restarted = False
        if p.restart_below > 0 and res.fitness < p.restart_below:
            res, information, restarted = self._restart(register, g, res, information)
        tag = " (restarted)" if restarted else ""
        corr = se2_between(g, res.pose)
        if res.fitness < p.min_fitness:
            return Verification(
                i, j, res.pose, False, f"fitness {res.fitness:.2f} < {p.min_fitness}{tag}", res
            )
        if res.rmse > p.max_rmse:
            reason = f"rmse {res.rmse:.3f} > {p.max_rmse}{tag}"
            return Verification(i, j, res.pose, False, reason, res)
        if math.hypot(corr[0], corr[1]) > p.max_correction_m or abs(corr[2]) > p.max_correction_rad:
            # a restart's better fit this far from the guess says the guess is wrong: the
            # closure is turned away, not kept with the guess's poorer fit
            reason = f"ICP moved too far from the guess{tag}"
            return Verification(i, j, res.pose, False, reason, res)
        cov, weak = closure_covariance(res.pose, information, p)
        reason = "verified"
        if weak is not None:
            reason += f", partial: translation along ({weak[0]:.2f}, {weak[1]:.2f}) widened"
        return Verification(i, j, res.pose, True, reason + tag, res, cov, weak)
