"""Poses, intrinsics, depth back-projection and top-down grids.

Frames (see docs/ARCHITECTURE.md):

* **World**: z up; a 2-D pose is ``(x, y, theta)`` in metres and radians, theta
  counter-clockwise from +x, wrapped to (-pi, pi].
* **Base**: the agent's frame on the floor: x forward, y left, z up.
* **Camera**: OpenCV convention: x right, y down, z forward (optical axis). The camera sits
  ``camera_height`` metres above the base origin, looking along base +x.
* **Grids** (:class:`GridFrame`): image-oriented top-down rasters, row 0 at the top (max y),
  column 0 at the left (min x); cell ``(r, c)`` is centred on world
  ``(x0 + c * res, y0 - r * res)``.
* **Egocentric map**: L x L cells, agent in cell ``(L - 1, L // 2)`` (bottom centre) facing up
  (row decreasing is base +x, column decreasing is base +y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import GeometryError

FloatArray = NDArray[np.float64]

#: Default camera: 224 x 224, 90 degree horizontal FOV, 1.25 m above the floor.
DEFAULT_IMAGE_SIZE = 224
DEFAULT_HFOV_DEG = 90.0
DEFAULT_CAMERA_HEIGHT = 1.25
#: Habitat's depth convention: metres, 0 = no return, clipped at 10 m.
MAX_DEPTH = 10.0
#: Egocentric map defaults: 101 cells of 5 cm.
EGO_MAP_SIZE = 101
MAP_RESOLUTION = 0.05


# --------------------------------------------------------------------------------------- SE(2)
def wrap_angle(theta: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles (radians, any shape) to (-pi, pi]."""
    t = np.asarray(theta, dtype=np.float64)
    w = np.mod(t + np.pi, 2.0 * np.pi) - np.pi
    # mod maps +pi to -pi; the convention keeps +pi.
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)


