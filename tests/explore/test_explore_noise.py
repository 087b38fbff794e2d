"""The explorer under actuation and depth noise: reaching a goal, escaping when stuck, not
repeating a blocked motion, doorways kept open under Redwood depth, coverage against clean."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from semreg.explore import Explorer, ExplorerConfig, GlobalContext, LocalPolicy, RandomWalk
from semreg.explore.coverage import CoverageTracker
from semreg.explore.gridworld import GridWorld, rooms_grid_world, two_room_world
from semreg.explore.occupancy import OccupancyMap
from semreg.explore.planner import GridPlanner
from semreg.geometry import Intrinsics, se2_compose, wrap_angle
from semreg.sim.actions import Action
from semreg.sim.noise_image import RedwoodDepthNoise


class FixedGoal:
    """Global policy that always returns one world point's cell."""

    def __init__(self, xy: tuple[float, float]) -> None:
        self.xy = xy

    def select_goal(self, ctx: GlobalContext) -> tuple[int, int] | None:
        return ctx.occupancy.cell_of(self.xy)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reaches_goal_in_other_room_under_actuation_noise(seed: int) -> None:
    """LoCoBot actuation (σ 7 cm sideways and 3.6° per forward, 6° per turn, turns that also
    translate): the closed-loop explorer still crosses the door to a goal 6 m away within
    250 steps (about 3x the 24 forwards + turns the straight route needs)."""
    world = two_room_world(
        intrinsics=Intrinsics.from_hfov(48), actuation="actuation_only", seed=seed
    )
    rng = np.random.default_rng(seed)
    start = np.array([-3.0 + rng.uniform(-0.3, 0.3), rng.uniform(-1.0, 1.0), rng.uniform(-3, 3)])
    goal = (3.0, float(rng.uniform(-1.0, 1.0)))
    ex = Explorer(
        ExplorerConfig(max_steps=250), world.intrinsics, seed=seed, global_policy=FixedGoal(goal)
    )
    obs = world.reset(start)
    ex.reset(obs["pose"])
    commanded = obs["pose"].copy()  # where exact actuation would have put the agent
    for _ in range(250):
        action = ex.act(obs, obs["pose"])
        commanded = se2_compose(commanded, action.commanded_delta())
        obs = world.step(action)
        if np.hypot(obs["pose"][0] - goal[0], obs["pose"][1] - goal[1]) < 0.35:
            break
    assert np.hypot(obs["pose"][0] - goal[0], obs["pose"][1] - goal[1]) < 0.35
    assert np.hypot(*(commanded[:2] - obs["pose"][:2])) > 0.1  # the noise really acted


class _StickyWorld(GridWorld):
    """Forwards within 30° of the start heading do not move the agent and raise no bump flag
    (wheels spinning on a rug, glass the camera sees through): only stuck detection helps."""

    h0 = 0.0

    def step(self, action: Action | str) -> dict[str, Any]:
        a = Action.resolve(action)
        if a is Action.FORWARD and abs(float(wrap_angle(self.pose[2] - self.h0))) < np.radians(30):
            self.steps += 1
            return self._obs(a.value, False)
        return super().step(a)


def test_stuck_agent_escapes() -> None:
    base = two_room_world(intrinsics=Intrinsics.from_hfov(48))
    world = _StickyWorld(base.occupancy, base.frame, intrinsics=base.intrinsics)
    goal = (-0.8, 0.0)  # straight ahead, through the sticky heading
    ex = Explorer(
        ExplorerConfig(max_steps=120), world.intrinsics, seed=0, global_policy=FixedGoal(goal)
    )
    obs = world.reset([-3.0, 0.0, 0.0])
    ex.reset(obs["pose"])
    for _ in range(120):
        obs = world.step(ex.act({"depth": obs["depth"]}, obs["pose"]))  # no bump sensor
    assert ex.stats.stuck >= 1
    # it left the sticky spot by another route instead of pushing forward all episode
    assert np.hypot(obs["pose"][0] + 3.0, obs["pose"][1]) > 0.5
    assert ex.stats.forward < 100


def test_blocked_forward_is_not_repeated() -> None:
    """After a bump the same forward (same spot, same heading) is refused; a turn comes
    instead, toward the goal's side; once the agent has moved away the block lapses."""
    pol = LocalPolicy(rng=np.random.default_rng(0))
    pose = np.array([0.0, 0.0, 0.0])
    ahead = np.array([1.0, 0.02])
    assert pol.act(pose, ahead) is Action.FORWARD
    pol.block_forward(pose)
    assert pol.act(pose, ahead) is Action.LEFT
    assert pol.act(pose, np.array([1.0, -0.02])) is Action.RIGHT
    turned = np.array([0.0, 0.0, np.radians(40.0)])
    assert pol.act(turned, np.array([np.cos(0.7), np.sin(0.7)])) is Action.FORWARD
    assert pol.act(np.array([0.3, 0.0, 0.0]), np.array([1.3, 0.0])) is Action.FORWARD
    assert not pol.forward_blocked(pose)  # lapsed once the agent stood elsewhere


def _doorway_view() -> tuple[GridWorld, np.ndarray, np.ndarray]:
    world = two_room_world(intrinsics=Intrinsics.from_hfov(128), door=0.8)
    pose = np.array([-1.5, 0.0, 0.0])  # facing the 0.8 m door at x = 0 head-on
    return world, pose, world.render_depth(pose)


