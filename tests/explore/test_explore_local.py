"""Local goal sampling and the local policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from semreg.errors import ExploreError
from semreg.explore import LocalPolicy, sample_local_goal
from semreg.sim.actions import Action


def test_local_goal_lies_on_path_within_lookahead_and_ahead() -> None:
    t = np.linspace(0, 3, 61)
    path = np.stack([t, 0.5 * np.sin(t)], axis=1)
    for i in (0, 10, 30, 55):
        pos = path[i] + np.array([0.0, 0.02])
        j, goal = sample_local_goal(path, pos, 0.25)
        assert j > i
        assert np.allclose(goal, path[j])
        if j + 1 < len(path):
            assert np.hypot(*(goal - pos)) <= 0.25 or j == i + 1


def test_local_goal_rejects_empty_path() -> None:
    with pytest.raises(ExploreError):
        sample_local_goal(np.zeros((0, 2)), np.zeros(2), 0.25)


@pytest.mark.parametrize("angle", [-2.0, -0.5, 0.0, 0.4, 2.5])
def test_local_policy_turns_toward_goal(angle: float) -> None:
    pol = LocalPolicy(turn_tolerance=math.radians(7.5))
    pose = np.array([1.0, 2.0, 0.3])
    goal = pose[:2] + np.array([math.cos(0.3 + angle), math.sin(0.3 + angle)])
    a = pol.act(pose, goal)
    if abs(angle) <= math.radians(7.5):
        assert a is Action.FORWARD
    else:
        assert a is (Action.LEFT if angle > 0 else Action.RIGHT)


def test_backoff_is_a_bounded_turn_sequence() -> None:
    pol = LocalPolicy(backoff_turns=(3, 5), rng=np.random.default_rng(1))
    pol.start_backoff()
    acts = []
    while pol.recovering:
        acts.append(pol.act(np.zeros(3), np.array([1.0, 0.0])))
    assert 3 <= len(acts) <= 5
    assert len(set(acts)) == 1 and acts[0] in (Action.LEFT, Action.RIGHT)
