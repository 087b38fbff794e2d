"""Depth → point clouds, dead-reckoning odometry and a KISS-ICP wrapper with a health check.

Pipeline of one frame (:class:`KissIcpOdometry.step`):

1. :func:`depth_to_base_points`: back-project the z-depth image (range limits, invalid pixels
   dropped, pixel stride), map camera points to the base frame with the camera's explicit
   ``T_base_cam``, and keep the *wall band* (heights ``z_band`` above the floor). Floor and
   ceiling points constrain only z/roll/pitch, which the planar agent does not have; keeping
   them made KISS-ICP's point-to-point registration slide on the voxelised planes (measured
   on the box world: 8.6 cm → 3.7 cm loop RMSE after dropping them and projecting to SE(2)).
2. Voxel downsampling with KISS-ICP's own voxel grid (``0.5 ×`` and ``1.5 ×`` the map voxel).
3. Registration against KISS-ICP's local voxel-hash map, initial guess = previous pose ⊕ the
   *reported* motion (the motion prior; KISS-ICP's constant-velocity prediction loses track on
   discrete 0.25 m / 10° motion). The SE(3) result is projected to SE(2) (x, y, yaw) and the
   planar pose is what enters the map, so z/roll/pitch never accumulate.
4. Health check (:class:`HealthReport`): too few wall points, degenerate geometry (the
   horizontal surface normals span only one direction — a blank wall or a featureless
   corridor), or an ICP correction of the prior beyond a gate → fall back to the reported
   motion for this step, and say why in ``fallback``.

Per-step covariances (KISS-ICP reports none) are diagonal in the base frame at the start of
the step; see :class:`MotionNoise`.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from localization.calibration import CalibrationParams, OdometerCalibration
from localization.errors import DepthError, LocalizationConfigError
from localization.geometry import (
    CameraModel,
    as_depth,
    as_pose,
    se2_between,
    se2_compose,
    se2_to_se3,
    se3_to_se2,
    voxel_downsample,
    wrap_angle,
)

logger = logging.getLogger(__name__)

if TYPE_CHECKING:  # planar imports this module; the annotation only
    from kiss_icp.kiss_icp import KissICP

    from localization.planar.scan import Scan2D

FloatArray = NDArray[np.float64]

#: ``source`` values of an odometry step.
SOURCE_ICP = "icp"
SOURCE_PRIOR = "prior"
#: ICP rotation and cross-wall translation, prior along the walls (degenerate geometry).
SOURCE_ICP_PARTIAL = "icp_partial"


# ----------------------------------------------------------------------------- point clouds
@dataclass(frozen=True)
class CloudParams:
    """Depth → cloud parameters: range limits (m), pixel stride, wall band heights (m above
    the floor), an optional voxel size (m, 0 = none) for :func:`depth_to_base_points`, and
    ``pool``: average each stride x stride block of valid depths instead of taking one pixel
    (halves the per-point depth noise at stride 2; blocks spanning a depth edge — spread >
    10 % of the depth — or with fewer than half valid pixels are dropped).

    ``depth_block``: the sensor delivers depth in ``b`` x ``b`` blocks, the reading at pixel
    ``(v, u)`` taken along the ray of ``(v - v mod b, u - u mod b)``, and every pixel is
    back-projected along that ray. Habitat's Redwood depth noise (the simulator's
    ``seed_noisy``) and half-resolution depth upsampled by replication have ``b = 2``; with
    ``b = 1`` (each pixel its own ray) the odd columns' copies of their even neighbours'
    readings sit one pixel off, a wall's ghost that biases a stride-1 registration
    (docs/localization.md, Known limits)."""

    min_range: float = 0.1
    max_range: float = 10.0
    stride: int = 4
    z_band: tuple[float, float] = (0.1, 2.0)
    voxel: float = 0.0
    pool: bool = False
    depth_block: int = 1

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_range < self.max_range:
            raise LocalizationConfigError(
                f"need 0 <= min_range < max_range, got {self.min_range}, {self.max_range}"
            )
        if self.stride < 1:
            raise LocalizationConfigError(f"stride must be >= 1, got {self.stride}")
        if self.depth_block < 1:
            raise LocalizationConfigError(f"depth_block must be >= 1, got {self.depth_block}")
        if not self.z_band[0] < self.z_band[1]:
            raise LocalizationConfigError(f"z_band must be (low, high), got {self.z_band}")


def _ray_pixels(n: int, block: int) -> FloatArray:
    """(n,) image coordinate (pixel centre) of the ray each of ``n`` pixels along one axis
    was read along, when readings come in runs of ``block`` taken at the run's first pixel."""
    i = np.arange(n)
    return (i - i % block) + 0.5


