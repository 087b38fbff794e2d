"""The hierarchical explorer: occupancy mapping, global policy, planner, local goal, local policy.

:class:`Explorer` only calls the stages in order. It consumes what a real robot has: the depth
image, the ``collided`` flag of the last action (a bump sensor; optional), the camera intrinsics
and a pose estimate supplied by the caller. It never reads simulator ground truth.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from semreg.errors import ConfigError, ExploreError
from semreg.explore.frontier import (
    Cell,
    GlobalContext,
    GlobalPolicy,
    RegionUncertainty,
    make_global_policy,
)
from semreg.explore.local import LocalPolicy, sample_local_goal
from semreg.explore.occupancy import OccupancyMap, check_depth
from semreg.explore.planner import GridPlanner, PlanField
from semreg.geometry import GridFrame, Intrinsics, as_pose
from semreg.sim.actions import TURN_STEP_RAD, Action

log = logging.getLogger(__name__)

#: Behaviour version of the explorer; datasets record it (their items depend on the route).
EXPLORER_VERSION = "2"


class MapSection(BaseModel):
    """The explorer's occupancy map."""

    model_config = ConfigDict(extra="forbid")
    size: int = Field(default=801, ge=11, description="cells per side, centred on the start pose")
    resolution: float = Field(default=0.05, gt=0, description="metres per cell")
    obstacle_height: tuple[float, float] = (0.10, 1.50)
    max_range: float = Field(
        default=5.0, gt=0, le=10.0, description="metres used of each depth ray"
    )
    depth_stride: int = Field(default=4, ge=1, description="pixel subsampling of the depth image")
    reject_isolated: bool = Field(
        default=True,
        description="drop obstacle samples no neighbouring sample supports (jittered blocks "
        "of Redwood-style depth; occupancy.isolated_obstacles)",
    )


class PlannerSection(BaseModel):
    """Shortest paths on the occupancy map."""

    model_config = ConfigDict(extra="forbid")
    agent_radius: float = Field(default=0.18, ge=0, description="metres; obstacle inflation")
    unknown_cost: float = Field(default=2.0, ge=0, description="extra cost factor of unknown cells")
    wall_cost: float = Field(default=1.0, ge=0, description="extra cost factor next to obstacles")


class GlobalSection(BaseModel):
    """Long-term goal selection."""

    model_config = ConfigDict(extra="forbid")
    policy: str = Field(default="frontier", description="registered global policy name")
    params: dict[str, Any] = Field(default_factory=dict, description="policy keyword arguments")
    interval: int = Field(default=25, ge=1, description="η: steps between goal selections")
    goal_radius: float = Field(default=0.3, gt=0, description="metres; the goal counts as reached")
    exclude_radius: float = Field(
        default=0.5, ge=0, description="metres blacklisted around bad goals"
    )
    min_unknown_cells: int = Field(
        default=10,
        ge=1,
        description="a goal with fewer unknown cells within exclude_radius is abandoned",
    )


class LocalSection(BaseModel):
    """Local goal and local policy."""

    model_config = ConfigDict(extra="forbid")
    lookahead: float = Field(
        default=0.5, gt=0, description="metres; local goal distance on the path"
    )
    reach_radius: float = Field(default=0.15, gt=0, description="metres; the local goal is reached")
    closed_loop: bool = Field(
        default=True,
        description="re-sample the local goal from the pose estimate at every step and re-plan "
        "when the estimate leaves the path by more than max_deviation",
    )
    max_deviation: float = Field(
        default=0.3, gt=0, description="metres off the path that trigger a re-plan (closed loop)"
    )
    escape_forwards: int = Field(
        default=2, ge=0, description="forward steps of the stuck escape after its turn"
    )
    turn_tolerance_deg: float = Field(
        default=12.0,
        gt=0,
        le=90,
        description="heading error (deg) within which the agent steps forward; a noisy 10° "
        "turn lands within about ±6°, so a tolerance under 10° + 1σ makes it oscillate",
    )
    backoff_turns: tuple[int, int] = (3, 9)
    stuck_forward_steps: int = Field(
        default=4, ge=1, description="failed forwards in a row = stuck"
    )
    stuck_min_progress: float = Field(default=0.05, ge=0, description="metres per forward step")


