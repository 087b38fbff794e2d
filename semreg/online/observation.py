"""Validation of observation dicts at the boundary of the online pipeline.

An observation follows docs/ARCHITECTURE.md: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W, 1)
float32 metres (0 = no return), ``action`` (str or None), optionally ``odometry`` (3,) — the
reported relative motion (dx, dy, dθ) in the base frame since the previous observation — and,
from a simulator, ground-truth ``pose`` (3,). Any other key is ignored.

Nothing here imports the simulator: the commanded motion of the three discrete actions is
restated below (it must equal :mod:`semreg.sim.actions`; a test checks that).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import PipelineError
from semreg.geometry import check_vec3

#: Commanded relative motion (dx m, dy m, dθ rad, base frame) per action name.
COMMANDED_DELTAS: dict[str, tuple[float, float, float]] = {
    "forward": (0.25, 0.0, 0.0),
    "left": (0.0, 0.0, math.radians(10.0)),
    "right": (0.0, 0.0, -math.radians(10.0)),
}


@dataclass(frozen=True)
class Observation:
    """A validated observation.

    ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32 metres, 0 = invalid; ``odometry`` (3,)
    float64 base-frame relative motion since the previous observation (from ``obs["odometry"]``
    or, when absent, the commanded motion of ``action``; zeros at reset); ``pose`` (3,) world
    ground truth or None; ``odometry_reported`` tells whether the stream gave odometry.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    action: str | None
    odometry: NDArray[np.float64]
    odometry_reported: bool
    pose: NDArray[np.float64] | None
    step: int | None

    @property
    def image_shape(self) -> tuple[int, int]:
        """(H, W) of the images."""
        return (int(self.depth.shape[0]), int(self.depth.shape[1]))


def _vec3(value: Any, key: str) -> NDArray[np.float64]:
    return check_vec3(value, f"observation[{key!r}]", PipelineError)


#: Decimals (metres, radians) the reported odometry is rounded to at the pipeline boundary.
ODOMETRY_DECIMALS = 9


def validate_observation(
    obs: Mapping[str, Any],
    expected_shape: tuple[int, int] | None = None,
    require_pose: bool = False,
) -> Observation:
    """Check an observation dict and return it as an :class:`Observation`.

    ``expected_shape`` (H, W), when given, is the image size fixed by earlier observations or
    the config; a different size mid-stream is an error. ``require_pose`` demands a
    ground-truth ``pose`` (the ``ground_truth`` localisation mode). Raises
    :class:`PipelineError` naming the problem; never modifies anything.
    """
    if not isinstance(obs, Mapping):
        raise PipelineError(f"an observation must be a dict, got {type(obs).__name__}")
    missing = [k for k in ("rgb", "depth") if k not in obs]
    if missing:
        raise PipelineError(f"observation is missing key(s) {missing}; it has {sorted(obs)}")
    rgb = np.asarray(obs["rgb"])
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise PipelineError(f"observation['rgb'] must have shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise PipelineError(f"observation['rgb'] must be uint8, got {rgb.dtype}")
    depth = np.asarray(obs["depth"])
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise PipelineError(
            f"observation['depth'] must have shape (H, W, 1) or (H, W), got "
            f"{np.asarray(obs['depth']).shape}"
        )
    if not np.issubdtype(depth.dtype, np.floating):
        raise PipelineError(f"observation['depth'] must be float metres, got {depth.dtype}")
    if depth.shape != rgb.shape[:2]:
        raise PipelineError(
            f"observation['depth'] is {depth.shape} but observation['rgb'] is {rgb.shape[:2]}"
        )
    if expected_shape is not None and depth.shape != tuple(expected_shape):
        raise PipelineError(
            f"observation images are {depth.shape}, expected {tuple(expected_shape)} "
            "(the size of the stream's first observation / the camera config)"
        )
    if not np.all(np.isfinite(depth)):
        raise PipelineError("observation['depth'] contains NaN or inf (use 0 for no return)")
    if depth.size and float(depth.min()) < 0.0:
        raise PipelineError("observation['depth'] contains negative values")

    action = obs.get("action")
    if action is not None:
        if not isinstance(action, str):
            action = getattr(action, "value", action)
        if not isinstance(action, str) or action.strip().lower() not in COMMANDED_DELTAS:
            raise PipelineError(
                f"observation['action'] must be None or one of {sorted(COMMANDED_DELTAS)}, "
                f"got {obs.get('action')!r}"
            )
        action = action.strip().lower()

    if obs.get("odometry") is not None:
        # Rounded to 1e-9 (m, rad), far below any odometer's resolution: the same motion
        # written as poses and differenced back (a ROS bag's odometry) then gives the same
        # input bit for bit, instead of a 1e-15 difference that the pose graph's gates can
        # grow into millimetres.
        odometry = np.round(_vec3(obs["odometry"], "odometry"), ODOMETRY_DECIMALS)
        reported = True
    else:
        delta = COMMANDED_DELTAS[action] if action is not None else (0.0, 0.0, 0.0)
        odometry = np.asarray(delta, dtype=np.float64)
        reported = False

    pose = None
    if obs.get("pose") is not None:
        pose = _vec3(obs["pose"], "pose")
    elif require_pose:
        raise PipelineError(
            "localization mode 'ground_truth' needs observation['pose'] (simulator only)"
        )
    step = obs.get("step")
    step_int = int(step) if isinstance(step, int | np.integer) else None
    return Observation(
        rgb=np.ascontiguousarray(rgb),
        depth=np.ascontiguousarray(depth, dtype=np.float32),
        action=action,
        odometry=odometry,
        odometry_reported=reported,
        pose=pose,
        step=step_int,
    )
