"""A tiny top-down grid world with an exact depth camera, for testing explorers without the
full renderer.

Every occupied cell is a prism from the floor to ``wall_height``; the camera (same pinhole and
frames as the simulator) sees the floor and the prisms, nothing above. The agent moves with the
project's action space, stops short of obstacles (``agent_radius``) and reports ``collided``.
Observations carry ``depth`` (H, W, 1) float32, ``collided``, ``pose`` (ground truth), ``step``
and ``action`` like the simulator's.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from semreg.errors import ExploreError
from semreg.geometry import MAX_DEPTH, GridFrame, Intrinsics, as_pose, se2_compose, wrap_angle
from semreg.sim.actions import Action


class GridWorld:
    """A grid world on ``frame`` with ``occupancy`` (H, W) bool.

    Args:
        occupancy: (H, W) bool obstacle cells.
        frame: grid frame of ``occupancy``.
        intrinsics: camera intrinsics (default 64 x 64, 90° HFOV).
        camera_height: metres.
        wall_height: metres.
        agent_radius: metres.
        actuation: a simulator noise preset name (e.g. ``"actuation_only"``) whose actuation
            model moves the agent (the executed motion then differs from the command, turns
            included); None = exact commanded motion.
    """

    def __init__(
        self,
        occupancy: NDArray[np.bool_],
        frame: GridFrame,
        intrinsics: Intrinsics | None = None,
        camera_height: float = 1.25,
        wall_height: float = 2.5,
        agent_radius: float = 0.18,
        region_grid: NDArray[np.integer] | None = None,
        seed: int = 0,
        actuation: str | None = None,
    ) -> None:
        occ = np.asarray(occupancy, dtype=bool)
        if occ.shape != frame.shape:
            raise ExploreError(f"occupancy shape {occ.shape} != frame shape {frame.shape}")
        self.occupancy = occ
        self.frame = frame
        self.intrinsics = intrinsics if intrinsics is not None else Intrinsics.from_hfov(64)
        self.camera_height = camera_height
        self.wall_height = wall_height
        self.agent_radius = agent_radius
        clearance = ndimage.distance_transform_edt(~occ) * frame.resolution
        #: (H, W) bool cells the agent's centre may occupy.
        self.navigable_grid: NDArray[np.bool_] = np.asarray(clearance >= agent_radius)
        if region_grid is None:
            region = np.where(occ, -1, 0).astype(np.int16)
        else:
            region = np.asarray(region_grid, dtype=np.int16)
            if region.shape != occ.shape:
                raise ExploreError(f"region grid shape {region.shape} != {occ.shape}")
        #: (H, W) int16 region label id per cell (-1 none).
        self.region_grid: NDArray[np.int16] = region
        self.rng = np.random.default_rng(seed)
        self._actuation_rng = np.random.default_rng([seed, 1])
        self.noise = None
        if actuation is not None:
            from semreg.sim.noise import resolve_noise

            self.noise = resolve_noise(actuation)
        self.pose = np.zeros(3)
        self.steps = 0
        k = self.intrinsics
        self._left = -((np.arange(k.width) + 0.5) - k.cx) / k.fx
        self._up = -((np.arange(k.height) + 0.5) - k.cy) / k.fy

    @property
    def occupancy_grid(self) -> NDArray[np.bool_]:
        """(H, W) bool obstacle cells (same as ``occupancy``; the house-grid name)."""
        return self.occupancy

    def sample_navigable_pose(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """A random navigable pose (3,) with a random heading."""
        cells = np.argwhere(self.navigable_grid)
        if len(cells) == 0:
            raise ExploreError("the world has no navigable cell")
        xy = self.frame.cell_to_world(cells[int(rng.integers(len(cells)))][None])[0]
        return np.array([xy[0], xy[1], float(wrap_angle(rng.uniform(-np.pi, np.pi)))])

    def is_navigable(self, xy: ArrayLike) -> bool:
        rc = self.frame.world_to_cell(np.asarray(xy, dtype=np.float64)[:2])
        return bool(self.frame.contains(rc)[0]) and bool(self.navigable_grid[rc[0, 0], rc[0, 1]])

    def reset(self, start_pose: ArrayLike | None = None) -> dict[str, Any]:
        """Place the agent at ``start_pose`` (must be navigable; None = random navigable pose
        from the world's seeded generator) and return the first observation."""
        p = as_pose(self.sample_navigable_pose(self.rng) if start_pose is None else start_pose)
        if not self.is_navigable(p[:2]):
            raise ExploreError(f"start pose {p} is not navigable")
        self.pose = p.copy()
        self.steps = 0
        return self._obs(None, False)

    def step(self, action: Action | str) -> dict[str, Any]:
        """Apply ``action`` and return the observation."""
        a = Action.resolve(action)
        collided = False
        if self.noise is not None:
            # Noisy actuation: translation (also during turns) in 5 sub-steps, stopped at the
            # first non-navigable one; the heading change is applied in full (as the simulator).
            full = self.noise.intended_motion(a, self._actuation_rng)
            start = self.pose.copy()
            xy = start[:2].copy()
            c, s = np.cos(start[2]), np.sin(start[2])
            dxy = np.array([c * full[0] - s * full[1], s * full[0] + c * full[1]])
            for k in range(1, 6):
                nxt = start[:2] + dxy * k / 5
                if not self.is_navigable(nxt):
                    collided = True
                    break
                xy = nxt
            self.pose = np.array([xy[0], xy[1], float(wrap_angle(start[2] + full[2]))])
        elif a is Action.FORWARD:
            n = 5
            delta = a.commanded_delta() / n
            for _ in range(n):
                nxt = se2_compose(self.pose, delta)
                if not self.is_navigable(nxt[:2]):
                    collided = True
                    break
                self.pose = nxt
        else:
            self.pose = np.array(
                [
                    self.pose[0],
                    self.pose[1],
                    float(wrap_angle(self.pose[2] + a.commanded_delta()[2])),
                ]
            )
        self.steps += 1
        return self._obs(a.value, collided)

    def _obs(self, action: str | None, collided: bool) -> dict[str, Any]:
        depth = self.render_depth(self.pose)
        shade = np.where(depth > 0, 255.0 * np.exp(-depth / 4.0), 0.0).astype(np.uint8)
        return {
            "rgb": np.repeat(shade[..., None], 3, axis=2),
            "depth": depth[..., None],
            "collided": collided,
            "pose": self.pose.copy(),
            "step": self.steps,
            "action": action,
        }

    def wall_distance(
        self, pose: NDArray[np.float64], bearings: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Horizontal distance (m) to the first occupied cell along world ``bearings`` (rad)
        from ``pose``'s position; inf if none within MAX_DEPTH."""
        step = 0.25 * self.frame.resolution
        t = np.arange(1, int(MAX_DEPTH / step) + 1) * step
        xs = pose[0] + np.cos(bearings)[:, None] * t[None, :]
        ys = pose[1] + np.sin(bearings)[:, None] * t[None, :]
        rc = self.frame.world_to_cell(np.stack([xs.ravel(), ys.ravel()], axis=1))
        inside = self.frame.contains(rc)
        hit = np.zeros(len(rc), dtype=bool)
        hit[inside] = self.occupancy[rc[inside, 0], rc[inside, 1]]
        hit = hit.reshape(xs.shape)
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
        return np.where(first >= 0, t[np.maximum(first, 0)], np.inf)

    def render_depth(self, pose: ArrayLike) -> NDArray[np.float32]:
        """(H, W) float32 z-depth metres (0 = no return) seen from ``pose``."""
        p = as_pose(pose)
        horiz = np.sqrt(1.0 + self._left**2)  # horizontal range per unit z
        dist = self.wall_distance(p, p[2] + np.arctan(self._left))
        z_wall = dist / horiz  # (W,)
        up = self._up[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            z_floor = np.where(up < 0, self.camera_height / -up, np.inf)  # (H, 1)
        h_at_wall = self.camera_height + up * z_wall[None, :]
        wall_ok = np.isfinite(z_wall)[None, :] & (h_at_wall <= self.wall_height)
        depth = np.where(z_floor < z_wall[None, :], z_floor, np.where(wall_ok, z_wall, 0.0))
        depth = np.where(np.isfinite(depth) & (depth <= MAX_DEPTH), depth, 0.0)
        return depth.astype(np.float32)


def two_room_world(
    room: float = 4.0,
    door: float = 1.0,
    resolution: float = 0.05,
    intrinsics: Intrinsics | None = None,
    actuation: str | None = None,
    seed: int = 0,
) -> GridWorld:
    """Two square rooms of side ``room`` metres side by side (x), joined by a ``door`` metres
    wide opening in the shared wall; outer walls one cell thick. World origin at the centre of
    the shared wall. Room A spans x < 0, room B x > 0. ``actuation`` / ``seed``: see
    :class:`GridWorld`."""
    n = round(room / resolution)
    rows, cols = n + 3, 2 * n + 3
    frame = GridFrame(rows, cols, resolution, -(n + 1) * resolution, (rows // 2) * resolution)
    occ = np.zeros((rows, cols), dtype=bool)
    occ[0, :] = occ[-1, :] = True
    occ[:, 0] = occ[:, -1] = True
    mid = n + 1
    occ[:, mid] = True
    half = round(door / resolution / 2)
    occ[rows // 2 - half : rows // 2 + half + 1, mid] = False
    region = np.full((rows, cols), -1, dtype=np.int16)
    region[:, :mid] = 1  # bedroom
    region[:, mid + 1 :] = 7  # kitchen
    region[occ] = -1
    return GridWorld(
        occ, frame, intrinsics=intrinsics, region_grid=region, seed=seed, actuation=actuation
    )


def rooms_grid_world(
    seed: int,
    nx: int = 3,
    ny: int = 2,
    room: float = 3.5,
    door: float = 0.9,
    resolution: float = 0.05,
    intrinsics: Intrinsics | None = None,
    actuation: str | None = None,
) -> GridWorld:
    """An ``nx`` x ``ny`` lattice of square rooms; a random spanning tree of doors (seeded)
    plus one extra door connects them. Used by tests and as a fallback benchmark world;
    ``actuation``: see :class:`GridWorld`."""
    rng = np.random.default_rng(seed)
    n = round(room / resolution)
    rows, cols = ny * (n + 1) + 1, nx * (n + 1) + 1
    frame = GridFrame(rows, cols, resolution, 0.0, (rows - 1) * resolution)
    occ = np.zeros((rows, cols), dtype=bool)
    for i in range(ny + 1):
        occ[i * (n + 1), :] = True
    for j in range(nx + 1):
        occ[:, j * (n + 1)] = True
    half = round(door / resolution / 2)
    # random spanning tree over rooms (i, j)
    visited = {(0, 0)}
    edges: list[tuple[tuple[int, int], tuple[int, int]]] = []
    frontier = [((0, 0), nb) for nb in ((0, 1), (1, 0)) if nb[0] < ny and nb[1] < nx]
    while frontier:
        k = int(rng.integers(len(frontier)))
        a, b = frontier.pop(k)
        if b in visited:
            continue
        visited.add(b)
        edges.append((a, b))
        for d in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            nb = (b[0] + d[0], b[1] + d[1])
            if 0 <= nb[0] < ny and 0 <= nb[1] < nx and nb not in visited:
                frontier.append((b, nb))
    for a, b in edges:
        (i0, j0), (i1, j1) = sorted([a, b])
        off = int(rng.integers(half + 2, n - half - 1))
        if i0 == i1:  # horizontal neighbours: door in the vertical wall
            c = (j1) * (n + 1)
            r = i0 * (n + 1) + off
            occ[r - half : r + half + 1, c] = False
        else:
            r = i1 * (n + 1)
            c = j0 * (n + 1) + off
            occ[r, c - half : c + half + 1] = False
    # a few boxes (furniture)
    for _ in range(nx * ny):
        r = int(rng.integers(4, rows - 12))
        c = int(rng.integers(4, cols - 12))
        occ[r : r + int(rng.integers(4, 10)), c : c + int(rng.integers(4, 10))] = True

    region = np.full((rows, cols), -1, dtype=np.int16)
    for i in range(ny):
        for j in range(nx):
            region[i * (n + 1) + 1 : (i + 1) * (n + 1), j * (n + 1) + 1 : (j + 1) * (n + 1)] = (
                (i * nx + j) * 5 + seed
            ) % 14
    region[occ] = -1
    return GridWorld(
        occ, frame, intrinsics=intrinsics, region_grid=region, seed=seed, actuation=actuation
    )