def as_pose(pose: ArrayLike, name: str = "pose") -> FloatArray:
    """Validate and return a pose array of shape (..., 3) (x [m], y [m], theta [rad])."""
    p = np.asarray(pose, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] != 3:
        raise GeometryError(f"{name} must have shape (..., 3) = (x, y, theta), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise GeometryError(f"{name} must be finite, got {p}")
    return p


def check_vec3(
    value: object,
    name: str = "pose",
    error: type[Exception] = GeometryError,
    components: str = "(x, y, theta)",
) -> FloatArray:
    """Return ``value`` as a finite ``(3,)`` float64 array (a pose or a relative motion).

    Raises ``error`` (a SemregError subclass of the caller's area) naming ``name`` when the
    value is not numeric, not of shape (3,), or not finite.
    """
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be numeric {components}, got {value!r}") from exc
    if v.shape != (3,):
        raise error(f"{name} must have shape (3,) = {components}, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise error(f"{name} must be finite, got {v.tolist()}")
    return v


def se2_compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Compose poses: ``a ⊕ b`` (b expressed in a's frame). Shapes (..., 3) broadcast."""
    pa, pb = as_pose(a, "a"), as_pose(b, "b")
    c, s = np.cos(pa[..., 2]), np.sin(pa[..., 2])
    x = pa[..., 0] + c * pb[..., 0] - s * pb[..., 1]
    y = pa[..., 1] + s * pb[..., 0] + c * pb[..., 1]
    return np.stack([x, y, wrap_angle(pa[..., 2] + pb[..., 2])], axis=-1)


def se2_inverse(a: ArrayLike) -> FloatArray:
    """Inverse pose ``a^-1`` such that ``a ⊕ a^-1 = identity``. Shape (..., 3)."""
    p = as_pose(a, "a")
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    x = -c * p[..., 0] - s * p[..., 1]
    y = s * p[..., 0] - c * p[..., 1]
    return np.stack([x, y, wrap_angle(-p[..., 2])], axis=-1)


def se2_between(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Relative pose of b in a's frame: ``a^-1 ⊕ b``. Shapes (..., 3)."""
    return se2_compose(se2_inverse(a), b)


def se2_transform_points(pose: ArrayLike, points: ArrayLike) -> FloatArray:
    """Map (N, 2) points from the pose's local frame into the parent frame."""
    p = as_pose(pose)
    if p.shape != (3,):
        raise GeometryError(f"pose must have shape (3,), got {p.shape}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise GeometryError(f"points must have shape (N, 2), got {pts.shape}")
    c, s = math.cos(p[2]), math.sin(p[2])
    rot = np.array([[c, -s], [s, c]])
    return pts @ rot.T + p[:2]


# ---------------------------------------------------------------------------------- intrinsics
@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for a ``width`` x ``height`` image (OpenCV camera frame)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise GeometryError(f"image size must be positive, got {self.width}x{self.height}")
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(math.isfinite(v) for v in vals) or self.fx <= 0 or self.fy <= 0:
            raise GeometryError(f"focal lengths must be finite and positive, got {vals}")

    @classmethod
    def from_hfov(
        cls, width: int = DEFAULT_IMAGE_SIZE, height: int | None = None, hfov_deg: float = 90.0
    ) -> Intrinsics:
        """Square-pixel intrinsics from a horizontal field of view (degrees), principal point
        at the image centre (pixel centres at integer + 0.5)."""
        h = width if height is None else height
        if not 0.0 < hfov_deg < 180.0:
            raise GeometryError(f"hfov must be in (0, 180) degrees, got {hfov_deg}")
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width=width, height=h, fx=f, fy=f, cx=width / 2.0, cy=h / 2.0)

    def matrix(self) -> FloatArray:
        """The 3 x 3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> Intrinsics:
        """Intrinsics of the same camera resampled to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


def _as_depth(depth: ArrayLike, intrinsics: Intrinsics) -> NDArray[np.float32]:
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise GeometryError(f"depth must be (H, W) or (H, W, 1), got shape {d.shape}")
    if d.shape != (intrinsics.height, intrinsics.width):
        raise GeometryError(
            f"depth shape {d.shape} does not match intrinsics {intrinsics.height}x"
            f"{intrinsics.width}"
        )
    if not np.issubdtype(d.dtype, np.floating):
        raise GeometryError(f"depth must be floating point metres, got dtype {d.dtype}")
    if not np.all(np.isfinite(d)):
        raise GeometryError("depth contains NaN or inf; use 0 for missing returns")
    return d.astype(np.float32, copy=False)


def depth_to_camera_points(
    depth: ArrayLike,
    intrinsics: Intrinsics,
    min_depth: float = 1e-3,
    max_depth: float = MAX_DEPTH,
    stride: int = 1,
) -> NDArray[np.float32]:
    """Back-project a z-depth image (metres, 0 = invalid) to (N, 3) camera-frame points.

    Pixels with depth outside ``[min_depth, max_depth]`` are dropped; ``stride`` subsamples
    rows and columns. Camera frame is OpenCV (x right, y down, z forward).
    """
    d = _as_depth(depth, intrinsics)
    if stride < 1:
        raise GeometryError(f"stride must be >= 1, got {stride}")
    vs = np.arange(0, intrinsics.height, stride)
    us = np.arange(0, intrinsics.width, stride)
    sub = d[np.ix_(vs, us)]
    valid = (sub >= min_depth) & (sub <= max_depth)
    z = sub[valid]
    uu, vv = np.meshgrid(us + 0.5, vs + 0.5)
    x = (uu[valid] - intrinsics.cx) / intrinsics.fx * z
    y = (vv[valid] - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=1).astype(np.float32)


def camera_to_base(
    points_cam: ArrayLike, camera_height: float = DEFAULT_CAMERA_HEIGHT, pitch: float = 0.0
) -> NDArray[np.float32]:
    """Camera-frame points (N, 3) → base frame (x forward, y left, z up from the floor).

    ``pitch`` (radians, positive = optical axis tilted down towards the floor) rotates the
    camera about the base's y axis; 0 is a level camera looking along base +x.
    """
    p = np.asarray(points_cam, dtype=np.float32)
    if p.ndim != 2 or p.shape[1] != 3:
        raise GeometryError(f"points must be (N, 3), got {p.shape}")
    if not math.isfinite(pitch):
        raise GeometryError(f"pitch must be finite, got {pitch}")
    level = np.stack([p[:, 2], -p[:, 0], -p[:, 1]], axis=1)
    if pitch != 0.0:
        c, s = np.float32(math.cos(pitch)), np.float32(math.sin(pitch))
        x, z = level[:, 0].copy(), level[:, 2].copy()
        level[:, 0] = c * x + s * z
        level[:, 2] = -s * x + c * z
    level[:, 2] += np.float32(camera_height)
    return level


def base_from_camera_matrix(
    camera_height: float = DEFAULT_CAMERA_HEIGHT, pitch: float = 0.0
) -> FloatArray:
    """The 4 x 4 rigid transform camera (OpenCV) → base of :func:`camera_to_base`."""
    t = np.zeros((4, 4))
    t[0, 2], t[1, 0], t[2, 1], t[3, 3] = 1.0, -1.0, -1.0, 1.0
    c, s = math.cos(pitch), math.sin(pitch)
    rot_y = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    t[:3, :3] = rot_y @ t[:3, :3]
    t[2, 3] = camera_height
    return t


def base_to_world(points_base: ArrayLike, pose: ArrayLike) -> NDArray[np.float64]:
    """Base-frame points (N, 3) → world frame for a 2-D pose (x, y, theta); z unchanged."""
    p = np.asarray(points_base, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise GeometryError(f"points must be (N, 3), got {p.shape}")
    xy = se2_transform_points(pose, p[:, :2])
    return np.concatenate([xy, p[:, 2:3]], axis=1)


def depth_to_world_points(
    depth: ArrayLike,
    intrinsics: Intrinsics,
    pose: ArrayLike,
    camera_height: float = DEFAULT_CAMERA_HEIGHT,
    max_depth: float = MAX_DEPTH,
    stride: int = 1,
) -> NDArray[np.float64]:
    """Depth image → (N, 3) world points for an agent at ``pose``."""
    cam = depth_to_camera_points(depth, intrinsics, max_depth=max_depth, stride=stride)
    return base_to_world(camera_to_base(cam, camera_height), pose)


# --------------------------------------------------------------------------------------- grids
@dataclass(frozen=True)
class GridFrame:
    """An image-oriented top-down raster: ``shape = (rows, cols)``, ``resolution`` metres per
    cell, ``(x0, y0)`` the world coordinates of the centre of cell (0, 0) (top-left).

    Cell ``(r, c)`` is centred on ``(x0 + c * res, y0 - r * res)``; rows grow towards -y.
    """

    rows: int
    cols: int
    resolution: float
    x0: float
    y0: float

    def __post_init__(self) -> None:
        if self.rows <= 0 or self.cols <= 0:
            raise GeometryError(f"grid shape must be positive, got {(self.rows, self.cols)}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise GeometryError(f"resolution must be positive, got {self.resolution}")
        if not (math.isfinite(self.x0) and math.isfinite(self.y0)):
            raise GeometryError("grid origin must be finite")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @classmethod
    def centered(
        cls, size: int, resolution: float = MAP_RESOLUTION, center: tuple[float, float] = (0, 0)
    ) -> GridFrame:
        """A ``size`` x ``size`` grid whose centre cell ``(size//2, size//2)`` sits on
        ``center`` (world metres)."""
        half = size // 2
        return cls(
            size, size, resolution, center[0] - half * resolution, center[1] + half * resolution
        )

    def world_to_cell(self, xy: ArrayLike) -> NDArray[np.int64]:
        """(N, 2) world points → (N, 2) integer (row, col), nearest cell (may be outside)."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        col = np.floor((p[:, 0] - self.x0) / self.resolution + 0.5)
        row = np.floor((self.y0 - p[:, 1]) / self.resolution + 0.5)
        return np.stack([row, col], axis=1).astype(np.int64)

    def cell_to_world(self, rc: ArrayLike) -> FloatArray:
        """(N, 2) (row, col) → (N, 2) world (x, y) of the cell centres."""
        c = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
        return np.stack(
            [self.x0 + c[:, 1] * self.resolution, self.y0 - c[:, 0] * self.resolution], axis=1
        )

    def contains(self, rc: ArrayLike) -> NDArray[np.bool_]:
        """Boolean (N,) mask of (row, col) cells inside the grid."""
        c = np.asarray(rc).reshape(-1, 2)
        return (c[:, 0] >= 0) & (c[:, 0] < self.rows) & (c[:, 1] >= 0) & (c[:, 1] < self.cols)


def ego_cell_to_base(
    rows: ArrayLike, cols: ArrayLike, map_size: int = EGO_MAP_SIZE, resolution: float = 0.05
) -> tuple[FloatArray, FloatArray]:
    """Egocentric cell indices → base-frame (forward, left) metres of the cell centres."""
    r = np.asarray(rows, dtype=np.float64)
    c = np.asarray(cols, dtype=np.float64)
    return (map_size - 1 - r) * resolution, (map_size // 2 - c) * resolution


def base_to_ego_cell(
    forward: ArrayLike, left: ArrayLike, map_size: int = EGO_MAP_SIZE, resolution: float = 0.05
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Base-frame (forward, left) metres → nearest egocentric (row, col); may fall outside."""
    f = np.asarray(forward, dtype=np.float64)
    lf = np.asarray(left, dtype=np.float64)
    row = (map_size - 1) - np.floor(f / resolution + 0.5)
    col = map_size // 2 - np.floor(lf / resolution + 0.5)
    return row.astype(np.int64), col.astype(np.int64)


def project_depth_to_egocentric(
    depth: ArrayLike,
    intrinsics: Intrinsics,
    camera_height: float = DEFAULT_CAMERA_HEIGHT,
    map_size: int = EGO_MAP_SIZE,
    resolution: float = MAP_RESOLUTION,
    obstacle_height: tuple[float, float] = (0.10, 1.50),
    max_depth: float = MAX_DEPTH,
    stride: int = 1,
    pitch: float = 0.0,
) -> NDArray[np.float32]:
    """Top-down projection of a depth image into an egocentric (2, L, L) grid.

    Channel 0 is occupancy (1 where a point with height inside ``obstacle_height`` metres above
    the floor falls), channel 1 is explored (1 where any valid point at or below the obstacle
    band's top falls, i.e. floor or obstacle). Values are 0/1 float32. Agent at the bottom
    centre facing up (see module docstring); points outside the L x L window are dropped.
    ``pitch`` (radians, positive down) is the camera's tilt (:func:`camera_to_base`).
    """
    lo, hi = obstacle_height
    if not lo < hi:
        raise GeometryError(f"obstacle_height must be (low, high) with low < high, got {lo, hi}")
    base = camera_to_base(
        depth_to_camera_points(depth, intrinsics, max_depth=max_depth, stride=stride),
        camera_height,
        pitch,
    )
    row, col = base_to_ego_cell(base[:, 0], base[:, 1], map_size, resolution)
    inside = (row >= 0) & (row < map_size) & (col >= 0) & (col < map_size)
    z = base[:, 2]
    out = np.zeros((2, map_size, map_size), dtype=np.float32)
    obstacle = inside & (z >= lo) & (z <= hi)
    seen = inside & (z <= hi)
    out[0][row[obstacle], col[obstacle]] = 1.0
    out[1][row[seen], col[seen]] = 1.0
    return out