def depth_to_base_grid(
    depth: ArrayLike, camera: CameraModel, params: CloudParams
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Strided organised cloud: base-frame points (h, w, 3) and a validity mask (h, w).

    Valid = depth inside ``[min_range, max_range]`` (0 is invalid). Heights are not filtered.
    Raises :class:`DepthError` on a malformed depth image.
    """
    d = as_depth(depth, camera)
    s = params.stride
    if params.pool and s > 1:
        h, w = (camera.height // s) * s, (camera.width // s) * s
        grid = d[:h, :w].astype(np.float64).reshape(h // s, s, w // s, s).transpose(0, 2, 1, 3)
        blocks = grid.reshape(h // s, w // s, s * s)
        ok = (blocks >= params.min_range) & (blocks <= params.max_range)
        n = ok.sum(-1)
        total = np.where(ok, blocks, 0.0).sum(-1)
        sub = np.divide(total, n, out=np.zeros_like(total), where=n > 0)
        hi = np.where(ok, blocks, -np.inf).max(-1)
        lo = np.where(ok, blocks, np.inf).min(-1)
        good = (n * 2 >= s * s) & (hi - lo <= 0.1 * sub)
        sub = np.where(good, sub, 0.0)
        # a pooled block's ray: the mean of its pixels' rays
        us = (_ray_pixels(w, params.depth_block).reshape(-1, s).mean(1) - camera.cx) / camera.fx
        vs = (_ray_pixels(h, params.depth_block).reshape(-1, s).mean(1) - camera.cy) / camera.fy
    else:
        sub = d[::s, ::s].astype(np.float64)
        us = (_ray_pixels(camera.width, params.depth_block)[::s] - camera.cx) / camera.fx
        vs = (_ray_pixels(camera.height, params.depth_block)[::s] - camera.cy) / camera.fy
    valid = (sub > 0) & (sub >= params.min_range) & (sub <= params.max_range)
    cam = np.stack(
        [us[None, :] * sub, vs[:, None] * sub, sub], axis=-1
    )  # (h, w, 3) OpenCV camera frame
    t = camera.T_base_cam
    base = cam @ t[:3, :3].T + t[:3, 3]
    return base, valid


def depth_to_base_points(depth: ArrayLike, camera: CameraModel, params: CloudParams) -> FloatArray:
    """Depth image (H, W) or (H, W, 1) metres → (N, 3) base-frame points in the wall band.

    Invalid pixels and pixels outside the range limits or the height band are dropped, then
    the cloud is voxel-downsampled when ``params.voxel > 0``. An empty cloud is returned as
    shape (0, 3) (the caller decides whether that is an error).
    """
    base, valid = depth_to_base_grid(depth, camera, params)
    z = base[..., 2]
    keep = valid & (z >= params.z_band[0]) & (z <= params.z_band[1])
    return voxel_downsample(base[keep], params.voxel)


def normal_spread(
    base: FloatArray, valid: NDArray[np.bool_], z_band: tuple[float, float]
) -> tuple[float, FloatArray]:
    """How many horizontal directions the visible vertical surfaces constrain.

    From the organised cloud (h, w, 3) base frame, the horizontal tangent between neighbouring
    pixels of a row lies along a vertical surface. Returns ``(spread, along)``: ``spread`` in
    [0, 1] is the ratio of the smaller to the larger eigenvalue of the tangents' scatter
    matrix (the normals' scatter has the same eigenvalues) — ~0 for a single wall or a
    corridor of parallel walls, where translation along the walls is unobservable, ~1 for a
    well-spread scene; ``along`` (2,) is the unit base-frame direction of the dominant tangent
    (the unobservable direction when ``spread`` is small).
    """
    z = base[..., 2]
    ok = valid & (z >= z_band[0]) & (z <= z_band[1])
    pair = ok[:, 1:] & ok[:, :-1]
    t = (base[:, 1:, :2] - base[:, :-1, :2])[pair]
    along = np.array([1.0, 0.0])
    if len(t) < 3:
        return 0.0, along
    n = np.linalg.norm(t, axis=1)
    good = (n > 1e-6) & (n < 0.3)  # skip depth discontinuities
    if good.sum() < 3:
        return 0.0, along
    t = t[good] / n[good, None]
    ev, vec = np.linalg.eigh(t.T @ t / len(t))
    return float(ev[0] / max(ev[1], 1e-12)), vec[:, 1]


# ---------------------------------------------------------------------------------- noise
@dataclass(frozen=True)
class MotionNoise:
    """Diagonal per-step covariances (base frame at the start of the step).

    Reported motion (the prior): ``σ_xy = prior_xy + prior_xy_per_m · ‖(dx, dy)‖`` metres and
    ``σ_θ = prior_theta + prior_theta_per_rad · |dθ| + prior_theta_per_m · ‖(dx, dy)‖`` rad.
    The defaults cover the seed's drifting pose sensor (0.025 m bias per 0.25 m step, 0.0157
    rad per 10° turn, i.e. about 1σ) plus actuation noise.
    ICP: ``σ_xy = icp_xy``, ``σ_θ = icp_theta`` — a few times the median per-step error measured
    on exact box-world depth (4–5 mm, 1.5 mrad), since real scenes and noisy depth do worse.
    """

    prior_xy: float = 0.02
    prior_xy_per_m: float = 0.10
    prior_theta: float = 0.01
    prior_theta_per_rad: float = 0.10
    prior_theta_per_m: float = 0.02
    icp_xy: float = 0.02
    icp_theta: float = 0.015

    def __post_init__(self) -> None:
        vals = (self.prior_xy, self.prior_theta, self.icp_xy, self.icp_theta)
        if not all(math.isfinite(v) and v > 0 for v in vals):
            raise LocalizationConfigError(f"noise sigmas must be finite and positive, got {vals}")
        rates = (self.prior_xy_per_m, self.prior_theta_per_rad, self.prior_theta_per_m)
        if not all(math.isfinite(v) and v >= 0 for v in rates):
            raise LocalizationConfigError(f"noise rates must be finite and >= 0, got {rates}")

    def prior_covariance(self, delta: ArrayLike) -> FloatArray:
        """(3, 3) covariance of a reported motion ``delta`` (dx, dy, dθ)."""
        d = as_pose(delta, "delta").reshape(3)
        dist = math.hypot(d[0], d[1])
        sxy = self.prior_xy + self.prior_xy_per_m * dist
        sth = (
            self.prior_theta + self.prior_theta_per_rad * abs(d[2]) + self.prior_theta_per_m * dist
        )
        return np.diag([sxy**2, sxy**2, sth**2])

    def icp_covariance(self) -> FloatArray:
        """(3, 3) covariance of one ICP step."""
        return np.diag([self.icp_xy**2, self.icp_xy**2, self.icp_theta**2])


# ---------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class HealthReport:
    """What the health check saw: wall-band points used, normal spread in [0, 1], the ICP
    correction of the prior ``prior^-1 ⊕ icp`` (None when ICP did not run), and the planar
    backend's rival minima: ``(offset (3,), cost ratio)`` per other converged start, the
    offset from the chosen registration's step in the previous base frame (m, m, rad; after
    a fallback the chosen registration is the rejected one) and its truncated cost over the
    chosen one's (see :mod:`localization.planar`). The planar backend's turn check:
    ``turn_disagreement`` (rad), the step's heading minus the turn the two frames' wall
    directions measure, modulo 90° (None when it was not checked), and ``turn_offset`` (3,),
    the step minus the frame-to-frame registration in the previous base frame (m, m, rad),
    by whose outer product the step's covariance was widened (None when it was not)."""

    n_points: int
    normal_spread: float
    correction: FloatArray | None
    rivals: tuple[tuple[FloatArray, float], ...] = ()
    turn_disagreement: float | None = None
    turn_offset: FloatArray | None = None


