"""The agent's discrete action space (the seed's): forward 0.25 m, turn left/right 10 degrees."""

from __future__ import annotations

import math
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from semreg.errors import SimError

FORWARD_STEP_M = 0.25
TURN_STEP_RAD = math.radians(10.0)


class Action(str, Enum):
    """A discrete action; the value is the name used in observation dicts and the CLI."""

    FORWARD = "forward"
    LEFT = "left"
    RIGHT = "right"

    @classmethod
    def resolve(cls, action: Action | str) -> Action:
        """Map ``"forward"``/``"left"``/``"right"`` (or an Action) to the Enum; else SimError."""
        if isinstance(action, Action):
            return action
        if isinstance(action, str):
            try:
                return cls(action.strip().lower())
            except ValueError:
                pass
        raise SimError(f"unknown action {action!r}; expected one of {[a.value for a in cls]}")

    def commanded_delta(self) -> NDArray[np.float64]:
        """The noise-free relative motion (dx forward m, dy left m, dtheta rad) in the base
        frame at the start of the action."""
        if self is Action.FORWARD:
            return np.array([FORWARD_STEP_M, 0.0, 0.0])
        sign = 1.0 if self is Action.LEFT else -1.0
        return np.array([0.0, 0.0, sign * TURN_STEP_RAD])
