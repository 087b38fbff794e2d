"""Egocentric ground truth: orientation, visibility, majority label."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from semreg.data.egomap import EgoMapper, ego_map_from_layers, majority_label
from semreg.geometry import GridFrame, se2_compose
from semreg.labels import NO_LABEL, NUM_CLASSES


@dataclass
class _House:
    frame: GridFrame
    occupancy_grid: np.ndarray
    region_grid: np.ndarray


def _house_with_block(pose: np.ndarray, rel: tuple[float, float]) -> _House:
    frame = GridFrame.centered(301, 0.05)
    occ = np.zeros(frame.shape, dtype=bool)
    xy = se2_compose(pose, [rel[0], rel[1], 0.0])[:2]
    r, c = frame.world_to_cell(xy)[0]
    occ[r, c] = True
    return _House(frame, occ, np.zeros(frame.shape, np.int16))


@pytest.mark.parametrize("theta", [0.0, math.pi / 2, -2.3, math.pi])
def test_obstacle_ahead_appears_straight_up(theta: float) -> None:
    pose = np.array([0.35, -0.4, theta])
    mapper = EgoMapper()
    L = mapper.map_size
    gt = mapper(_house_with_block(pose, (1.0, 0.0)), pose)
    rows, cols = np.nonzero(gt.occupancy)
    assert len(rows) >= 1
    assert np.all(np.abs(cols - L // 2) <= 1)  # straight up from the bottom-centre cell
    assert np.all(np.abs(rows - (L - 1 - 20)) <= 1)  # 1 m = 20 cells


@pytest.mark.parametrize("theta", [0.3, -1.2])
def test_obstacle_on_the_left_appears_left(theta: float) -> None:
    pose = np.array([0.0, 0.0, theta])
    mapper = EgoMapper()
    L = mapper.map_size
    gt = mapper(_house_with_block(pose, (0.5, 1.0)), pose)
    rows, cols = np.nonzero(gt.occupancy)
    assert np.all(np.abs(cols - (L // 2 - 20)) <= 1)
    assert np.all(np.abs(rows - (L - 1 - 10)) <= 1)


def test_wall_hides_cells_behind_it_and_fov_limits_view() -> None:
    frame = GridFrame.centered(301, 0.05)
    occ = np.zeros(frame.shape, dtype=bool)
    occ[:, 150 + 40] = True  # wall 2 m ahead of an agent at the origin facing +x
    house = _House(frame, occ, np.zeros(frame.shape, np.int16))
    mapper = EgoMapper(vfov_deg=None)
    L = mapper.map_size
    gt = mapper(house, np.zeros(3))
    assert gt.visible[L - 1 - 20, L // 2]  # 1 m ahead: seen
    assert gt.visible[L - 1 - 40, L // 2]  # the wall cell itself: seen
    assert not gt.visible[L - 1 - 60, L // 2]  # 3 m ahead, behind the wall: hidden
    assert not gt.visible[L - 1 - 5, L // 2 - 30]  # 1.5 m left, 0.25 m ahead: outside 90° FOV


def test_floor_blind_zone_follows_vertical_fov() -> None:
    frame = GridFrame.centered(301, 0.05)
    house = _House(frame, np.zeros(frame.shape, bool), np.zeros(frame.shape, np.int16))
    L = 101
    gt = EgoMapper(vfov_deg=90.0, camera_height=1.25)(house, np.zeros(3))
    assert not gt.visible[L - 1 - 20, L // 2]  # 1.0 m < 1.25 m: floor below the image
    assert gt.visible[L - 1 - 30, L // 2]  # 1.5 m: in view


def test_majority_label_counts_visible_cells_only() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        region = rng.integers(-1, 5, (31, 31))
        visible = rng.random((31, 31)) < 0.5
        counts = np.bincount(region[visible & (region >= 0)], minlength=5)
        want = int(np.flatnonzero(counts == counts.max())[0])  # ties: smallest id
        assert majority_label(region, visible) == want
    region = np.zeros((5, 5), int)
    region[:, 3:] = 2
    visible = np.zeros((5, 5), bool)
    visible[:, 3:] = True  # the label 0 majority lies outside the view
    assert majority_label(region, visible) == 2
    assert majority_label(np.full((5, 5), -1), np.ones((5, 5), bool)) == NO_LABEL
    region = np.array([[1, 3], [3, 1]])
    assert majority_label(region, np.ones((2, 2), bool)) == 1  # tie → smaller id


def test_ego_map_layers_are_one_hot() -> None:
    rng = np.random.default_rng(1)
    region = rng.integers(-1, NUM_CLASSES, (7, 7)).astype(np.int8)
    m = ego_map_from_layers(rng.random((7, 7)) < 0.3, rng.random((7, 7)) < 0.5, region)
    assert m.shape == (2 + NUM_CLASSES, 7, 7)
    assert np.array_equal(m[2:].sum(0), (region >= 0).astype(np.float32))
    assert np.array_equal(m[2:].argmax(0)[region >= 0], region[region >= 0])