@dataclass(frozen=True)
class OdometryStep:
    """One odometry step: relative motion ``delta`` (3,) in the previous base frame, its
    (3, 3) covariance, ``source`` ("icp", "icp_partial" or "prior"), ``fallback`` (why ICP
    was not used, or only partly, or None), the health report, the frame's base-frame
    cloud (N, 3) for loop closure, and the prior the step used: the reported motion after
    the odometer calibration (:mod:`localization.calibration`) and its (3, 3) covariance;
    ``scan`` is the planar backend's :class:`~localization.planar.Scan2D` of the frame (None
    from KISS-ICP), which loop closures then verify by point-to-line registration."""

    delta: FloatArray
    covariance: FloatArray
    source: str
    fallback: str | None
    health: HealthReport
    points: FloatArray
    prior: FloatArray | None = None
    prior_covariance: FloatArray | None = None
    scan: Scan2D | None = None
    anchors: tuple[StepAnchor, ...] = ()
    sequential_covariance: FloatArray | None = None


@dataclass(frozen=True)
class StepAnchor:
    """The scan-to-map part of a step as a constraint to one keyframe of the local map.

    A scan registered against a map of many keyframes is a measurement relative to those
    keyframes, not to the previous pose (:class:`localization.planar.PlanarParams`,
    ``anchors``). ``frames_back``: the keyframe's frame is this many frames before the step's
    (≥ 1); ``measured`` (3,): the step's pose seen from the keyframe's (x, y [m], θ [rad]);
    ``covariance`` (3, 3): of ``measured``, in the step's base frame. A step with anchors
    links to the previous pose by ``delta`` with ``OdometryStep.sequential_covariance`` (the
    prior's covariance when the step's information is split, else the step's own; None:
    the step's own) and to the keyframes by its anchors."""

    frames_back: int
    measured: FloatArray
    covariance: FloatArray


