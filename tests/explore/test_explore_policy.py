"""Global policy registry, frontier scoring and the region-aware preference."""

from __future__ import annotations

import numpy as np
import pytest

from semreg.errors import ExploreError
from semreg.explore import (
    FrontierPolicy,
    FrontierScore,
    GlobalContext,
    GlobalPolicy,
    GridPlanner,
    OccupancyMap,
    RegionUncertainty,
    global_policy_names,
    make_global_policy,
    register_global_policy,
)


def test_registry_builds_and_refuses() -> None:
    assert {"frontier", "random-goal"} <= set(global_policy_names())
    assert isinstance(make_global_policy("frontier", score="nearest"), GlobalPolicy)
    with pytest.raises(ExploreError):
        make_global_policy("no-such-policy")
    with pytest.raises(ExploreError):
        register_global_policy("frontier", FrontierPolicy)
    with pytest.raises(ExploreError):
        FrontierScore.resolve("biggest")


def _corridor() -> tuple[OccupancyMap, GlobalContext]:
    """A known free corridor along x (|y| <= 0.5 m, |x| <= 2 m), unknown beyond both ends;
    walls along its sides. The agent stands in the middle."""
    om = OccupancyMap(size=161)
    f = om.frame
    rr, cc = np.mgrid[0 : f.rows, 0 : f.cols]
    xy = f.cell_to_world(np.stack([rr.ravel(), cc.ravel()], 1)).reshape(f.rows, f.cols, 2)
    inside = (np.abs(xy[..., 0]) <= 2.0) & (np.abs(xy[..., 1]) <= 0.5)
    wall = (np.abs(xy[..., 0]) <= 3.0) & (np.abs(np.abs(xy[..., 1]) - 0.55) < 0.03)
    om.observed[inside | wall] = True
    om.log_odds[inside] = -2.0
    om.log_odds[wall] = 3.0
    field = GridPlanner().plan(om.occupied, om.unknown, om.cell_of((0.0, 0.0)))
    ctx = GlobalContext(
        occupancy=om,
        field=field,
        pose=np.array([0.0, 0.0, np.pi / 2]),  # facing +y: both ends need the same turn
        excluded=np.zeros(f.shape, bool),
        region_uncertainty=None,
        rng=np.random.default_rng(0),
    )
    return om, ctx


def test_frontiers_found_at_both_ends() -> None:
    om, ctx = _corridor()
    fronts = FrontierPolicy().frontiers(ctx)
    xs = sorted(om.frame.cell_to_world(np.array([fr.goal]))[0, 0] for fr in fronts)
    assert len(fronts) == 2
    assert xs[0] == pytest.approx(-2.0, abs=0.06) and xs[1] == pytest.approx(2.0, abs=0.06)


@pytest.mark.parametrize("uncertain_side", [-1.0, 1.0])
def test_region_aware_policy_prefers_uncertain_side(uncertain_side: float) -> None:
    om, ctx = _corridor()
    values = np.zeros(om.frame.shape, np.float32)
    rr, cc = np.mgrid[0 : om.frame.rows, 0 : om.frame.cols]
    x = om.frame.cell_to_world(np.stack([rr.ravel(), cc.ravel()], 1))[:, 0].reshape(values.shape)
    values[np.sign(x) == uncertain_side] = 1.0
    ctx.region_uncertainty = RegionUncertainty(values, om.frame)
    goal = FrontierPolicy(region_weight=5.0).select_goal(ctx)
    assert goal is not None
    gx = om.frame.cell_to_world(np.array([goal]))[0, 0]
    assert np.sign(gx) == uncertain_side


def test_no_frontier_means_no_goal() -> None:
    _, ctx = _corridor()
    ctx.excluded[:] = True
    assert FrontierPolicy().select_goal(ctx) is None


def test_explorer_config_errors_are_typed() -> None:
    from semreg.errors import ConfigError
    from semreg.explore import load_explorer_config

    cfg = load_explorer_config({"global": {"interval": 10}, "max_steps": 50})
    assert cfg.global_.interval == 10 and cfg.max_steps == 50
    with pytest.raises(ConfigError, match="interval"):
        load_explorer_config({"global": {"interval": 0}})
    with pytest.raises(ConfigError):
        load_explorer_config({"no_such_section": {}})
