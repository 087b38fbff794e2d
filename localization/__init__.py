"""localization: a self-contained 2-D SLAM back end (odometry, pose graph, loop closure, I/O).

It imports nothing from semreg. The front class is :class:`Localizer`::

    from localization import CameraModel, Localizer, LocalizerConfig

    cam = CameraModel.from_hfov(224, hfov_deg=90.0, height_m=1.25)
    loc = Localizer(LocalizerConfig(mode="pose_graph"), cam, initial_pose=(0.0, 0.0, 0.0))
    res = loc.step(depth, odometry)  # depth (H, W[, 1]) metres, odometry (dx, dy, dθ)
"""

from __future__ import annotations

import logging

from localization.errors import (
    CameraError,
    DepthError,
    GraphError,
    LocalizationConfigError,
    LocalizationError,
    LocalizationFormatError,
    LoopClosureError,
    PoseError,
)
from localization.geometry import CameraModel
from localization.graph import PoseCorrection, PoseGraph
from localization.pipeline import (
    LocalizationMode,
    Localizer,
    LocalizerConfig,
    LoopClosureEvent,
    StepResult,
)
from localization.planar import PlanarParams, PlanarScanOdometry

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
    "StepResult",
]
