"""The agent in a house: Habitat-like ``reset`` / ``step`` returning observation dicts.

Motion: ``step(action)`` asks the noise models for the *intended* relative motion (the
commanded one without actuation noise), then executes it against the house: the translation
is sub-stepped every 1 cm along the straight world-frame path and stops at the last
collision-free position (a blocked forward moves as far as free); the rotation always
applies in full, because rotating a disc never changes what it overlaps. The executed motion
goes to the odometry source (true, commanded or the noisy pose sensor) and the reported pose
integrates the reported motions from the true start pose.

Randomness: one :class:`numpy.random.SeedSequence` per environment, spawned into independent
streams for start poses, actuation, the pose sensor, depth noise and RGB noise, so the same
seed and the same calls give identical arrays.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from semreg.errors import SimError
from semreg.geometry import Intrinsics, check_vec3, se2_between, se2_compose, wrap_angle
from semreg.sim.actions import Action
from semreg.sim.house import House
from semreg.sim.noise import NoiseConfig, NoiseModels, resolve_noise
from semreg.sim.render import RenderBackend, RenderOutput, make_backend

#: Sub-step length (m) of the collision check along a translation.
SUBSTEP_M = 0.01
#: Largest image side the environment accepts.
MAX_IMAGE_SIDE = 2048

Observation = dict[str, Any]


class EnvConfig(BaseModel):
    """Camera, agent and noise settings (lengths in metres, angles in degrees)."""

    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)

    width: int = Field(224, ge=8, le=MAX_IMAGE_SIDE)
    height: int = Field(224, ge=8, le=MAX_IMAGE_SIDE)
    hfov_deg: float = Field(90.0, gt=0.0, lt=180.0)
    camera_height: float = Field(1.25, gt=0.0)
    max_depth: float = Field(10.0, gt=0.0)
    agent_radius: float = Field(0.18, gt=0.0, le=0.4)
    noise: str | NoiseConfig = "none"
    backend: str = "numpy"

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            errs = "; ".join(
                f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()
            )
            raise SimError(f"invalid EnvConfig: {errs}") from None


def _seed_sequence(seed: int | np.random.Generator) -> np.random.SeedSequence:
    if isinstance(seed, np.random.Generator):
        return np.random.SeedSequence(seed.integers(0, 2**63, size=4).tolist())
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise SimError(f"seed must be an int or numpy.random.Generator, got {type(seed).__name__}")
    if seed < 0:
        raise SimError(f"seed must be non-negative, got {seed}")
    return np.random.SeedSequence(int(seed))


class Env:
    """An agent with an RGB-D camera in ``house``.

    Args:
        house: a generated :class:`House`.
        config: camera/agent/noise settings (default :class:`EnvConfig`).
        seed: int (>= 0) or Generator; seeds start poses and every noise stream.

    Raises:
        SimError: bad house/config/seed types, a camera height outside (0, ceiling), an
            agent radius different from the one the house was checked for.
    """

    def __init__(
        self,
        house: House,
        config: EnvConfig | None = None,
        seed: int | np.random.Generator = 0,
    ) -> None:
        if not isinstance(house, House):
            raise SimError(f"house must be a House, got {type(house).__name__}")
        cfg = config if config is not None else EnvConfig()
        if not isinstance(cfg, EnvConfig):
            raise SimError(f"config must be an EnvConfig, got {type(cfg).__name__}")
        if abs(cfg.agent_radius - house.config.agent_radius) > 1e-9:
            raise SimError(
                f"agent_radius {cfg.agent_radius} differs from the house's "
                f"{house.config.agent_radius}; generate the house with the same radius"
            )
        ss = _seed_sequence(seed)
        self.noise: NoiseModels = resolve_noise(cfg.noise)
        self.intrinsics = Intrinsics.from_hfov(cfg.width, cfg.height, cfg.hfov_deg)
        self.renderer: RenderBackend = make_backend(
            cfg.backend, house, self.intrinsics, cfg.camera_height, cfg.max_depth
        )
        self.house = house
        self.config = cfg
        streams = [np.random.default_rng(s) for s in ss.spawn(5)]
        self._rng_start, self._rng_act, self._rng_sensor, self._rng_depth, self._rng_rgb = streams
        self._labels = np.concatenate([[-1], house.room_labels]).astype(np.int16)
        self._pose: NDArray[np.float64] | None = None
        self._reported: NDArray[np.float64] | None = None
        self._step = 0

    # ------------------------------------------------------------------ state
    @property
    def pose(self) -> NDArray[np.float64]:
        """True pose (3,) (x, y, θ) in world metres/radians."""
        if self._pose is None:
            raise SimError("call reset() before reading the pose")
        return self._pose.copy()

    @property
    def reported_pose(self) -> NDArray[np.float64]:
        """Reported (odometry-integrated) pose (3,)."""
        if self._reported is None:
            raise SimError("call reset() before reading the reported pose")
        return self._reported.copy()

    @property
    def steps(self) -> int:
        return self._step

    def _check_pose(self, start_pose: ArrayLike) -> NDArray[np.float64]:
        p = check_vec3(start_pose, "start pose", SimError)
        if self.house.room_at(p[None, :2])[0] < 0:
            raise SimError(f"start pose {p[:2].tolist()} is outside the house (or in a wall)")
        if not self.house.is_free(p[None, :2])[0]:
            raise SimError(
                f"start pose {p[:2].tolist()} collides with a wall or furniture for an agent "
                f"of radius {self.config.agent_radius} m"
            )
        return np.array([p[0], p[1], float(wrap_angle(p[2]))])

    # ------------------------------------------------------------------ api
    def reset(self, start_pose: ArrayLike | None = None) -> Observation:
        """Place the agent (``None``: a random navigable pose) and return the first
        observation (``action`` None, ``odometry`` zeros, ``step`` 0)."""
        if start_pose is None:
            pose = self.house.sample_navigable_pose(self._rng_start)
        else:
            pose = self._check_pose(start_pose)
        self._pose = pose
        self._reported = pose.copy()
        self._step = 0
        return self._observe(None, np.zeros(3), False)

    def step(self, action: Action | str) -> Observation:
        """Execute one action (``forward``/``left``/``right``) and observe."""
        if self._pose is None or self._reported is None:
            raise SimError("call reset() before step()")
        a = Action.resolve(action)
        intended = self.noise.intended_motion(a, self._rng_act)
        new_pose, collided = self._execute(self._pose, intended)
        executed = se2_between(self._pose, new_pose)
        odom = self.noise.report_odometry(executed, a, self._rng_sensor)
        self._pose = new_pose
        self._reported = se2_compose(self._reported, odom)
        self._step += 1
        return self._observe(a.value, odom, collided)

    def render(self, pose: ArrayLike | None = None) -> RenderOutput:
        """Noise-free render at ``pose`` (default: the current true pose)."""
        return self.renderer.render(self.pose if pose is None else pose)

    # ------------------------------------------------------------------ internals
    def _execute(
        self, pose: NDArray[np.float64], delta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], bool]:
        target = se2_compose(pose, delta)
        dist = math.hypot(target[0] - pose[0], target[1] - pose[1])
        theta = float(wrap_angle(pose[2] + delta[2]))
        if dist < 1e-12:
            return np.array([pose[0], pose[1], theta]), False
        n = max(1, math.ceil(dist / SUBSTEP_M))
        s = np.arange(1, n + 1) / n
        pts = pose[None, :2] + s[:, None] * (target[None, :2] - pose[None, :2])
        free = self.house.is_free(pts)
        if free.all():
            return np.array([target[0], target[1], theta]), False
        j = int(np.argmin(free))  # first blocked sub-step
        xy = pose[:2] if j == 0 else pts[j - 1]
        return np.array([xy[0], xy[1], theta]), True

    def _observe(
        self, action: str | None, odom: NDArray[np.float64], collided: bool
    ) -> Observation:
        assert self._pose is not None and self._reported is not None
        out = self.renderer.render(self._pose)
        depth = self.noise.apply_depth(out.depth, self._rng_depth)
        depth = np.asarray(depth, dtype=np.float32).reshape(out.depth.shape)[..., None]
        rgb = self.noise.apply_rgb(out.rgb, self._rng_rgb)
        return {
            "rgb": rgb,
            "depth": depth,
            "action": action,
            "odometry": np.asarray(odom, dtype=np.float64).copy(),
            "reported_pose": self._reported.copy(),
            "pose": self._pose.copy(),
            "semantic": out.room_id,
            "region": self._labels[out.room_id + 1],
            "object_id": out.object_id,
            "collided": bool(collided),
            "step": self._step,
        }
