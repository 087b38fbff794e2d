"""The pipeline config: sections, Enum resolution, JSON round trip, validation errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from semreg.errors import ConfigError
from semreg.online.config import (
    EgoMapperKind,
    FusionKind,
    LocalizationConfig,
    LocalizationMode,
    OnlineConfig,
    load_config,
    save_config,
)


def test_round_trip_through_json(tmp_path: Path) -> None:
    cfg = OnlineConfig.build(
        map={"fusion": "Bayesian", "size": 401},
        localization={"mode": "pose-graph"},
        ego={"kind": "projection_argmax"},
        camera={"width": 128, "height": 96},
    )
    assert cfg.map.fusion is FusionKind.BAYESIAN
    assert cfg.localization.mode is LocalizationMode.POSE_GRAPH
    assert cfg.ego.kind is EgoMapperKind.PROJECTION_ARGMAX
    assert OnlineConfig.from_json(cfg.to_json()) == cfg
    save_config(cfg, tmp_path / "c.json")
    assert load_config(tmp_path / "c.json") == cfg
    assert cfg.updated(map={"fusion": "dirichlet"}).map.fusion is FusionKind.DIRICHLET


@pytest.mark.parametrize(
    "sections",
    [
        {"map": {"fusion": "median"}},
        {"localization": {"mode": "gps"}},
        {"ego": {"map_size": 100}},
        {"ego": {"obstacle_low": 2.0, "obstacle_high": 1.0}},
        {"ego": {"resolution": 0.1}},
        {"camera": {"hfov_deg": 200.0}},
        {"camera": {"width": 0}},
        {"unknown_section": {}},
        {"map": {"unknown_field": 1}},
        {"version": 99},
    ],
)
def test_invalid_configs_raise_config_error(sections: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        OnlineConfig.build(**sections)


def test_enum_resolve_and_bad_json(tmp_path: Path) -> None:
    assert LocalizationMode.resolve("ICP") is LocalizationMode.ICP
    with pytest.raises(ConfigError, match="expected one of"):
        FusionKind.resolve("nope")
    with pytest.raises(ConfigError):
        OnlineConfig.from_json("{not json")
    with pytest.raises(ConfigError):
        load_config(tmp_path / "missing.json")
    with pytest.raises(ConfigError, match="section"):
        OnlineConfig().updated(nope={"a": 1})


def test_default_localization_is_the_planar_setting_of_localization() -> None:
    from localization import LocalizerConfig
    from localization.presets import PLANAR_SETTING

    opts = LocalizationConfig().options
    assert opts["planar"] == PLANAR_SETTING
    cfg = LocalizerConfig(**opts)
    assert cfg.icp.backend == "planar" and cfg.planar.correlative
