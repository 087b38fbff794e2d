"""Typed exceptions for :mod:`localization`.

Every error the package raises on bad input derives from :class:`LocalizationError`, which
derives from ``ValueError`` so callers that only know the standard library still catch it.
Errors are raised before any state (graph, filter, odometry map) changes; a failure found
only after the state began to change is rolled back first (:class:`StepError`).
"""

from __future__ import annotations


class LocalizationError(ValueError):
    """Base class of every error :mod:`localization` raises on bad input or bad state."""


class LocalizationConfigError(LocalizationError):
    """A configuration value is out of range, or a mode/strategy name is unknown."""


class CameraError(LocalizationError):
    """Bad camera intrinsics or camera-to-base transform."""


class DepthError(LocalizationError):
    """A depth image of the wrong shape/dtype, with NaN/inf, or with no valid return."""


class PoseError(LocalizationError):
    """A pose, relative motion or covariance that is malformed or not finite."""


class GraphError(LocalizationError):
    """Pose-graph misuse: unknown keys, self-loops, updates that would corrupt the graph."""


class StepError(LocalizationError):
    """A failure inside the odometry or the pose graph during a call that had passed its
    input checks (e.g. GTSAM's ``IndeterminantLinearSystemException``); the localiser was
    rolled back, so it is as it was before the call. The original error is the cause."""


class LoopClosureError(LocalizationError):
    """Loop-closure misuse: clouds of the wrong shape, unknown poses."""


class LocalizationFormatError(LocalizationError):
    """A trajectory or graph file is corrupt, or of another ``format_version``."""
