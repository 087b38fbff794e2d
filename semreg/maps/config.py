"""Configuration of the map layer (pydantic, in sections) and the factory that unpacks it.

Components take plain arguments (``GlobalRegionMap(size=..., fusion=...)``); this module is
the one place that turns a config (e.g. from a JSON file or an experiment) into them, and the
config it used can be saved beside results with ``config.model_dump(mode="json")``.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from semreg.errors import ConfigError
from semreg.geometry import EGO_MAP_SIZE, MAP_RESOLUTION
from semreg.labels import NUM_CLASSES
from semreg.maps.base import Fusion
from semreg.maps.fused import Backend
from semreg.maps.global_map import GlobalRegionMap
from semreg.maps.occupancy import OccupancyMode


class FusionConfig(BaseModel):
    """Which fusion strategy and its constructor keyword arguments (validated by it)."""

    model_config = ConfigDict(extra="forbid")

    name: Fusion = Fusion.MOVING_AVERAGE
    params: dict[str, Any] = Field(default_factory=dict)


class OccupancyConfig(BaseModel):
    """Occupancy/explored fusion (see :class:`~semreg.maps.occupancy.OccupancyLayer`)."""

    model_config = ConfigDict(extra="forbid")

    mode: OccupancyMode = OccupancyMode.MOVING_AVERAGE
    momentum: float = Field(default=0.9, ge=0.0, lt=1.0)
    explored_threshold: float = Field(default=0.5, ge=0.0, lt=1.0)
    eps: float = Field(default=0.01, gt=0.0, le=0.5)
    clamp: float = Field(default=10.0, gt=0.0)


class MapConfig(BaseModel):
    """The global map: geometry, labels, keyframes, then the fusion and occupancy sections."""

    model_config = ConfigDict(extra="forbid")

    #: None: the map grows with what was seen (no extent); an int: a G x G view frame.
    size: int | None = Field(default=None, ge=1)
    resolution: float = Field(default=MAP_RESOLUTION, gt=0.0)
    center: tuple[float, float] = (0.0, 0.0)
    num_classes: int = Field(default=NUM_CLASSES, ge=2)
    ego_size: int = Field(default=EGO_MAP_SIZE, ge=1)
    explored_threshold: float = Field(default=0.5, ge=0.0, le=1.0)
    keep_keyframes: bool = False
    #: ``numba`` | ``numpy``; None: numba when it imports (see :class:`~semreg.maps.fused.Backend`).
    backend: Backend | None = None
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    occupancy: OccupancyConfig = Field(default_factory=OccupancyConfig)


def load_map_config(data: dict[str, Any] | MapConfig | None = None) -> MapConfig:
    """Validate a plain dict (or pass a config through); :class:`ConfigError` if invalid."""
    if isinstance(data, MapConfig):
        return data
    try:
        return MapConfig.model_validate(data or {})
    except ValidationError as exc:
        raise ConfigError(f"invalid map config: {exc}") from exc


def build_map(config: MapConfig | dict[str, Any] | None = None) -> GlobalRegionMap:
    """A :class:`GlobalRegionMap` built from a config (defaults: tiled, no size, moving
    average)."""
    cfg = load_map_config(config)
    occ = cfg.occupancy.model_dump()
    mode = occ.pop("mode")
    return GlobalRegionMap(
        size=cfg.size,
        resolution=cfg.resolution,
        num_classes=cfg.num_classes,
        fusion=cfg.fusion.name,
        center=cfg.center,
        occupancy=mode,
        keep_keyframes=cfg.keep_keyframes,
        ego_size=cfg.ego_size,
        explored_threshold=cfg.explored_threshold,
        fusion_params=cfg.fusion.params,
        occupancy_params=occ,
        backend=cfg.backend,
    )
