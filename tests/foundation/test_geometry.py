"""Invariants of semreg.geometry: SE(2) algebra, back-projection, grids, top-down projection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semreg.errors import GeometryError
from semreg.geometry import (
    GridFrame,
    Intrinsics,
    base_to_ego_cell,
    camera_to_base,
    depth_to_camera_points,
    depth_to_world_points,
    ego_cell_to_base,
    project_depth_to_egocentric,
    se2_between,
    se2_compose,
    se2_inverse,
    se2_transform_points,
    wrap_angle,
)

finite = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)


def test_wrap_angle_range_and_pi() -> None:
    t = np.linspace(-20, 20, 2001)
    w = wrap_angle(t)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(t), atol=1e-12)
    assert wrap_angle(np.pi) == pytest.approx(np.pi)
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)


@settings(max_examples=50, deadline=None)
@given(finite, finite, angle, finite, finite, angle)
def test_compose_inverse_round_trip(
    x: float, y: float, t: float, u: float, v: float, s: float
) -> None:
    a, b = np.array([x, y, t]), np.array([u, v, s])
    ident = se2_compose(a, se2_inverse(a))
    np.testing.assert_allclose(ident, 0.0, atol=1e-9)
    np.testing.assert_allclose(se2_compose(a, se2_between(a, b))[:2], b[:2], atol=1e-9)
    assert math.cos(se2_compose(a, se2_between(a, b))[2] - s) == pytest.approx(1.0)


def test_compose_known_values() -> None:
    a = np.array([1.0, 2.0, np.pi / 2])
    b = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(se2_compose(a, b), [1.0, 3.0, np.pi / 2], atol=1e-12)
    pts = se2_transform_points(a, np.array([[1.0, 0.0], [0.0, 1.0]]))
    np.testing.assert_allclose(pts, [[1.0, 3.0], [0.0, 2.0]], atol=1e-12)


def test_pose_validation() -> None:
    with pytest.raises(GeometryError):
        se2_compose([0, 0], [0, 0, 0])
    with pytest.raises(GeometryError):
        se2_inverse([0, np.nan, 0])


def test_intrinsics_from_hfov() -> None:
    k = Intrinsics.from_hfov(224, hfov_deg=90.0)
    assert k.fx == pytest.approx(112.0)
    assert (k.cx, k.cy) == (112.0, 112.0)
    half = k.scaled(112, 112)
    assert half.fx == pytest.approx(56.0)
    with pytest.raises(GeometryError):
        Intrinsics.from_hfov(224, hfov_deg=180.0)
    with pytest.raises(GeometryError):
        Intrinsics(0, 10, 1.0, 1.0, 0.0, 0.0)


def test_fronto_parallel_plane_back_projects_to_plane() -> None:
    k = Intrinsics.from_hfov(64, hfov_deg=90.0)
    depth = np.full((64, 64, 1), 3.0, dtype=np.float32)
    pts = depth_to_camera_points(depth, k)
    assert pts.shape == (64 * 64, 3)
    np.testing.assert_allclose(pts[:, 2], 3.0)
    # 90 degree HFOV: the outermost pixel centres sit just inside x = ±z.
    assert np.abs(pts[:, 0]).max() < 3.0
    assert np.abs(pts[:, 0]).max() > 3.0 * (1 - 2 / 64)
    base = camera_to_base(pts, camera_height=1.25)
    np.testing.assert_allclose(base[:, 0], 3.0)
    # Image top rows (camera y < 0) are above the camera.
    assert base[:, 2].max() > 1.25 > base[:, 2].min()


def test_invalid_depth_dropped_and_checked() -> None:
    k = Intrinsics.from_hfov(8)
    depth = np.zeros((8, 8), dtype=np.float32)
    depth[2, 3] = 1.0
    depth[4, 4] = 11.0  # beyond max depth
    assert depth_to_camera_points(depth, k).shape == (1, 3)
    with pytest.raises(GeometryError):
        depth_to_camera_points(np.full((8, 8), np.nan, dtype=np.float32), k)
    with pytest.raises(GeometryError):
        depth_to_camera_points(np.ones((8, 9), dtype=np.float32), k)
    with pytest.raises(GeometryError):
        depth_to_camera_points(np.ones((8, 8), dtype=np.int32), k)


def test_world_points_follow_pose() -> None:
    k = Intrinsics.from_hfov(16)
    depth = np.full((16, 16), 2.0, dtype=np.float32)
    pose = np.array([1.0, -1.0, np.pi / 2])
    pts = depth_to_world_points(depth, k, pose)
    # Facing +y: every point is 2 m ahead in y.
    np.testing.assert_allclose(pts[:, 1], 1.0, atol=1e-5)


def test_grid_frame_round_trip() -> None:
    f = GridFrame.centered(2001, 0.05)
    assert f.world_to_cell([[0.0, 0.0]]).tolist() == [[1000, 1000]]
    assert f.world_to_cell([[0.05, 0.0]]).tolist() == [[1000, 1001]]
    assert f.world_to_cell([[0.0, 0.05]]).tolist() == [[999, 1000]]
    rng = np.random.default_rng(0)
    cells = rng.integers(0, 2001, size=(100, 2))
    np.testing.assert_array_equal(f.world_to_cell(f.cell_to_world(cells)), cells)
    assert f.contains([[0, 0], [2001, 0], [-1, 5]]).tolist() == [True, False, False]


def test_ego_cell_conventions() -> None:
    fwd, left = ego_cell_to_base(100, 50)
    assert (float(fwd), float(left)) == (0.0, 0.0)
    fwd, left = ego_cell_to_base(0, 0)
    assert float(fwd) == pytest.approx(5.0) and float(left) == pytest.approx(2.5)
    r, c = base_to_ego_cell(1.0, -0.5)
    assert (int(r), int(c)) == (80, 60)


def test_projection_of_wall_ahead_lands_straight_up() -> None:
    """A wall 2 m ahead projects to row L-1-40 across the view, centred on the agent column."""
    k = Intrinsics.from_hfov(64, hfov_deg=90.0)
    depth = np.full((64, 64), 2.0, dtype=np.float32)
    ego = project_depth_to_egocentric(depth, k, camera_height=1.25)
    assert ego.shape == (2, 101, 101)
    occ_rows, occ_cols = np.nonzero(ego[0])
    assert set(occ_rows.tolist()) == {100 - 40}
    assert occ_cols.min() < 50 < occ_cols.max()
    assert abs((occ_cols.min() + occ_cols.max()) / 2 - 50) <= 1
    # Occupied cells are explored.
    assert np.all(ego[1][ego[0] > 0] == 1)


def test_projection_floor_is_free_explored() -> None:
    k = Intrinsics.from_hfov(32, hfov_deg=90.0)
    v = np.arange(32) + 0.5
    # Lower half rows look at the floor: z = f * h / (v - cy).
    z_rows = np.where(v > 16, k.fy * 1.25 / np.maximum(v - 16, 1e-6), 0.0)
    depth = np.repeat(z_rows[:, None], 32, axis=1).astype(np.float32)
    depth[depth > 10] = 0.0
    ego = project_depth_to_egocentric(depth, k)
    assert ego[0].sum() == 0
    assert ego[1].sum() > 50


def test_check_vec3_raises_the_callers_error_type() -> None:
    from semreg.errors import MapError
    from semreg.geometry import check_vec3

    np.testing.assert_array_equal(check_vec3([1, 2, 3]), [1.0, 2.0, 3.0])
    with pytest.raises(MapError, match="shape"):
        check_vec3([1, 2], "pose", MapError)
    with pytest.raises(MapError, match="finite"):
        check_vec3([1, np.inf, 0], "pose", MapError)
    with pytest.raises(GeometryError, match="numeric"):
        check_vec3(["a", "b", "c"], "delta")