class ExplorerConfig(BaseModel):
    """Configuration of :class:`Explorer` in sections; ``max_steps`` bounds the episode.

    The global section is spelled ``global`` in mappings/JSON and ``global_`` in Python."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    map: MapSection = Field(default_factory=MapSection)
    planner: PlannerSection = Field(default_factory=PlannerSection)
    global_: GlobalSection = Field(default_factory=GlobalSection, alias="global")
    local: LocalSection = Field(default_factory=LocalSection)
    max_steps: int = Field(default=1000, ge=1, description="act() raises after this many steps")


def load_explorer_config(obj: ExplorerConfig | Mapping[str, Any] | None) -> ExplorerConfig:
    """An :class:`ExplorerConfig` from a config, a mapping (e.g. parsed JSON) or None
    (defaults); ConfigError names the bad field."""
    if obj is None:
        return ExplorerConfig()
    if isinstance(obj, ExplorerConfig):
        return obj
    try:
        return ExplorerConfig.model_validate(dict(obj))
    except (ValidationError, TypeError, ValueError) as exc:
        raise ConfigError(f"bad explorer config: {exc}") from None


@dataclass
class ExplorerStats:
    """Event counts of one episode (diagnostics: where steps go and why plans change).

    ``forward`` / ``turns``: actions returned; ``collisions``: bumps reported after a forward;
    ``stuck``: stuck detections; ``plans``: Dijkstra runs; ``goals``: global goals selected;
    ``local_goals``: local goals set; ``local_reached``: local goals reached;
    ``replans_blocked``: re-plans because the path ahead turned occupied;
    ``replans_collision``: re-plans forced by a bump or stuck;
    ``replans_deviation``: re-plans because the pose estimate left the path (closed loop);
    ``look_arounds``: full turns on the spot when no frontier was reachable.
    """

    forward: int = 0
    turns: int = 0
    collisions: int = 0
    stuck: int = 0
    plans: int = 0
    local_goals: int = 0
    goals: int = 0
    local_reached: int = 0
    replans_blocked: int = 0
    replans_collision: int = 0
    replans_deviation: int = 0
    look_arounds: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Explorer:
    """Hierarchical frontier explorer (the seed's navigation module).

    Args:
        config: :class:`ExplorerConfig`.
        intrinsics: camera intrinsics of the depth images passed to :meth:`act`.
        camera_height: metres above the floor.
        seed: random seed (back-off turns, stochastic global policies).
        global_policy: an explicit :class:`GlobalPolicy` (overrides ``config.global_.policy``).

    Usage::

        ex = Explorer(ExplorerConfig(), env.intrinsics)
        ex.reset(pose0)
        action = ex.act(obs, pose_estimate)      # repeat; ex.finished when nothing is left
    """

    def __init__(
        self,
        config: ExplorerConfig | None = None,
        intrinsics: Intrinsics | None = None,
        camera_height: float = 1.25,
        seed: int = 0,
        global_policy: GlobalPolicy | None = None,
    ) -> None:
        self.config = config if config is not None else ExplorerConfig()
        self.intrinsics = intrinsics if intrinsics is not None else Intrinsics.from_hfov(224)
        if not 0.0 < camera_height < 10.0:
            raise ExploreError(f"camera_height must be in (0, 10) m, got {camera_height}")
        self.camera_height = float(camera_height)
        self.seed = int(seed)
        cfg = self.config
        self.global_policy: GlobalPolicy = (
            global_policy
            if global_policy is not None
            else make_global_policy(cfg.global_.policy, **cfg.global_.params)
        )
        self.planner = GridPlanner(
            resolution=cfg.map.resolution,
            agent_radius=cfg.planner.agent_radius,
            unknown_cost=cfg.planner.unknown_cost,
            wall_cost=cfg.planner.wall_cost,
        )
        self._reset_state(np.zeros(3))
        self._started = False

    # ------------------------------------------------------------------------------ state
    def _reset_state(self, pose: NDArray[np.float64]) -> None:
        cfg = self.config
        self.rng = np.random.default_rng(self.seed)
        self.occupancy_map = OccupancyMap(
            size=cfg.map.size,
            resolution=cfg.map.resolution,
            center=(float(pose[0]), float(pose[1])),
            obstacle_height=cfg.map.obstacle_height,
            max_range=cfg.map.max_range,
        )
        self.local_policy = LocalPolicy(
            turn_tolerance=math.radians(cfg.local.turn_tolerance_deg),
            backoff_turns=cfg.local.backoff_turns,
            rng=self.rng,
        )
        self.excluded = np.zeros(self.occupancy_map.frame.shape, dtype=bool)
        self.goal: Cell | None = None
        self.path: NDArray[np.float64] | None = None  # (N, 2) world points
        self.local_goal: NDArray[np.float64] | None = None
        self.field: PlanField | None = None
        self.steps = 0
        self.finished = False
        self.n_plans = 0
        self.n_goals = 0
        self.n_collisions = 0
        self.stats = ExplorerStats()
        self._since_goal = 0
        self._last_action: Action | None = None
        self._last_pose: NDArray[np.float64] | None = None
        self._bad_forwards = 0
        self._region_uncertainty: RegionUncertainty | None = None
        self._forward_history: deque[float] = deque(maxlen=cfg.local.stuck_forward_steps)
        self._looked_around = False
        self._persist_goal: Cell | None = None

    def reset(self, pose: ArrayLike) -> None:
        """Start a new episode at ``pose`` (x, y, θ) world (the caller's estimate); the map is
        centred on it."""
        p = as_pose(pose)
        if p.shape != (3,):
            raise ExploreError(f"pose must have shape (3,), got {p.shape}")
        self._reset_state(p)
        self._started = True

    def set_region_uncertainty(self, values: ArrayLike | None, frame: GridFrame | None) -> None:
        """Give region-aware global policies an (H, W) region uncertainty in [0, 1] on
        ``frame`` (e.g. the global region map's normalised entropy); None clears it."""
        if values is None or frame is None:
            self._region_uncertainty = None
            return
        self._region_uncertainty = RegionUncertainty(np.asarray(values, np.float32), frame)

    @property
    def done(self) -> bool:
        """True when the episode is over: step budget spent or nothing left to explore."""
        return self.finished or self.steps >= self.config.max_steps

    # ------------------------------------------------------------------------------- step
    def act(self, obs: dict[str, Any], pose_estimate: ArrayLike) -> Action:
        """Update the map with ``obs`` taken at ``pose_estimate`` and return the next action.

        Args:
            obs: observation dict; uses ``depth`` ((H, W, 1) float32 metres, 0 = no return) and,
                if present, ``collided`` (bool, the last action was blocked).
            pose_estimate: (3,) the caller's pose estimate (x, y, θ) in the world frame.

        Raises:
            ExploreError: before :meth:`reset`, after ``max_steps``, or on malformed input.
        """
        if not self._started:
            raise ExploreError("call reset(pose) before act()")
        if self.steps >= self.config.max_steps:
            raise ExploreError(f"episode length bound reached ({self.config.max_steps} steps)")
        if "depth" not in obs:
            raise ExploreError("observation lacks 'depth'")
        depth = check_depth(obs["depth"], self.intrinsics)
        pose = as_pose(pose_estimate)
        if pose.shape != (3,):
            raise ExploreError(f"pose_estimate must have shape (3,), got {pose.shape}")
        collided = bool(obs.get("collided", False))
        cfg = self.config
        om = self.occupancy_map

        # 1. mapping
        om.integrate_depth(
            depth,
            self.intrinsics,
            pose,
            self.camera_height,
            cfg.map.depth_stride,
            cfg.map.reject_isolated,
        )
        om.mark_free_disk(pose[:2], 0.5 * cfg.planner.agent_radius)
        force_replan = False
        # 2. collision / stuck handling
        if self._last_action is Action.FORWARD and self._last_pose is not None:
            moved = float(np.hypot(*(pose[:2] - self._last_pose[:2])))
            self._forward_history.append(moved)
            if collided:
                self.n_collisions += 1
                self.stats.collisions += 1
                ahead = pose[:2] + (cfg.planner.agent_radius + 0.05) * np.array(
                    [math.cos(pose[2]), math.sin(pose[2])]
                )
                om.mark_occupied_disk(ahead, 0.05)
                # Never repeat the blocked motion: the same forward from here is refused, and
                # the re-plan (which now sees the bump mark) leads around it.
                self.local_policy.block_forward(pose)
                force_replan = True
            if len(self._forward_history) == self._forward_history.maxlen and all(
                m < cfg.local.stuck_min_progress for m in self._forward_history
            ):
                log.debug("stuck at %s; excluding goal %s", pose, self.goal)
                self.stats.stuck += 1
                self._exclude_goal()
                self._forward_history.clear()
                self._escape(pose)
                force_replan = True
        # 3. global goal / plan / local goal
        self._since_goal += 1
        if not self.local_policy.recovering:
            self._update_plan(pose, force_replan)
        if force_replan:
            self.stats.replans_collision += 1
        action = self.local_policy.act(pose, self.local_goal)
        if action is Action.FORWARD:
            self.stats.forward += 1
        else:
            self.stats.turns += 1
        self._last_action = action
        self._last_pose = pose.copy()
        self.steps += 1
        return action

    # ----------------------------------------------------------------------------- stages
    def _escape(self, pose: NDArray[np.float64]) -> None:
        """Stuck escape: turn to the most open bearing (longest obstacle-free ray, 1.5 m at
        most, none within 30° of the heading that got stuck) and step forward."""
        om = self.occupancy_map
        occ = om.occupied
        res = om.frame.resolution
        t = np.arange(1, math.ceil(1.5 / res) + 1) * res  # (S,) metres along each ray
        turns = np.arange(-18, 18)  # 10° turns; negative = right
        bearing = pose[2] + turns * TURN_STEP_RAD
        xy = (
            pose[None, None, :2]
            + t[None, :, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=-1)[:, None, :]
        )
        rc = om.frame.world_to_cell(xy.reshape(-1, 2))
        inside = om.frame.contains(rc)
        flat = np.ones(len(rc), dtype=bool)  # outside the map counts as blocked
        flat[inside] = occ[rc[inside, 0], rc[inside, 1]]
        hit = flat.reshape(len(turns), len(t))
        free_len = np.where(hit.any(axis=1), np.argmax(hit, axis=1), len(t)).astype(float)
        free_len[np.abs(turns) < 3] = -1.0  # not back into what got stuck
        free_len += 1e-3 * self.rng.random(len(turns))  # ties broken at random
        k = int(turns[int(np.argmax(free_len))])
        side = Action.LEFT if k > 0 else Action.RIGHT
        self.local_policy.start_escape(abs(k), side, self.config.local.escape_forwards)

    def _exclude_goal(self) -> None:
        if self.goal is None:
            return
        om = self.occupancy_map
        k = math.ceil(self.config.global_.exclude_radius / om.frame.resolution)
        r, c = self.goal
        rr, cc = np.mgrid[-k : k + 1, -k : k + 1]
        m = rr**2 + cc**2 <= k * k
        rr, cc = rr[m] + r, cc[m] + c
        ok = (rr >= 0) & (rr < om.frame.rows) & (cc >= 0) & (cc < om.frame.cols)
        self.excluded[rr[ok], cc[ok]] = True
        self.goal = None

    def _goal_needs_change(self, pose: NDArray[np.float64]) -> bool:
        self._persist_goal = None
        if self.goal is None:
            return True
        if self._since_goal >= self.config.global_.interval:
            self._persist_goal = self.goal  # periodic re-selection: the old goal may win again
            return True
        om = self.occupancy_map
        gxy = om.frame.cell_to_world(np.array([self.goal]))[0]
        if float(np.hypot(*(gxy - pose[:2]))) <= self.config.global_.goal_radius:
            return True
        # The goal's neighbourhood has been seen: nothing left to gain there.
        r, c = self.goal
        k = max(1, round(self.config.global_.exclude_radius / om.frame.resolution))
        window = om.unknown[max(0, r - k) : r + k + 1, max(0, c - k) : c + k + 1]
        return int(window.sum()) < self.config.global_.min_unknown_cells

    def _plan_field(self, pose: NDArray[np.float64], include: Cell | None = None) -> PlanField:
        om = self.occupancy_map
        start = om.cell_of(pose[:2])
        r0, r1, c0, c1 = om.observed_bbox()
        if include is not None:
            r0, r1 = min(r0, include[0]), max(r1, include[0] + 1)
            c0, c1 = min(c0, include[1]), max(c1, include[1] + 1)
        self.n_plans += 1
        self.stats.plans += 1
        return self.planner.plan(om.occupied, om.unknown, start, bbox=(r0, r1, c0, c1))

    def _set_path(self, field: PlanField, goal: Cell) -> bool:
        try:
            cells = field.path_to(goal)
        except ExploreError:
            return False
        self.path = self.occupancy_map.frame.cell_to_world(cells)
        return True

    def _path_blocked(self, pose: NDArray[np.float64]) -> bool:
        """True if the local goal, or the next stretch of the path (2 m from the path point
        nearest the agent), is now occupied."""
        if self.path is None or self.local_goal is None:
            return True
        om = self.occupancy_map
        i0 = int(np.argmin(np.hypot(*(self.path - pose[:2]).T)))
        pts = self.path[i0 : i0 + 40]
        rc = om.frame.world_to_cell(pts)
        rc = rc[om.frame.contains(rc)]
        k = math.ceil(self.config.planner.agent_radius / om.frame.resolution)
        occ = om.occupied
        for r, c in rc[:: max(1, k // 2)]:
            win = occ[max(0, r - k) : r + k + 1, max(0, c - k) : c + k + 1]
            if win.any():
                rr, cc = np.nonzero(win)
                rr = rr + max(0, r - k) - r
                cc = cc + max(0, c - k) - c
                if np.any(rr**2 + cc**2 <= k * k):
                    return True
        return False

    def _update_plan(self, pose: NDArray[np.float64], force_replan: bool) -> None:
        cfg = self.config
        new_goal = self._goal_needs_change(pose)
        replan = force_replan or new_goal or self.path is None
        if not replan:
            assert self.local_goal is not None
            reached = float(np.hypot(*(self.local_goal - pose[:2]))) <= cfg.local.reach_radius
            if self._path_blocked(pose):
                self.stats.replans_blocked += 1
                replan = True
            elif cfg.local.closed_loop:
                assert self.path is not None
                deviation = float(np.min(np.hypot(*(self.path - pose[:2]).T)))
                if deviation > cfg.local.max_deviation:
                    self.stats.replans_deviation += 1
                    replan = True
                else:
                    self.stats.local_reached += int(reached)
                    self._resample_local_goal(pose)
                    return
            elif reached:
                self.stats.local_reached += 1
                self._resample_local_goal(pose)
                return
            else:
                return
        field = self._plan_field(pose)
        self.field = field
        for _ in range(8):
            if new_goal or self.goal is None:
                ctx = GlobalContext(
                    occupancy=self.occupancy_map,
                    field=field,
                    pose=pose,
                    excluded=self.excluded,
                    region_uncertainty=self._region_uncertainty,
                    rng=self.rng,
                    current_goal=self._persist_goal,
                )
                goal = self.global_policy.select_goal(ctx)
                if goal is None:
                    self.goal = self.path = self.local_goal = None
                    if self._looked_around:
                        self.finished = True
                    else:
                        # Nothing reachable to explore yet: look around once before giving up.
                        self._looked_around = True
                        self.stats.look_arounds += 1
                        self.local_policy.start_look_around(round(2 * math.pi / TURN_STEP_RAD))
                    return
                self._looked_around = False
                self.goal = (int(goal[0]), int(goal[1]))
                self.n_goals += 1
                self.stats.goals += 1
                self._since_goal = 0
            assert self.goal is not None
            if not field.contains(self.goal):
                field = self.field = self._plan_field(pose, include=self.goal)
            if self._set_path(field, self.goal):
                self._resample_local_goal(pose)
                return
            self._exclude_goal()
            new_goal = True
        self.goal = self.path = self.local_goal = None

    def _resample_local_goal(self, pose: NDArray[np.float64]) -> None:
        assert self.path is not None
        self.stats.local_goals += 1
        j, goal = sample_local_goal(self.path, pose[:2], self.config.local.lookahead)
        if self.config.local.closed_loop:
            # A lookahead longer than one step cuts corners: pull the local goal back along
            # the path until the straight line to it keeps the agent radius off obstacles.
            i0 = int(np.argmin(np.hypot(*(self.path - pose[:2]).T)))
            while j > i0 + 1 and not self._segment_clear(pose[:2], self.path[j]):
                j -= 1
            goal = self.path[j].copy()
        self.local_goal = goal

    def _segment_clear(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
        """True if no occupied cell lies within the agent radius of the segment a → b (world
        metres), ignoring its first agent radius (the agent may already stand close to a
        wall; leaving is always allowed)."""
        om = self.occupancy_map
        res = om.frame.resolution
        radius = self.config.planner.agent_radius
        length = float(np.hypot(*(b - a)))
        if length <= radius:
            return True
        s = np.arange(radius, length + 1e-9, 0.5 * res) / length
        pts = a[None, :] + s[:, None] * (b - a)[None, :]
        rc = om.frame.world_to_cell(pts)
        k = math.ceil(radius / res)
        r0, c0 = rc.min(axis=0) - k
        r1, c1 = rc.max(axis=0) + k + 1
        r0, c0 = max(0, int(r0)), max(0, int(c0))
        # the occupied test on the window only (om.occupied builds the whole map's mask)
        win = om.observed[r0 : int(r1), c0 : int(c1)] & (
            om.log_odds[r0 : int(r1), c0 : int(c1)] > om.occupied_threshold
        )
        if not win.any():
            return True
        orr, occ_c = np.nonzero(win)
        d2 = (rc[:, None, 0] - (orr[None, :] + r0)) ** 2 + (
            rc[:, None, 1] - (occ_c[None, :] + c0)
        ) ** 2
        return bool(d2.min() * res * res > radius * radius)
