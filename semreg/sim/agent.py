"""The agent API under the name the design uses: ``Agent`` is :class:`~semreg.sim.env.Env`.

The simulator keeps one implementation of the agent in a house (``semreg.sim.env``); this
module only re-exports it so ``from semreg.sim.agent import Agent`` works as the issue
describes. ``Agent(house, EnvConfig(...), seed)`` then ``reset(start_pose)`` /
``step(action)`` return the observation dicts documented in docs/ARCHITECTURE.md.
"""

from __future__ import annotations

from semreg.sim.actions import Action
from semreg.sim.env import Env, EnvConfig, Observation

#: The agent with its RGB-D camera: the same class as :class:`~semreg.sim.env.Env`.
Agent = Env

__all__ = ["Action", "Agent", "Env", "EnvConfig", "Observation"]
