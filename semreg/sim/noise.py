"""Sensor and actuation noise of the simulator: configuration, presets and the model bundle.

The Env uses one :class:`NoiseModels` bundle per episode::

    models = resolve_noise("seed_noisy")              # or "none", "actuation_only", a NoiseConfig
    intended = models.intended_motion(action, rng)    # commanded + actuation noise, (3,)
    executed = ...                                    # Env: intended motion after collisions
    odometry = models.report_odometry(executed, action, rng)   # what the agent is told, (3,)
    depth = models.apply_depth(depth, rng)            # (H, W[, 1]) float32
    rgb = models.apply_rgb(rgb, rng)                  # (H, W, 3) uint8

or the fields directly (``models.actuation``, ``models.odometry``, ``models.pose_sensor``,
``models.depth``, ``models.rgb``; ``None`` = no noise of that kind). The models themselves live
in :mod:`semreg.sim.noise_actuation`, :mod:`semreg.sim.noise_pose` and
:mod:`semreg.sim.noise_image` and are re-exported here; see ``docs/noise.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic import model_validator as _model_validator

from semreg.errors import NoiseError
from semreg.geometry import MAX_DEPTH
from semreg.sim.actions import Action
from semreg.sim.noise_actuation import (
    LOCOBOT_NOISE_TABLES,
    Controller,
    ControllerNoiseTable,
    LoCoBotActuationNoise,
    MotionNoiseTable,
    Robot,
)
from semreg.sim.noise_common import (
    ActuationNoise,
    DepthNoise,
    FloatArray,
    PoseSensor,
    Resolvable,
    RGBNoise,
    check_action,
    check_delta,
    check_rng,
    truncated_normal,
)
from semreg.sim.noise_image import (
    DISTORTION_SHAPE,
    GaussianDepthNoise,
    GaussianRGBNoise,
    RedwoodDepthNoise,
    load_redwood_distortion,
    save_redwood_distortion,
)
from semreg.sim.noise_pose import GaussianPoseNoise, NoisyPoseSensor

__all__ = [
    "DISTORTION_SHAPE",
    "LOCOBOT_NOISE_TABLES",
    "PRESETS",
    "ActuationConfig",
    "ActuationKind",
    "ActuationNoise",
    "Controller",
    "ControllerNoiseTable",
    "DepthConfig",
    "DepthKind",
    "DepthNoise",
    "GaussianDepthNoise",
    "GaussianPoseNoise",
    "GaussianRGBNoise",
    "LoCoBotActuationNoise",
    "MotionNoiseTable",
    "NoiseConfig",
    "NoiseError",
    "NoiseModels",
    "NoisyPoseSensor",
    "OdometrySource",
    "PoseSensor",
    "PoseSensorConfig",
    "PoseSensorKind",
    "RGBConfig",
    "RGBKind",
    "RGBNoise",
    "RedwoodDepthNoise",
    "Robot",
    "build_noise_models",
    "depth_block",
    "load_redwood_distortion",
    "resolve_noise",
    "save_redwood_distortion",
    "truncated_normal",
]


# ------------------------------------------------------------------------------ strategy enums
class OdometrySource(Resolvable):
    """Odometry source."""

    #: The Env reports the executed (true) motion.
    TRUE = "true"
    #: The Env reports ``action.commanded_delta()`` (the gap to the truth is the actuation noise).
    COMMANDED = "commanded"
    #: The Env reports ``pose_sensor.report(executed, action, rng)``.
    SENSOR = "sensor"


class ActuationKind(Resolvable):
    """Actuation noise model."""

    NONE = "none"
    LOCOBOT = "locobot"
    GAUSSIAN = "gaussian"


class PoseSensorKind(Resolvable):
    """Pose sensor model."""

    NONE = "none"
    #: The seed's biased odometer (OccupancyAnticipation ``NoisyPoseSensor``).
    NOISY = "noisy"
    GAUSSIAN = "gaussian"


class DepthKind(Resolvable):
    """Depth noise model."""

    NONE = "none"
    REDWOOD = "redwood"
    GAUSSIAN = "gaussian"


class RGBKind(Resolvable):
    """RGB noise model."""

    NONE = "none"
    GAUSSIAN = "gaussian"


# ---------------------------------------------------------------------------------- config
def _validation_message(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err.get("loc", ())) or "config"
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        msg = msg.replace("invalid noise config: ", "")
        parts.append(f"{loc}: {msg}")
    return "invalid noise config: " + "; ".join(parts)


class _Section(BaseModel):
    """Base of the config sections: frozen, no unknown keys, NoiseError on bad values."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise NoiseError(_validation_message(exc)) from exc

    @classmethod
    def model_validate(cls, obj: Any, *args: Any, **kwargs: Any) -> Any:
        """pydantic's ``model_validate`` raising NoiseError instead of ValidationError."""
        try:
            return super().model_validate(obj, *args, **kwargs)
        except ValidationError as exc:
            raise NoiseError(_validation_message(exc)) from exc

    @classmethod
    def model_validate_json(cls, json_data: Any, *args: Any, **kwargs: Any) -> Any:
        """pydantic's ``model_validate_json`` raising NoiseError instead of ValidationError."""
        try:
            return super().model_validate_json(json_data, *args, **kwargs)
        except ValidationError as exc:
            raise NoiseError(_validation_message(exc)) from exc


