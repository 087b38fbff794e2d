"""Configuration of the online pipeline: one pydantic model in sections, saved with every output.

:class:`OnlineConfig` composes one section per stage (camera, classifier, ego mapper, global
map, localisation, pipeline). Factories in :mod:`semreg.online.components` unpack it and build the
components with plain arguments; the config that was actually used (with derived values such
as the image size filled in) is written next to every map file and every demo output.

Strategies are named by Enums with a ``resolve(str)`` class method.
"""

from __future__ import annotations

import json
import math
from enum import Enum
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from semreg.errors import ConfigError
from semreg.geometry import (
    DEFAULT_CAMERA_HEIGHT,
    DEFAULT_HFOV_DEG,
    DEFAULT_IMAGE_SIZE,
    EGO_MAP_SIZE,
    MAP_RESOLUTION,
    MAX_DEPTH,
    Intrinsics,
)
from semreg.labels import NUM_CLASSES

#: Version of the config schema written into every saved config.
CONFIG_VERSION = 1


class _ResolvableEnum(str, Enum):
    """A string Enum whose ``resolve`` maps a (case-insensitive) name to a member."""

    @classmethod
    def resolve(cls, value: Any) -> Any:
        """Return the member named ``value`` (a member or its string value); else ConfigError."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            key = value.strip().lower().replace("-", "_")
            for member in cls:
                if member.value == key:
                    return member
        raise ConfigError(
            f"unknown {cls.__name__} {value!r}; expected one of {[m.value for m in cls]}"
        )


class LocalizationMode(_ResolvableEnum):
    """Where the pose used for mapping comes from.

    ``ground_truth`` reads ``obs["pose"]`` (simulator only); ``odometry`` integrates the
    reported odometry; ``filter`` is the UKF/EKF baseline; ``icp`` is scan-matching odometry
    (the backend of ``LocalizationConfig.options``: planar point-to-line by default, or
    KISS-ICP); ``pose_graph`` adds GTSAM with loop closures and keyframe re-fusion.
    """

    GROUND_TRUTH = "ground_truth"
    ODOMETRY = "odometry"
    FILTER = "filter"
    ICP = "icp"
    POSE_GRAPH = "pose_graph"


class FusionKind(_ResolvableEnum):
    """Global-map fusion strategy (implemented in :mod:`semreg.maps`)."""

    MOVING_AVERAGE = "moving_average"
    BAYESIAN = "bayesian"
    DIRICHLET = "dirichlet"


class EgoMapperKind(_ResolvableEnum):
    """Which egocentric mapper turns an observation into an ego map.

    ``neural`` runs the learned mapper (:class:`semreg.mapper.NeuralMapper`, checkpoint
    ``EgoMapperConfig.checkpoint``), which splits one view into regions;
    ``projection_soft`` paints the classifier's distribution over the depth-visible cells;
    ``projection_argmax`` paints its one-hot argmax (the seed's first baseline row);
    ``scene_label`` paints the frame's one label over the visible frustum (scene-classifier
    baseline).
    """

    NEURAL = "neural"
    PROJECTION_SOFT = "projection_soft"
    PROJECTION_ARGMAX = "projection_argmax"
    SCENE_LABEL = "scene_label"


#: The ego mapper the pipeline, the episode runner, the demo and ``semreg map`` use unless
#: told otherwise: the best measured one (docs/results/mapper.md, online comparison).
DEFAULT_EGO_KIND = EgoMapperKind.NEURAL


class _Section(BaseModel):
    """A frozen section validated on construction; a bad value is :class:`ConfigError`."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise ConfigError(f"invalid {type(self).__name__}: {_one_line(exc)}") from exc


