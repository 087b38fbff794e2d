"""The explorer's own geometric occupancy map, built incrementally from depth and a pose estimate.

The map is a log-odds grid on a :class:`~semreg.geometry.GridFrame` (5 cm cells by default) whose
cell centres sit on multiples of the resolution, like every grid in the project. Each depth frame
is reduced to a horizontal scan per image column (every pinhole column is a vertical plane through
the camera centre): points whose height lies in the obstacle band mark cells occupied, floor
points and the free stretch of every column ray (up to the first obstacle) mark cells free. Only
the cells touched by the frame are updated, so a step costs a few milliseconds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import ExploreError
from semreg.geometry import MAP_RESOLUTION, MAX_DEPTH, GridFrame, Intrinsics, as_pose

#: Redwood disparity constants (:mod:`semreg.sim.noise_image`): the depth quantisation step at
#: z metres is z² / (REDWOOD_QUANT_STEPS · REDWOOD_BASELINE).
REDWOOD_BASELINE = 35.130
REDWOOD_QUANT_STEPS = 8.0

BoolGrid = NDArray[np.bool_]


def check_depth(depth: ArrayLike, intrinsics: Intrinsics) -> NDArray[np.float32]:
    """Validate a depth image ((H, W) or (H, W, 1) float metres, 0 = no return) against the
    intrinsics and return it as (H, W) float32; ExploreError otherwise."""
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ExploreError(
            f"depth must be ({intrinsics.height}, {intrinsics.width}[, 1]), got {np.shape(depth)}"
        )
    if not np.issubdtype(d.dtype, np.floating) or not np.all(np.isfinite(d)):
        raise ExploreError("depth must be finite floating-point metres (0 = no return)")
    return d.astype(np.float32, copy=False)


def isolated_obstacles(
    obstacle: NDArray[np.bool_], hrange: NDArray[np.float64], tolerance: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Obstacle samples with no 4-neighbour (same column or same row of the sampled image)
    that is an obstacle at a consistent range.

    Redwood-style depth (:class:`semreg.sim.noise_image.RedwoodDepthNoise`) reads a pixel from
    the first pixel of its 2 x 2 block after a random jitter of about a pixel. At a depth edge
    (a door jamb against the room behind) the jitter hands a floor block the jamb's depth, and
    that ray back-projects to a point above the floor inside the opening: a phantom obstacle
    that the planner's inflation widens. A real surface in the obstacle band (wall, furniture
    side, table top) is seen by at least two adjacent samples at nearly the same horizontal
    range (stacked on a wall, side by side on a table top); a jittered block sampled at a
    stride of two blocks or more is one sample on its own.

    Args:
        obstacle: (h, w) bool obstacle samples (rows top to bottom).
        hrange: (h, w) horizontal range of each sample, metres.
        tolerance: (h, w) metres two samples' ranges may differ and still be one surface.

    Returns:
        (h, w) bool: obstacle samples without support.
    """
    support = np.zeros_like(obstacle)
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        ta, tb = tuple(a), tuple(b)
        close = np.abs(hrange[ta] - hrange[tb]) <= np.minimum(tolerance[ta], tolerance[tb])
        pair = obstacle[ta] & obstacle[tb] & close
        support[ta] |= pair
        support[tb] |= pair
    result: NDArray[np.bool_] = obstacle & ~support
    return result


