"""Baseline exploration agents with the explorer's interface (``reset(pose)``, ``act(obs,
pose)``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from semreg.errors import ExploreError
from semreg.sim.actions import Action


class RandomWalk:
    """Random walk: forward, with a random turn sequence of 1..``max_turns`` turns to a random
    side with probability ``turn_prob`` per step and after every collision.

    Args:
        turn_prob: probability of starting a random turn sequence at a step.
        max_turns: longest turn sequence (turns of 10°).
        max_steps: episode length bound; act() raises after it.
        seed: random seed.
    """

    def __init__(
        self, turn_prob: float = 0.1, max_turns: int = 18, max_steps: int = 1000, seed: int = 0
    ) -> None:
        if not 0.0 <= turn_prob <= 1.0 or max_turns < 1 or max_steps < 1:
            raise ExploreError("turn_prob in [0, 1], max_turns >= 1, max_steps >= 1 required")
        self.turn_prob = turn_prob
        self.max_turns = max_turns
        self.max_steps = max_steps
        self.seed = seed
        self.reset(np.zeros(3))

    def reset(self, pose: ArrayLike) -> None:
        """Start an episode (the pose is not used)."""
        _ = pose
        self.rng = np.random.default_rng(self.seed)
        self.steps = 0
        self._queue: list[Action] = []

    @property
    def done(self) -> bool:
        return self.steps >= self.max_steps

    def act(self, obs: dict[str, Any], pose_estimate: ArrayLike) -> Action:
        """Next action; uses only ``obs['collided']``."""
        _ = pose_estimate
        if self.steps >= self.max_steps:
            raise ExploreError(f"episode length bound reached ({self.max_steps} steps)")
        self.steps += 1
        if not self._queue and (
            bool(obs.get("collided", False)) or self.rng.random() < self.turn_prob
        ):
            side = Action.LEFT if self.rng.random() < 0.5 else Action.RIGHT
            self._queue = [side] * int(self.rng.integers(1, self.max_turns + 1))
        if self._queue:
            return self._queue.pop()
        return Action.FORWARD
