"""Registration: ego → global warp exactness, window size, validity masking, bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from maps_testutil import lattice_pose, one_hot_ego, random_ego

from semreg.errors import MapError
from semreg.geometry import GridFrame, ego_cell_to_base, se2_transform_points
from semreg.maps import GlobalRegionMap, compute_warp
from semreg.maps.registration import ego_support_window

L = 101
C = 14


def expected_cells(frame: GridFrame, pose: np.ndarray, rows: np.ndarray, cols: np.ndarray):
    """Analytic global cells of ego cells: ego cell → base metres → world → nearest cell."""
    fwd, left = ego_cell_to_base(rows, cols, L, frame.resolution)
    world = se2_transform_points(pose, np.stack([fwd, left], axis=1))
    return world, frame.world_to_cell(world)


@pytest.mark.parametrize("quarter", [0, 1, 2, 3, -1])
def test_quarter_turns_copy_every_cell_exactly(quarter: int) -> None:
    rng = np.random.default_rng(10 + quarter)
    frame = GridFrame.centered(401, 0.05)
    ego = random_ego(rng, C, L)
    pose = np.array([*frame.cell_to_world([[190, 215]])[0], quarter * math.pi / 2])
    warp = compute_warp(pose, frame, L)
    ev = warp.apply(ego)
    ii, jj = np.meshgrid(np.arange(L), np.arange(L), indexing="ij")
    _, rc = expected_cells(frame, pose, ii.ravel(), jj.ravel())
    r = rc[:, 0] - warp.window.r0
    c = rc[:, 1] - warp.window.c0
    np.testing.assert_array_equal(ev.weight[r, c], ego[1].ravel())
    seen = ego[1].ravel() > 0
    np.testing.assert_array_equal(ev.occupancy[r, c][seen], ego[0].ravel()[seen])
    got = ev.probs[:, r, c][:, seen]
    np.testing.assert_allclose(got, ego[2:].reshape(C, -1)[:, seen], rtol=1e-6, atol=1e-7)
    # Nothing else in the window received evidence.
    mask = np.ones(warp.window.shape, bool)
    mask[r, c] = False
    assert np.all(ev.weight[mask] == 0.0)


def test_facing_up_is_identity_block() -> None:
    """θ = +π/2 faces world +y = image up: the ego map appears unrotated, agent bottom-centre."""
    frame = GridFrame.centered(401, 0.05)
    rng = np.random.default_rng(3)
    ego = random_ego(rng, C, L, soft_explored=False)
    row, col = 250, 180
    pose = np.array([*frame.cell_to_world([[row, col]])[0], math.pi / 2])
    warp = compute_warp(pose, frame, L)
    ev = warp.apply(ego)
    r0 = row - (L - 1) - warp.window.r0
    c0 = col - L // 2 - warp.window.c0
    np.testing.assert_array_equal(ev.weight[r0 : r0 + L, c0 : c0 + L], ego[1])


@pytest.mark.parametrize("seed", range(6))
def test_single_marked_cell_lands_on_expected_cell(seed: int) -> None:
    rng = np.random.default_rng(seed)
    gmap = GlobalRegionMap(size=401, num_classes=C, fusion="moving_average")
    for _ in range(8):
        theta = rng.uniform(-math.pi, math.pi)
        i, j, k = int(rng.integers(0, L)), int(rng.integers(0, L)), int(rng.integers(0, C))
        ego = np.zeros((2 + C, L, L), np.float32)
        ego[2:] = 1.0 / C
        ego[1, i, j] = 1.0
        ego[2:, i, j] = 0.0
        ego[2 + k, i, j] = 1.0
        pose = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), theta])
        world, rc = expected_cells(gmap.frame, pose, np.array([i]), np.array([j]))
        # Shift the pose so the marked cell's centre lands exactly on a global cell centre.
        target = gmap.frame.cell_to_world(rc)[0]
        pose[:2] += target - world[0]
        gmap.reset()
        res = gmap.integrate(ego, pose)
        explored = gmap.explored(res.window)
        r, c = np.unravel_index(int(np.argmax(explored)), explored.shape)
        assert (r + res.window.r0, c + res.window.c0) == tuple(rc[0])
        assert explored[r, c] == pytest.approx(1.0, abs=1e-6)
        assert np.sort(explored.ravel())[-2] < 0.9
        assert gmap.labels_at(target[None])[0] == k


def test_window_is_bounding_box_not_the_map() -> None:
    frame = GridFrame.centered(2001, 0.05)
    for theta in np.linspace(-math.pi, math.pi, 13):
        win = ego_support_window(np.array([1.0, -2.0, theta]), frame, L, 0.05)
        h, w = win.shape
        side = L * (abs(math.cos(theta)) + abs(math.sin(theta))) + 3
        assert h <= side and w <= side
        assert h >= L - 1 and w >= L - 1


def test_unseen_cells_never_dilute_seen_ones() -> None:
    """Explored cells say class 0, unexplored ones class 1: no class-1 mass may leak in."""
    rng = np.random.default_rng(5)
    frame = GridFrame.centered(401, 0.05)
    ego = np.zeros((2 + C, L, L), np.float32)
    seen = rng.random((L, L)) < 0.5
    ego[1] = seen
    ego[2] = seen
    ego[3] = ~seen
    for theta in (0.3, 1.1, -2.5):
        ev = compute_warp(np.array([0.1, 0.2, theta]), frame, L).apply(ego)
        on = ev.weight > 0
        assert on.any()
        np.testing.assert_allclose(ev.probs[0][on], 1.0, atol=1e-6)
        assert np.all(ev.probs[1][on] == 0.0)


def test_a_window_past_the_view_frame_grows_the_map_and_a_wild_pose_raises() -> None:
    gmap = GlobalRegionMap(size=201, num_classes=C)
    ego = one_hot_ego(0, C, L)
    res = gmap.integrate(ego, lattice_pose(gmap, 100, 195, 0.0))
    assert res.window.c1 > gmap.frame.cols  # past the view frame: tiles beyond it
    far = gmap.integrate(ego, np.array([100.0, 0.0, 0.0]))
    assert gmap.argmax(far.window).max() == 0
    with pytest.raises(MapError, match="sanity bound"):
        gmap.integrate(ego, np.array([1e5, 0.0, 0.0]))


@settings(max_examples=20, deadline=None)
@given(
    x=st.floats(-3.0, 3.0),
    y=st.floats(-3.0, 3.0),
    theta=st.floats(-math.pi, math.pi),
    seed=st.integers(0, 2**31 - 1),
)
def test_property_warp_is_normalised_and_preserves_explored_area(
    x: float, y: float, theta: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    frame = GridFrame.centered(401, 0.05)
    ego = random_ego(rng, C, L)
    ego[1] = 0.0
    ego[1, 20:81, 20:81] = 1.0  # an interior block: no clipping by the ego border
    ev = compute_warp(np.array([x, y, theta]), frame, L).apply(ego)
    assert np.all((ev.weight >= 0.0) & (ev.weight <= 1.0))
    seen = ev.weight > 0
    np.testing.assert_allclose(ev.probs.sum(axis=0)[seen], 1.0, atol=1e-5)
    assert np.all(ev.probs[:, ~seen] == 0.0)
    # Bilinear resampling on a rotated lattice preserves the explored area (to boundary terms).
    assert ev.weight.sum() == pytest.approx(61 * 61, rel=0.03)