class OccupancyMap:
    """Log-odds occupancy grid of the explorer (world frame, image-oriented ``GridFrame``).

    Args:
        size: cells per side (square map centred on ``center``).
        resolution: metres per cell.
        center: world (x, y) metres the centre cell sits on (snapped to the lattice).
        obstacle_height: (low, high) metres above the floor; points in this band are obstacles.
        max_range: metres; points beyond are ignored for occupancy, free rays are cut there.
        log_odds_occ, log_odds_free: increments (log-odds) per observation.
        clamp: log-odds are clipped to ``[-clamp, clamp]``.
        occupied_threshold: log-odds above which a cell counts as occupied.
    """

    def __init__(
        self,
        size: int = 801,
        resolution: float = MAP_RESOLUTION,
        center: tuple[float, float] = (0.0, 0.0),
        obstacle_height: tuple[float, float] = (0.10, 1.50),
        max_range: float = 5.0,
        log_odds_occ: float = 0.85,
        log_odds_free: float = 0.4,
        clamp: float = 4.0,
        occupied_threshold: float = 0.4,
    ) -> None:
        if size < 3:
            raise ExploreError(f"map size must be >= 3 cells, got {size}")
        if not obstacle_height[0] < obstacle_height[1]:
            raise ExploreError(f"obstacle_height must be (low, high), got {obstacle_height}")
        if not 0.0 < max_range <= MAX_DEPTH:
            raise ExploreError(f"max_range must be in (0, {MAX_DEPTH}] m, got {max_range}")
        cx = round(center[0] / resolution) * resolution
        cy = round(center[1] / resolution) * resolution
        self.frame = GridFrame.centered(size, resolution, (cx, cy))
        self.obstacle_height = (float(obstacle_height[0]), float(obstacle_height[1]))
        self.max_range = float(max_range)
        self.l_occ = float(log_odds_occ)
        self.l_free = float(log_odds_free)
        self.clamp = float(clamp)
        self.occupied_threshold = float(occupied_threshold)
        self.log_odds = np.zeros(self.frame.shape, dtype=np.float32)
        self.observed = np.zeros(self.frame.shape, dtype=bool)
        self._cache: dict[tuple[int, float, int], tuple[NDArray[np.floating[Any]], ...]] = {}

    # ------------------------------------------------------------------------------- queries
    @property
    def occupied(self) -> BoolGrid:
        """(H, W) bool: observed cells believed occupied."""
        return self.observed & (self.log_odds > self.occupied_threshold)

    @property
    def free(self) -> BoolGrid:
        """(H, W) bool: observed cells believed free."""
        return self.observed & (self.log_odds <= self.occupied_threshold)

    @property
    def unknown(self) -> BoolGrid:
        """(H, W) bool: never observed cells."""
        return ~self.observed

    def cell_of(self, xy: ArrayLike) -> tuple[int, int]:
        """Nearest (row, col) of a world point (x, y) metres; ExploreError if outside the map."""
        rc = self.frame.world_to_cell(np.asarray(xy, dtype=np.float64)[:2])
        if not bool(self.frame.contains(rc)[0]):
            raise ExploreError(f"point {tuple(np.asarray(xy)[:2])} lies outside the explorer map")
        return int(rc[0, 0]), int(rc[0, 1])

    def observed_bbox(self, margin: int = 0) -> tuple[int, int, int, int]:
        """(r0, r1, c0, c1) half-open bounding box of observed cells grown by ``margin``."""
        rows = np.flatnonzero(self.observed.any(axis=1))
        cols = np.flatnonzero(self.observed.any(axis=0))
        if rows.size == 0:
            return (0, 0, 0, 0)
        h, w = self.frame.shape
        return (
            max(0, int(rows[0]) - margin),
            min(h, int(rows[-1]) + 1 + margin),
            max(0, int(cols[0]) - margin),
            min(w, int(cols[-1]) + 1 + margin),
        )

    # ------------------------------------------------------------------------------- updates
    def _column_geometry(
        self, intrinsics: Intrinsics, stride: int
    ) -> tuple[NDArray[np.floating[Any]], ...]:
        key = (intrinsics.width, intrinsics.fx, stride)
        if key not in self._cache:
            us = np.arange(0, intrinsics.width, stride) + 0.5
            vs = np.arange(0, intrinsics.height, stride) + 0.5
            # Base-frame horizontal direction of each column: (forward, left) per unit z-depth.
            left_per_z = -(us - intrinsics.cx) / intrinsics.fx
            up_per_z = -(vs - intrinsics.cy) / intrinsics.fy
            self._cache[key] = (us, vs, left_per_z, up_per_z)
        return self._cache[key]

    def integrate_depth(
        self,
        depth: ArrayLike,
        intrinsics: Intrinsics,
        pose: ArrayLike,
        camera_height: float = 1.25,
        stride: int = 4,
        reject_isolated: bool = False,
    ) -> None:
        """Fuse one depth image taken at ``pose`` (world (x, y, θ)) into the map.

        Args:
            depth: (H, W) or (H, W, 1) float z-depth metres, 0 = no return.
            intrinsics: camera intrinsics matching ``depth``.
            pose: (3,) agent pose estimate in the world frame.
            camera_height: metres above the floor.
            stride: pixel subsampling for rows and columns.
            reject_isolated: drop obstacle samples no neighbouring sample supports
                (:func:`isolated_obstacles`): jittered blocks of Redwood-style depth.
        """
        d = check_depth(depth, intrinsics)
        p = as_pose(pose)
        if p.shape != (3,):
            raise ExploreError(f"pose must have shape (3,), got {p.shape}")
        if stride < 1:
            raise ExploreError(f"stride must be >= 1, got {stride}")
        _, _, left_per_z, up_per_z = self._column_geometry(intrinsics, stride)
        sub = d[::stride, ::stride].astype(np.float64)  # (h, w)
        valid = (sub > 1e-3) & (sub <= MAX_DEPTH)
        height = camera_height + up_per_z[:, None] * sub  # metres above the floor
        hrange = sub * np.sqrt(1.0 + left_per_z[None, :] ** 2)  # horizontal range
        lo, hi = self.obstacle_height
        obstacle = valid & (height >= lo) & (height <= hi) & (hrange <= self.max_range)
        if reject_isolated:
            # Two readings of one surface differ by up to two disparity quantisation steps
            # (z² / (8 · 35.13) m each) plus the surface's own slope between samples.
            tol = 0.1 + 2.0 * sub**2 / (REDWOOD_QUANT_STEPS * REDWOOD_BASELINE)
            obstacle &= ~isolated_obstacles(obstacle, hrange, tol)
        floor = valid & (height < lo) & (hrange <= self.max_range)
        # Per-column free range: up to the nearest obstacle, else the farthest floor point.
        obs_r = np.where(obstacle, hrange, np.inf).min(axis=0)
        floor_r = np.where(floor, hrange, 0.0).max(axis=0)
        free_r = np.where(np.isfinite(obs_r), obs_r - 0.5 * self.frame.resolution, floor_r)
        free_r = np.minimum(free_r, self.max_range)
        # Bearing of each column relative to the heading (ascending order for interpolation).
        rel = np.arctan(left_per_z)[::-1]
        free_r = free_r[::-1]
        obs_r = obs_r[::-1]
        res = self.frame.resolution
        half = 0.5 * res
        # Free space: rays at an angular step fine enough for half-cell spacing at max range;
        # a fine ray between two columns takes the smaller of their free ranges.
        n_rays = max(len(rel), math.ceil((rel[-1] - rel[0]) * self.max_range / half) + 1)
        fine = np.linspace(rel[0], rel[-1], n_rays)
        k = np.clip(np.searchsorted(rel, fine) - 1, 0, len(rel) - 2) if len(rel) > 1 else 0
        fine_r = np.minimum(free_r[k], free_r[np.minimum(k + 1, len(rel) - 1)])
        n_samples = math.ceil(self.max_range / half) + 1
        t = np.arange(n_samples) * half  # (S,)
        keep = t[None, :] <= fine_r[:, None]  # (R, S)
        cb, sb = np.cos(p[2] + fine), np.sin(p[2] + fine)
        tt = np.broadcast_to(t[None, :], keep.shape)[keep]
        rows = np.nonzero(keep)[0]
        free_xy = np.stack([p[0] + cb[rows] * tt, p[1] + sb[rows] * tt], axis=1)
        # Obstacles: every obstacle point, plus the surface between the nearest hits of
        # adjacent columns when they are close (walls seen by sparse columns stay closed).
        c, s = math.cos(p[2]), math.sin(p[2])
        fwd = sub
        lft = left_per_z[None, :] * sub
        ox = p[0] + c * fwd[obstacle] - s * lft[obstacle]
        oy = p[1] + s * fwd[obstacle] + c * lft[obstacle]
        pts = [np.stack([ox, oy], axis=1)]
        hx = p[0] + obs_r * np.cos(p[2] + rel)
        hy = p[1] + obs_r * np.sin(p[2] + rel)
        pair = np.isfinite(obs_r[:-1]) & np.isfinite(obs_r[1:])
        a = np.where(pair, obs_r[:-1], 0.0)
        b = np.where(pair, obs_r[1:], 0.0)
        pair &= np.abs(a - b) <= 0.1 + 0.1 * np.minimum(a, b)
        if pair.any():
            i = np.flatnonzero(pair)
            seg = np.hypot(hx[i + 1] - hx[i], hy[i + 1] - hy[i])
            m = int(min(32, math.ceil(float(seg.max()) / half))) + 1
            u = np.linspace(0.0, 1.0, m)[None, :]
            sx = hx[i, None] + u * (hx[i + 1, None] - hx[i, None])
            sy = hy[i, None] + u * (hy[i + 1, None] - hy[i, None])
            pts.append(np.stack([sx.ravel(), sy.ravel()], axis=1))
        occ_xy = np.concatenate(pts, axis=0)
        self._apply(free_xy, occ_xy)

    def _cells(self, xy: NDArray[np.float64]) -> NDArray[np.int64]:
        if xy.size == 0:
            return np.zeros(0, dtype=np.int64)
        rc = self.frame.world_to_cell(xy)
        rc = rc[self.frame.contains(rc)]
        flat = rc[:, 0] * self.frame.cols + rc[:, 1]
        return np.unique(flat)

    def _apply(self, free_xy: NDArray[np.float64], occ_xy: NDArray[np.float64]) -> None:
        free_idx = self._cells(free_xy)
        occ_idx = self._cells(occ_xy)
        free_idx = np.setdiff1d(free_idx, occ_idx, assume_unique=True)
        lo = self.log_odds.reshape(-1)
        ob = self.observed.reshape(-1)
        lo[free_idx] = np.maximum(lo[free_idx] - self.l_free, -self.clamp)
        lo[occ_idx] = np.minimum(lo[occ_idx] + self.l_occ, self.clamp)
        ob[free_idx] = True
        ob[occ_idx] = True

    def mark_free_disk(self, xy: ArrayLike, radius: float) -> None:
        """Mark the cells within ``radius`` metres of world ``xy`` observed free (the agent's
        footprint: it stands there)."""
        self._disk(xy, radius, occupied=False)

    def mark_occupied_disk(self, xy: ArrayLike, radius: float) -> None:
        """Mark the cells within ``radius`` metres of world ``xy`` occupied (e.g. a bump)."""
        self._disk(xy, radius, occupied=True)

    def _disk(self, xy: ArrayLike, radius: float, occupied: bool) -> None:
        res = self.frame.resolution
        k = math.ceil(radius / res)
        dr, dc = np.mgrid[-k : k + 1, -k : k + 1]
        m = (dr**2 + dc**2) * res**2 <= radius**2 + 1e-12
        r0, c0 = self.frame.world_to_cell(np.asarray(xy, dtype=np.float64)[:2])[0]
        rc = np.stack([r0 + dr[m], c0 + dc[m]], axis=1)
        rc = rc[self.frame.contains(rc)]
        if occupied:
            self.log_odds[rc[:, 0], rc[:, 1]] = self.clamp
        else:
            self.log_odds[rc[:, 0], rc[:, 1]] = np.minimum(
                self.log_odds[rc[:, 0], rc[:, 1]], -self.l_free
            )
        self.observed[rc[:, 0], rc[:, 1]] = True
