"""Shared fixtures for the localization tests: a box-world loop episode rendered exactly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from localization.geometry import CameraModel
from localization.synthetic import BoxWorld, biased_odometry, box_world_loop


@dataclass(frozen=True)
class Episode:
    camera: CameraModel
    poses: np.ndarray  # (N + 1, 3) ground truth
    odometry: np.ndarray  # (N, 3) reported (biased, noisy)
    depths: list[np.ndarray]  # N + 1 images (H, W) float32


@pytest.fixture(scope="session")
def box_episode() -> Episode:
    cam = CameraModel.from_hfov(128, hfov_deg=90.0, height_m=1.25)
    world = BoxWorld()
    poses, _ = box_world_loop(world, laps=2)
    odo = biased_odometry(poses, np.random.default_rng(7))
    depths = [world.render_depth(p, cam) for p in poses]
    return Episode(cam, poses, odo, depths)
