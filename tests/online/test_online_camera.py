"""Full pinhole intrinsics and the camera mount in CameraConfig: a synthetic floor plane seen
by a non-square, off-centre, pitched camera lands on the cells the ray geometry says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from semreg.errors import ConfigError
from semreg.geometry import Intrinsics, base_from_camera_matrix, base_to_ego_cell
from semreg.online.components import build_ego_mapper, camera_intrinsics, localizer_factory
from semreg.online.config import CameraConfig, OnlineConfig
from semreg.online.ego import ProjectionMapper

CAM_H = 0.6
K = Intrinsics(width=64, height=48, fx=41.0, fy=47.0, cx=27.3, cy=20.6)


def _rot_y(pitch: float) -> np.ndarray:
    c, s = math.cos(pitch), math.sin(pitch)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _floor(k: Intrinsics, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """z-depth of the floor for every pixel and the base-frame (forward, left) of each hit,
    from the ray of each pixel centre (independent of semreg.geometry's back-projection)."""
    uu, vv = np.meshgrid(np.arange(k.width) + 0.5, np.arange(k.height) + 0.5)
    ray = np.stack([(uu - k.cx) / k.fx, (vv - k.cy) / k.fy, np.ones_like(uu)], axis=-1)
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    d_base = ray @ (_rot_y(pitch) @ level).T
    down = d_base[..., 2] < -1e-6
    t = np.where(down, -CAM_H / np.where(down, d_base[..., 2], -1.0), 0.0)
    t = np.where(t <= 10.0, t, 0.0)
    return t.astype(np.float32), t[..., None] * d_base[..., :2]


@pytest.mark.parametrize("pitch_deg", [0.0, 20.0])
def test_off_centre_intrinsics_put_the_floor_on_its_cells(pitch_deg: float) -> None:
    cfg = OnlineConfig.build(
        camera=dict(
            width=K.width,
            height=K.height,
            fx=K.fx,
            fy=K.fy,
            cx=K.cx,
            cy=K.cy,
            camera_height=CAM_H,
            camera_pitch_deg=pitch_deg,
        ),
        localization={"mode": "odometry"},
        ego={"kind": "projection_soft"},
    )
    assert camera_intrinsics(cfg) == K
    depth, fl = _floor(K, math.radians(pitch_deg))
    hit = depth > 0
    assert hit.sum() > 100
    mapper = build_ego_mapper(cfg)
    assert isinstance(mapper, ProjectionMapper)
    geo = mapper.geometry(depth)
    L = mapper.map_size
    r, c = base_to_ego_cell(fl[hit][:, 0], fl[hit][:, 1], L, mapper.resolution)
    inside = (r >= 0) & (r < L) & (c >= 0) & (c < L)
    expected = np.zeros((L, L), bool)
    expected[r[inside], c[inside]] = True
    # The floor is explored, never an obstacle, and exactly where the rays meet it.
    np.testing.assert_array_equal(geo[1] > 0.5, expected)
    assert geo[0].sum() == 0
    # The hfov shorthand (square pixels, centred) of the same size misplaces it.
    wrong = build_ego_mapper(cfg.updated(camera={"fx": None, "fy": None, "cx": None, "cy": None}))
    assert isinstance(wrong, ProjectionMapper)
    assert not np.array_equal(wrong.geometry(depth)[1] > 0.5, expected)


def test_pitched_mount_reaches_the_localiser() -> None:
    cfg = OnlineConfig.build(
        camera=dict(width=64, height=48, fx=41.0, fy=47.0, cx=27.3, cy=20.6, camera_pitch_deg=15),
        localization={"mode": "icp"},
    )
    assert localizer_factory(cfg) is not None
    t = base_from_camera_matrix(1.25, math.radians(15))
    # The optical axis points forward and down by the pitch.
    np.testing.assert_allclose(
        t[:3, 2], [math.cos(math.radians(15)), 0, -math.sin(math.radians(15))]
    )


@pytest.mark.parametrize(
    "camera",
    [
        {"fx": 40.0},  # partial pinhole
        {"fx": 40.0, "fy": -1.0, "cx": 1.0, "cy": 1.0},
        {"fx": 40.0, "fy": 40.0, "cx": float("nan"), "cy": 1.0},
        {"camera_pitch_deg": 95.0},
    ],
)
def test_bad_pinhole_is_refused(camera: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        OnlineConfig.build(camera=camera)


def test_hfov_shorthand_unchanged() -> None:
    cam = CameraConfig(width=96, height=64, hfov_deg=70.0)
    assert not cam.has_pinhole
    assert cam.intrinsics() == Intrinsics.from_hfov(96, 64, 70.0)