def _nonneg(name: str, v: float) -> float:
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be finite and >= 0, got {v}")
    return v


def _finite(name: str, v: float) -> float:
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


class ActuationConfig(_Section):
    """Actuation noise: ``kind`` none | locobot | gaussian."""

    kind: ActuationKind = ActuationKind.NONE
    robot: Robot = Robot.LOCOBOT
    controller: Controller = Controller.ILQR
    noise_multiplier: float = 1.0
    #: σ of the Gaussian actuation noise (kind gaussian): metres, metres, radians.
    sigma_x: float = 0.01
    sigma_y: float = 0.01
    sigma_theta: float = math.radians(1.0)

    @field_validator("kind", mode="before")
    @classmethod
    def _kind(cls, v: object) -> ActuationKind:
        return ActuationKind.resolve(v)

    @field_validator("robot", mode="before")
    @classmethod
    def _robot(cls, v: object) -> Robot:
        return Robot.resolve(v)

    @field_validator("controller", mode="before")
    @classmethod
    def _controller(cls, v: object) -> Controller:
        return Controller.resolve(v)

    @field_validator("noise_multiplier", "sigma_x", "sigma_y", "sigma_theta")
    @classmethod
    def _nonneg(cls, v: float, info: Any) -> float:
        return _nonneg(info.field_name, v)


class PoseSensorConfig(_Section):
    """Pose sensor: ``kind`` none | noisy (the seed's odometer) | gaussian."""

    kind: PoseSensorKind = PoseSensorKind.NONE
    forward_mean: float = 0.025
    forward_variance: float = 1e-6
    rotation_mean: float = 0.0157
    rotation_variance: float = 1e-6
    truncation_sigmas: float = 2.0
    noise_multiplier: float = 1.0
    #: σ of the Gaussian pose noise (kind gaussian): metres, metres, radians.
    sigma_x: float = 0.01
    sigma_y: float = 0.01
    sigma_theta: float = math.radians(1.0)

    @field_validator("kind", mode="before")
    @classmethod
    def _kind(cls, v: object) -> PoseSensorKind:
        return PoseSensorKind.resolve(v)

    @field_validator("forward_mean", "rotation_mean")
    @classmethod
    def _finite(cls, v: float, info: Any) -> float:
        return _finite(info.field_name, v)

    @field_validator(
        "forward_variance",
        "rotation_variance",
        "truncation_sigmas",
        "noise_multiplier",
        "sigma_x",
        "sigma_y",
        "sigma_theta",
    )
    @classmethod
    def _nonneg(cls, v: float, info: Any) -> float:
        return _nonneg(info.field_name, v)


class DepthConfig(_Section):
    """Depth noise: ``kind`` none | redwood | gaussian."""

    kind: DepthKind = DepthKind.NONE
    noise_multiplier: float = 1.0
    #: Optional Redwood distortion table (habitat's ``.npy`` or semreg's ``.npz``).
    distortion_model_path: str | None = None
    max_depth: float = MAX_DEPTH
    #: Gaussian depth noise: σ = sigma + sigma_per_m · depth (metres).
    sigma: float = 0.01
    sigma_per_m: float = 0.0

    @field_validator("kind", mode="before")
    @classmethod
    def _kind(cls, v: object) -> DepthKind:
        return DepthKind.resolve(v)

    @field_validator("noise_multiplier", "sigma", "sigma_per_m")
    @classmethod
    def _nonneg(cls, v: float, info: Any) -> float:
        return _nonneg(info.field_name, v)

    @field_validator("max_depth")
    @classmethod
    def _positive(cls, v: float) -> float:
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"max_depth must be finite and > 0, got {v}")
        return v


