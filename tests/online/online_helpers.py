"""Helpers for the online pipeline tests: a tiny deterministic classifier double and a
synthetic observation stream in an analytic box world (no simulator needed)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.labels import NUM_CLASSES


class TinyClassifier:
    """Test double of the region classifier: P(r | rgb) = softmax(mean colour @ W)."""

    def __init__(self, seed: int = 0, sharpness: float = 8.0) -> None:
        rng = np.random.default_rng(seed)
        self.w = rng.normal(size=(3, NUM_CLASSES)) * sharpness
        self.input_size = 32
        self.calls = 0

    def predict_proba(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        self.calls += 1
        x = np.asarray(rgb, dtype=np.float64).reshape(-1, 3).mean(axis=0) / 255.0
        z = x @ self.w
        e = np.exp(z - z.max())
        return (e / e.sum()).astype(np.float32)


def box_stream(
    size: int = 48, steps: int = 40, odometry_noise: float = 0.0, seed: int = 0, laps: int = 1
) -> list[dict[str, Any]]:
    """Observations along a loop in localization's analytic box world: exact depth, a colour
    image depending on the x position (so the classifier's output varies), true ``pose``,
    reported ``odometry`` (commanded motion plus optional Gaussian noise)."""
    from localization.geometry import CameraModel
    from localization.synthetic import BoxWorld, box_world_loop

    rng = np.random.default_rng(seed)
    world = BoxWorld()
    cam = CameraModel.from_hfov(size, size, 90.0, 1.25)
    poses, actions = box_world_loop(world, laps=laps)
    out: list[dict[str, Any]] = []
    deltas = {"forward": (0.25, 0.0, 0.0), "left": (0.0, 0.0, np.radians(10.0))}
    for t in range(min(steps, len(poses))):
        p = poses[t]
        depth = world.render_depth(p, cam)[..., None]
        shade = int(np.clip(128 + 30 * p[0], 0, 255))
        rgb = np.full((size, size, 3), shade, dtype=np.uint8)
        rgb[..., 1] = np.uint8(255 - shade)
        odo = np.zeros(3) if t == 0 else np.asarray(deltas[actions[t - 1]], dtype=np.float64)
        if t > 0 and odometry_noise > 0:
            odo = odo + rng.normal(scale=odometry_noise, size=3)
        out.append(
            {
                "rgb": rgb,
                "depth": depth,
                "action": None if t == 0 else actions[t - 1],
                "odometry": odo,
                "pose": p.copy(),
                "step": t,
            }
        )
    return out
