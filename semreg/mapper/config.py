"""Configuration of the neural ego mapper: network inputs, feature injection, sizes, training.

One frozen pydantic model per concern (:class:`MapperConfig` for the network,
:class:`TrainConfig` for a training run); both are saved in every checkpoint and run folder,
so a checkpoint rebuilds its network without any other file. The ablations of the issue are
named presets (:data:`ABLATIONS`), each a small override of the default.
"""

from __future__ import annotations

from enum import Enum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from semreg.errors import MapperError
from semreg.geometry import (
    DEFAULT_CAMERA_HEIGHT,
    DEFAULT_HFOV_DEG,
    EGO_MAP_SIZE,
    MAP_RESOLUTION,
    MAX_DEPTH,
)
from semreg.labels import NUM_CLASSES

__all__ = [
    "ABLATIONS",
    "ClassifierMode",
    "FeatureInjection",
    "MapperConfig",
    "MapperInputs",
    "TrainConfig",
    "ablation_config",
]


class _Resolvable(str, Enum):
    @classmethod
    def resolve(cls, value: Any) -> Any:
        """Member named ``value`` (case-insensitive, ``-`` or ``_``); MapperError otherwise."""
        if isinstance(value, cls):
            return value
        key = str(value).strip().lower().replace("-", "_")
        for m in cls:
            if m.value == key:
                return m
        raise MapperError(
            f"unknown {cls.__name__} {value!r}; expected one of {[m.value for m in cls]}"
        )


class MapperInputs(_Resolvable):
    """Which sensors feed the network (the seed's Table IV rows)."""

    RGB = "rgb"
    DEPTH = "depth"
    RGBD = "rgbd"


class FeatureInjection(_Resolvable):
    """How the region classifier's features enter the region branch (the seed's Table III).

    ``spatial``: image-plane maps of two levels of its tower, upsampled by transposed
    convolutions to the RGB trunk's resolution and lifted into the top-down grid with the RGB
    features; ``repeated``: its final embedding repeated over the top-down bottleneck;
    ``none``: no classifier features.
    """

    SPATIAL = "spatial"
    REPEATED = "repeated"
    NONE = "none"


class ClassifierMode(_Resolvable):
    """Whether the injected classifier's image tower trains with the mapper."""

    FROZEN = "frozen"
    FINETUNE = "finetune"


