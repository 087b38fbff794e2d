"""KISS-ICP odometry with the reported motion as prior, the health check and its fallbacks."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import Episode

from localization import LocalizerConfig
from localization.errors import DepthError, LocalizationConfigError, PoseError
from localization.geometry import CameraModel, se2_compose, se2_integrate
from localization.odometry import (
    SOURCE_ICP,
    SOURCE_ICP_PARTIAL,
    SOURCE_PRIOR,
    CloudParams,
    DeadReckoning,
    HealthParams,
    KissIcpOdometry,
    MotionNoise,
    depth_to_base_grid,
    depth_to_base_points,
)
from localization.synthetic import BoxWorld


def _run(odo: KissIcpOdometry, ep: Episode) -> tuple[np.ndarray, list[str]]:
    est = [ep.poses[0]]
    sources = []
    for k, d in enumerate(ep.depths):
        r = odo.step(d, ep.odometry[k - 1] if k else np.zeros(3))
        if k:
            est.append(se2_compose(est[-1], r.delta))
            sources.append(r.source)
    return np.array(est), sources


def test_icp_beats_dead_reckoning_on_a_loop(box_episode: Episode) -> None:
    ep = box_episode
    est, sources = _run(KissIcpOdometry(ep.camera, CloudParams(stride=2)), ep)
    dr = se2_integrate(ep.poses[0], ep.odometry)
    e_icp = np.sqrt(np.mean(np.sum((est[:, :2] - ep.poses[:, :2]) ** 2, axis=1)))
    e_dr = np.sqrt(np.mean(np.sum((dr[:, :2] - ep.poses[:, :2]) ** 2, axis=1)))
    assert e_icp < e_dr / 5
    assert e_icp < 0.10
    assert sources.count(SOURCE_ICP) > len(sources) // 2


def test_blank_wall_is_degenerate_and_keeps_the_prior_along_it() -> None:
    cam = CameraModel.from_hfov(64)
    # one wall 1.5 m ahead, the side walls far outside the view
    world = BoxWorld(x0=-5.0, y0=-40.0, x1=1.5, y1=40.0, ceiling=30.0, boxes=())
    odo = KissIcpOdometry(cam, CloudParams(stride=1, max_range=10.0))
    truth = [np.zeros(3), np.array([0.0, 0.25, 0.0])]  # slide along the wall
    prior = np.array([0.0, 0.20, 0.0])  # reported motion is 5 cm short
    odo.step(world.render_depth(truth[0], cam), np.zeros(3))
    r = odo.step(world.render_depth(truth[1], cam), prior)
    assert r.source == SOURCE_ICP_PARTIAL
    assert r.fallback is not None and "degenerate" in r.fallback
    assert r.health.normal_spread < 0.02
    # the along-wall (y) component is the prior's; the covariance says it is uncertain there
    assert r.delta[1] == pytest.approx(0.20, abs=1e-3)
    assert r.covariance[1, 1] > 4 * r.covariance[0, 0]


def test_few_points_falls_back_to_prior() -> None:
    cam = CameraModel.from_hfov(64)
    odo = KissIcpOdometry(cam, CloudParams(stride=1), health=HealthParams(min_points=50))
    d = np.zeros((64, 64), np.float32)
    odo.step(BoxWorld().render_depth((0.0, 0.0, 0.0), cam), np.zeros(3))
    d[30:32, 30:32] = 2.0  # four valid pixels
    r = odo.step(d, (0.25, 0.0, 0.0))
    assert r.source == SOURCE_PRIOR and r.fallback is not None and "few points" in r.fallback
    np.testing.assert_allclose(r.delta, [0.25, 0.0, 0.0])
    np.testing.assert_allclose(r.covariance, MotionNoise().prior_covariance((0.25, 0, 0)))


def test_large_correction_falls_back(box_episode: Episode) -> None:
    ep = box_episode
    odo = KissIcpOdometry(
        ep.camera, CloudParams(stride=2), health=HealthParams(max_correction_m=1e-4)
    )
    odo.step(ep.depths[0], np.zeros(3))
    r = odo.step(ep.depths[1], ep.odometry[0])
    assert r.source == SOURCE_PRIOR
    assert r.fallback is not None and "correction" in r.fallback
    assert r.health.correction is not None


def test_bad_input_raises_and_leaves_state(box_episode: Episode) -> None:
    ep = box_episode
    a = KissIcpOdometry(ep.camera, CloudParams(stride=2))
    b = KissIcpOdometry(ep.camera, CloudParams(stride=2))
    a.step(ep.depths[0], np.zeros(3))
    b.step(ep.depths[0], np.zeros(3))
    bad_nan = ep.depths[1].copy()
    bad_nan[5, 5] = np.nan
    with pytest.raises(DepthError):
        a.step(bad_nan, ep.odometry[0])
    with pytest.raises(DepthError):
        a.step(np.zeros_like(ep.depths[1]), ep.odometry[0])
    with pytest.raises(DepthError):
        a.step(ep.depths[1][:, :-1], ep.odometry[0])
    with pytest.raises(PoseError):
        a.step(ep.depths[1], (np.inf, 0.0, 0.0))
    ra = a.step(ep.depths[1], ep.odometry[0])
    rb = b.step(ep.depths[1], ep.odometry[0])
    np.testing.assert_allclose(ra.delta, rb.delta)


def test_dead_reckoning_and_cloud_band() -> None:
    d, cov = DeadReckoning().step((0.25, 0.0, 0.1))
    np.testing.assert_allclose(d, [0.25, 0.0, 0.1])
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    cam = CameraModel.from_hfov(32)
    pts = depth_to_base_points(BoxWorld().render_depth((0, 0, 0), cam), cam, CloudParams(stride=1))
    assert len(pts) > 0 and pts[:, 2].min() >= 0.1 and pts[:, 2].max() <= 2.0


def _snapped(depth: np.ndarray) -> np.ndarray:
    """The depth a 2 x 2 block sensor delivers: each pixel the reading of its block's first."""
    out = depth.copy()
    out[:, 1::2] = out[:, 0::2][:, : out[:, 1::2].shape[1]]
    out[1::2, :] = out[0::2, :][: out[1::2, :].shape[0]]
    return out


