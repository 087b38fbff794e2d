"""Ego mappers: geometry from the depth projection, distribution painted on visible cells."""

from __future__ import annotations

import numpy as np
import pytest

from semreg.errors import PipelineError
from semreg.geometry import Intrinsics, project_depth_to_egocentric
from semreg.labels import NUM_CLASSES
from semreg.online.ego import EgoMapper, ProjectionMapper, SceneLabelMapper

SIZE = 64
CAM_H = 1.25


def _floor_depth(k: Intrinsics, cam_h: float = CAM_H) -> np.ndarray:
    """Analytic z-depth of an infinite floor plane seen by a level camera (0 above horizon)."""
    v = np.arange(k.height) + 0.5
    below = v > k.cy
    z = np.zeros(k.height, dtype=np.float64)
    z[below] = cam_h * k.fy / (v[below] - k.cy)
    z[z > 10.0] = 0.0
    return np.repeat(z[:, None], k.width, axis=1).astype(np.float32)


def _wall_depth(k: Intrinsics, dist: float) -> np.ndarray:
    """A fronto-parallel wall at ``dist`` metres: constant z-depth."""
    return np.full((k.height, k.width), dist, dtype=np.float32)


@pytest.fixture
def k() -> Intrinsics:
    return Intrinsics.from_hfov(SIZE, SIZE, 90.0)


@pytest.fixture
def proba() -> np.ndarray:
    rng = np.random.default_rng(3)
    p = rng.dirichlet(np.ones(NUM_CLASSES)).astype(np.float32)
    return p


@pytest.mark.parametrize("soft", [True, False])
def test_projection_mapper_paints_distribution_on_explored(
    k: Intrinsics, proba: np.ndarray, soft: bool
) -> None:
    m = ProjectionMapper(k, camera_height=CAM_H, soft=soft)
    assert isinstance(m, EgoMapper)
    depth = _floor_depth(k)
    ego = m(np.zeros((SIZE, SIZE, 3), np.uint8), depth, proba)
    L = m.map_size
    assert ego.shape == (2 + NUM_CLASSES, L, L) and ego.dtype == np.float32
    geo = project_depth_to_egocentric(depth, k, camera_height=CAM_H)
    np.testing.assert_array_equal(ego[:2], geo)
    seen = ego[1] > 0.5
    assert seen.sum() > 50
    assert ego[0].sum() == 0  # a bare floor has no obstacle
    np.testing.assert_allclose(ego[2:].sum(axis=0), 1.0, atol=1e-6)
    expected = proba if soft else np.eye(NUM_CLASSES, dtype=np.float32)[np.argmax(proba)]
    np.testing.assert_allclose(ego[2:, seen], np.repeat(expected[:, None], seen.sum(), 1), 1e-6)
    np.testing.assert_allclose(ego[2:, ~seen], 1.0 / NUM_CLASSES, atol=1e-7)


def test_wall_ahead_is_occupied_straight_up(k: Intrinsics, proba: np.ndarray) -> None:
    dist = 2.0
    m = ProjectionMapper(k, camera_height=CAM_H)
    ego = m(np.zeros((SIZE, SIZE, 3), np.uint8), _wall_depth(k, dist), proba)
    L = m.map_size
    rows, cols = np.nonzero(ego[0])
    assert rows.size > 0
    # Every obstacle cell lies at forward distance ~dist (the wall plane), centred column.
    fwd = (L - 1 - rows) * m.resolution
    assert np.all(np.abs(fwd - dist) <= m.resolution)
    # ... and spreads symmetrically about the agent's column (the wall is centred ahead).
    assert abs((cols.min() + cols.max()) / 2 - L // 2) <= 1


def test_scene_label_mapper_fills_free_space_up_to_the_wall(
    k: Intrinsics, proba: np.ndarray
) -> None:
    dist = 2.0
    m = SceneLabelMapper(k, camera_height=CAM_H)
    proj = ProjectionMapper(k, camera_height=CAM_H)
    depth = _wall_depth(k, dist)
    ego = m(np.zeros((SIZE, SIZE, 3), np.uint8), depth, proba)
    base = proj(np.zeros((SIZE, SIZE, 3), np.uint8), depth, proba)
    L = m.map_size
    assert np.all(ego[1] >= base[1])  # superset of the projected cells
    centre = L // 2
    ahead = ego[1][:, centre]
    row_wall = L - 1 - round(dist / m.resolution)
    assert np.all(ahead[row_wall + 1 : L - 1] == 1.0)  # free space in front of the wall
    assert np.all(ahead[: row_wall - 2] == 0.0)  # nothing beyond it
    onehot = np.eye(NUM_CLASSES, dtype=np.float32)[np.argmax(proba)]
    seen = ego[1] > 0.5
    np.testing.assert_array_equal(ego[2:, seen], np.repeat(onehot[:, None], seen.sum(), 1))


def test_bad_inputs_raise(k: Intrinsics, proba: np.ndarray) -> None:
    m = ProjectionMapper(k)
    rgb = np.zeros((SIZE, SIZE, 3), np.uint8)
    with pytest.raises(PipelineError, match="depth shape"):
        m(rgb, np.zeros((SIZE + 1, SIZE), np.float32), proba)
    with pytest.raises(PipelineError, match="sum to one"):
        m(rgb, _floor_depth(k), proba * 2)
    with pytest.raises(PipelineError, match="shape"):
        m(rgb, _floor_depth(k), proba[:-1])
    bad = proba.copy()
    bad[0] = np.nan
    with pytest.raises(PipelineError, match="finite"):
        m(rgb, _floor_depth(k), bad)
    with pytest.raises(PipelineError, match="odd"):
        ProjectionMapper(k, map_size=100)
