"""Local goal selection on a planned path and the local (reactive) policy.

The local goal is a path point at most ``lookahead`` metres from the agent. The explorer
re-samples it from the pose estimate at every step (closed loop: a forward step that drifted
sideways is corrected by the next step's bearing, not by chasing a point the step missed), and
re-plans when the global goal changes, when the path ahead is found occupied, or when the
estimate has left the path by more than the motion noise explains. The local policy turns
toward the local goal until the heading error is within a tolerance, then moves forward. After
a collision it never repeats the blocked motion: a forward from the same spot in the same
heading is refused and replaced by a turn (:meth:`LocalPolicy.block_forward`).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from semreg.errors import ExploreError
from semreg.geometry import wrap_angle
from semreg.sim.actions import TURN_STEP_RAD, Action


def sample_local_goal(
    path_xy: NDArray[np.float64], position: NDArray[np.float64], lookahead: float
) -> tuple[int, NDArray[np.float64]]:
    """Pick the local goal on a path.

    Args:
        path_xy: (N, 2) world points (metres) of the path, start first.
        position: (2,) agent position (world metres).
        lookahead: metres; the goal is the farthest path point, at or after the point nearest
            the agent, still within ``lookahead`` of it (Euclidean). If even the next point is
            farther, that next point is taken.

    Returns:
        (index into ``path_xy``, (2,) goal point).
    """
    if path_xy.ndim != 2 or path_xy.shape[1] != 2 or len(path_xy) == 0:
        raise ExploreError(f"path must be a non-empty (N, 2) array, got {path_xy.shape}")
    d = np.hypot(path_xy[:, 0] - position[0], path_xy[:, 1] - position[1])
    i0 = int(np.argmin(d))
    j = i0
    while j + 1 < len(path_xy) and d[j + 1] <= lookahead:
        j += 1
    if j == i0 and i0 + 1 < len(path_xy):
        j = i0 + 1
    return j, path_xy[j].copy()


class LocalPolicy:
    """Turn toward the local goal, then step forward; back-off turns after a collision.

    Args:
        turn_tolerance: radians; heading errors within it lead to ``forward``.
        backoff_turns: (min, max) number of turns of one back-off manoeuvre (inclusive).
        rng: random generator (side and length of back-off turns).
    """

    def __init__(
        self,
        turn_tolerance: float = math.radians(7.5),
        backoff_turns: tuple[int, int] = (3, 9),
        rng: np.random.Generator | None = None,
    ) -> None:
        if turn_tolerance <= 0 or backoff_turns[0] < 1 or backoff_turns[1] < backoff_turns[0]:
            raise ExploreError("turn_tolerance > 0 and 1 <= backoff_turns[0] <= [1] required")
        self.turn_tolerance = turn_tolerance
        self.backoff_turns = backoff_turns
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._queue: deque[Action] = deque()
        # (x, y, θ) of the last blocked forward, and the cone around it that stays refused.
        self._blocked: NDArray[np.float64] | None = None
        self.blocked_radius = 0.08
        self.blocked_cone = math.radians(25.0)
        self._side: Action = Action.LEFT

    def reset(self) -> None:
        self._queue.clear()
        self._blocked = None

    def block_forward(self, pose: NDArray[np.float64]) -> None:
        """Refuse forwards from (within ``blocked_radius`` of) ``pose``'s position in headings
        within ``blocked_cone`` of its heading: the motion that just bumped."""
        self._blocked = np.asarray(pose, dtype=np.float64).copy()

    def forward_blocked(self, pose: NDArray[np.float64]) -> bool:
        """True if a forward at ``pose`` would repeat the last blocked motion."""
        b = self._blocked
        if b is None:
            return False
        if math.hypot(pose[0] - b[0], pose[1] - b[1]) > self.blocked_radius:
            self._blocked = None  # the agent has moved on: the block no longer applies
            return False
        return abs(float(wrap_angle(pose[2] - b[2]))) < self.blocked_cone

    def start_escape(self, turns: int, side: Action, forwards: int) -> None:
        """Queue an escape: ``turns`` turns to ``side`` then ``forwards`` forward steps (a
        forward the block refuses is replaced by a further turn to ``side``)."""
        self._queue.clear()
        self._side = side
        self._queue.extend([side] * max(0, turns) + [Action.FORWARD] * max(0, forwards))

    @property
    def recovering(self) -> bool:
        """True while a back-off manoeuvre is being executed."""
        return bool(self._queue)

    def start_backoff(self, prefer: Action | None = None) -> None:
        """Queue a back-off turn (``prefer`` side, else random) of random length."""
        side = prefer or (Action.LEFT if self.rng.random() < 0.5 else Action.RIGHT)
        n = int(self.rng.integers(self.backoff_turns[0], self.backoff_turns[1] + 1))
        self._queue.clear()
        self._queue.extend([side] * n)

    def start_look_around(self, turns: int) -> None:
        """Queue ``turns`` left turns on the spot (a full circle is 36 turns of 10°)."""
        self._queue.clear()
        self._queue.extend([Action.LEFT] * turns)

    def act(self, pose: NDArray[np.float64], goal_xy: NDArray[np.float64] | None) -> Action:
        """Next action for an agent at ``pose`` (x, y, θ) heading to ``goal_xy`` (world m).

        Without a goal the agent turns left on the spot (looks around)."""
        if self._queue:
            a = self._queue.popleft()
            if a is Action.FORWARD and self.forward_blocked(pose):
                return self._side
            return a
        if goal_xy is None:
            return Action.LEFT
        err = heading_error(pose, goal_xy)
        forward = abs(err) <= self.turn_tolerance or abs(err) < 0.5 * TURN_STEP_RAD
        if forward and self.forward_blocked(pose):
            # The goal lies straight through what was just bumped: turn off its line, to the
            # goal's side, and let the re-planned path lead around.
            return Action.LEFT if err >= 0 else Action.RIGHT
        if forward:
            return Action.FORWARD
        return Action.LEFT if err > 0 else Action.RIGHT


def heading_error(pose: NDArray[np.float64], goal_xy: NDArray[np.float64]) -> float:
    """Signed angle (rad, CCW positive) from the agent's heading to the bearing of the goal."""
    bearing = math.atan2(goal_xy[1] - pose[1], goal_xy[0] - pose[0])
    return float(wrap_angle(bearing - pose[2]))