def test_depth_block_back_projects_every_pixel_along_its_blocks_ray() -> None:
    cam = CameraModel.from_hfov(64)
    clean = BoxWorld().render_depth((0.3, -0.2, 0.4), cam)
    snapped = _snapped(clean)
    ref, ref_ok = depth_to_base_grid(clean, cam, CloudParams(stride=1))
    got, ok = depth_to_base_grid(snapped, cam, CloudParams(stride=1, depth_block=2))
    src = np.ix_(np.arange(64) & ~1, np.arange(64) & ~1)
    np.testing.assert_array_equal(ok, ref_ok[src])
    np.testing.assert_allclose(got[ok], ref[src][ok], atol=1e-12)
    # read at their own rays, the odd pixels' copies sit off the walls by up to a pixel
    ghost, _ = depth_to_base_grid(snapped, cam, CloudParams(stride=1))
    assert np.abs(ghost[ok] - ref[src][ok]).max() > 0.01
    # at stride 2 only the blocks' first pixels are read: the same cloud with either setting
    a, _ = depth_to_base_grid(snapped, cam, CloudParams(stride=2, depth_block=2))
    b, _ = depth_to_base_grid(snapped, cam, CloudParams(stride=2))
    np.testing.assert_array_equal(a, b)
    # a pooled 2 x 2 block of such a sensor is one reading at its first pixel's ray
    pooled, pok = depth_to_base_grid(snapped, cam, CloudParams(stride=2, pool=True, depth_block=2))
    np.testing.assert_allclose(pooled[pok], b[pok], atol=1e-12)
    with pytest.raises(LocalizationConfigError):
        CloudParams(depth_block=0)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(cloud={"depth_block": 0})
