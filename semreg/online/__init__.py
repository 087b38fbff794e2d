"""semreg.online: the online region-mapping facade a user imports.

``OnlineRegionMapper`` runs classifier → ego mapper → localisation → fusion on any observation
stream that follows docs/ARCHITECTURE.md; nothing here imports the simulator.
"""

from __future__ import annotations

from semreg.online.config import (
    CameraConfig,
    ClassifierConfig,
    EgoMapperConfig,
    EgoMapperKind,
    FusionKind,
    LocalizationConfig,
    LocalizationMode,
    MapConfig,
    OnlineConfig,
    load_config,
    save_config,
)
from semreg.online.ego import EgoMapper, ProjectionMapper, SceneLabelMapper
from semreg.online.mapper import (
    LocalizationEvent,
    OnlineRegionMapper,
    RegionMap,
    StepState,
    Trajectories,
)
from semreg.online.observation import Observation, validate_observation

__all__ = [
    "CameraConfig",
    "ClassifierConfig",
    "EgoMapper",
    "EgoMapperConfig",
    "EgoMapperKind",
    "FusionKind",
    "LocalizationConfig",
    "LocalizationEvent",
    "LocalizationMode",
    "MapConfig",
    "Observation",
    "OnlineConfig",
    "OnlineRegionMapper",
    "ProjectionMapper",
    "RegionMap",
    "SceneLabelMapper",
    "StepState",
    "Trajectories",
    "load_config",
    "save_config",
    "validate_observation",
]