@dataclass(frozen=True)
class HealthParams:
    """Health-check thresholds: minimum wall points, minimum normal spread, and the largest
    ICP correction of the prior accepted (metres, radians, and squared Mahalanobis distance
    under the reported motion's covariance plus the covariance of the steps since the last
    full ICP step, whose unobserved error a later registration may catch up — 16.27 is
    χ²(3) at 99.9 %)."""

    min_points: int = 30
    min_normal_spread: float = 0.02
    max_correction_m: float = 0.40
    max_correction_rad: float = 0.40
    max_correction_chi2: float = 16.266


# ---------------------------------------------------------------------- heading search
class RecentCloud:
    """Wall-band points of the last ``window`` frames in the odometry frame (voxelised), for
    scoring candidate poses by their inlier fraction."""

    def __init__(self, window: int = 5, voxel: float = 0.05) -> None:
        self.window, self.voxel = window, voxel
        self._frames: list[FloatArray] = []
        self._tree: cKDTree | None = None

    def add(self, points: FloatArray, pose: FloatArray) -> None:
        """Add a frame's base-frame points (N, 3) at its planar pose (3,)."""
        m = se2_to_se3(pose)
        self._frames.append(voxel_downsample(points @ m[:3, :3].T + m[:3, 3], self.voxel))
        if len(self._frames) > self.window:
            self._frames.pop(0)
        self._tree = None

    def best_heading(
        self, points: FloatArray, pose: FloatArray, offsets: tuple[float, ...], inlier: float = 0.1
    ) -> tuple[FloatArray, float]:
        """The pose among ``pose`` with its heading offset by each of ``offsets`` (rad) whose
        transformed ``points`` (N, 3) have the most neighbours within ``inlier`` m."""
        if not self._frames or len(points) == 0:
            return pose, 0.0
        if self._tree is None:
            self._tree = cKDTree(np.concatenate(self._frames))
        best, best_fit = pose, -1.0
        for off in (0.0, *offsets):
            cand = np.array([pose[0], pose[1], float(wrap_angle(pose[2] + off))])
            m = se2_to_se3(cand)
            d, _ = self._tree.query(points @ m[:3, :3].T + m[:3, 3], distance_upper_bound=inlier)
            fit = float(np.isfinite(d).mean())
            if fit > best_fit + 1e-9:
                best, best_fit = cand, fit
        return best, best_fit