class MapperConfig(BaseModel):
    """The network and the camera it was trained for.

    Units: ``image_size`` pixels (square RGB-D input), ``hfov_deg`` degrees,
    ``camera_height`` and ``max_depth`` metres, ``resolution`` metres per ego cell,
    ``obstacle_low``/``obstacle_high`` metres above the floor.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    inputs: MapperInputs = MapperInputs.RGBD
    features: FeatureInjection = FeatureInjection.SPATIAL
    classifier: ClassifierMode = ClassifierMode.FROZEN
    #: Classifier checkpoint whose features are injected ("embedded" = the shipped one).
    classifier_checkpoint: str = "embedded"
    #: Classifier levels injected by ``spatial`` (names of ``RegionClassifier.features``).
    spatial_levels: tuple[str, ...] = ("stage2", "stage3")
    image_size: int = Field(default=128, ge=32, le=512)
    hfov_deg: float = Field(default=DEFAULT_HFOV_DEG, gt=0.0, lt=180.0)
    camera_height: float = Field(default=DEFAULT_CAMERA_HEIGHT, gt=0.0)
    max_depth: float = Field(default=MAX_DEPTH, gt=0.0)
    map_size: int = Field(default=EGO_MAP_SIZE, ge=9)
    resolution: float = Field(default=MAP_RESOLUTION, gt=0.0)
    num_classes: int = Field(default=NUM_CLASSES, ge=2)
    obstacle_low: float = 0.10
    obstacle_high: float = 1.50
    #: Channels of the compact ResNet-18 RGB trunk's four stages.
    trunk_widths: tuple[int, int, int, int] = (16, 32, 64, 96)
    #: Channels of the top-down UNet levels (full, 1/2, 1/4, 1/8 of the padded ego grid).
    topdown_widths: tuple[int, int, int, int] = (8, 16, 32, 48)
    #: Channels of the image-plane features lifted into the top-down grid.
    lift_channels: int = Field(default=32, ge=1)
    #: Explored probability from which a cell of the output counts as explored.
    explored_threshold: float = Field(default=0.5, gt=0.0, lt=1.0)
    seed: int = 0

    @field_validator("inputs", mode="before")
    @classmethod
    def _inputs(cls, v: Any) -> MapperInputs:
        return MapperInputs.resolve(v)

    @field_validator("features", mode="before")
    @classmethod
    def _features(cls, v: Any) -> FeatureInjection:
        return FeatureInjection.resolve(v)

    @field_validator("classifier", mode="before")
    @classmethod
    def _classifier(cls, v: Any) -> ClassifierMode:
        return ClassifierMode.resolve(v)

    @field_validator("map_size")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 != 1:
            raise ValueError(f"map_size must be odd (agent on the centre column), got {v}")
        return v

    @field_validator("trunk_widths", "topdown_widths")
    @classmethod
    def _positive(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if min(v) <= 0:
            raise ValueError(f"widths must be positive, got {v}")
        return v

    @property
    def uses_rgb(self) -> bool:
        """True when the RGB branch (and so the classifier features) is built."""
        return self.inputs is not MapperInputs.DEPTH

    @property
    def uses_depth(self) -> bool:
        """True when depth feeds the network (top-down grid and geometric lifting)."""
        return self.inputs is not MapperInputs.RGB

    @property
    def injects(self) -> bool:
        """True when classifier features are injected."""
        return self.uses_rgb and self.features is not FeatureInjection.NONE

    @classmethod
    def build(cls, **values: Any) -> MapperConfig:
        """Validated config; MapperError (one line per problem) on bad values."""
        try:
            return cls(**values)
        except ValidationError as exc:
            raise MapperError(_one_line(exc)) from exc


class TrainConfig(BaseModel):
    """A training run: data, optimisation, loss weights and the seed."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    epochs: int = Field(default=6, ge=1)
    batch_size: int = Field(default=32, ge=1)
    lr: float = Field(default=2e-3, gt=0.0)
    weight_decay: float = Field(default=1e-4, ge=0.0)
    #: Cap on training items per epoch (a fresh seeded subset each epoch); None = all.
    items_per_epoch: int | None = Field(default=None, ge=1)
    #: Weight of the region loss on labelled cells the camera does not see (anticipation).
    occluded_weight: float = Field(default=0.25, ge=0.0)
    #: Weight of the occupancy loss outside the visible cells (anticipation).
    anticipation_weight: float = Field(default=0.25, ge=0.0)
    #: Exponent of the inverse-frequency class weights (0 = none, 0.5 = inverse sqrt).
    class_weight_power: float = Field(default=0.5, ge=0.0, le=1.0)
    #: Sensor noise added to the training views (a ``semreg.sim.noise`` preset or None).
    noise: str | None = None
    seed: int = 0
    num_workers: int = Field(default=0, ge=0)
    #: Start from this mapper checkpoint's weights (same network config) instead of the
    #: seeded initialisation: a second training stage with its own schedule.
    init: str | None = None

    @classmethod
    def build(cls, **values: Any) -> TrainConfig:
        """Validated config; MapperError on bad values."""
        try:
            return cls(**values)
        except ValidationError as exc:
            raise MapperError(_one_line(exc)) from exc


#: Named network variants of the seed's Tables III and IV (overrides of the default).
ABLATIONS: dict[str, dict[str, Any]] = {
    "spatial": {},
    "repeated": {"features": "repeated"},
    "no_features": {"features": "none"},
    "rgb_only": {"inputs": "rgb"},
    "depth_only": {"inputs": "depth", "features": "none"},
    "finetuned": {"classifier": "finetune"},
}


def ablation_config(name: str, **overrides: Any) -> MapperConfig:
    """The :data:`ABLATIONS` variant ``name`` with further ``overrides``."""
    if name not in ABLATIONS:
        raise MapperError(f"unknown ablation {name!r}; known: {sorted(ABLATIONS)}")
    return MapperConfig.build(**{**ABLATIONS[name], **overrides})


def _one_line(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err.get("loc", ())) or "config"
        parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    return "; ".join(parts)
