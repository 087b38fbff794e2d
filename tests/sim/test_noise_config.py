"""NoiseConfig, presets, resolve_noise and the NoiseModels bundle the Env uses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semreg.errors import NoiseError
from semreg.sim.actions import Action
from semreg.sim.noise import (
    DISTORTION_SHAPE,
    PRESETS,
    ActuationNoise,
    DepthNoise,
    GaussianDepthNoise,
    GaussianPoseNoise,
    GaussianRGBNoise,
    LoCoBotActuationNoise,
    NoiseConfig,
    NoiseModels,
    NoisyPoseSensor,
    OdometrySource,
    PoseSensor,
    RedwoodDepthNoise,
    RGBNoise,
    resolve_noise,
    save_redwood_distortion,
)


def test_presets_resolve_case_insensitively() -> None:
    for name in ("none", "NONE", " None "):
        assert NoiseConfig.resolve(name) is PRESETS["none"]
    for name in ("seed_noisy", "Seed-Noisy", "SEED_NOISY"):
        assert NoiseConfig.resolve(name) is PRESETS["seed_noisy"]
    assert NoiseConfig.resolve("Actuation_Only").name == "actuation_only"


def test_preset_none() -> None:
    m = resolve_noise("none")
    assert m.actuation is None and m.pose_sensor is None and m.depth is None and m.rgb is None
    assert m.odometry is OdometrySource.TRUE


def test_preset_actuation_only() -> None:
    m = resolve_noise("actuation_only")
    assert isinstance(m.actuation, LoCoBotActuationNoise)
    assert m.actuation.controller.value == "ilqr" and m.actuation.noise_multiplier == 1.0
    assert m.odometry is OdometrySource.COMMANDED
    assert m.pose_sensor is None and m.depth is None and m.rgb is None


def test_preset_seed_noisy() -> None:
    m = resolve_noise("seed_noisy")
    assert isinstance(m.actuation, LoCoBotActuationNoise)
    assert m.actuation.controller.value == "ilqr" and m.actuation.noise_multiplier == 1.0
    assert m.odometry is OdometrySource.SENSOR
    assert isinstance(m.pose_sensor, NoisyPoseSensor)
    assert (m.pose_sensor.forward_mean, m.pose_sensor.rotation_mean) == (0.025, 0.0157)
    assert isinstance(m.depth, RedwoodDepthNoise) and m.depth.noise_multiplier == 1.0
    assert m.rgb is None
    assert isinstance(m.actuation, ActuationNoise)
    assert isinstance(m.pose_sensor, PoseSensor)
    assert isinstance(m.depth, DepthNoise)


def test_unknown_preset_and_controller_name_the_choices() -> None:
    with pytest.raises(NoiseError, match=r"actuation_only.*none.*seed_noisy"):
        resolve_noise("very_noisy")
    with pytest.raises(NoiseError, match=r"ilqr.*proportional.*movebase"):
        NoiseConfig(actuation={"kind": "locobot", "controller": "pid"})  # type: ignore[arg-type]
    with pytest.raises(NoiseError, match="redwood"):
        NoiseConfig(depth={"kind": "kinect"})  # type: ignore[arg-type]
    with pytest.raises(NoiseError):
        resolve_noise(42)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "data",
    [
        {"odometry": "sensor"},
        {"odometry": "gps"},
        {"actuation": {"noise_multiplier": -1.0}},
        {"pose_sensor": {"forward_variance": -1.0}},
        {"depth": {"max_depth": 0.0}},
        {"rgb": {"sigma": float("nan")}},
        {"rgb": {"kind": "gaussian", "colour": 1}},
        {"unknown_section": {}},
    ],
)
def test_invalid_configs_raise_noise_error(data: dict[str, object]) -> None:
    with pytest.raises(NoiseError):
        NoiseConfig.model_validate(data)
    with pytest.raises(NoiseError):
        resolve_noise(data)


def test_config_round_trips_through_json() -> None:
    for cfg in PRESETS.values():
        text = json.dumps(cfg.model_dump(mode="json"))
        assert NoiseConfig.model_validate(json.loads(text)) == cfg
        assert NoiseConfig.model_validate_json(cfg.model_dump_json()) == cfg
    with pytest.raises(NoiseError):
        NoiseConfig.model_validate_json('{"odometry": "gps"}')


def test_custom_config_builds_every_kind(tmp_path: Path) -> None:
    table = np.ones(DISTORTION_SHAPE, np.float32)
    path = tmp_path / "dist.npz"
    save_redwood_distortion(path, table)
    cfg = NoiseConfig(
        actuation={"kind": "gaussian", "sigma_x": 0.02},  # type: ignore[arg-type]
        odometry="sensor",  # type: ignore[arg-type]
        pose_sensor={"kind": "Gaussian"},  # type: ignore[arg-type]
        depth={"kind": "redwood", "distortion_model_path": str(path)},  # type: ignore[arg-type]
        rgb={"kind": "gaussian", "sigma": 0.5},  # type: ignore[arg-type]
    )
    m = resolve_noise(cfg)
    assert isinstance(m.actuation, GaussianPoseNoise) and m.actuation.sigma_x == 0.02
    assert isinstance(m.pose_sensor, GaussianPoseNoise)
    assert isinstance(m.depth, RedwoodDepthNoise) and m.depth.distortion is not None
    assert isinstance(m.rgb, GaussianRGBNoise) and isinstance(m.rgb, RGBNoise)
    m2 = resolve_noise({"depth": {"kind": "gaussian", "sigma": 0.03}})
    assert isinstance(m2.depth, GaussianDepthNoise) and m2.depth.sigma == 0.03


def test_report_odometry_follows_the_source() -> None:
    rng = np.random.default_rng(0)
    executed = np.array([0.21, -0.01, 0.004])
    none, act, seed = (resolve_noise(n) for n in ("none", "actuation_only", "seed_noisy"))
    np.testing.assert_array_equal(none.report_odometry(executed, "forward", rng), executed)
    np.testing.assert_array_equal(
        act.report_odometry(executed, "forward", rng), Action.FORWARD.commanded_delta()
    )
    r = seed.report_odometry(executed, Action.FORWARD, np.random.default_rng(1))
    assert seed.pose_sensor is not None
    np.testing.assert_array_equal(
        r, seed.pose_sensor.report(executed, Action.FORWARD, np.random.default_rng(1))
    )
    assert np.hypot(r[0], r[1]) > np.hypot(executed[0], executed[1])  # biased odometer


def test_intended_motion_and_image_helpers() -> None:
    rng = np.random.default_rng(0)
    none, seed = resolve_noise("none"), resolve_noise("seed_noisy")
    np.testing.assert_array_equal(none.intended_motion("left", rng), Action.LEFT.commanded_delta())
    a = seed.intended_motion("left", np.random.default_rng(3))
    assert seed.actuation is not None
    np.testing.assert_array_equal(a, seed.actuation.sample(Action.LEFT, np.random.default_rng(3)))
    depth = np.full((8, 8, 1), 2.0, np.float32)
    rgb = np.zeros((8, 8, 3), np.uint8)
    assert none.apply_depth(depth, rng) is depth and none.apply_rgb(rgb, rng) is rgb
    assert seed.apply_depth(depth, rng).shape == (8, 8, 1)
    with pytest.raises(NoiseError):
        none.report_odometry(np.zeros(4), "forward", rng)


def test_bundle_requires_pose_sensor_for_sensor_odometry() -> None:
    with pytest.raises(NoiseError):
        NoiseModels(None, OdometrySource.SENSOR, None, None, None, PRESETS["none"])


def test_odometry_source_resolve() -> None:
    assert OdometrySource.resolve("Commanded") is OdometrySource.COMMANDED
    with pytest.raises(NoiseError, match=r"true.*commanded.*sensor"):
        OdometrySource.resolve("gps")
