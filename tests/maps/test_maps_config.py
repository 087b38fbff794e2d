"""Map config sections and the factory."""

from __future__ import annotations

import pytest

from semreg.errors import ConfigError, MapError
from semreg.maps import BayesianFusion, MapConfig, build_map, load_map_config
from semreg.maps.occupancy import OccupancyMode


def test_build_map_unpacks_every_section() -> None:
    cfg = {
        "size": 301,
        "center": [1.0, 2.0],
        "keep_keyframes": True,
        "fusion": {"name": "bayesian", "params": {"temperature": 2.5}},
        "occupancy": {"mode": "log_odds", "clamp": 4.0},
    }
    gmap = build_map(cfg)
    assert gmap.size == 301 and gmap.center == (1.0, 2.0) and gmap.keep_keyframes
    assert isinstance(gmap.fusion, BayesianFusion) and gmap.fusion.temperature == 2.5
    assert gmap.occupancy_layer.mode is OccupancyMode.LOG_ODDS
    assert gmap.occupancy_layer.clamp == 4.0
    dumped = load_map_config(cfg).model_dump(mode="json")
    assert MapConfig.model_validate(dumped) == load_map_config(cfg)


def test_bad_configs_raise_typed_errors() -> None:
    for bad in ({"size": 0}, {"fusion": {"name": "kalman"}}, {"unknown": 1}):
        with pytest.raises(ConfigError):
            build_map(bad)
    with pytest.raises(MapError):  # the strategy validates its own parameters
        build_map({"size": 101, "fusion": {"name": "dirichlet", "params": {"alpha0": -1}}})
