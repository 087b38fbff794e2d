"""Global policies: pick a long-term goal on the explorer's map.

A global policy implements the :class:`GlobalPolicy` protocol and is registered by name in an
explicit registry (:func:`register_global_policy`, :func:`make_global_policy`), so a learned
policy (the seed's impact-driven RL policy) can plug in beside the frontier policy shipped here.

The frontier policy clusters frontier cells (known free cells 4-adjacent to unknown ones, that the
agent can reach), and scores each cluster's representative cell by an information gain (unknown
cells within ``gain_radius`` metres, plus optionally the region uncertainty there) against its
geodesic distance from the agent.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from semreg.errors import ExploreError
from semreg.explore.occupancy import OccupancyMap
from semreg.explore.planner import PlanField
from semreg.geometry import GridFrame, wrap_angle

Cell = tuple[int, int]


@dataclass(frozen=True)
class RegionUncertainty:
    """A region-uncertainty map on its own grid (e.g. the global region map's).

    Attributes:
        values: (H, W) float in [0, 1]; 1 = region unknown (e.g. normalised entropy).
        frame: the grid ``values`` lives on.
    """

    values: NDArray[np.float32]
    frame: GridFrame

    def __post_init__(self) -> None:
        v = np.asarray(self.values)
        if v.shape != self.frame.shape:
            raise ExploreError(f"uncertainty shape {v.shape} != frame shape {self.frame.shape}")
        if not np.all(np.isfinite(v)) or v.min(initial=0.0) < 0 or v.max(initial=0.0) > 1:
            raise ExploreError("region uncertainty values must be finite and in [0, 1]")

    def sample(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Values at (N, 2) world points (nearest cell); 1 outside the grid (unknown)."""
        rc = self.frame.world_to_cell(xy)
        inside = self.frame.contains(rc)
        out = np.ones(len(rc), dtype=np.float64)
        out[inside] = np.asarray(self.values)[rc[inside, 0], rc[inside, 1]]
        return out


@dataclass
class GlobalContext:
    """What a global policy may look at.

    Attributes:
        occupancy: the explorer's occupancy map (world frame).
        field: geodesic distances from the agent's cell (cells), with predecessors.
        pose: (3,) agent pose estimate (x, y, θ) in the world frame.
        excluded: (H, W) bool cells not to choose (e.g. around goals that failed).
        region_uncertainty: optional region uncertainty for region-aware policies.
        rng: random generator for stochastic policies.
        current_goal: the goal being pursued (None at the start or after it was dropped).
    """

    occupancy: OccupancyMap
    field: PlanField
    pose: NDArray[np.float64]
    excluded: NDArray[np.bool_]
    region_uncertainty: RegionUncertainty | None
    rng: np.random.Generator
    current_goal: Cell | None = None


@runtime_checkable
class GlobalPolicy(Protocol):
    """Picks a long-term goal cell (full-map (row, col)) or None when nothing is left."""

    def select_goal(self, ctx: GlobalContext) -> Cell | None:
        """Return the goal cell on ``ctx.occupancy``'s grid, or None (exploration finished)."""
        ...


class FrontierScore(str, enum.Enum):
    """How the frontier policy ranks frontier clusters."""

    UTILITY = "utility"  # information gain / (distance + offset)
    NEAREST = "nearest"  # smallest geodesic distance
    LARGEST = "largest"  # largest information gain

    @classmethod
    def resolve(cls, value: FrontierScore | str) -> FrontierScore:
        """Map a name to the Enum; ExploreError on an unknown one."""
        if isinstance(value, FrontierScore):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            raise ExploreError(
                f"unknown frontier score {value!r}; expected one of {[s.value for s in cls]}"
            ) from None


@dataclass(frozen=True)
class Frontier:
    """One frontier cluster: ``goal`` (row, col), ``size`` cells, ``gain``, ``distance`` cells."""

    goal: Cell
    size: int
    gain: float
    distance: float
    score: float


class FrontierPolicy:
    """Frontier-based global policy with an information-gain score.

    Args:
        score: ranking rule (:class:`FrontierScore` or its name).
        min_frontier_cells: clusters smaller than this are ignored (noise).
        gain_radius: metres around a goal in which unknown cells count as gain.
        distance_offset: metres added to the distance in the utility (avoids div by 0 and
            over-rating tiny nearby frontiers).
        min_goal_distance: metres; frontier cells closer to the agent are not chosen.
        region_weight: weight of the summed region uncertainty in the gain (0 = geometry only).
        turn_weight: metres of travel one radian of turning is worth (turning toward a goal
            costs steps too: a 10° turn takes one step, like a 0.25 m forward move, so the
            default is 0.25 / radians(10) ≈ 1.43 m/rad); added to the path length.
        persistence: relative score bonus of the cluster holding (or within 0.5 m of) the
            current goal, so the periodic re-selection does not flip between equal frontiers.
    """

    def __init__(
        self,
        score: FrontierScore | str = FrontierScore.UTILITY,
        min_frontier_cells: int = 4,
        gain_radius: float = 1.5,
        distance_offset: float = 1.0,
        min_goal_distance: float = 0.5,
        region_weight: float = 0.0,
        turn_weight: float = 0.25 / math.radians(10.0),
        persistence: float = 0.5,
    ) -> None:
        if min_frontier_cells < 1 or gain_radius <= 0 or distance_offset <= 0:
            raise ExploreError("min_frontier_cells >= 1, gain_radius > 0, distance_offset > 0")
        if region_weight < 0 or min_goal_distance < 0:
            raise ExploreError("region_weight and min_goal_distance must be >= 0")
        self.score = FrontierScore.resolve(score)
        self.min_frontier_cells = min_frontier_cells
        self.gain_radius = gain_radius
        self.distance_offset = distance_offset
        self.min_goal_distance = min_goal_distance
        self.region_weight = region_weight
        if turn_weight < 0:
            raise ExploreError("turn_weight must be >= 0")
        self.turn_weight = turn_weight
        if persistence < 0:
            raise ExploreError("persistence must be >= 0")
        self.persistence = persistence

    def frontiers(self, ctx: GlobalContext) -> list[Frontier]:
        """All reachable frontier clusters, best first."""
        f = ctx.field
        om = ctx.occupancy
        res = om.frame.resolution
        r0, c0 = f.origin
        h, w = f.dist.shape
        free = om.free[r0 : r0 + h, c0 : c0 + w]
        unknown = om.unknown[r0 : r0 + h, c0 : c0 + w]
        near_unknown = ndimage.binary_dilation(
            unknown, structure=ndimage.generate_binary_structure(2, 1)
        )
        frontier = free & near_unknown & ~f.blocked & np.isfinite(f.dist)
        frontier &= ~ctx.excluded[r0 : r0 + h, c0 : c0 + w]
        frontier &= f.dist * res >= self.min_goal_distance
        if not frontier.any():
            return []
        labels, _ = ndimage.label(frontier, structure=np.ones((3, 3), dtype=bool))
        k = max(1, round(self.gain_radius / res))
        gain_map = (
            ndimage.uniform_filter(unknown.astype(np.float64), size=2 * k + 1) * (2 * k + 1) ** 2
        )
        if self.region_weight > 0 and ctx.region_uncertainty is not None:
            rr, cc = np.mgrid[r0 : r0 + h, c0 : c0 + w]
            xy = om.frame.cell_to_world(np.stack([rr.ravel(), cc.ravel()], axis=1))
            unc = ctx.region_uncertainty.sample(xy).reshape(h, w)
            unc = np.where(unknown, 1.0, unc)
            gain_map = (
                gain_map
                + self.region_weight
                * ndimage.uniform_filter(unc, size=2 * k + 1)
                * (2 * k + 1) ** 2
            )
        objects = ndimage.find_objects(labels)
        out: list[Frontier] = []
        for lab, sl in enumerate(objects, start=1):
            if sl is None:
                continue
            rr, cc = np.nonzero(labels[sl] == lab)
            if rr.size < self.min_frontier_cells:
                continue
            rr = rr + sl[0].start
            cc = cc + sl[1].start
            cr, cc_ = rr.mean(), cc.mean()
            i = int(np.argmin((rr - cr) ** 2 + (cc - cc_) ** 2))
            gr, gc = int(rr[i]), int(cc[i])
            gain = float(gain_map[gr, gc])
            dist = float(f.dist[gr, gc])
            gxy = om.frame.cell_to_world(np.array([[gr + r0, gc + c0]]))[0]
            turn = abs(
                float(
                    wrap_angle(math.atan2(gxy[1] - ctx.pose[1], gxy[0] - ctx.pose[0]) - ctx.pose[2])
                )
            )
            cost = dist * res + self.turn_weight * turn  # metres
            if self.score is FrontierScore.NEAREST:
                score = -cost
            elif self.score is FrontierScore.LARGEST:
                score = gain + rr.size
            else:
                score = (gain + rr.size) / (cost + self.distance_offset)
            if ctx.current_goal is not None and self.persistence > 0:
                near = (rr + r0 - ctx.current_goal[0]) ** 2 + (cc + c0 - ctx.current_goal[1]) ** 2
                if float(near.min()) * res**2 <= 0.25:
                    score = score + abs(score) * self.persistence
            out.append(Frontier((gr + r0, gc + c0), int(rr.size), gain, dist, score))
        out.sort(key=lambda fr: -fr.score)
        return out

    def select_goal(self, ctx: GlobalContext) -> Cell | None:
        """The best frontier's goal cell, or None when no reachable frontier is left."""
        fronts = self.frontiers(ctx)
        return fronts[0].goal if fronts else None


class RandomGoalPolicy:
    """Baseline global policy: a uniformly random reachable known-free cell at least
    ``min_goal_distance`` metres away (geodesic)."""

    def __init__(self, min_goal_distance: float = 1.0) -> None:
        self.min_goal_distance = min_goal_distance

    def select_goal(self, ctx: GlobalContext) -> Cell | None:
        f = ctx.field
        r0, c0 = f.origin
        h, w = f.dist.shape
        res = ctx.occupancy.frame.resolution
        ok = ctx.occupancy.free[r0 : r0 + h, c0 : c0 + w] & np.isfinite(f.dist) & ~f.blocked
        ok &= f.dist * res >= self.min_goal_distance
        ok &= ~ctx.excluded[r0 : r0 + h, c0 : c0 + w]
        rr, cc = np.nonzero(ok)
        if rr.size == 0:
            return None
        i = int(ctx.rng.integers(rr.size))
        return int(rr[i]) + r0, int(cc[i]) + c0


# ------------------------------------------------------------------------------- registry
GlobalPolicyFactory = Callable[..., GlobalPolicy]
_REGISTRY: dict[str, GlobalPolicyFactory] = {
    "frontier": FrontierPolicy,
    "random-goal": RandomGoalPolicy,
}


def register_global_policy(name: str, factory: GlobalPolicyFactory) -> None:
    """Register a global policy factory under ``name`` (lower-case); ExploreError if taken."""
    key = name.strip().lower()
    if not key or key in _REGISTRY:
        raise ExploreError(f"global policy name {name!r} is empty or already registered")
    _REGISTRY[key] = factory


def global_policy_names() -> tuple[str, ...]:
    """Registered global policy names."""
    return tuple(sorted(_REGISTRY))


def make_global_policy(name: str, **kwargs: Any) -> GlobalPolicy:
    """Build a registered global policy by name with keyword arguments."""
    key = name.strip().lower()
    if key not in _REGISTRY:
        raise ExploreError(f"unknown global policy {name!r}; registered: {global_policy_names()}")
    policy = _REGISTRY[key](**kwargs)
    if not isinstance(policy, GlobalPolicy):
        raise ExploreError(f"factory for {name!r} did not return a GlobalPolicy")
    return policy
