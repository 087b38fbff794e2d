"""Hierarchical exploration: occupancy from depth, frontier global policy, Dijkstra planner,
local goal and local policy, plus a random-walk baseline and a grid world for tests."""

from __future__ import annotations

from semreg.explore.baselines import RandomWalk
from semreg.explore.explorer import (
    EXPLORER_VERSION,
    Explorer,
    ExplorerConfig,
    GlobalSection,
    LocalSection,
    MapSection,
    PlannerSection,
    load_explorer_config,
)
from semreg.explore.frontier import (
    Frontier,
    FrontierPolicy,
    FrontierScore,
    GlobalContext,
    GlobalPolicy,
    RandomGoalPolicy,
    RegionUncertainty,
    global_policy_names,
    make_global_policy,
    register_global_policy,
)
from semreg.explore.local import LocalPolicy, sample_local_goal
from semreg.explore.occupancy import OccupancyMap
from semreg.explore.planner import GridPlanner, PlanField

__all__ = [
    "EXPLORER_VERSION",
    "Explorer",
    "ExplorerConfig",
    "Frontier",
    "FrontierPolicy",
    "FrontierScore",
    "GlobalContext",
    "GlobalPolicy",
    "GlobalSection",
    "GridPlanner",
    "LocalPolicy",
    "LocalSection",
    "MapSection",
    "OccupancyMap",
    "PlanField",
    "PlannerSection",
    "RandomGoalPolicy",
    "RandomWalk",
    "RegionUncertainty",
    "global_policy_names",
    "load_explorer_config",
    "make_global_policy",
    "register_global_policy",
    "sample_local_goal",
]