class RGBConfig(_Section):
    """RGB noise: ``kind`` none | gaussian (habitat's GaussianNoiseModel)."""

    kind: RGBKind = RGBKind.NONE
    intensity_constant: float = 0.2
    mean: float = 0.0
    sigma: float = 1.0

    @field_validator("kind", mode="before")
    @classmethod
    def _kind(cls, v: object) -> RGBKind:
        return RGBKind.resolve(v)

    @field_validator("intensity_constant", "sigma")
    @classmethod
    def _nonneg(cls, v: float, info: Any) -> float:
        return _nonneg(info.field_name, v)

    @field_validator("mean")
    @classmethod
    def _finite(cls, v: float) -> float:
        return _finite("mean", v)


class NoiseConfig(_Section):
    """All noise of one simulator run, in sections. Frozen; save it with ``model_dump()``.

    ``odometry`` = ``sensor`` needs a pose sensor (``pose_sensor.kind`` not ``none``).
    """

    name: str = "custom"
    actuation: ActuationConfig = Field(default_factory=ActuationConfig)
    odometry: OdometrySource = OdometrySource.TRUE
    pose_sensor: PoseSensorConfig = Field(default_factory=PoseSensorConfig)
    depth: DepthConfig = Field(default_factory=DepthConfig)
    rgb: RGBConfig = Field(default_factory=RGBConfig)

    @field_validator("odometry", mode="before")
    @classmethod
    def _odometry(cls, v: object) -> OdometrySource:
        return OdometrySource.resolve(v)

    @_model_validator(mode="after")
    def _sensor_needs_model(self) -> NoiseConfig:
        if self.odometry is OdometrySource.SENSOR and self.pose_sensor.kind is PoseSensorKind.NONE:
            raise ValueError(
                "odometry 'sensor' needs a pose sensor; set pose_sensor.kind to 'noisy' or "
                "'gaussian', or choose odometry 'true' / 'commanded'"
            )
        return self

    @classmethod
    def resolve(cls, spec: str | NoiseConfig | Mapping[str, Any]) -> NoiseConfig:
        """A preset name (case-insensitive, ``-``/``_`` alike), a NoiseConfig, or a mapping.

        Raises:
            NoiseError: unknown preset (the message lists them) or invalid mapping.
        """
        if isinstance(spec, NoiseConfig):
            return spec
        if isinstance(spec, str):
            key = spec.strip().lower().replace("-", "_").replace(" ", "_")
            if key in PRESETS:
                return PRESETS[key]
            raise NoiseError(f"unknown noise preset {spec!r}; expected one of {sorted(PRESETS)}")
        if isinstance(spec, Mapping):
            return cls.model_validate(dict(spec))
        raise NoiseError(
            f"noise spec must be a preset name, a NoiseConfig or a mapping, got "
            f"{type(spec).__name__}"
        )


#: Named presets. ``seed_noisy`` is the seed paper's noisy evaluation: LoCoBot ILQR actuation
#: (×1.0), the seed's noisy pose sensor as odometry, Redwood depth noise (×1.0, no distortion
#: table shipped).
PRESETS: dict[str, NoiseConfig] = {
    "none": NoiseConfig(name="none"),
    "actuation_only": NoiseConfig(
        name="actuation_only",
        actuation=ActuationConfig(
            kind=ActuationKind.LOCOBOT, controller=Controller.ILQR, noise_multiplier=1.0
        ),
        odometry=OdometrySource.COMMANDED,
    ),
    "seed_noisy": NoiseConfig(
        name="seed_noisy",
        actuation=ActuationConfig(
            kind=ActuationKind.LOCOBOT, controller=Controller.ILQR, noise_multiplier=1.0
        ),
        odometry=OdometrySource.SENSOR,
        pose_sensor=PoseSensorConfig(kind=PoseSensorKind.NOISY),
        depth=DepthConfig(kind=DepthKind.REDWOOD, noise_multiplier=1.0),
    ),
}