def correction_gate(
    correction: FloatArray, covariance: FloatArray, health: HealthParams, what: str
) -> str | None:
    """Why a registration's correction (3,) of the prior is refused — beyond the metre /
    radian limits or the χ² gate under ``covariance`` (3, 3) — or None when it passes."""
    d2 = float(correction @ np.linalg.solve(covariance, correction))
    if (
        math.hypot(correction[0], correction[1]) > health.max_correction_m
        or abs(correction[2]) > health.max_correction_rad
        or d2 > health.max_correction_chi2
    ):
        return (
            f"{what} correction of the prior too large: ({correction[0]:.3f} m, "
            f"{correction[1]:.3f} m, {correction[2]:.3f} rad), χ² {d2:.1f} under the "
            f"reported motion's covariance"
        )
    return None


def calibrated_prior(
    calibration: OdometerCalibration | None, noise: MotionNoise, odometry: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """The prior of a step: the reported motion (3,) corrected by the calibration (by its
    stored ``initial_offsets`` before it is calibrated) and its (3, 3) covariance — the
    calibration's once calibrated, before that the stored calibration's
    (:meth:`OdometerCalibration.initial_covariance`), else
    :meth:`MotionNoise.prior_covariance` of the reported motion. Raises :class:`PoseError`
    on a bad motion."""
    raw = as_pose(odometry, "odometry").reshape(3)
    if calibration is None:
        return raw.copy(), noise.prior_covariance(raw)
    if not calibration.calibrated:
        stored = calibration.initial_covariance()
        before = noise.prior_covariance(raw) if stored is None else stored
        return calibration.correct(raw), before
    cov = calibration.covariance()
    assert cov is not None
    return calibration.correct(raw), cov


class DeadReckoning:
    """Action-only odometry: the reported motion, with :meth:`MotionNoise.prior_covariance`."""

    def __init__(self, noise: MotionNoise | None = None) -> None:
        self.noise = noise or MotionNoise()

    def step(self, odometry: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Reported (3,) motion → (delta (3,), covariance (3, 3))."""
        d = as_pose(odometry, "odometry").reshape(3)
        return d.copy(), self.noise.prior_covariance(d)


class KissIcpOdometry:
    """KISS-ICP registration against its local voxel map, driven by the reported motion.

    Args:
        camera: the depth camera (intrinsics + ``T_base_cam``).
        cloud: depth → cloud parameters (wall band, range, stride).
        voxel_size: KISS-ICP map voxel (m); the source cloud uses ``1.5 ×`` of it.
        max_points_per_voxel: KISS-ICP map density.
        threshold: fixed correspondence kernel σ (m); the correspondence gate is ``3 σ``. A
            fixed value suits the small, known prior error (the adaptive one starts at 2 m and
            adapts only on motions > 0.1 m).
        coarse_thresholds: kernels of registration passes run before the final one
            (coarse to fine), for priors that can be far off (bare commanded actions under
            actuation noise are off by up to 0.3 m / 0.3 rad).
        heading_offsets: before registration, try the prior's heading offset by each of
            these (rad) and start from the one whose points best overlap the last frames —
            KISS-ICP does not recover from heading errors much beyond its correspondence
            gate, and bare commanded turns under LoCoBot actuation noise are off by up to
            0.3 rad. Only offsets within 3 σ_θ of the prior's covariance are tried.
        max_iterations, convergence: ICP stopping rule.
        health: fallback thresholds. noise: covariances.
        calibration: online odometer calibration of the prior (None = off).
    """

    def __init__(
        self,
        camera: CameraModel,
        cloud: CloudParams | None = None,
        voxel_size: float = 0.1,
        max_points_per_voxel: int = 20,
        threshold: float = 0.1,
        max_iterations: int = 100,
        convergence: float = 1e-4,
        health: HealthParams | None = None,
        noise: MotionNoise | None = None,
        coarse_thresholds: tuple[float, ...] = (),
        heading_offsets: tuple[float, ...] = (0.1, -0.1, 0.2, -0.2, 0.3, -0.3),
        calibration: CalibrationParams | None = None,
    ) -> None:
        from kiss_icp.config import KISSConfig
        from kiss_icp.config.config import (
            AdaptiveThresholdConfig,
            DataConfig,
            MappingConfig,
            RegistrationConfig,
        )
        from kiss_icp.kiss_icp import KissICP

        if not (voxel_size > 0 and threshold > 0 and max_iterations >= 1):
            raise LocalizationConfigError(
                f"voxel_size, threshold must be > 0 and max_iterations >= 1, got "
                f"{voxel_size}, {threshold}, {max_iterations}"
            )
        self.camera = camera
        self.cloud = cloud or CloudParams()
        self.health_params = health or HealthParams()
        self.noise = noise or MotionNoise()
        self.threshold = float(threshold)
        self.coarse_thresholds = tuple(float(c) for c in coarse_thresholds)
        if any(not c > 0 for c in self.coarse_thresholds):
            raise LocalizationConfigError(f"coarse thresholds must be > 0, got {coarse_thresholds}")
        self.config = KISSConfig(
            data=DataConfig(
                max_range=self.cloud.max_range, min_range=self.cloud.min_range, deskew=False
            ),
            mapping=MappingConfig(voxel_size=voxel_size, max_points_per_voxel=max_points_per_voxel),
            registration=RegistrationConfig(
                max_num_iterations=max_iterations,
                convergence_criterion=convergence,
                max_num_threads=1,
            ),
            adaptive_threshold=AdaptiveThresholdConfig(fixed_threshold=threshold),
        )
        self._kiss: KissICP | None = KissICP(self.config)
        self._kiss_points: FloatArray | None = None  # the map's points while _kiss is None
        self._pose = np.zeros(3)  # planar pose of the current frame in the odometry frame
        self._started = False
        self._pending_cov = np.zeros((3, 3))
        self.heading_offsets = tuple(float(o) for o in heading_offsets)
        self._recent = RecentCloud() if self.heading_offsets else None
        self.calibration = OdometerCalibration(calibration) if calibration else None

    def __deepcopy__(self, memo: dict[int, Any]) -> KissIcpOdometry:
        """An independent copy (a localiser takes one as its checkpoint every step).
        KISS-ICP's C++ voxel map cannot be pickled, and filling a fresh one costs 15 ms at
        48 000 points where exporting its points costs 0.5 ms
        (benchmarks/localizer_checkpoint.py): the copy keeps the points and builds its map
        on first use, voxel by voxel in the same order, so registration against it gives
        the same result bit for bit."""
        new = object.__new__(type(self))
        memo[id(self)] = new
        for name, value in vars(self).items():
            if name not in ("_kiss", "_kiss_points"):
                setattr(new, name, copy.deepcopy(value, memo))
        new._kiss = None
        new._kiss_points = (
            self._kiss.local_map.point_cloud()
            if self._kiss is not None
            else np.array(self._kiss_points, copy=True)
        )
        return new

    def _kiss_icp(self) -> KissICP:
        """The KISS-ICP instance (voxel map, registration), built here after a copy."""
        if self._kiss is None:
            from kiss_icp.kiss_icp import KissICP

            kiss = KissICP(self.config)
            if self._kiss_points is not None and len(self._kiss_points):
                kiss.local_map.add_points(self._kiss_points)
            self._kiss, self._kiss_points = kiss, None
        return self._kiss

    @property
    def pose(self) -> FloatArray:
        """Current pose (3,) in the odometry frame (the first frame is the origin)."""
        return self._pose.copy()

    def advance(self, odometry: ArrayLike) -> None:
        """Move the internal pose by a reported motion (3,) without a frame (a step without
        depth), so the next frame's prior starts from the right place."""
        u, _ = calibrated_prior(self.calibration, self.noise, odometry)
        if self._started:
            self._pose = se2_compose(self._pose, u)

    def step(self, depth: ArrayLike, odometry: ArrayLike) -> OdometryStep:
        """Register one frame. ``odometry`` (3,) is the reported motion since the previous
        frame (ignored for the first frame). Raises :class:`DepthError` when the depth image
        is malformed or has no valid return, :class:`~localization.errors.PoseError` for a bad
        motion; nothing changes then."""
        from kiss_icp.voxelization import voxel_down_sample

        raw = as_pose(odometry, "odometry").reshape(3)
        prior, prior_cov = calibrated_prior(self.calibration, self.noise, raw)
        base, valid = depth_to_base_grid(depth, self.camera, self.cloud)
        if not valid.any():
            raise DepthError("depth has no valid return inside the range limits")
        z = base[..., 2]
        band = valid & (z >= self.cloud.z_band[0]) & (z <= self.cloud.z_band[1])
        pts = base[band]
        spread, along = normal_spread(base, valid, self.cloud.z_band)
        vox = self.config.mapping.voxel_size or 0.1
        frame = np.asarray(voxel_down_sample(pts, vox * 0.5)) if len(pts) else np.zeros((0, 3))
        source = np.asarray(voxel_down_sample(frame, vox * 1.5)) if len(frame) else frame
        hp = self.health_params
        fallback: str | None = None
        correction: FloatArray | None = None
        prior_pose = se2_compose(self._pose, prior) if self._started else self._pose
        new_pose = prior_pose
        src = SOURCE_ICP
        degenerate = spread < hp.min_normal_spread
        if not self._started:
            src = SOURCE_PRIOR
        elif len(source) < hp.min_points:
            fallback = f"few points: {len(source)} wall points < {hp.min_points}"
        elif self._kiss_icp().local_map.empty():
            fallback = "empty local map"
        else:
            start = prior_pose
            if self._recent is not None:
                sth = 3.0 * math.sqrt(prior_cov[2, 2])
                offs = tuple(o for o in self.heading_offsets if abs(o) <= sth)
                if offs:
                    start, _ = self._recent.best_heading(source, prior_pose, offs)
            t = se2_to_se3(start)
            for sigma in (*self.coarse_thresholds, self.threshold):
                kiss = self._kiss_icp()
                t = kiss.registration.align_points_to_map(
                    points=source,
                    voxel_map=kiss.local_map,
                    initial_guess=se2_to_se3(se3_to_se2(np.asarray(t))),
                    max_correspondance_distance=3.0 * sigma,
                    kernel=sigma,
                )
            icp_pose = se3_to_se2(np.asarray(t))
            correction = se2_between(prior_pose, icp_pose)
            if degenerate:
                # translation along the walls is unobservable: keep the prior's there
                c_xy = correction[:2] - float(correction[:2] @ along) * along
                correction = np.array([c_xy[0], c_xy[1], correction[2]])
            # uncertainty left by earlier fallback/partial steps may be caught up now
            fallback = correction_gate(correction, prior_cov + self._pending_cov, hp, "ICP")
            if fallback is None:
                new_pose = se2_compose(prior_pose, correction)
                if degenerate:
                    src = SOURCE_ICP_PARTIAL
                    fallback = (
                        f"degenerate geometry: surface normals span one direction (spread "
                        f"{spread:.3f} < {hp.min_normal_spread}); translation along "
                        f"({along[0]:.2f}, {along[1]:.2f}) taken from the reported motion"
                    )
        # the first frame only anchors the map: its delta is the reported motion
        delta = se2_between(self._pose, new_pose) if self._started else prior.copy()
        if not self._started:
            cov = prior_cov
        elif src == SOURCE_ICP and fallback is None:
            cov = self.noise.icp_covariance()
        elif src == SOURCE_ICP_PARTIAL:
            icp_cov = self.noise.icp_covariance()
            rot = np.array([[along[0], -along[1]], [along[1], along[0]]])
            cov = icp_cov.copy()
            cov[:2, :2] = rot @ np.diag([prior_cov[0, 0], icp_cov[1, 1]]) @ rot.T
        else:
            src = SOURCE_PRIOR
            cov = prior_cov
            logger.debug("ICP fallback: %s", fallback)
        if src == SOURCE_ICP and fallback is None:
            if self._started and self.calibration is not None:
                self.calibration.update(raw, delta)
            self._pending_cov = np.zeros((3, 3))
        elif self._started:
            self._pending_cov = self._pending_cov + cov
            if self.calibration is not None:
                self.calibration.interrupt()
        if len(frame):
            self._kiss_icp().local_map.update(frame, se2_to_se3(new_pose))
        if self._recent is not None and len(source):
            self._recent.add(source, new_pose)
        self._pose = new_pose
        self._started = True
        return OdometryStep(
            delta=delta,
            covariance=cov,
            source=src,
            fallback=fallback,
            health=HealthReport(len(source), spread, correction),
            points=frame,
            prior=prior,
            prior_covariance=prior_cov,
        )
