"""localization: a self-contained 2-D SLAM back end (odometry, pose graph, loop closure, I/O).

It imports nothing from semreg. The front class is :class:`Localizer`::

    from localization import CameraModel, Localizer, LocalizerConfig

    cam = CameraModel.from_hfov(224, hfov_deg=90.0, height_m=1.25)
    loc = Localizer(LocalizerConfig.preset("biased_odometer"), cam, initial_pose=(0.0, 0.0, 0.0))
    res = loc.step(depth, odometry)  # depth (H, W[, 1]) metres, odometry (dx, dy, dθ)
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from localization.config import LocalizationMode, LocalizerConfig
from localization.errors import (
    CameraError,
    DepthError,
    GraphError,
    LocalizationConfigError,
    LocalizationError,
    LocalizationFormatError,
    LoopClosureError,
    PoseError,
    StepError,
)
from localization.geometry import CameraModel

if TYPE_CHECKING:
    from localization.graph import PoseCorrection, PoseGraph
    from localization.pipeline import Localizer, LoopClosureEvent, StepResult
    from localization.planar import PlanarParams, PlanarScanOdometry

# The pose graph needs gtsam; its names load on first use so that the configs and presets
# import without it (``import localization.presets``).
_LAZY = {
    "PoseCorrection": "localization.graph",
    "PoseGraph": "localization.graph",
    "Localizer": "localization.pipeline",
    "LoopClosureEvent": "localization.pipeline",
    "StepResult": "localization.pipeline",
    "PlanarParams": "localization.planar",
    "PlanarScanOdometry": "localization.planar",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'localization' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)


logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = [
    "CameraError",
    "CameraModel",
    "DepthError",
    "GraphError",
    "LocalizationConfigError",
    "LocalizationError",
    "LocalizationFormatError",
    "LocalizationMode",
    "Localizer",
    "LocalizerConfig",
    "LoopClosureError",
    "LoopClosureEvent",
    "PlanarParams",
    "PlanarScanOdometry",
    "PoseCorrection",
    "PoseError",
    "PoseGraph",
    "StepError",
    "StepResult",
]