def _passable_width(om: OccupancyMap) -> float:
    """Metres of the door line (x = 0) the planner may cross: cells neither occupied nor
    within the agent radius of an occupied cell."""
    blocked = GridPlanner(resolution=om.frame.resolution).inflate(om.occupied)
    ys = np.arange(-0.6, 0.61, om.frame.resolution)
    rc = om.frame.world_to_cell(np.stack([np.zeros_like(ys), ys], axis=1))
    return float((~blocked[rc[:, 0], rc[:, 1]]).sum()) * om.frame.resolution


def _doorway_open(om: OccupancyMap) -> bool:
    """The planner finds a near-straight path from room A into room B through the door."""
    planner = GridPlanner(resolution=om.frame.resolution)
    field = planner.plan(om.occupied, om.unknown, om.cell_of([-1.5, 0.0]))
    return field.distance(om.cell_of([1.0, 0.0])) < 1.5 * 2.5 / om.frame.resolution


def _jittered_jambs(depth: np.ndarray) -> np.ndarray:
    """What Redwood's jitter does at a door: a 2 x 2 floor block seen through the opening
    next to each jamb reads the jamb's depth (the block to its side)."""
    d = depth.copy()
    mid = d.shape[0] // 2
    cols = np.flatnonzero(d[mid] > 1.6)  # columns that see through the door
    r = int(0.7 * d.shape[0]) & ~1  # a floor row, block aligned
    for edge, jamb, step in (
        (int(cols[0]), int(cols[0]) - 1, 1),
        (int(cols[-1]), int(cols[-1]) + 1, -1),
    ):
        c = (edge + 2 * step) & ~1
        d[r : r + 2, c : c + 2] = d[mid, jamb]
    return d


def test_isolated_obstacle_filter_keeps_a_doorway_open() -> None:
    world, pose, clean = _doorway_view()
    noisy = _jittered_jambs(clean)
    width = {}
    for name, depth, reject in (
        ("clean", clean, False),
        ("raw", noisy, False),
        ("filtered", noisy, True),
    ):
        om = OccupancyMap(size=201, center=(0.0, 0.0))
        om.integrate_depth(depth, world.intrinsics, pose, 1.25, stride=2, reject_isolated=reject)
        width[name] = _passable_width(om)
        assert _doorway_open(om) or name == "raw", name
    # the jittered blocks narrow the passage by phantom obstacles inside the opening ...
    assert width["raw"] < width["clean"] - 0.1, width
    # ... the filter removes them and gives back the clean passage
    assert width["filtered"] == pytest.approx(width["clean"]), width
    assert width["clean"] > 0.0


def test_doorway_stays_open_under_redwood_noise() -> None:
    """Ten views of the door with seeded Redwood noise (jitter, 2 x 2 blocks, disparity
    quantisation), each fused from three positions: the doorway is passable every time."""
    world, _, _ = _doorway_view()
    noise = RedwoodDepthNoise()
    for seed in range(10):
        rng = np.random.default_rng(seed)
        om = OccupancyMap(size=201, center=(0.0, 0.0))
        for x in (-3.0, -2.2, -1.5):
            pose = np.array([x, 0.1 * (seed % 3 - 1), 0.0])
            d = noise.apply(world.render_depth(pose), rng)
            om.integrate_depth(d, world.intrinsics, pose, 1.25, stride=2, reject_isolated=True)
        assert _doorway_open(om), seed


def _coverage(world: GridWorld, agent: Explorer | RandomWalk, steps: int, seed: int) -> float:
    start = world.sample_navigable_pose(np.random.default_rng(seed))
    obs = world.reset(start)
    agent.reset(obs["pose"])
    cov = CoverageTracker(world.frame, world.navigable_grid, world.intrinsics, stride=1)
    cov.update(obs["depth"], obs["pose"])
    for _ in range(steps):
        if agent.done:
            break
        obs = world.step(
            agent.act({"depth": obs["depth"], "collided": obs["collided"]}, obs["pose"])
        )
        cov.update(obs["depth"], obs["pose"])
    return cov.fraction


def test_coverage_under_actuation_noise_beats_random_and_stays_near_clean() -> None:
    """Three 3 x 2-room grid worlds, 200 steps, 32-pixel depth: under LoCoBot actuation noise
    the explorer keeps at least 0.75 of its clean coverage (0.82 measured) and beats a random
    walk under the same noise by 0.1 (0.15 measured)."""
    clean, noisy, rand = [], [], []
    k = Intrinsics.from_hfov(32)
    for seed in range(3):
        world = rooms_grid_world(seed, intrinsics=k)
        clean.append(
            _coverage(world, Explorer(ExplorerConfig(max_steps=200), k, seed=seed), 200, seed)
        )
        world = rooms_grid_world(seed, intrinsics=k, actuation="actuation_only")
        noisy.append(
            _coverage(world, Explorer(ExplorerConfig(max_steps=200), k, seed=seed), 200, seed)
        )
        world = rooms_grid_world(seed, intrinsics=k, actuation="actuation_only")
        rand.append(_coverage(world, RandomWalk(max_steps=200, seed=seed), 200, seed))
    assert np.mean(noisy) >= 0.75 * np.mean(clean), (clean, noisy)
    assert np.mean(noisy) > np.mean(rand) + 0.1, (noisy, rand)
