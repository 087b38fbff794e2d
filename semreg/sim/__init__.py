"""The embedded house simulator: procedural houses, numpy RGB-D renderer, agent and noise.

Typical use::

    from semreg.sim import Env, EnvConfig, generate_house

    house = generate_house(seed=7)
    env = Env(house, EnvConfig(noise="seed_noisy"), seed=0)
    obs = env.reset()
    obs = env.step("forward")

See docs/sim.md for the generator's priors, the renderer's design and measured speed.
"""

from __future__ import annotations

from semreg.sim.actions import Action
from semreg.sim.env import Env, EnvConfig, Observation
from semreg.sim.ground_truth import load_ground_truth, save_ground_truth, save_region_map_png
from semreg.sim.house import (
    DEFAULT_AMBIGUITY,
    SIM_VERSION,
    Door,
    House,
    HouseConfig,
    Room,
    SceneObject,
    generate_house,
)
from semreg.sim.render import (
    APPEARANCE_VERSION,
    Backend,
    NumpyRenderer,
    RenderBackend,
    RenderOutput,
    make_backend,
    register_backend,
)

__all__ = [
    "APPEARANCE_VERSION",
    "DEFAULT_AMBIGUITY",
    "SIM_VERSION",
    "Action",
    "Backend",
    "Door",
    "Env",
    "EnvConfig",
    "House",
    "HouseConfig",
    "NumpyRenderer",
    "Observation",
    "RenderBackend",
    "RenderOutput",
    "Room",
    "SceneObject",
    "generate_house",
    "load_ground_truth",
    "make_backend",
    "register_backend",
    "save_ground_truth",
    "save_region_map_png",
]