# ---------------------------------------------------------------------------- model bundle
@dataclass(frozen=True)
class NoiseModels:
    """The noise models of one run, built from a :class:`NoiseConfig` (None = no noise)."""

    actuation: ActuationNoise | None
    odometry: OdometrySource
    pose_sensor: PoseSensor | None
    depth: DepthNoise | None
    rgb: RGBNoise | None
    config: NoiseConfig

    def __post_init__(self) -> None:
        if self.odometry is OdometrySource.SENSOR and self.pose_sensor is None:
            raise NoiseError("odometry source SENSOR needs a pose_sensor")

    def intended_motion(self, action: Action | str, rng: np.random.Generator) -> FloatArray:
        """(3,) motion the robot tries to make for ``action`` (base frame, m, m, rad):
        ``actuation.sample`` or, without actuation noise, the commanded motion."""
        a = check_action(action)
        check_rng(rng)
        if self.actuation is None:
            return a.commanded_delta()
        return np.asarray(self.actuation.sample(a, rng), dtype=np.float64)

    def report_odometry(
        self, executed_delta: ArrayLike, action: Action | str, rng: np.random.Generator
    ) -> FloatArray:
        """(3,) relative motion the agent is told, per :attr:`odometry` (base frame)."""
        d = check_delta(executed_delta)
        a = check_action(action)
        check_rng(rng)
        if self.odometry is OdometrySource.TRUE:
            return d.copy()
        if self.odometry is OdometrySource.COMMANDED:
            return a.commanded_delta()
        assert self.pose_sensor is not None  # checked in __post_init__
        return np.asarray(self.pose_sensor.report(d, a, rng), dtype=np.float64)

    def apply_depth(
        self, depth: NDArray[np.float32], rng: np.random.Generator
    ) -> NDArray[np.float32]:
        """Depth after noise ((H, W) or (H, W, 1) float32 metres); the input if no model."""
        return depth if self.depth is None else self.depth.apply(depth, rng)

    def apply_rgb(self, rgb: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        """RGB after noise ((H, W, 3) uint8); the input if no model."""
        return rgb if self.rgb is None else self.rgb.apply(rgb, rng)


def build_noise_models(config: NoiseConfig) -> NoiseModels:
    """Factory: unpack a :class:`NoiseConfig` into model objects (loads a distortion file)."""
    if not isinstance(config, NoiseConfig):
        raise NoiseError(f"config must be a NoiseConfig, got {type(config).__name__}")
    ac = config.actuation
    actuation: ActuationNoise | None
    if ac.kind is ActuationKind.LOCOBOT:
        actuation = LoCoBotActuationNoise(ac.robot, ac.controller, ac.noise_multiplier)
    elif ac.kind is ActuationKind.GAUSSIAN:
        actuation = GaussianPoseNoise(ac.sigma_x, ac.sigma_y, ac.sigma_theta)
    else:
        actuation = None

    pc = config.pose_sensor
    pose: PoseSensor | None
    if pc.kind is PoseSensorKind.NOISY:
        pose = NoisyPoseSensor(
            pc.forward_mean,
            pc.forward_variance,
            pc.rotation_mean,
            pc.rotation_variance,
            pc.truncation_sigmas,
            pc.noise_multiplier,
        )
    elif pc.kind is PoseSensorKind.GAUSSIAN:
        pose = GaussianPoseNoise(pc.sigma_x, pc.sigma_y, pc.sigma_theta)
    else:
        pose = None

    dc = config.depth
    depth: DepthNoise | None
    if dc.kind is DepthKind.REDWOOD:
        table = (
            None
            if dc.distortion_model_path is None
            else load_redwood_distortion(dc.distortion_model_path)
        )
        depth = RedwoodDepthNoise(dc.noise_multiplier, table, dc.max_depth)
    elif dc.kind is DepthKind.GAUSSIAN:
        depth = GaussianDepthNoise(dc.sigma, dc.sigma_per_m, dc.max_depth)
    else:
        depth = None

    rc = config.rgb
    rgb: RGBNoise | None = (
        GaussianRGBNoise(rc.intensity_constant, rc.mean, rc.sigma)
        if rc.kind is RGBKind.GAUSSIAN
        else None
    )
    return NoiseModels(actuation, config.odometry, pose, depth, rgb, config)


def resolve_noise(spec: str | NoiseConfig | Mapping[str, Any]) -> NoiseModels:
    """Noise models from a preset name (``none``, ``actuation_only``, ``seed_noisy``; any
    case), a :class:`NoiseConfig` or a config mapping.

    Raises:
        NoiseError: unknown preset or controller (the message lists the choices), bad values.
    """
    return build_noise_models(NoiseConfig.resolve(spec))


def depth_block(spec: str | NoiseConfig | Mapping[str, Any]) -> int:
    """Side (pixels) of the blocks the depth of a noise setting comes in: the Redwood model
    reads every pixel from the first pixel of its 2 x 2 block (:mod:`semreg.sim.noise_image`,
    step 2), so 2 with Redwood depth noise, else 1. A consumer that back-projects depth
    should take each pixel along its block's ray (``localization``'s
    ``cloud.depth_block``); at its own ray an odd pixel's copy is one pixel off.

    Raises:
        NoiseError: as :func:`resolve_noise`.
    """
    return 2 if NoiseConfig.resolve(spec).depth.kind is DepthKind.REDWOOD else 1
