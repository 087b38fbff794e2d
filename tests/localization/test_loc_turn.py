"""The planar odometry's turn check: consecutive frames' wall directions measure the turn of a
step, and a scan-to-map step that disagrees with it — one that caught up an error of the
frames before it — is widened in the graph by its offset from a frame-to-frame registration."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from localization import LocalizerConfig
from localization.errors import LocalizationConfigError
from localization.geometry import CameraModel, se2_between
from localization.odometry import MotionNoise, OdometryStep
from localization.planar import PlanarParams, PlanarScanOdometry, Scan2D, _quarter_wrap
from localization.synthetic import BoxWorld

# three frames in the default box room, turning left while driving along its south side
POSES = np.array([[0.0, -1.5, 0.0], [0.25, -1.5, 0.1], [0.5, -1.45, 0.25]])
# the gate must pass the 0.2 rad catch-up of the test, as it does for fallback steps
NOISE = MotionNoise(prior_theta=0.1)


@pytest.fixture(scope="module")
def depths() -> tuple[CameraModel, list[np.ndarray]]:
    cam = CameraModel.from_hfov(128, hfov_deg=90.0, height_m=1.25)
    world = BoxWorld()
    return cam, [world.render_depth(p, cam) for p in POSES]


def _turned(
    cam: CameraModel, depths: list[np.ndarray], chi2: float, pose_error: float
) -> tuple[PlanarScanOdometry, OdometryStep]:
    """Frames 0–1 on the true motions, then the odometry's pose turned by ``pose_error``
    (rad) while its map stays right — what a fallback step 0.2 rad off leaves once the map's
    older keyframes outweigh its own; the odometry and frame 1's step."""
    odo = PlanarScanOdometry(cam, params=PlanarParams(turn_chi2=chi2), noise=NOISE)
    odo.step(depths[0], np.zeros(3))
    s1 = odo.step(depths[1], se2_between(POSES[0], POSES[1]))
    odo._pose = odo._pose + np.array([0.0, 0.0, pose_error])
    return odo, s1


def _catch_up(
    cam: CameraModel, depths: list[np.ndarray], chi2: float, pose_error: float = 0.2
) -> tuple[PlanarScanOdometry, OdometryStep, OdometryStep]:
    """:func:`_turned`, then frame 2, whose registration onto the map catches the error up:
    its step is ``pose_error`` off as a relative motion."""
    odo, s1 = _turned(cam, depths, chi2, pose_error)
    s2 = odo.step(depths[2], se2_between(POSES[1], POSES[2]))
    return odo, s1, s2


def test_quarter_wrap_is_modulo_ninety_degrees() -> None:
    q = math.pi / 2
    for a in (0.0, 0.3, -0.3, 0.7, -0.7):
        for k in (-2, -1, 1, 3):
            assert _quarter_wrap(a + k * q) == pytest.approx(a, abs=1e-12)
    assert -q / 2 <= _quarter_wrap(q / 2) < q / 2


def test_a_catch_up_step_is_flagged_and_widened_by_its_offset(
    depths: tuple[CameraModel, list[np.ndarray]],
) -> None:
    cam, d = depths
    _, s1_off, off = _catch_up(cam, d, 0.0)
    _, s1, on = _catch_up(cam, d, 10.83)
    truth = se2_between(POSES[1], POSES[2])
    err = se2_between(truth, on.delta)
    # the odometry is the same either way: only the graph's covariance changes
    np.testing.assert_array_equal(on.delta, off.delta)
    assert err[2] == pytest.approx(-0.2, abs=0.01)
    assert abs(err[2]) > 10 * math.sqrt(off.covariance[2, 2])  # confident and wrong
    assert off.health.turn_disagreement is None and off.health.turn_offset is None
    dis, d_off = on.health.turn_disagreement, on.health.turn_offset
    assert dis is not None and dis == pytest.approx(err[2], abs=0.01)
    assert d_off is not None
    # the frame-to-frame registration recovers the true turn and translation
    np.testing.assert_allclose(d_off, on.delta - truth, atol=0.01)
    np.testing.assert_allclose(on.covariance, off.covariance + np.outer(d_off, d_off))
    assert abs(err[2]) < 1.5 * math.sqrt(on.covariance[2, 2])
    # the ordinary step before it was checked, agreed and kept its covariance
    assert s1.health.turn_disagreement is not None and abs(s1.health.turn_disagreement) < 0.01
    assert s1.health.turn_offset is None
    np.testing.assert_array_equal(s1.covariance, s1_off.covariance)


