"""Egocentric ground-truth maps cut from a house's top-down grids.

The egocentric window follows the project convention: L x L cells of 5 cm, the agent in cell
``(L - 1, L // 2)`` facing up (row decreasing = base +x forward, column decreasing = base +y
left). Three layers are produced:

* ``occupancy`` (L, L) bool: the house's occupancy grid under the window.
* ``visible`` (L, L) bool: cells the camera sees. A cell is visible when it lies inside the
  horizontal field of view, within ``max_range`` metres, no occupied cell lies between it and
  the agent (2-D ray casting on ``occupancy``; the first occupied cell on a ray is visible), and,
  for free cells, it is not in the floor blind zone closer than
  ``camera_height / tan(vfov / 2)`` metres (the floor there is below the image).
* ``region`` (L, L) int8: region label id per cell, -1 none (outside rooms, walls).

The image's **majority region label** is the label held by the most *visible* cells (ties go to
the smaller id); -1 when no visible cell carries a label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import DataError
from semreg.geometry import EGO_MAP_SIZE, MAP_RESOLUTION, GridFrame, as_pose, ego_cell_to_base
from semreg.labels import NO_LABEL, NUM_CLASSES


class HouseGrids(Protocol):
    """What the ego map needs from a house (``semreg.sim.House`` satisfies it)."""

    @property
    def frame(self) -> GridFrame: ...

    @property
    def occupancy_grid(self) -> NDArray[np.bool_]: ...

    @property
    def region_grid(self) -> NDArray[np.int16]: ...


@dataclass(frozen=True)
class EgoGroundTruth:
    """Egocentric ground truth at one pose (see module docstring): ``occupancy`` (L, L) bool,
    ``visible`` (L, L) bool, ``region`` (L, L) int8 (-1 none), ``label`` majority label id."""

    occupancy: NDArray[np.bool_]
    visible: NDArray[np.bool_]
    region: NDArray[np.int8]
    label: int

    def to_map(self, num_classes: int = NUM_CLASSES) -> NDArray[np.float32]:
        """The (2 + C, L, L) float32 map: occupancy, visible, region one-hot (all cells that
        carry a label, visible or not)."""
        return ego_map_from_layers(self.occupancy, self.visible, self.region, num_classes)


def ego_map_from_layers(
    occupancy: NDArray[np.bool_],
    visible: NDArray[np.bool_],
    region: NDArray[np.integer],
    num_classes: int = NUM_CLASSES,
) -> NDArray[np.float32]:
    """Stack compact layers ((..., L, L) bool, bool, int with -1 none) into the
    (..., 2 + C, L, L) float32 egocentric map (occupancy, visible, region one-hot)."""
    reg = np.asarray(region)
    lead = reg.shape[:-2]
    out = np.zeros((*lead, 2 + num_classes, *reg.shape[-2:]), dtype=np.float32)
    out[..., 0, :, :] = occupancy
    out[..., 1, :, :] = visible
    onehot = (reg[..., None, :, :] == np.arange(num_classes)[:, None, None]).astype(np.float32)
    out[..., 2:, :, :] = onehot
    return out


class EgoMapper:
    """Cuts egocentric ground truth out of house grids.

    Args:
        map_size: L, cells per side.
        resolution: metres per cell.
        hfov_deg: horizontal field of view of the camera (degrees).
        vfov_deg: vertical field of view (degrees), for the floor blind zone; None = no zone.
        camera_height: metres.
        max_range: metres of visibility.
    """

    def __init__(
        self,
        map_size: int = EGO_MAP_SIZE,
        resolution: float = MAP_RESOLUTION,
        hfov_deg: float = 90.0,
        vfov_deg: float | None = 90.0,
        camera_height: float = 1.25,
        max_range: float = 10.0,
    ) -> None:
        if map_size < 3 or map_size % 2 == 0:
            raise DataError(f"map_size must be odd and >= 3, got {map_size}")
        if not 0 < hfov_deg < 180 or (vfov_deg is not None and not 0 < vfov_deg < 180):
            raise DataError("fields of view must be in (0, 180) degrees")
        self.map_size = map_size
        self.resolution = resolution
        self.hfov = math.radians(hfov_deg)
        self.near = (
            0.0 if vfov_deg is None else camera_height / math.tan(math.radians(vfov_deg) / 2)
        )
        self.max_range = max_range
        rows, cols = np.mgrid[0:map_size, 0:map_size]
        fwd, left = ego_cell_to_base(rows, cols, map_size, resolution)
        self._fwd = fwd.ravel()
        self._left = left.ravel()
        # Rays for visibility, in ego cell coordinates.
        agent_r, agent_c = map_size - 1, map_size // 2
        reach = min(max_range, math.hypot(map_size, map_size) * resolution)
        step = 0.5 * resolution
        n_rays = max(3, math.ceil(self.hfov * reach / step) + 1)
        angles = np.linspace(-self.hfov / 2, self.hfov / 2, n_rays)  # left positive
        t = np.arange(0, math.ceil(reach / step) + 1) * step
        f = np.cos(angles)[:, None] * t[None, :]
        lft = np.sin(angles)[:, None] * t[None, :]
        rr = np.floor(agent_r - f / resolution + 0.5).astype(np.int64)
        cc = np.floor(agent_c - lft / resolution + 0.5).astype(np.int64)
        inside = (rr >= 0) & (rr < map_size) & (cc >= 0) & (cc < map_size)
        self._ray_inside = inside
        self._ray_idx = np.where(inside, rr * map_size + cc, 0)
        self._ray_t = np.broadcast_to(t[None, :], rr.shape)

    def sample(
        self, grid: NDArray[np.generic], frame: GridFrame, pose: ArrayLike, fill: float
    ) -> NDArray[np.generic]:
        """Nearest-cell sample of a world grid (H, W) on ``frame`` into the (L, L) ego window
        of an agent at ``pose`` (x, y, θ); cells outside the grid get ``fill``."""
        p = as_pose(pose)
        c, s = math.cos(p[2]), math.sin(p[2])
        wx = p[0] + c * self._fwd - s * self._left
        wy = p[1] + s * self._fwd + c * self._left
        rc = frame.world_to_cell(np.stack([wx, wy], axis=1))
        inside = frame.contains(rc)
        out = np.full(len(rc), fill, dtype=grid.dtype)
        out[inside] = grid[rc[inside, 0], rc[inside, 1]]
        return out.reshape(self.map_size, self.map_size)

    def visibility(self, occupancy: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """(L, L) bool visible cells given the ego (L, L) occupancy (see module docstring)."""
        occ = occupancy.ravel()
        hit = occ[self._ray_idx] & self._ray_inside
        # Cells strictly after the first hit on a ray are hidden.
        blocked_before = np.cumsum(hit, axis=1) - hit > 0
        ok = self._ray_inside & ~blocked_before & (self._ray_t <= self.max_range)
        ok &= (self._ray_t >= self.near) | hit
        vis = np.zeros(occ.shape, dtype=bool)
        vis[self._ray_idx[ok]] = True
        return vis.reshape(occupancy.shape)

    def __call__(self, house: HouseGrids, pose: ArrayLike) -> EgoGroundTruth:
        """Egocentric ground truth of ``house`` for an agent at ``pose`` (world x, y, θ)."""
        occ = np.asarray(
            self.sample(np.asarray(house.occupancy_grid, dtype=bool), house.frame, pose, True),
            dtype=bool,
        )
        region = self.sample(
            np.asarray(house.region_grid, dtype=np.int16), house.frame, pose, NO_LABEL
        )
        vis = self.visibility(occ)
        region8 = region.astype(np.int8)
        return EgoGroundTruth(occ, vis, region8, majority_label(region8, vis))


def majority_label(region: NDArray[np.integer], visible: NDArray[np.bool_]) -> int:
    """The label id held by most visible cells of an (L, L) region grid (-1 = none); ties go
    to the smaller id; -1 when no visible cell carries a label."""
    r = np.asarray(region)
    v = np.asarray(visible, dtype=bool)
    if r.shape != v.shape:
        raise DataError(f"region shape {r.shape} != visible shape {v.shape}")
    vals = r[v & (r >= 0)].astype(np.int64)
    if vals.size == 0:
        return NO_LABEL
    return int(np.argmax(np.bincount(vals)))
