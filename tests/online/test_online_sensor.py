"""The online pipeline's ``sensor=`` profile: the localiser gets the library preset."""

from __future__ import annotations

import pytest

from semreg.errors import ConfigError
from semreg.online.config import LocalizationConfig, OnlineConfig


def test_a_sensor_drops_the_no_sensor_default_options() -> None:
    assert LocalizationConfig(sensor="Commanded-Motion").options == {}
    assert LocalizationConfig(sensor="exact", options={"loop": {"enabled": True}}).options
    cfg = OnlineConfig().updated(localization={"sensor": "biased_odometer"})
    assert cfg.localization.sensor == "biased_odometer" and cfg.localization.options == {}
    assert OnlineConfig.from_json(cfg.to_json()) == cfg


def test_an_unknown_sensor_raises_config_error() -> None:
    with pytest.raises(ConfigError, match="sensor"):
        OnlineConfig.build(localization={"sensor": "lidar"})


@pytest.mark.parametrize("sensor", ["exact", "biased_odometer", "commanded_motion"])
def test_the_localiser_runs_the_preset_with_the_online_mode(sensor: str) -> None:
    pytest.importorskip("gtsam")
    from localization import LocalizerConfig
    from semreg.online.components import localizer_factory

    cfg = OnlineConfig.build(localization={"mode": "icp", "sensor": sensor})
    loc = localizer_factory(cfg)((0.0, 0.0, 0.0))
    assert loc.config == LocalizerConfig.preset(sensor, mode="icp")


def test_options_override_the_preset_field_by_field() -> None:
    pytest.importorskip("gtsam")
    from localization import LocalizerConfig
    from semreg.online.components import localizer_factory

    cfg = OnlineConfig.build(
        localization={"sensor": "commanded_motion", "options": {"loop": {"enabled": False}}}
    )
    loc = localizer_factory(cfg)((0.0, 0.0, 0.0))
    expected = LocalizerConfig.preset("commanded_motion", loop={"enabled": False})
    assert loc.config == expected and loc.config.loop.submap == 3
