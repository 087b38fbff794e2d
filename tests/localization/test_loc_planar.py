"""The planar point-to-line backend: accuracy, heading search, degeneracy, fallbacks, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import Episode

from localization import Localizer, LocalizerConfig
from localization.errors import DepthError, LocalizationConfigError, PoseError
from localization.geometry import CameraModel, se2_between, se2_compose, se2_integrate
from localization.odometry import (
    SOURCE_ICP,
    SOURCE_ICP_PARTIAL,
    SOURCE_PRIOR,
    CloudParams,
    KissIcpOdometry,
    MotionNoise,
)
from localization.pipeline import make_odometry
from localization.planar import PlanarParams, PlanarScanOdometry, vertical_scan
from localization.synthetic import BoxWorld


def _run(
    odo: PlanarScanOdometry | KissIcpOdometry, ep: Episode, odometry: np.ndarray
) -> np.ndarray:
    est = [ep.poses[0]]
    for k, d in enumerate(ep.depths):
        r = odo.step(d, odometry[k - 1] if k else np.zeros(3))
        if k:
            est.append(se2_compose(est[-1], r.delta))
    return np.array(est)


def _rmse(est: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, axis=1))))


def test_planar_beats_dead_reckoning_on_a_loop(box_episode: Episode) -> None:
    ep = box_episode
    est = _run(PlanarScanOdometry(ep.camera), ep, ep.odometry)
    dr = se2_integrate(ep.poses[0], ep.odometry)
    assert _rmse(est, ep.poses) < _rmse(dr, ep.poses) / 10
    assert _rmse(est, ep.poses) < 0.03


def test_exact_prior_and_depth_stay_exact_where_kiss_drifts(box_episode: Episode) -> None:
    # the sampling-pattern bias of point-to-point ICP, absent with point-to-line residuals
    ep = box_episode
    truth = se2_between(ep.poses[:-1], ep.poses[1:])
    planar = _rmse(_run(PlanarScanOdometry(ep.camera), ep, truth), ep.poses)
    kiss = _rmse(_run(KissIcpOdometry(ep.camera, CloudParams(stride=2)), ep, truth), ep.poses)
    assert planar < 0.01
    assert planar < kiss


def test_heading_search_recovers_a_far_off_prior(box_episode: Episode) -> None:
    ep = box_episode
    loose = MotionNoise(prior_xy=0.05, prior_theta=0.1, prior_theta_per_rad=0.2)
    odo = PlanarScanOdometry(ep.camera, noise=loose)
    odo.step(ep.depths[0], np.zeros(3))
    truth = se2_between(ep.poses[0], ep.poses[1])
    prior = truth + np.array([0.08, -0.05, 0.25])  # 0.25 rad heading error
    r = odo.step(ep.depths[1], prior)
    assert r.source in (SOURCE_ICP, SOURCE_ICP_PARTIAL)
    err = se2_between(truth, r.delta)
    assert abs(err[2]) < 0.01 and np.hypot(err[0], err[1]) < 0.02
    without = PlanarScanOdometry(ep.camera, params=PlanarParams(heading_step=0.0), noise=loose)
    without.step(ep.depths[0], np.zeros(3))
    r0 = without.step(ep.depths[1], prior)
    assert abs(se2_between(truth, r0.delta)[2]) > abs(err[2])


def test_blank_wall_keeps_the_prior_along_it() -> None:
    cam = CameraModel.from_hfov(64)
    world = BoxWorld(x0=-5.0, y0=-40.0, x1=1.5, y1=40.0, ceiling=30.0, boxes=())
    odo = PlanarScanOdometry(cam)
    odo.step(world.render_depth((0.0, 0.0, 0.0), cam), np.zeros(3))
    r = odo.step(world.render_depth((0.0, 0.25, 0.0), cam), (0.0, 0.20, 0.0))
    assert r.source == SOURCE_ICP_PARTIAL
    assert r.fallback is not None and "degenerate" in r.fallback
    assert r.health.normal_spread < 0.02
    assert r.delta[1] == pytest.approx(0.20, abs=2e-3)  # along the wall: the prior's
    assert abs(r.delta[0]) < 2e-3  # across the wall: the scan's (no motion)
    assert r.covariance[1, 1] > 4 * r.covariance[0, 0]


def test_few_points_and_poor_match_fall_back() -> None:
    cam = CameraModel.from_hfov(64)
    odo = PlanarScanOdometry(cam)
    odo.step(BoxWorld().render_depth((0.0, 0.0, 0.0), cam), np.zeros(3))
    d = np.zeros((64, 64), np.float32)
    d[30:32, 30:32] = 2.0
    r = odo.step(d, (0.25, 0.0, 0.0))
    assert r.source == SOURCE_PRIOR and r.fallback is not None and "few points" in r.fallback
    np.testing.assert_allclose(r.delta, [0.25, 0.0, 0.0])
    np.testing.assert_allclose(r.covariance, MotionNoise().prior_covariance((0.25, 0, 0)))
    # a view of somewhere else entirely: nothing in the local map lines up
    other = BoxWorld(x0=-9.0, y0=-1.0, x1=0.6, y1=1.0, boxes=())
    r2 = odo.step(other.render_depth((0.0, 0.0, 0.0), cam), (0.0, 0.0, 0.0))
    assert r2.source == SOURCE_PRIOR and r2.fallback is not None


def test_bad_input_raises_and_leaves_state(box_episode: Episode) -> None:
    ep = box_episode
    a, b = PlanarScanOdometry(ep.camera), PlanarScanOdometry(ep.camera)
    a.step(ep.depths[0], np.zeros(3))
    b.step(ep.depths[0], np.zeros(3))
    bad = ep.depths[1].copy()
    bad[5, 5] = np.inf
    for depth, odo, err in (
        (bad, ep.odometry[0], DepthError),
        (np.zeros_like(ep.depths[1]), ep.odometry[0], DepthError),
        (ep.depths[1][:-1], ep.odometry[0], DepthError),
        (ep.depths[1], (np.nan, 0.0, 0.0), PoseError),
        (ep.depths[1], (0.0, 0.0), PoseError),
    ):
        with pytest.raises(err):
            a.step(depth, odo)
    np.testing.assert_array_equal(a.pose, b.pose)
    ra, rb = a.step(ep.depths[1], ep.odometry[0]), b.step(ep.depths[1], ep.odometry[0])
    np.testing.assert_array_equal(ra.delta, rb.delta)
    np.testing.assert_array_equal(ra.covariance, rb.covariance)
    assert np.all(np.linalg.eigvalsh(ra.covariance) > 0)


def test_params_and_config_validation() -> None:
    with pytest.raises(LocalizationConfigError):
        PlanarParams(voxel=0.0)
    with pytest.raises(LocalizationConfigError):
        PlanarParams(min_fitness=1.5)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(icp={"backend": "lidar"})
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(planar={"no_such_field": 1})


def test_scan_normals_face_the_sensor_and_are_unit() -> None:
    cam = CameraModel.from_hfov(64)
    from localization.odometry import depth_to_base_grid

    base, valid = depth_to_base_grid(
        BoxWorld().render_depth((0.0, 0.0, 0.3), cam), cam, CloudParams(stride=1)
    )
    s = vertical_scan(base, valid, (0.1, 2.0), PlanarParams())
    assert len(s) > 50
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-9)
    assert np.all(np.einsum("ij,ij->i", s.normals, s.points) < 0)


def test_localizer_pose_graph_with_planar_backend(box_episode: Episode) -> None:
    ep = box_episode
    cfg = LocalizerConfig(mode="pose_graph", icp={"backend": "planar"})
    assert isinstance(make_odometry(cfg, ep.camera), PlanarScanOdometry)
    loc = Localizer(cfg, ep.camera, ep.poses[0])
    for k, d in enumerate(ep.depths):
        loc.step(d, ep.odometry[k - 1] if k else np.zeros(3))
    est = loc.trajectory()
    assert est.shape == ep.poses.shape
    assert _rmse(est, ep.poses) < 0.05
    assert any(c.active for c in loc.graph.loop_closures) if loc.graph else False


def test_loop_closure_verification_uses_the_scans(box_episode: Episode) -> None:
    from localization.loop_closure import KeyframeStore, LoopClosureParams

    ep = box_episode
    odo = PlanarScanOdometry(ep.camera)
    steps = [odo.step(d, ep.odometry[k - 1] if k else np.zeros(3)) for k, d in enumerate(ep.depths)]
    # the tour is back at its start pose after one lap (80 actions): a true loop closure
    i, j = 2, 82
    assert np.allclose(ep.poses[i], ep.poses[j], atol=1e-6)
    store = KeyframeStore(LoopClosureParams())
    for k in (i, j):
        assert steps[k].scan is not None
        store.add(k, steps[k].points, steps[k].health.normal_spread, steps[k].scan)
    truth = se2_between(ep.poses[i], ep.poses[j])
    ver = store.verify(i, j, truth + np.array([0.06, -0.04, 0.03]))
    assert ver.accepted, ver.reason
    err = se2_between(truth, ver.measured)
    assert np.hypot(err[0], err[1]) < 0.01 and abs(err[2]) < 0.005
    assert ver.icp is not None and ver.icp.iterations == 0  # point-to-line, not icp_se2


def test_closure_cloud_is_the_wall_band_at_twice_the_stride() -> None:
    from localization.odometry import depth_to_base_points

    for size, stride in ((64, 1), (100, 3)):
        cam = CameraModel.from_hfov(size)
        d = BoxWorld().render_depth((0.3, -0.2, 0.4), cam)
        r = PlanarScanOdometry(cam, CloudParams(stride=stride)).step(d, np.zeros(3))
        ref = depth_to_base_points(d, cam, CloudParams(stride=2 * stride, voxel=0.05))
        np.testing.assert_array_equal(np.sort(r.points, axis=0), np.sort(ref, axis=0))
