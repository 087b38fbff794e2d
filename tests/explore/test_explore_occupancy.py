"""The explorer's occupancy map built from exact depth of a grid world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from semreg.errors import ExploreError
from semreg.explore import OccupancyMap
from semreg.explore.gridworld import GridWorld
from semreg.geometry import GridFrame, Intrinsics


def _wall_world(distance: float) -> GridWorld:
    frame = GridFrame.centered(201, 0.05)
    occ = np.zeros(frame.shape, dtype=bool)
    col = 100 + round(distance / 0.05)
    occ[:, col] = True  # a wall x = distance
    return GridWorld(occ, frame, intrinsics=Intrinsics.from_hfov(64))


@pytest.mark.parametrize("distance", [1.5, 2.5, 3.5])
def test_wall_ahead_is_occupied_and_space_before_it_free(distance: float) -> None:
    world = _wall_world(distance)
    obs = world.reset([0.0, 0.0, 0.0])
    om = OccupancyMap(size=201)
    om.integrate_depth(obs["depth"], world.intrinsics, obs["pose"], stride=1)
    r, c = om.cell_of((distance, 0.0))
    # the wall face lies on the cell boundary: the hit cell is the wall's or the one before
    assert om.occupied[r, c - 1 : c + 1].any()
    for x in np.arange(0.1, distance - 0.15, 0.25):
        rr, cc = om.cell_of((x, 0.0))
        assert om.free[rr, cc], x
    # behind the agent nothing is known
    rb, cb = om.cell_of((-1.0, 0.0))
    assert om.unknown[rb, cb]
    # outside the field of view (90°) nothing is known either
    rs, cs = om.cell_of((0.5, 1.5))
    assert om.unknown[rs, cs]


def test_rotated_pose_maps_the_wall_where_it_is() -> None:
    frame = GridFrame.centered(201, 0.05)
    occ = np.zeros(frame.shape, dtype=bool)
    occ[100 - 40, :] = True  # wall at y = +2 m
    world = GridWorld(occ, frame, intrinsics=Intrinsics.from_hfov(64))
    obs = world.reset([0.0, 0.0, math.pi / 2])  # facing +y
    om = OccupancyMap(size=201)
    om.integrate_depth(obs["depth"], world.intrinsics, obs["pose"], stride=1)
    occ_rows = np.nonzero(om.occupied.any(axis=1))[0]
    assert set(occ_rows.tolist()) <= {59, 60, 61}


def test_bad_depth_is_refused_without_change() -> None:
    om = OccupancyMap(size=51)
    k = Intrinsics.from_hfov(32)
    with pytest.raises(ExploreError):
        om.integrate_depth(np.zeros((16, 16), np.float32), k, [0, 0, 0])
    with pytest.raises(ExploreError):
        om.integrate_depth(np.full((32, 32), np.nan, np.float32), k, [0, 0, 0])
    assert not om.observed.any()
