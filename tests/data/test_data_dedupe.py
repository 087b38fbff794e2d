"""The seed's revisit rule on synthetic trajectories."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from semreg.data.extract import Deduper, collect_items, make_extract_config
from semreg.explore.gridworld import two_room_world
from semreg.geometry import Intrinsics, wrap_angle


def _reference_new(poses: np.ndarray, dist: float, ang: float) -> list[bool]:
    """O(n²) statement of the rule: new unless some earlier pose is within both tolerances."""
    out = []
    for i, p in enumerate(poses):
        new = True
        for q in poses[:i]:
            if math.hypot(*(p[:2] - q[:2])) <= dist and abs(float(wrap_angle(p[2] - q[2]))) <= ang:
                new = False
        out.append(new)
    return out


def test_exact_revisits_are_dropped_and_turns_kept() -> None:
    d = Deduper(0.1, 0.1)
    p0 = np.array([1.0, 2.0, 3.1])
    assert d.is_new(p0)
    assert not d.is_new(p0)  # same pose
    assert not d.is_new(p0 + np.array([0.05, -0.05, 0.0]))  # within 0.1 m
    assert not d.is_new([1.0, 2.0, 3.1 - 2 * math.pi])  # same heading, wrapped
    assert d.is_new(p0 + np.array([0.0, 0.0, math.radians(10)]))  # one 10° turn: new view
    assert d.is_new(p0 + np.array([0.25, 0.0, 0.0]))  # one forward step: new place


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_revisiting_trajectory_matches_rule(seed: int) -> None:
    rng = np.random.default_rng(seed)
    base = np.stack([rng.uniform(0, 2, 30), rng.uniform(0, 2, 30), rng.uniform(-3, 3, 30)], 1)
    # revisit a third of the poses with small perturbations (some inside, some outside)
    idx = rng.integers(0, 30, 20)
    revisit = base[idx] + rng.normal(0, [0.06, 0.06, 0.08], (20, 3))
    poses = np.concatenate([base, revisit])
    poses[:, 2] = wrap_angle(poses[:, 2])
    d = Deduper(0.1, 0.1)
    got = [d.is_new(p) for p in poses]
    assert got == _reference_new(poses, 0.1, 0.1)
    assert 0 < sum(got) < len(poses)


class _ScriptedEnv:
    """Replays a fixed pose sequence whatever the action (depth from a grid world)."""

    def __init__(self, poses: np.ndarray) -> None:
        self.world = two_room_world(intrinsics=Intrinsics.from_hfov(32))
        self.poses = poses
        self.i = 0

    def _obs(self) -> dict[str, Any]:
        p = self.poses[min(self.i, len(self.poses) - 1)]
        depth = self.world.render_depth(p)
        return {
            "rgb": np.zeros((32, 32, 3), np.uint8),
            "depth": depth[..., None],
            "pose": p.copy(),
            "collided": False,
        }

    def reset(self, start_pose: Any = None) -> dict[str, Any]:
        self.i = 0
        return self._obs()

    def step(self, action: Any) -> dict[str, Any]:
        self.i += 1
        return self._obs()


def test_extraction_stores_exactly_the_new_poses() -> None:
    rng = np.random.default_rng(3)
    base = np.stack([rng.uniform(-3, -1, 15), rng.uniform(-1, 1, 15), rng.uniform(-3, 3, 15)], 1)
    poses = np.concatenate([base, base[::2] + np.array([0.02, 0.0, 0.03]), base[1::3]])
    env = _ScriptedEnv(poses)
    cfg = make_extract_config(image_size=32, steps_per_house=len(poses) - 1)
    items = collect_items(env.world, env, env.world.intrinsics, cfg, seed=0)
    new = _reference_new(poses, 0.1, 0.1)
    expected_steps = [i for i, n in enumerate(new) if n]
    # items carry their step; unlabelled views (no visible labelled cell) are the only others
    assert set(items.arrays["step"].tolist()) <= set(expected_steps)
    assert items.count + items.unlabelled == len(expected_steps)
    assert items.duplicates == len(poses) - len(expected_steps)
    assert np.allclose(items.arrays["pose"], poses[items.arrays["step"]])
