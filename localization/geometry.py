"""SE(2)/SE(3) maths, the camera model and depth back-projection for :mod:`localization`.

A self-contained copy of the few formulas the package needs, so that it imports nothing from
``semreg``. Frames (the project's conventions):

* **World / odometry frame**: z up; a 2-D pose is ``(x, y, theta)`` in metres and radians,
  theta counter-clockwise from +x, wrapped to (-pi, pi].
* **Base frame**: on the floor under the agent, x forward, y left, z up.
* **Camera frame**: OpenCV (x right, y down, z forward), ``height_m`` above the base origin,
  looking along base +x. :attr:`CameraModel.T_base_cam` maps camera points to base points.
* A relative motion ("delta") ``(dx, dy, dtheta)`` is expressed in the base frame at the start
  of the motion, so ``pose_next = se2_compose(pose, delta)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.errors import CameraError, DepthError, PoseError

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------------------- SE(2)
def wrap_angle(theta: ArrayLike) -> FloatArray:
    """Wrap angles (radians, any shape) to (-pi, pi]."""
    t = np.asarray(theta, dtype=np.float64)
    w = np.mod(t + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)


def wrap_angle_float(theta: float) -> float:
    """:func:`wrap_angle` of one float in Python floats, for hot scalar paths: the same
    floor-mod (IEEE fmod, then the divisor's sign), so the same bits, without numpy's
    per-call overhead."""
    w = (theta + math.pi) % (2.0 * math.pi) - math.pi
    return w + 2.0 * math.pi if w <= -math.pi else w


def as_pose(pose: ArrayLike, name: str = "pose") -> FloatArray:
    """Validate a pose / delta array of shape (..., 3) = (x [m], y [m], theta [rad]).

    Raises :class:`PoseError` on a wrong shape or a non-finite value.
    """
    try:
        p = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PoseError(f"{name} must be numeric (x, y, theta), got {pose!r}") from exc
    if p.ndim == 0 or p.shape[-1] != 3:
        raise PoseError(f"{name} must have shape (..., 3) = (x, y, theta), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise PoseError(f"{name} must be finite, got {p}")
    return p


def as_covariance(cov: ArrayLike, name: str = "covariance", dim: int = 3) -> FloatArray:
    """Validate a symmetric positive-definite (dim, dim) covariance; :class:`PoseError` else."""
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (dim, dim):
        raise PoseError(f"{name} must have shape ({dim}, {dim}), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise PoseError(f"{name} must be finite")
    if not np.allclose(c, c.T, atol=1e-12, rtol=1e-9):
        raise PoseError(f"{name} must be symmetric")
    if np.linalg.eigvalsh(c).min() <= 0.0:
        raise PoseError(f"{name} must be positive definite")
    return c


def se2_compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """``a ⊕ b``: pose b (expressed in a's frame) mapped to a's parent frame. (..., 3)."""
    pa, pb = as_pose(a, "a"), as_pose(b, "b")
    c, s = np.cos(pa[..., 2]), np.sin(pa[..., 2])
    x = pa[..., 0] + c * pb[..., 0] - s * pb[..., 1]
    y = pa[..., 1] + s * pb[..., 0] + c * pb[..., 1]
    return np.stack([x, y, wrap_angle(pa[..., 2] + pb[..., 2])], axis=-1)


def se2_inverse(a: ArrayLike) -> FloatArray:
    """``a^-1`` such that ``a ⊕ a^-1 = 0``. Shape (..., 3)."""
    p = as_pose(a, "a")
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    x = -c * p[..., 0] - s * p[..., 1]
    y = s * p[..., 0] - c * p[..., 1]
    return np.stack([x, y, wrap_angle(-p[..., 2])], axis=-1)


def se2_between(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Relative pose of b in a's frame, ``a^-1 ⊕ b``. Shapes (..., 3)."""
    return se2_compose(se2_inverse(a), b)


def se2_within(rel: ArrayLike, tol: tuple[float, float]) -> bool:
    """Whether a relative pose (3,) is within ``tol`` = (metres of translation, radians of
    wrapped heading), both inclusive."""
    r = np.asarray(rel, dtype=np.float64).reshape(3)
    return math.hypot(r[0], r[1]) <= tol[0] and abs(float(wrap_angle(r[2]))) <= tol[1]


def se2_integrate(start: ArrayLike, deltas: ArrayLike) -> FloatArray:
    """Chain ``start ⊕ d_0 ⊕ d_1 ...``: returns (N + 1, 3) poses, the first being ``start``."""
    pose = as_pose(start, "start").reshape(3)
    d = as_pose(deltas, "deltas").reshape(-1, 3)
    out = np.empty((len(d) + 1, 3))
    out[0] = pose
    for k in range(len(d)):
        out[k + 1] = se2_compose(out[k], d[k])
    return out


def se2_to_matrix(pose: ArrayLike) -> FloatArray:
    """(3,) pose → 3 x 3 homogeneous matrix."""
    x, y, t = as_pose(pose).reshape(3)
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def se2_to_se3(pose: ArrayLike) -> FloatArray:
    """(3,) planar pose → 4 x 4 SE(3) matrix (rotation about z, z translation 0)."""
    x, y, t = as_pose(pose).reshape(3)
    c, s = math.cos(t), math.sin(t)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[0, 3], m[1, 3] = x, y
    return m


def se3_to_se2(matrix: ArrayLike) -> FloatArray:
    """Project a 4 x 4 SE(3) matrix (base frame, z up) to (x, y, yaw).

    Yaw is the heading of the rotated x axis projected on the floor plane, ``atan2(R10, R00)``;
    z, roll and pitch are dropped.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise PoseError(f"SE(3) matrix must be a finite 4x4, got shape {m.shape}")
    yaw = math.atan2(m[1, 0], m[0, 0])
    return np.array([m[0, 3], m[1, 3], float(wrap_angle(yaw))])


def se2_rotation_jacobian(pose: ArrayLike) -> FloatArray:
    """3 x 3 rotation that maps a base-frame (dx, dy, dθ) covariance into the parent frame."""
    t = float(as_pose(pose).reshape(3)[2])
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# -------------------------------------------------------------------------------------- camera
def _default_t_base_cam(height_m: float) -> FloatArray:
    # OpenCV camera (x right, y down, z forward) → base (x fwd, y left, z up).
    t = np.zeros((4, 4))
    t[0, 2] = 1.0  # base x = cam z
    t[1, 0] = -1.0  # base y = -cam x
    t[2, 1] = -1.0  # base z = height - cam y
    t[2, 3] = height_m
    t[3, 3] = 1.0
    return t


@dataclass(frozen=True)
class CameraModel:
    """Pinhole depth camera: image size (pixels), focal lengths and principal point (pixels,
    pixel centres at integer + 0.5), and the camera's height above the base origin (metres).

    The camera looks along base +x; :attr:`T_base_cam` is the explicit 4 x 4 camera-to-base
    transform (OpenCV camera frame → base frame). Pass ``T_base_cam`` to override it (e.g. a
    tilted camera); ``height_m`` is then ignored for the transform.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    height_m: float = 1.25
    T_base_cam: FloatArray = field(default_factory=lambda: np.empty((0, 0)), compare=False)

    def __post_init__(self) -> None:
        if not (
            isinstance(self.width, int | np.integer) and isinstance(self.height, int | np.integer)
        ):
            raise CameraError(f"image size must be integers, got {self.width!r}x{self.height!r}")
        if self.width <= 0 or self.height <= 0:
            raise CameraError(f"image size must be positive, got {self.width}x{self.height}")
        vals = (self.fx, self.fy, self.cx, self.cy, self.height_m)
        if not all(math.isfinite(float(v)) for v in vals) or self.fx <= 0 or self.fy <= 0:
            raise CameraError(f"focal lengths must be finite and positive, got {vals}")
        t = np.asarray(self.T_base_cam, dtype=np.float64)
        if t.size == 0:
            t = _default_t_base_cam(float(self.height_m))
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise CameraError(f"T_base_cam must be a finite 4x4 matrix, got shape {t.shape}")
        r = t[:3, :3]
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or not np.allclose(t[3], [0, 0, 0, 1]):
            raise CameraError("T_base_cam must be a rigid transform (orthonormal rotation)")
        t.setflags(write=False)
        object.__setattr__(self, "T_base_cam", t)

    @classmethod
    def from_hfov(
        cls,
        width: int = 224,
        height: int | None = None,
        hfov_deg: float = 90.0,
        height_m: float = 1.25,
    ) -> CameraModel:
        """Square pixels from a horizontal field of view (degrees), principal point centred."""
        h = width if height is None else height
        if not 0.0 < hfov_deg < 180.0:
            raise CameraError(f"hfov must be in (0, 180) degrees, got {hfov_deg}")
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, h, f, f, width / 2.0, h / 2.0, height_m)

    @classmethod
    def from_matrix(
        cls, K: ArrayLike, width: int, height: int, height_m: float = 1.25
    ) -> CameraModel:
        """From a 3 x 3 camera matrix; :class:`CameraError` on a wrong shape."""
        k = np.asarray(K, dtype=np.float64)
        if k.shape != (3, 3):
            raise CameraError(f"intrinsics matrix must be 3x3, got shape {k.shape}")
        return cls(
            width, height, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), height_m
        )

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same camera resampled to ``width`` x ``height`` pixels."""
        sx, sy = width / self.width, height / self.height
        return CameraModel(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            self.cx * sx,
            self.cy * sy,
            self.height_m,
            np.array(self.T_base_cam),
        )


def as_depth(depth: ArrayLike, camera: CameraModel) -> NDArray[np.float32]:
    """Validate a z-depth image (H, W) or (H, W, 1), metres, 0 = invalid; return (H, W) float32.

    Raises :class:`DepthError` on a wrong shape (or one that disagrees with ``camera``), a
    non-float dtype, or NaN/inf.
    """
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise DepthError(f"depth must be (H, W) or (H, W, 1), got shape {d.shape}")
    if d.shape != (camera.height, camera.width):
        raise DepthError(
            f"depth shape {d.shape} does not match the camera's {camera.height}x{camera.width}"
        )
    if not np.issubdtype(d.dtype, np.floating):
        raise DepthError(f"depth must be floating-point metres, got dtype {d.dtype}")
    if not np.all(np.isfinite(d)):
        raise DepthError("depth contains NaN or inf; use 0 for missing returns")
    if np.any(d < 0):
        raise DepthError("depth contains negative values; use 0 for missing returns")
    return d.astype(np.float32, copy=False)


def depth_to_camera_points(
    depth: ArrayLike,
    camera: CameraModel,
    min_range: float = 0.1,
    max_range: float = 10.0,
    stride: int = 1,
) -> NDArray[np.float64]:
    """Back-project a z-depth image to (N, 3) OpenCV camera-frame points (metres).

    Pixels whose depth is 0 or outside ``[min_range, max_range]`` are dropped; ``stride``
    subsamples rows and columns. Raises :class:`DepthError` on bad depth.
    """
    d = as_depth(depth, camera)
    if stride < 1:
        raise DepthError(f"stride must be >= 1, got {stride}")
    vs = np.arange(0, camera.height, stride)
    us = np.arange(0, camera.width, stride)
    sub = d[::stride, ::stride]
    valid = (sub > 0) & (sub >= min_range) & (sub <= max_range)
    z = sub[valid].astype(np.float64)
    uu = np.broadcast_to((us + 0.5 - camera.cx) / camera.fx, sub.shape)[valid]
    vv = np.broadcast_to(((vs + 0.5 - camera.cy) / camera.fy)[:, None], sub.shape)[valid]
    return np.stack([uu * z, vv * z, z], axis=1)


def transform_points(T: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Apply a 4 x 4 transform to (N, 3) points."""
    t = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ t[:3, :3].T + t[:3, 3]


def voxel_downsample(points: ArrayLike, voxel: float) -> NDArray[np.float64]:
    """Keep the first point falling in each ``voxel``-metre cube; (N, 3) → (M, 3), M ≤ N
    (any number of columns works the same way).

    ``voxel <= 0`` returns the points unchanged.
    """
    p = np.asarray(points, dtype=np.float64)
    if voxel <= 0 or len(p) == 0:
        return p
    keys = np.floor(p / voxel).astype(np.int64)
    lo, hi = keys.min(axis=0), keys.max(axis=0)
    # the extent is checked in floats, so neither the shift nor the key can overflow int64
    if float(np.prod(hi.astype(np.float64) - lo.astype(np.float64) + 1.0)) < 2.0**62:
        # one int64 per voxel: a 1-D unique is several times faster than unique rows, and
        # both keep the first point of each voxel (stable sort), so the result is the same
        keys -= lo
        span = hi - lo + 1
        lin = keys[:, 0].copy()
        for c in range(1, keys.shape[1]):
            lin = lin * span[c] + keys[:, c]
        _, idx = np.unique(lin, return_index=True)
    else:
        _, idx = np.unique(keys, axis=0, return_index=True)
    return p[np.sort(idx)]
