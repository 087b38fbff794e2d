"""Shortest paths on the explorer's occupancy map.

Obstacles are inflated by the agent radius (a disk dilation) and become impassable; unknown cells
are traversable at a configurable extra cost; cells next to inflated obstacles cost a little more
so paths keep off walls. The search is Dijkstra on the 8-connected grid of a crop around the
observed area, run in C by :func:`scipy.sparse.csgraph.dijkstra` from the agent, which also gives
the geodesic distance from the agent to every cell (the frontier policy scores goals with it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from semreg.errors import ExploreError

_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


def disk(radius_cells: float) -> NDArray[np.bool_]:
    """Boolean disk structuring element of the given radius (cells)."""
    k = math.ceil(radius_cells)
    dr, dc = np.mgrid[-k : k + 1, -k : k + 1]
    return np.asarray(dr**2 + dc**2 <= radius_cells**2 + 1e-9)


@dataclass
class PlanField:
    """Distances from one start cell over a crop of the map.

    Attributes:
        origin: (row, col) of the crop's top-left cell in the full map.
        dist: (h, w) float64 path cost (cells) from the start; inf where unreachable.
        predecessors: (h, w) int32 flat index of the previous cell on the best path, -9999 none.
        blocked: (h, w) bool impassable cells (inflated obstacles).
        start: (row, col) start cell in the full map.
    """

    origin: tuple[int, int]
    dist: NDArray[np.float64]
    predecessors: NDArray[np.int32]
    blocked: NDArray[np.bool_]
    start: tuple[int, int]

    def contains(self, cell: tuple[int, int]) -> bool:
        r, c = cell[0] - self.origin[0], cell[1] - self.origin[1]
        return 0 <= r < self.dist.shape[0] and 0 <= c < self.dist.shape[1]

    def distance(self, cell: tuple[int, int]) -> float:
        """Path cost (cells) from the start to ``cell`` (full-map indices); inf if unreachable."""
        if not self.contains(cell):
            return math.inf
        return float(self.dist[cell[0] - self.origin[0], cell[1] - self.origin[1]])

    def path_to(self, cell: tuple[int, int]) -> NDArray[np.int64]:
        """(N, 2) full-map (row, col) cells from the start to ``cell`` inclusive.

        Raises ExploreError when ``cell`` is unreachable or outside the crop."""
        if not math.isfinite(self.distance(cell)):
            raise ExploreError(f"cell {cell} is not reachable from {self.start}")
        w = self.dist.shape[1]
        idx = (cell[0] - self.origin[0]) * w + (cell[1] - self.origin[1])
        flat_pred = self.predecessors.reshape(-1)
        out = [idx]
        while flat_pred[idx] >= 0:
            idx = int(flat_pred[idx])
            out.append(idx)
        arr = np.array(out[::-1], dtype=np.int64)
        return np.stack([arr // w + self.origin[0], arr % w + self.origin[1]], axis=1)


class GridPlanner:
    """Dijkstra planner on an occupancy grid.

    Args:
        resolution: metres per cell.
        agent_radius: metres; occupied cells are dilated by this radius.
        unknown_cost: extra cost factor of an unknown cell (a free cell costs 1 per cell).
        wall_cost: extra cost factor of cells within ``wall_margin`` metres of inflated obstacles.
        wall_margin: metres.
        crop_margin: cells added around the observed bounding box.
    """

    def __init__(
        self,
        resolution: float = 0.05,
        agent_radius: float = 0.18,
        unknown_cost: float = 2.0,
        wall_cost: float = 1.0,
        wall_margin: float = 0.10,
        crop_margin: int = 20,
    ) -> None:
        if agent_radius < 0 or unknown_cost < 0 or wall_cost < 0:
            raise ExploreError("agent_radius, unknown_cost and wall_cost must be >= 0")
        self.resolution = resolution
        self.agent_radius = agent_radius
        self.unknown_cost = unknown_cost
        self.wall_cost = wall_cost
        self.crop_margin = crop_margin
        self._inflate = disk(agent_radius / resolution)
        self._margin = disk((agent_radius + wall_margin) / resolution)

    def inflate(self, occupied: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """(H, W) bool cells closer than the agent radius to an occupied cell."""
        return np.asarray(ndimage.binary_dilation(occupied, structure=self._inflate))

    def plan(
        self,
        occupied: NDArray[np.bool_],
        unknown: NDArray[np.bool_],
        start: tuple[int, int],
        bbox: tuple[int, int, int, int] | None = None,
        extra_blocked: NDArray[np.bool_] | None = None,
    ) -> PlanField:
        """Distances and predecessors from ``start`` over the crop ``bbox`` (r0, r1, c0, c1,
        half-open, full-map indices; default: the whole map) grown by ``crop_margin``.

        ``occupied`` / ``unknown`` are (H, W) bool maps; ``extra_blocked`` (H, W) bool cells are
        impassable too. The start cell and its immediate footprint stay passable (at a high
        cost) even when inflation covers them, so the agent can always leave a tight spot.
        """
        h, w = occupied.shape
        if unknown.shape != (h, w):
            raise ExploreError(f"unknown map shape {unknown.shape} != occupied {occupied.shape}")
        if not (0 <= start[0] < h and 0 <= start[1] < w):
            raise ExploreError(f"start cell {start} outside the {h}x{w} map")
        m = self.crop_margin
        r0, r1, c0, c1 = bbox if bbox is not None else (0, h, 0, w)
        r0, r1 = max(0, min(r0, start[0]) - m), min(h, max(r1, start[0] + 1) + m)
        c0, c1 = max(0, min(c0, start[1]) - m), min(w, max(c1, start[1] + 1) + m)
        occ = occupied[r0:r1, c0:c1]
        unk = unknown[r0:r1, c0:c1]
        blocked = np.asarray(ndimage.binary_dilation(occ, structure=self._inflate))
        if extra_blocked is not None:
            blocked |= extra_blocked[r0:r1, c0:c1]
        near = np.asarray(ndimage.binary_dilation(occ, structure=self._margin)) & ~blocked
        cost = np.ones(occ.shape, dtype=np.float64)
        cost += self.unknown_cost * unk
        cost += self.wall_cost * near
        sr, sc = start[0] - r0, start[1] - c0
        # Let the agent leave its own (possibly inflated) surroundings: inflated, unoccupied
        # cells within one agent radius (+2 cells) of the start stay passable at a high cost.
        fp = disk(self.agent_radius / self.resolution + 2.0)
        k = fp.shape[0] // 2
        rr, cc = np.nonzero(fp)
        rr, cc = rr - k + sr, cc - k + sc
        ok = (rr >= 0) & (rr < occ.shape[0]) & (cc >= 0) & (cc < occ.shape[1])
        rr, cc = rr[ok], cc[ok]
        was_blocked = blocked[rr, cc] & ~occ[rr, cc]
        blocked[rr, cc] &= occ[rr, cc]
        cost[rr[was_blocked], cc[was_blocked]] += 10.0
        graph = self._graph(cost, blocked)
        start_idx = sr * occ.shape[1] + sc
        dist, pred = csgraph.dijkstra(
            graph, directed=True, indices=start_idx, return_predecessors=True
        )
        return PlanField(
            origin=(r0, c0),
            dist=dist.reshape(occ.shape),
            predecessors=pred.reshape(occ.shape).astype(np.int32),
            blocked=blocked,
            start=start,
        )

    @staticmethod
    def _graph(cost: NDArray[np.float64], blocked: NDArray[np.bool_]) -> sparse.csr_matrix:
        h, w = cost.shape
        idx = np.arange(h * w).reshape(h, w)
        srcs, dsts, wts = [], [], []
        passable = ~blocked
        for dr, dc in _NEIGHBOURS:
            rs = slice(max(0, -dr), h - max(0, dr))
            cs = slice(max(0, -dc), w - max(0, dc))
            rd = slice(max(0, dr), h + min(0, dr))
            cd = slice(max(0, dc), w + min(0, dc))
            ok = passable[rs, cs] & passable[rd, cd]
            step = math.sqrt(2.0) if dr and dc else 1.0
            srcs.append(idx[rs, cs][ok])
            dsts.append(idx[rd, cd][ok])
            wts.append(step * 0.5 * (cost[rs, cs][ok] + cost[rd, cd][ok]))
        return sparse.csr_matrix(
            (np.concatenate(wts), (np.concatenate(srcs), np.concatenate(dsts))), shape=(h * w,) * 2
        )
