"""SE(2)/SE(3) maths, the camera model and depth back-projection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from localization.errors import CameraError, DepthError, PoseError
from localization.geometry import (
    CameraModel,
    depth_to_camera_points,
    se2_between,
    se2_compose,
    se2_integrate,
    se2_inverse,
    se2_to_se3,
    se3_to_se2,
    transform_points,
    voxel_downsample,
    wrap_angle,
    wrap_angle_float,
)
from localization.synthetic import BoxWorld

poses = st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-math.pi, math.pi)).map(
    np.array
)


@settings(max_examples=60, deadline=None)
@given(poses, poses)
def test_se2_between_inverts_compose(a: np.ndarray, b: np.ndarray) -> None:
    c = se2_compose(a, b)
    np.testing.assert_allclose(se2_between(a, c)[:2], b[:2], atol=1e-9)
    assert abs(wrap_angle(se2_between(a, c)[2] - b[2])) < 1e-9
    ident = se2_compose(a, se2_inverse(a))
    np.testing.assert_allclose(ident[:2], 0.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(poses)
def test_se3_projection_roundtrip(p: np.ndarray) -> None:
    q = se3_to_se2(se2_to_se3(p))
    np.testing.assert_allclose(q[:2], p[:2], atol=1e-9)
    assert abs(wrap_angle(q[2] - p[2])) < 1e-9


def test_wrap_angle_keeps_plus_pi() -> None:
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_integrate_matches_compose_chain() -> None:
    rng = np.random.default_rng(0)
    d = rng.normal(0, 0.3, (20, 3))
    out = se2_integrate((1.0, 2.0, 0.5), d)
    p = np.array([1.0, 2.0, 0.5])
    for k in range(20):
        p = se2_compose(p, d[k])
    np.testing.assert_allclose(out[-1], p)


def test_camera_axis_maps_to_base_forward() -> None:
    cam = CameraModel.from_hfov(64, height_m=1.25)
    pts = transform_points(
        cam.T_base_cam, np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    )
    np.testing.assert_allclose(pts[0], [2.0, 0.0, 1.25])  # optical axis → forward
    np.testing.assert_allclose(pts[1], [0.0, -1.0, 1.25])  # camera right → base -y
    np.testing.assert_allclose(pts[2], [0.0, 0.0, 0.25])  # camera down → base -z


def test_wall_at_known_distance_backprojects_onto_the_wall() -> None:
    cam = CameraModel.from_hfov(64)
    world = BoxWorld(x0=-5.0, y0=-20.0, x1=2.0, y1=20.0, ceiling=30.0, boxes=())
    depth = world.render_depth((0.0, 0.0, 0.0), cam)
    pts = transform_points(cam.T_base_cam, depth_to_camera_points(depth, cam))
    on_floor = np.abs(pts[:, 2]) < 1e-4
    assert on_floor.sum() > 100 and (~on_floor).sum() > 100
    # every point is on the floor (z = 0) or on the wall (x = 2), never in between
    np.testing.assert_allclose(pts[~on_floor, 0], 2.0, atol=1e-4)
    assert np.all(pts[on_floor, 0] <= 2.0 + 1e-4)


def test_depth_range_limits_and_invalid_dropped() -> None:
    cam = CameraModel.from_hfov(16)
    d = np.full((16, 16), 3.0, dtype=np.float32)
    d[0, :] = 0.0
    d[1, :] = 12.0
    d[2, :] = 0.05
    pts = depth_to_camera_points(d, cam, min_range=0.1, max_range=10.0)
    assert len(pts) == 13 * 16
    np.testing.assert_allclose(pts[:, 2], 3.0)


def test_voxel_downsample_one_point_per_voxel() -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 1, (5000, 3))
    q = voxel_downsample(p, 0.25)
    keys = np.floor(q / 0.25)
    assert len(np.unique(keys, axis=0)) == len(q) <= 64


@pytest.mark.parametrize(("scale", "dim"), [(1.0, 3), (1e17, 3), (1e17, 2), (1.0, 2)])
def test_voxel_downsample_keeps_the_first_point_of_each_voxel_in_input_order(
    scale: float, dim: int
) -> None:
    # scale 1e17: the voxel indices span more than an int64 key can hold, the row path
    rng = np.random.default_rng(2)
    p = rng.uniform(-2.0, 3.0, (3000, dim))
    p[:5] *= scale
    q = voxel_downsample(p, 0.2)
    keys = np.floor(p / 0.2).astype(np.int64)
    first: dict[tuple[int, ...], int] = {}
    for i, k in enumerate(map(tuple, keys)):
        first.setdefault(k, i)
    np.testing.assert_array_equal(q, p[sorted(first.values())])


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((10, 10)),
        np.full((16, 16), np.nan, np.float32),
        np.zeros((16, 16), np.int32),
        np.zeros((16, 16, 3)),
    ],
)
def test_bad_depth_raises(bad: np.ndarray) -> None:
    with pytest.raises(DepthError):
        depth_to_camera_points(bad, CameraModel.from_hfov(16))


def test_bad_camera_raises() -> None:
    with pytest.raises(CameraError):
        CameraModel(16, 16, -1.0, 10.0, 8.0, 8.0)
    with pytest.raises(CameraError):
        CameraModel.from_matrix(np.eye(4), 16, 16)
    with pytest.raises(CameraError):
        CameraModel(16, 16, 10.0, 10.0, 8.0, 8.0, T_base_cam=np.ones((4, 4)))
    with pytest.raises(PoseError):
        se2_compose((0.0, np.nan, 0.0), (0.0, 0.0, 0.0))


def test_package_imports_without_semreg() -> None:
    import subprocess
    import sys

    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'semreg' or name.startswith('semreg.'):\n"
        "            raise ImportError('semreg is off limits')\n"
        "        return None\n"
        "sys.meta_path.insert(0, Block())\n"
        "import localization, localization.io, localization.trajectory, localization.synthetic\n"
        "assert not any(m.startswith('semreg') for m in sys.modules)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_wrap_angle_float_gives_wrap_angles_bits() -> None:
    rng = np.random.default_rng(4)
    angles = np.concatenate(
        [
            rng.uniform(-20.0, 20.0, 2000),
            np.array([0.0, -0.0, np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 2 * np.pi, 1e-300]),
            np.nextafter(np.pi, 0.0) * np.array([1.0, -1.0]),
        ]
    )
    for a in angles:
        assert wrap_angle_float(float(a)) == float(wrap_angle(a)), a