def _one_line(exc: ValidationError) -> str:
    """pydantic's errors as one line: ``field: message; field: message``."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(v) for v in err.get("loc", ())) or "value"
        parts.append(f"{loc}: {err.get('msg', '')} (got {err.get('input')!r})")
    return "; ".join(parts)


class CameraConfig(_Section):
    """Pinhole camera of the observation stream and its mount on the robot.

    ``width``/``height`` in pixels (any aspect ratio). The intrinsics are either the full
    pinhole ``fx``, ``fy``, ``cx``, ``cy`` (pixels, semreg's convention: pixel centres at
    integer + 0.5, so a centred principal point is ``width / 2``; set all four) or, when they
    are None, the shorthand ``hfov_deg`` (square pixels, principal point at the centre).
    The mount: ``camera_height`` metres above the floor, ``camera_pitch_deg`` degrees of tilt
    (positive = looking down), ``max_depth`` metres. Observations of another size are refused.
    """

    width: int = Field(default=DEFAULT_IMAGE_SIZE, gt=0)
    height: int = Field(default=DEFAULT_IMAGE_SIZE, gt=0)
    hfov_deg: float = Field(default=DEFAULT_HFOV_DEG, gt=0.0, lt=180.0)
    fx: float | None = Field(default=None, gt=0.0)
    fy: float | None = Field(default=None, gt=0.0)
    cx: float | None = None
    cy: float | None = None
    camera_height: float = Field(default=DEFAULT_CAMERA_HEIGHT, gt=0.0)
    camera_pitch_deg: float = Field(default=0.0, gt=-90.0, lt=90.0)
    max_depth: float = Field(default=MAX_DEPTH, gt=0.0)

    @model_validator(mode="after")
    def _pinhole(self) -> CameraConfig:
        given = [v is not None for v in (self.fx, self.fy, self.cx, self.cy)]
        if any(given) and not all(given):
            raise ValueError("set all of fx, fy, cx, cy (or none, to use hfov_deg)")
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        return self

    @property
    def has_pinhole(self) -> bool:
        """Whether the full pinhole intrinsics are set (else ``hfov_deg`` defines them)."""
        return self.fx is not None

    def intrinsics(self) -> Intrinsics:
        """The camera's :class:`~semreg.geometry.Intrinsics` (pixels, width x height)."""
        if self.fx is None or self.fy is None or self.cx is None or self.cy is None:
            return Intrinsics.from_hfov(self.width, self.height, self.hfov_deg)
        return Intrinsics(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    @property
    def pitch(self) -> float:
        """The mount's pitch in radians (positive down)."""
        return math.radians(self.camera_pitch_deg)


class ClassifierConfig(_Section):
    """Region classifier: ``"embedded"`` (the shipped checkpoint) or a checkpoint path."""

    checkpoint: str = "embedded"


class EgoMapperConfig(_Section):
    """Egocentric map: L x L cells of ``resolution`` metres, agent bottom-centre facing up."""

    kind: EgoMapperKind = DEFAULT_EGO_KIND
    map_size: int = Field(default=EGO_MAP_SIZE, gt=2)
    resolution: float = Field(default=MAP_RESOLUTION, gt=0.0)
    #: Heights (m above the floor) of points counted as obstacles.
    obstacle_low: float = 0.10
    obstacle_high: float = 1.50
    #: Row/column subsampling of the depth image for the projection (1 = every pixel).
    depth_stride: int = Field(default=1, ge=1)
    #: Checkpoint of the ``neural`` mapper: ``"embedded"`` (shipped) or a file path.
    checkpoint: str = "embedded"

    @field_validator("kind", mode="before")
    @classmethod
    def _kind(cls, v: Any) -> EgoMapperKind:
        return EgoMapperKind.resolve(v)

    @field_validator("map_size")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 != 1:
            raise ValueError(f"map_size must be odd (agent on the centre column), got {v}")
        return v

    @model_validator(mode="after")
    def _band(self) -> EgoMapperConfig:
        if not self.obstacle_low < self.obstacle_high:
            raise ValueError(
                f"obstacle_low < obstacle_high required, got {self.obstacle_low}, "
                f"{self.obstacle_high}"
            )
        return self


class MapConfig(_Section):
    """Global map of ``resolution`` m cells that grows with the path (sparse tiles; no size
    needed). ``size`` (optional) gives it a ``size x size`` view frame centred on ``center``
    (reads with no window cover it; the map still grows past it). ``center`` None anchors
    the lattice at the initial pose (rounded to the lattice)."""

    size: int | None = Field(default=None, gt=2)
    resolution: float = Field(default=MAP_RESOLUTION, gt=0.0)
    num_classes: int = Field(default=NUM_CLASSES, gt=1)
    fusion: FusionKind = FusionKind.DIRICHLET
    #: Keyword arguments of the fusion strategy (semreg.maps), e.g. ``{"temperature": 2.0}``.
    fusion_params: dict[str, float | int | str | None] = Field(default_factory=dict)
    center: tuple[float, float] | None = None
    #: Keep egocentric maps (explored cells, float16) as keyframes so a pose correction can
    #: re-fuse the map; None = only in the ``pose_graph`` localisation mode.
    keep_keyframes: bool | None = None

    @field_validator("fusion", mode="before")
    @classmethod
    def _fusion(cls, v: Any) -> FusionKind:
        return FusionKind.resolve(v)


def _default_localization_options() -> dict[str, dict[str, Any]]:
    # imported here, not at the top: the presets are data only and import no gtsam, but the
    # config module itself should not load localization until a config is built
    from localization.presets import PLANAR_SETTING

    return {
        "icp": {"backend": "planar"},
        "planar": dict(PLANAR_SETTING),
        "calibration": {"enabled": True},
    }


class LocalizationConfig(_Section):
    """Localisation mode, sensor profile and the threshold above which a past-pose
    correction re-fuses."""

    mode: LocalizationMode = LocalizationMode.POSE_GRAPH
    #: Re-fuse keyframes when the localiser reports a correction of past poses.
    refuse_on_correction: bool = True
    #: A sensor profile of ``localization.presets`` (``"exact"``, ``"biased_odometer"``,
    #: ``"commanded_motion"``): the measured-best localiser setting for that odometry source
    #: (docs/localization.md, Presets). None = ``options`` alone.
    sensor: str | None = None
    #: Sections of ``localization.LocalizerConfig`` to override, e.g. ``{"loop": {...}}``:
    #: over the ``sensor`` profile when one is set (where the no-sensor default below counts
    #: as no override), else over the library defaults (``{}`` = the planar backend without
    #: calibration, ``LocalizerConfig()``). The no-sensor
    #: default is planar point-to-line odometry with the correlative search and the online
    #: odometer calibration (``localization.presets.PLANAR_SETTING``).
    options: dict[str, dict[str, Any]] = Field(default_factory=_default_localization_options)
    #: Plausibility bound on one step's reported odometry (metres, radians), checked before
    #: any state changes in every mode but ``ground_truth``; the localiser gets the same bound
    #: (``localization.LimitsConfig``, which documents how 1 m / 1 rad follows from the
    #: motion model). Raise it for streams whose frames are farther apart.
    max_step_m: float = Field(default=1.0, gt=0.0, allow_inf_nan=False)
    max_step_rad: float = Field(default=1.0, gt=0.0, allow_inf_nan=False)

    @field_validator("mode", mode="before")
    @classmethod
    def _mode(cls, v: Any) -> LocalizationMode:
        return LocalizationMode.resolve(v)

    @model_validator(mode="before")
    @classmethod
    def _sensor(cls, data: Any) -> Any:
        if not isinstance(data, dict) or data.get("sensor") is None:
            return data
        from localization.presets import PROFILES

        name = data["sensor"]
        key = name.strip().lower().replace("-", "_") if isinstance(name, str) else name
        if key not in PROFILES:
            raise ValueError(f"unknown sensor {name!r}; expected one of {sorted(PROFILES)}")
        options = data.get("options")
        if options is None or options == _default_localization_options():
            options = {}
        return {**data, "sensor": key, "options": options}

    @model_validator(mode="after")
    def _options(self) -> LocalizationConfig:
        # build the localiser's config now so a bad option fails here, not at the first step
        if self.mode in (LocalizationMode.GROUND_TRUTH, LocalizationMode.ODOMETRY):
            return self
        try:
            self.localizer_config()
        except ValueError as exc:
            raise ValueError(f"invalid localization options: {exc}") from exc
        return self

    def localizer_config(self) -> Any:
        """The ``localization.LocalizerConfig`` of this section (mode, sensor profile,
        options, and the step bound as its ``limits`` unless the options set them)."""
        from localization.config import LocalizerConfig

        options = dict(self.options)
        limits = {"max_step_m": self.max_step_m, "max_step_rad": self.max_step_rad}
        options["limits"] = {**limits, **dict(options.get("limits") or {})}
        if self.sensor is not None:
            return LocalizerConfig.preset(self.sensor, mode=self.mode.value, **options)
        return LocalizerConfig(mode=self.mode.value, **options)


class OnlineConfig(_Section):
    """The whole online pipeline's configuration (saved with every output)."""

    version: int = CONFIG_VERSION
    camera: CameraConfig = CameraConfig()
    classifier: ClassifierConfig = ClassifierConfig()
    ego: EgoMapperConfig = EgoMapperConfig()
    map: MapConfig = MapConfig()
    localization: LocalizationConfig = LocalizationConfig()

    @field_validator("version")
    @classmethod
    def _version(cls, v: int) -> int:
        if v != CONFIG_VERSION:
            raise ValueError(f"config version {v} is not supported (expected {CONFIG_VERSION})")
        return v

    @model_validator(mode="after")
    def _resolutions(self) -> OnlineConfig:
        if abs(self.ego.resolution - self.map.resolution) > 1e-9:
            raise ValueError(
                f"ego map resolution {self.ego.resolution} must equal the global map's "
                f"{self.map.resolution}"
            )
        return self

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def build(cls, **sections: Any) -> OnlineConfig:
        """Build a config from section dicts/models, turning validation errors into ConfigError.

        Example: ``OnlineConfig.build(map={"fusion": "bayesian"}, localization={"mode": "icp"})``.
        """
        try:
            return cls.model_validate(sections)
        except ValidationError as exc:
            raise ConfigError(f"invalid online config: {_one_line(exc)}") from exc

    def updated(self, **sections: dict[str, Any]) -> OnlineConfig:
        """A copy with the given sections' fields replaced (validated), e.g.
        ``cfg.updated(map={"fusion": "bayesian"})``."""
        data = self.model_dump(mode="json")
        for name, fields in sections.items():
            if name not in data or not isinstance(data[name], dict):
                raise ConfigError(f"unknown config section {name!r}")
            data[name].update(fields)
        return OnlineConfig.build(**data)

    def to_json(self) -> str:
        """The config as a JSON string (Enums as their names)."""
        return json.dumps(self.model_dump(mode="json"), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> OnlineConfig:
        """Parse :meth:`to_json` output; ConfigError on anything else."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"config is not valid JSON: {exc}") from exc
        if not isinstance(data, dict):
            raise ConfigError("config JSON must be an object")
        return cls.build(**data)


def load_config(path: str | Path) -> OnlineConfig:
    """Read an :class:`OnlineConfig` from a JSON file written by :func:`save_config`."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {p} does not exist")
    return OnlineConfig.from_json(p.read_text())


def save_config(config: OnlineConfig, path: str | Path) -> None:
    """Write ``config`` as indented JSON, atomically."""
    from semreg._io import atomic_write_json

    atomic_write_json(path, config.model_dump(mode="json"))
