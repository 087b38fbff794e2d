"""End to end: the explorer in grid worlds (reaches a goal, beats random walk, bounded)."""

from __future__ import annotations

import numpy as np
import pytest

from semreg.errors import ExploreError
from semreg.explore import Explorer, ExplorerConfig, GlobalContext, RandomWalk
from semreg.explore.coverage import CoverageTracker
from semreg.explore.gridworld import GridWorld, rooms_grid_world, two_room_world
from semreg.geometry import Intrinsics


class FixedGoal:
    """Global policy that always returns one world point's cell."""

    def __init__(self, xy: tuple[float, float]) -> None:
        self.xy = xy

    def select_goal(self, ctx: GlobalContext) -> tuple[int, int] | None:
        return ctx.occupancy.cell_of(self.xy)


def _run(world: GridWorld, agent: Explorer | RandomWalk, start: np.ndarray, steps: int) -> float:
    obs = world.reset(start)
    agent.reset(obs["pose"])
    cov = CoverageTracker(world.frame, world.navigable_grid, world.intrinsics, stride=1)
    cov.update(obs["depth"], obs["pose"])
    for _ in range(steps):
        if agent.done:
            break
        # the explorer sees depth and the bump flag only; the pose is passed separately
        a = agent.act({"depth": obs["depth"], "collided": obs["collided"]}, obs["pose"])
        obs = world.step(a)
        cov.update(obs["depth"], obs["pose"])
    return cov.fraction


@pytest.mark.parametrize("seed", [0, 1])
def test_reaches_goal_in_other_room(seed: int) -> None:
    world = two_room_world(intrinsics=Intrinsics.from_hfov(48))
    rng = np.random.default_rng(seed)
    start = np.array([-3.0 + rng.uniform(-0.3, 0.3), rng.uniform(-1.0, 1.0), rng.uniform(-3, 3)])
    goal = (3.0, float(rng.uniform(-1.0, 1.0)))
    ex = Explorer(
        ExplorerConfig(max_steps=300), world.intrinsics, seed=seed, global_policy=FixedGoal(goal)
    )
    obs = world.reset(start)
    ex.reset(obs["pose"])
    for _ in range(300):
        obs = world.step(ex.act(obs, obs["pose"]))
        if np.hypot(obs["pose"][0] - goal[0], obs["pose"][1] - goal[1]) < 0.35:
            break
    assert np.hypot(obs["pose"][0] - goal[0], obs["pose"][1] - goal[1]) < 0.35


def test_explorer_covers_more_than_random_walk() -> None:
    ours, rand = [], []
    for seed in range(3):
        world = rooms_grid_world(seed, intrinsics=Intrinsics.from_hfov(48))
        start = world.sample_navigable_pose(np.random.default_rng(seed))
        ours.append(
            _run(
                world,
                Explorer(ExplorerConfig(max_steps=300), world.intrinsics, seed=seed),
                start,
                300,
            )
        )
        rand.append(_run(world, RandomWalk(max_steps=300, seed=seed), start, 300))
    assert np.mean(ours) > np.mean(rand) + 0.15


def test_episode_is_bounded_and_needs_reset() -> None:
    world = two_room_world(intrinsics=Intrinsics.from_hfov(32))
    ex = Explorer(ExplorerConfig(max_steps=5), world.intrinsics)
    obs = world.reset([-2.0, 0.0, 0.0])
    with pytest.raises(ExploreError):
        ex.act(obs, obs["pose"])
    ex.reset(obs["pose"])
    for _ in range(5):
        obs = world.step(ex.act(obs, obs["pose"]))
    assert ex.done
    with pytest.raises(ExploreError):
        ex.act(obs, obs["pose"])


def test_collision_is_recovered_from() -> None:
    """An obstacle the camera cannot see (too low: below the obstacle band) blocks the way; the
    bump flag marks it and the explorer turns away instead of pushing forever."""
    world = two_room_world(intrinsics=Intrinsics.from_hfov(32))
    ex = Explorer(
        ExplorerConfig(max_steps=200),
        world.intrinsics,
        seed=0,
        global_policy=FixedGoal((-0.6, 0.0)),
    )
    obs = world.reset([-3.0, 0.0, 0.0])
    ex.reset(obs["pose"])
    # an invisible block across the way: navigability only (the camera sees through it)
    (r0, c), (r1, _) = world.frame.world_to_cell([[-2.4, 0.6], [-2.4, -0.6]])
    world.navigable_grid[r0 : r1 + 1, c - 2 : c + 3] = False
    collisions = 0
    reached = False
    for _ in range(200):
        obs = world.step(ex.act(obs, obs["pose"]))
        collisions += bool(obs["collided"])
        if np.hypot(obs["pose"][0] + 0.6, obs["pose"][1]) < 0.35:
            reached = True
            break
    assert ex.n_collisions >= 1
    assert collisions < 40  # never pushes into the block forever
    assert reached


class _Watched(dict):
    """An observation dict that records every key the explorer reads."""

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)
        self.read: set[str] = set()

    def __getitem__(self, key: str) -> object:
        self.read.add(key)
        return super().__getitem__(key)

    def get(self, key: str, default: object = None) -> object:
        self.read.add(key)
        return super().get(key, default)

    def __contains__(self, key: object) -> bool:
        self.read.add(str(key))
        return super().__contains__(key)


def test_explorer_reads_only_depth_and_bump_flag() -> None:
    """Given the full simulator observation (with ground-truth pose and labels), the explorer
    touches only what a robot has: depth and the bump flag (the pose comes separately)."""
    world = two_room_world(intrinsics=Intrinsics.from_hfov(32))
    ex = Explorer(ExplorerConfig(max_steps=40), world.intrinsics, seed=0)
    obs = world.reset([-2.0, 0.0, 0.0])
    ex.reset(obs["pose"])
    read: set[str] = set()
    for _ in range(40):
        watched = _Watched(obs)
        action = ex.act(watched, np.asarray(obs["pose"]) + 0.0)
        read |= watched.read
        obs = world.step(action)
    assert "pose" in obs  # the ground truth was there to be read ...
    assert read <= {"depth", "collided"}  # ... and was not
    assert "depth" in read