def test_a_small_disagreement_passes_the_check(
    depths: tuple[CameraModel, list[np.ndarray]],
) -> None:
    cam, d = depths
    _, _, off = _catch_up(cam, d, 0.0, pose_error=0.02)
    _, _, on = _catch_up(cam, d, 10.83, pose_error=0.02)
    dis = on.health.turn_disagreement
    assert dis is not None and 0.01 < abs(dis) < 0.03
    limit = 10.83 * (off.covariance[2, 2] + 2 * 0.0087**2)
    assert dis**2 < limit  # within the gate: nothing changes
    assert on.health.turn_offset is None
    np.testing.assert_array_equal(on.covariance, off.covariance)


def test_without_a_usable_previous_scan_the_offset_is_the_heading_alone(
    depths: tuple[CameraModel, list[np.ndarray]],
) -> None:
    cam, d = depths
    odo, _ = _turned(cam, d, 10.83, 0.2)
    # the previous frame's direction stays, its scan is too small to register onto
    last = odo._last_scan
    assert last is not None
    odo._last_scan = Scan2D(last.points[:3], last.normals[:3], last.weights[:3])
    s2 = odo.step(d[2], se2_between(POSES[1], POSES[2]))
    dis, off = s2.health.turn_disagreement, s2.health.turn_offset
    assert dis is not None and off is not None
    np.testing.assert_array_equal(off, [0.0, 0.0, dis])


def test_a_motion_without_a_frame_skips_the_next_check(
    depths: tuple[CameraModel, list[np.ndarray]],
) -> None:
    cam, d = depths
    odo = PlanarScanOdometry(cam, params=PlanarParams(turn_chi2=10.83), noise=NOISE)
    odo.step(d[0], np.zeros(3))
    half = se2_between(POSES[0], POSES[1]) / 2
    odo.advance(half)  # the turn between the frames is no longer one step's
    s1 = odo.step(d[1], half)
    assert s1.health.turn_disagreement is None and s1.health.turn_offset is None
    s2 = odo.step(d[2], se2_between(POSES[1], POSES[2]))
    assert s2.health.turn_disagreement is not None


@pytest.mark.parametrize("field", ["turn_chi2", "turn_sigma"])
@pytest.mark.parametrize("value", [-1.0, math.nan, math.inf])
def test_bad_turn_settings_raise(field: str, value: Any) -> None:
    with pytest.raises(LocalizationConfigError, match=field):
        kw: dict[str, Any] = {field: value}
        replace(PlanarParams(), **kw)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(icp={"backend": "planar"}, planar={field: value})


@pytest.mark.parametrize("field", ["turn_chi2", "turn_sigma"])
def test_a_bool_is_not_a_turn_setting(field: str) -> None:
    # (the pydantic section converts a JSON true to 1.0 before the parameters see it)
    with pytest.raises(LocalizationConfigError, match=field):
        kw: dict[str, Any] = {field: True}
        replace(PlanarParams(), **kw)


def test_the_check_is_off_by_default_and_on_in_the_actuation_only_setting() -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments.localization_ate import default_experiment_config
    from localization.presets import ACTUATION_TURN_SETTING

    assert PlanarParams().turn_chi2 == 0.0
    assert (
        default_experiment_config("actuation_only").planar.turn_chi2
        == (ACTUATION_TURN_SETTING["turn_chi2"])
    )
    assert default_experiment_config("seed_noisy").planar.turn_chi2 == 0.0
