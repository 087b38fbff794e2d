"""Sensor profiles (localization.presets): complete configs, gtsam-free, and `exact` never
worse than the perfect odometry it is given."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

from localization import CameraModel, LocalizationConfigError, LocalizerConfig
from localization.geometry import se2_between
from localization.presets import PROFILES, SIM_NOISE_SENSOR
from localization.synthetic import BoxWorld, box_world_loop


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_every_profile_is_a_complete_valid_config(name: str) -> None:
    cfg = LocalizerConfig.preset(name)
    assert isinstance(cfg, LocalizerConfig)
    assert cfg == LocalizerConfig(**cfg.model_dump())
    assert cfg.cloud.depth_block >= 1
    assert cfg.icp.backend == "planar"


def test_names_resolve_case_insensitively_and_unknown_names_raise() -> None:
    assert LocalizerConfig.preset("Biased-Odometer") == LocalizerConfig.preset("biased_odometer")
    with pytest.raises(LocalizationConfigError, match="unknown localization preset"):
        LocalizerConfig.preset("lidar")
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig.preset(3)  # type: ignore[arg-type]


def test_overrides_replace_only_the_named_fields() -> None:
    base = LocalizerConfig.preset("commanded_motion")
    cfg = LocalizerConfig.preset("commanded_motion", mode="icp", loop={"enabled": False})
    assert cfg.mode.value == "icp" and not cfg.loop.enabled
    assert cfg.loop.submap == base.loop.submap and cfg.graph == base.graph
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig.preset("exact", lidar={"x": 1})
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig.preset("exact", noise={"prior_xy": "wide"})


def test_the_profiles_differ_where_their_sensors_do() -> None:
    exact, biased, commanded = (
        LocalizerConfig.preset(n) for n in ("exact", "biased_odometer", "commanded_motion")
    )
    # the biased odometer's depth comes in Redwood 2 x 2 blocks; a calibration learns its bias
    assert biased.cloud.depth_block == 2 and biased.calibration.enabled
    assert not commanded.calibration.enabled and not exact.calibration.enabled
    # the reported motion's heading σ grows with how little the report says
    assert exact.noise.prior_theta < biased.noise.prior_theta < commanded.noise.prior_theta


def test_every_simulator_noise_preset_has_a_profile() -> None:
    pytest.importorskip("semreg.sim")
    from semreg.sim.noise import PRESETS as NOISE_PRESETS

    assert set(SIM_NOISE_SENSOR) == set(NOISE_PRESETS)
    assert set(SIM_NOISE_SENSOR.values()) <= set(PROFILES)


def test_importing_the_presets_does_not_import_gtsam() -> None:
    code = (
        "import sys; from localization import LocalizerConfig; LocalizerConfig.preset('exact'); "
        "sys.exit(int('gtsam' in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


@dataclass(frozen=True)
class _ExactLoop:
    camera: CameraModel
    poses: np.ndarray  # (N + 1, 3) ground truth
    odometry: np.ndarray  # (N, 3) the true relative motions
    depths: list[np.ndarray]


@pytest.fixture(scope="module")
def exact_loop() -> _ExactLoop:
    cam = CameraModel.from_hfov(96, hfov_deg=90.0, height_m=1.25)
    world = BoxWorld()
    poses, _ = box_world_loop(world, laps=1)
    return _ExactLoop(
        cam, poses, se2_between(poses[:-1], poses[1:]), [world.render_depth(p, cam) for p in poses]
    )


def _run(cfg: LocalizerConfig, ep: _ExactLoop) -> tuple[float, list[str]]:
    """(ATE m against the truth, every step's fallback reason) of ``cfg`` on ``ep``."""
    from localization import Localizer

    loc = Localizer(cfg, ep.camera, initial_pose=ep.poses[0])
    fallbacks = []
    for k, depth in enumerate(ep.depths):
        res = loc.step(depth, ep.odometry[k - 1] if k else np.zeros(3))
        if res.fallback is not None:
            fallbacks.append(res.fallback)
    est = loc.trajectory()
    return float(np.sqrt(np.mean(np.sum((est[:, :2] - ep.poses[:, :2]) ** 2, axis=1)))), fallbacks


def test_exact_pose_graph_is_no_worse_than_the_perfect_odometry(exact_loop: _ExactLoop) -> None:
    pytest.importorskip("gtsam")
    graph_ate, fallbacks = _run(LocalizerConfig.preset("exact"), exact_loop)
    reckoning_ate, _ = _run(LocalizerConfig.preset("exact", mode="odometry"), exact_loop)
    assert reckoning_ate < 1e-9
    assert graph_ate <= reckoning_ate + 1e-3  # m: a millimetre over a 10 m loop
    # what is left is geometry the scan cannot constrain, never a disagreement with the prior
    assert all(f.startswith("degenerate geometry") for f in fallbacks)


def test_exact_reports_fewer_degenerate_steps_than_a_loose_prior(exact_loop: _ExactLoop) -> None:
    pytest.importorskip("gtsam")
    _, exact = _run(LocalizerConfig.preset("exact"), exact_loop)
    loose = LocalizerConfig.preset(
        "exact", noise=LocalizerConfig().noise.model_dump(), planar={"partial_info": 0}
    )
    _, other = _run(loose, exact_loop)
    tight_no_floor = LocalizerConfig.preset("exact", planar={"partial_info": 0})
    _, unfloored = _run(tight_no_floor, exact_loop)
    # without the floor a perfect prior makes every step look degenerate
    assert len(unfloored) == len(exact_loop.depths) - 1
    assert len(exact) <= len(other) < len(unfloored)
