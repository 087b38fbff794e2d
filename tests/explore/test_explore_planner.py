"""Dijkstra planner: inflation, unknown cost, reachability."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from semreg.errors import ExploreError
from semreg.explore import GridPlanner


def _clearance(occ: np.ndarray) -> np.ndarray:
    return ndimage.distance_transform_edt(~occ) * 0.05


def test_path_keeps_agent_radius_from_obstacles() -> None:
    occ = np.zeros((80, 80), dtype=bool)
    occ[20:60, 38:42] = True  # a pillar between start and goal
    unknown = np.zeros_like(occ)
    planner = GridPlanner(agent_radius=0.18)
    field = planner.plan(occ, unknown, (40, 10))
    path = field.path_to((40, 70))
    assert tuple(path[0]) == (40, 10) and tuple(path[-1]) == (40, 70)
    steps = np.abs(np.diff(path, axis=0)).max(axis=1)
    assert np.all(steps == 1)  # 8-connected, no jumps
    clear = _clearance(occ)[path[:, 0], path[:, 1]]
    assert clear.min() > 0.18


def test_unknown_cells_cost_more_than_known_free() -> None:
    occ = np.zeros((60, 60), dtype=bool)
    unknown = np.zeros_like(occ)
    unknown[20:40, 5:55] = True  # the straight line crosses unknown space
    cheap = GridPlanner(unknown_cost=0.0, wall_cost=0.0).plan(occ, unknown, (10, 30))
    dear = GridPlanner(unknown_cost=20.0, wall_cost=0.0).plan(occ, unknown, (10, 30))
    p_cheap = cheap.path_to((50, 30))
    p_dear = dear.path_to((50, 30))
    assert unknown[p_cheap[:, 0], p_cheap[:, 1]].sum() > unknown[p_dear[:, 0], p_dear[:, 1]].sum()
    assert len(p_dear) > len(p_cheap)
    # unknown stays traversable: a goal inside unknown space is reachable
    assert np.isfinite(dear.distance((30, 30)))


def test_unreachable_goal_raises() -> None:
    occ = np.zeros((50, 50), dtype=bool)
    occ[:, 25] = True
    field = GridPlanner(agent_radius=0.0).plan(occ, np.zeros_like(occ), (25, 5))
    assert not np.isfinite(field.distance((25, 45)))
    with pytest.raises(ExploreError):
        field.path_to((25, 45))


def test_start_inside_inflation_can_leave() -> None:
    occ = np.zeros((50, 50), dtype=bool)
    occ[:, 20] = True
    field = GridPlanner(agent_radius=0.18).plan(occ, np.zeros_like(occ), (25, 22))
    assert np.isfinite(field.distance((25, 40)))
