"""The planar point-to-line backend: accuracy, heading search, degeneracy, fallbacks, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import Episode
from scipy.spatial import cKDTree

from localization import Localizer, LocalizerConfig
from localization.errors import DepthError, LocalizationConfigError, PoseError
from localization.geometry import (
    CameraModel,
    se2_between,
    se2_compose,
    se2_integrate,
    wrap_angle,
)
from localization.odometry import (
    SOURCE_ICP,
    SOURCE_ICP_PARTIAL,
    SOURCE_PRIOR,
    CloudParams,
    KissIcpOdometry,
    MotionNoise,
    depth_to_base_grid,
)
from localization.pipeline import make_odometry
from localization.planar import (
    WALL_MIN_POINTS,
    PersistentScanMap,
    PlanarParams,
    PlanarScanOdometry,
    Scan2D,
    _length,
    _widen_by_rivals,
    correlative_search,
    merge_scans,
    vertical_scan,
    wall_direction,
)
from localization.presets import PLANAR_SETTING
from localization.synthetic import BoxWorld, biased_odometry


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


def test_covariance_inflation_applies_to_the_scan_not_the_prior() -> None:
    # along a blank wall the step is the prior's: its variance there must be the prior's,
    # not cov_inflation times it (that made long partial stretches look metres uncertain)
    cam = CameraModel.from_hfov(64)
    world = BoxWorld(x0=-5.0, y0=-40.0, x1=1.5, y1=40.0, ceiling=30.0, boxes=())
    prior_var = MotionNoise().prior_covariance((0.0, 0.2, 0.0))[1, 1]
    var = {}
    for inflate in (False, True):
        odo = PlanarScanOdometry(cam, params=PlanarParams(inflate_prior=inflate))
        odo.step(world.render_depth((0.0, 0.0, 0.0), cam), np.zeros(3))
        r = odo.step(world.render_depth((0.0, 0.25, 0.0), cam), (0.0, 0.20, 0.0))
        assert r.source == SOURCE_ICP_PARTIAL
        var[inflate] = r.covariance[1, 1]
    assert 0.9 * prior_var < var[False] <= prior_var + PlanarParams().cov_floor_xy ** 2 + 1e-12
    assert var[True] == pytest.approx(4.0 * var[False], rel=0.1)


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


@pytest.mark.parametrize(
    "extra",
    [{}, {"planar": PLANAR_SETTING, "loop": {"submap": 3}}],
    ids=["defaults", "correlative+submap"],
)
def test_localizer_pose_graph_with_planar_backend(
    box_episode: Episode, extra: dict[str, dict[str, object]]
) -> None:
    ep = box_episode
    cfg = LocalizerConfig(mode="pose_graph", icp={"backend": "planar"}, **extra)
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


def test_loop_closure_verification_against_a_submap(box_episode: Episode) -> None:
    from localization.loop_closure import KeyframeStore, LoopClosureParams

    ep = box_episode
    odo = PlanarScanOdometry(ep.camera)
    steps = [odo.step(d, ep.odometry[k - 1] if k else np.zeros(3)) for k, d in enumerate(ep.depths)]
    i, j = 2, 82
    store = KeyframeStore(LoopClosureParams(submap=3))
    for k in (*range(0, 6), j):
        store.add(k, steps[k].points, steps[k].health.normal_spread, steps[k].scan)
    truth = se2_between(ep.poses[i], ep.poses[j])
    guess = truth + np.array([0.06, -0.04, 0.03])
    near = {m: se2_between(ep.poses[i], ep.poses[m]) for m in (0, 1, 3, 4, 5)}
    ver = store.verify(i, j, guess, near)
    assert ver.accepted, ver.reason
    err = se2_between(truth, ver.measured)
    assert np.hypot(err[0], err[1]) < 0.01 and abs(err[2]) < 0.005
    # it registered against the merged submap, not the keyframe alone; keys without a scan
    # are left out, which leaves the keyframe alone
    alone = store.verify(i, j, guess)
    assert not np.array_equal(ver.measured, alone.measured)
    np.testing.assert_array_equal(store.verify(i, j, guess, {99: near[1]}).measured, alone.measured)


def test_merge_scans_places_each_scan_at_its_pose() -> None:
    cam = CameraModel.from_hfov(64)
    world = BoxWorld()
    base, valid = depth_to_base_grid(world.render_depth((0.0, 0.0, 0.0), cam), cam, CloudParams())
    scan = vertical_scan(base, valid, CloudParams().z_band, PlanarParams())
    pose = np.array([1.0, -0.5, 0.4])
    moved = merge_scans([scan], [pose], 1e-4)  # a grid fine enough to keep every point
    c, s_ = np.cos(0.4), np.sin(0.4)
    expect = scan.points @ np.array([[c, -s_], [s_, c]]).T + pose[:2]
    order = np.lexsort(expect.T[::-1])
    got = np.lexsort(moved.points.T[::-1])
    np.testing.assert_allclose(moved.points[got], expect[order], atol=1e-9)
    assert len(merge_scans([], [], 0.03)) == 0
    both = merge_scans([scan, scan], [np.zeros(3), np.zeros(3)], 0.03)
    np.testing.assert_allclose(both.weights.sum(), 2 * scan.weights.sum())


def test_closure_cloud_is_the_wall_band_at_twice_the_stride() -> None:
    from localization.odometry import depth_to_base_points

    for size, stride in ((64, 1), (100, 3)):
        cam = CameraModel.from_hfov(size)
        d = BoxWorld().render_depth((0.3, -0.2, 0.4), cam)
        r = PlanarScanOdometry(cam, CloudParams(stride=stride)).step(d, np.zeros(3))
        ref = depth_to_base_points(d, cam, CloudParams(stride=2 * stride, voxel=0.05))
        np.testing.assert_array_equal(np.sort(r.points, axis=0), np.sort(ref, axis=0))


def _walls() -> np.ndarray:
    """Map points (M, 2) of a room corner with a box: three walls and two box sides."""
    t = np.linspace(0.0, 1.0, 120)[:, None]
    segs = [((0.0, 0.0), (4.0, 0.0)), ((0.0, 0.0), (0.0, 3.0)), ((4.0, 0.0), (4.0, 2.0))]
    segs += [((2.0, 1.5), (2.6, 1.5)), ((2.6, 1.5), (2.6, 2.2))]
    return np.vstack([np.array(a) + t * (np.array(b) - np.array(a)) for a, b in segs])


def _in_base(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return (points - pose[:2]) @ np.array([[c, -s], [s, c]])


def test_correlative_search_finds_a_far_offset() -> None:
    m = _walls()
    truth = np.array([1.2, 0.9, 0.35])
    scan = _in_base(m, truth)[::3]
    center = truth + np.array([0.2, -0.16, -0.27])  # far outside Gauss-Newton's basin
    best, cost, at_center = correlative_search(scan, m, center, (0.3, 0.4), (0.04, 0.03), 0.1)
    assert np.hypot(*(best[:2] - truth[:2])) < 0.03 and abs(best[2] - truth[2]) < 0.02
    assert cost < 0.1 * at_center
    # the search never leaves its window: a span too small to reach the truth
    near, _, _ = correlative_search(scan, m, center, (0.08, 0.06), (0.04, 0.03), 0.1)
    assert np.all(np.abs(near[:2] - center[:2]) <= 0.08 + 1e-9)
    assert abs(near[2] - center[2]) <= 0.06 + 1e-9


def _correlative_direct(
    points: np.ndarray,
    m: np.ndarray,
    c: np.ndarray,
    span: tuple[float, float],
    step: tuple[float, float],
    cap: float,
) -> tuple[np.ndarray, float, float]:
    """The search with every (heading, x offset, y offset) cell looked up on its own."""
    from scipy.ndimage import distance_transform_edt

    cell = 0.5 * step[0]
    nth, nxy = int(np.floor(span[1] / step[1] + 1e-9)), int(np.floor(span[0] / step[0] + 1e-9))
    th = c[2] + np.arange(-nth, nth + 1) * step[1]
    dxy = np.arange(-nxy, nxy + 1) * step[0]
    rx = np.cos(th)[:, None] * points[:, 0] - np.sin(th)[:, None] * points[:, 1] + c[0]
    ry = np.sin(th)[:, None] * points[:, 0] + np.cos(th)[:, None] * points[:, 1] + c[1]
    reach = dxy[-1] + cap
    lo = np.array([rx.min() - reach, ry.min() - reach])
    shape = np.ceil((np.array([rx.max() + reach, ry.max() + reach]) - lo) / cell).astype(int) + 1
    grid = np.ones(tuple(shape), dtype=bool)
    inside = np.all((m >= lo) & (m <= lo + (shape - 1) * cell + 1e-9), axis=1)
    mk = np.floor((m[inside] - lo) / cell).astype(int)
    grid[mk[:, 0], mk[:, 1]] = False
    g = np.minimum(distance_transform_edt(grid) * cell, cap) ** 2
    best, best_cost, centre_cost = c.copy(), np.inf, np.nan
    for h in range(len(th)):
        for a, ox in enumerate(dxy):
            for b, oy in enumerate(dxy):
                ix = np.floor((rx[h] + ox - lo[0]) / cell).astype(int)
                iy = np.floor((ry[h] + oy - lo[1]) / cell).astype(int)
                cost = float(g[ix, iy].mean())
                if h == nth and a == nxy and b == nxy:
                    centre_cost = cost
                if cost < best_cost:
                    best, best_cost = np.array([c[0] + ox, c[1] + oy, th[h]]), cost
    return best, best_cost, centre_cost


def test_correlative_search_equals_the_cell_by_cell_search() -> None:
    rng = np.random.default_rng(4)
    m = _walls()
    for _ in range(3):
        truth = np.array([1.2, 0.9, 0.35]) + rng.normal(0.0, [0.1, 0.1, 0.1])
        scan = _in_base(m, truth)[::4] + rng.normal(0.0, 0.01, (len(m[::4]), 2))
        center = truth + rng.uniform(-0.2, 0.2, 3)
        got = correlative_search(scan, m, center, (0.2, 0.15), (0.04, 0.03), 0.1)
        want = _correlative_direct(scan, m, center, (0.2, 0.15), (0.04, 0.03), 0.1)
        np.testing.assert_allclose(got[0], want[0], atol=1e-12)
        assert got[1] == pytest.approx(want[1], abs=1e-15)
        assert got[2] == pytest.approx(want[2], abs=1e-15)


def test_truncated_costs_of_several_poses_equal_each_pose_alone() -> None:
    ep_cam = CameraModel.from_hfov(64)
    odo = PlanarScanOdometry(ep_cam)
    m = _walls()
    odo._map = (m, np.tile([0.0, 1.0], (len(m), 1)), cKDTree(m))
    pts = _in_base(m, np.array([1.0, 1.0, 0.2]))[::5]
    poses = [np.array([1.0, 1.0, 0.2]), np.array([1.02, 0.97, 0.25]), np.array([3.0, 3.0, 1.0])]
    batch = odo._truncated_costs(poses, pts)
    assert batch == [odo._truncated_costs([p], pts)[0] for p in poses]
    # the cost itself: residuals along the nearest map point's normal, capped at 5 cm, and
    # the cap for a point with no map point within 10 cm
    for p, got in zip(poses, batch, strict=True):
        c, s = np.cos(p[2]), np.sin(p[2])
        w = pts @ np.array([[c, -s], [s, c]]).T + p[:2]
        d = np.linalg.norm(w[:, None] - m[None], axis=2)
        j = d.argmin(1)
        r = np.where(d.min(1) <= 0.1, np.minimum((w[:, 1] - m[j, 1]) ** 2, 0.05**2), 0.05**2)
        assert got == pytest.approx(float(r.sum()), rel=1e-9)


def test_correlative_search_without_points_or_map_returns_the_centre() -> None:
    c = np.array([0.5, -0.2, 0.1])
    for pts, m in ((np.zeros((0, 2)), _walls()), (_walls(), np.zeros((0, 2)))):
        best, cost, at_center = correlative_search(pts, m, c, (0.2, 0.2), (0.04, 0.03), 0.1)
        np.testing.assert_array_equal(best, c)
        assert cost == pytest.approx(0.01) and at_center == pytest.approx(0.01)


def test_correlative_seed_recovers_a_prior_the_heading_search_does_not(
    box_episode: Episode,
) -> None:
    ep = box_episode
    loose = MotionNoise(prior_xy=0.1, prior_theta=0.12, prior_theta_per_rad=0.2)
    truth = se2_between(ep.poses[20], ep.poses[21])
    # a 0.3 m sideways slip and a 0.2 rad turn error (bare command under actuation noise):
    # the heading search at the prior's translation and Gauss-Newton settle 0.3 m off
    prior = truth + np.array([0.0, 0.3, 0.2])
    errs = {}
    for corr in (False, True):
        odo = PlanarScanOdometry(ep.camera, params=PlanarParams(correlative=corr), noise=loose)
        for k in range(21):
            odo.step(ep.depths[k], se2_between(ep.poses[k - 1], ep.poses[k]) if k else np.zeros(3))
        r = odo.step(ep.depths[21], prior)
        e = se2_between(truth, r.delta)
        errs[corr] = (float(np.hypot(e[0], e[1])), abs(float(e[2])), r.source)
    assert errs[True][0] < 0.02 and errs[True][1] < 0.01, errs
    assert errs[True][2] in (SOURCE_ICP, SOURCE_ICP_PARTIAL)
    assert errs[False][0] > 0.1, errs


def test_correlative_and_seed_settings_are_validated() -> None:
    for bad in (
        {"correlative_step": (0.0, 0.03)},
        {"correlative_max_span": (0.4, -0.1)},
        {"correlative_cap": float("nan")},
        {"correlative_points": 0},
        {"seed_tolerance": (-0.01, 0.003)},
    ):
        with pytest.raises(LocalizationConfigError):
            PlanarParams(**bad)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(planar={"correlative_step": (0.04, 0.0)})


def test_kiss_seed_is_not_calibrated_a_second_time() -> None:
    # the planar backend feeds the seed its already-calibrated prior
    cfg = LocalizerConfig(
        icp={"backend": "planar"}, planar={"kiss_seed": True}, calibration={"enabled": True}
    )
    odo = make_odometry(cfg, CameraModel.from_hfov(64))
    assert isinstance(odo, PlanarScanOdometry) and odo.kiss_seed is not None
    assert odo.calibration is not None and odo.kiss_seed.calibration is None
    kiss_cfg = LocalizerConfig(icp={"backend": "kiss"}, calibration={"enabled": True})
    kiss = make_odometry(kiss_cfg, CameraModel.from_hfov(64))
    assert isinstance(kiss, KissIcpOdometry) and kiss.calibration is not None


def test_rival_minima_widen_the_covariance_but_not_the_estimate(box_episode: Episode) -> None:
    # the slip of the correlative test: the heading search's start settles 0.3 m off, the
    # correlative start on the truth; the loser is reported as a rival and, within the cost
    # ratio, widens the step's covariance by its offset's outer product
    ep = box_episode
    loose = MotionNoise(prior_xy=0.1, prior_theta=0.12, prior_theta_per_rad=0.2)
    truth = se2_between(ep.poses[20], ep.poses[21])
    prior = truth + np.array([0.0, 0.3, 0.2])
    steps = {}
    for ratio in (0.0, 1e9):
        params = PlanarParams(correlative=True, ambiguity_ratio=ratio, prior_start=True)
        odo = PlanarScanOdometry(ep.camera, params=params, noise=loose)
        for k in range(21):
            odo.step(ep.depths[k], se2_between(ep.poses[k - 1], ep.poses[k]) if k else np.zeros(3))
        steps[ratio] = odo.step(ep.depths[21], prior)
    off, on = steps[0.0], steps[1e9]
    np.testing.assert_array_equal(off.delta, on.delta)
    assert off.source == on.source == SOURCE_ICP
    e = se2_between(truth, on.delta)
    assert np.hypot(e[0], e[1]) < 0.02 and abs(e[2]) < 0.01
    assert len(on.health.rivals) >= 1 and len(on.health.rivals) == len(off.health.rivals)
    far = [d for d, ratio in on.health.rivals if np.hypot(d[0], d[1]) > 0.1]
    assert far and all(ratio > 1.0 for _, ratio in on.health.rivals)  # the winner is cheapest
    added = sum(np.outer(d, d) for d, _ in on.health.rivals)
    np.testing.assert_allclose(on.covariance - off.covariance, added, atol=1e-12)
    # a ratio below the rivals' keeps the covariance
    tight = PlanarParams(correlative=True, ambiguity_ratio=0.5, prior_start=True)
    odo = PlanarScanOdometry(ep.camera, params=tight, noise=loose)
    for k in range(21):
        odo.step(ep.depths[k], se2_between(ep.poses[k - 1], ep.poses[k]) if k else np.zeros(3))
    np.testing.assert_array_equal(odo.step(ep.depths[21], prior).covariance, off.covariance)


def test_ambiguity_settings_are_validated() -> None:
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(LocalizationConfigError):
            PlanarParams(ambiguity_ratio=bad)
        with pytest.raises(LocalizationConfigError):
            LocalizerConfig(planar={"ambiguity_ratio": bad})


def test_rivals_never_change_a_later_estimate(box_episode: Episode) -> None:
    # a widened step must not leak into later steps' gates or search windows (the partial
    # steps' uncertainty is carried forward): every delta of a run is bit-identical
    ep = box_episode
    rng = np.random.default_rng(0)
    truth = se2_between(ep.poses[:-1], ep.poses[1:])
    noisy = truth + rng.normal(0.0, [0.05, 0.05, 0.1], truth.shape)
    tight = MotionNoise(prior_xy=0.01, prior_theta=0.1)  # partial steps along the walls
    runs = {}
    for ratio in (0.0, 1e9):
        params = PlanarParams(correlative=True, prior_start=True, ambiguity_ratio=ratio)
        odo = PlanarScanOdometry(ep.camera, params=params, noise=tight)
        runs[ratio] = [
            odo.step(d, noisy[k - 1] if k else np.zeros(3)) for k, d in enumerate(ep.depths)
        ]
    widened = []
    for a, b in zip(runs[0.0], runs[1e9], strict=True):
        np.testing.assert_array_equal(a.delta, b.delta)
        assert a.source == b.source and a.fallback == b.fallback
        if not np.array_equal(a.covariance, b.covariance):
            widened.append(b.source)
            assert np.all(np.linalg.eigvalsh(b.covariance - a.covariance) > -1e-12)
    # widened partial steps are the case that could leak (their uncertainty is carried on)
    assert SOURCE_ICP_PARTIAL in widened, widened


def test_widening_counts_each_separate_basin_once() -> None:
    cov = np.diag([0.01**2, 0.01**2, 0.01**2])
    far = np.array([0.0, 0.0, 0.3])
    twin = far + np.array([0.002, 0.0, 0.001])  # the same basin, reached from another start
    near = np.array([0.02, 0.0, 0.0])  # inside the step's own covariance (χ² 4)
    other = np.array([0.2, 0.0, 0.0])
    out = _widen_by_rivals(cov, [(far, 0.9), (twin, 0.95), (near, 0.5), (other, 1.0)], 1.0)
    np.testing.assert_allclose(out, cov + np.outer(far, far) + np.outer(other, other))
    # above the ratio: ignored
    np.testing.assert_allclose(_widen_by_rivals(cov, [(other, 1.01)], 1.0), cov)


def test_length_gives_numpys_bits() -> None:
    v = np.random.default_rng(4).normal(0.0, 3.0, (7, 5, 2))
    np.testing.assert_array_equal(_length(v), np.linalg.norm(v, axis=-1))


def _box_scan(pose: tuple[float, float, float] = (-1.5, -1.3, 0.0)) -> Scan2D:
    """The box world's walls seen from ``pose`` (outside the central box), base frame."""
    cam = CameraModel.from_hfov(64)
    cp = CloudParams(stride=1)
    base, valid = depth_to_base_grid(BoxWorld().render_depth(pose, cam), cam, cp)
    return vertical_scan(base, valid, cp.z_band, PlanarParams())


def _blocker(m: PersistentScanMap, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, cKDTree]:
    loc = m.local(pose, 100.0)
    return loc.points, loc.normals, cKDTree(loc.points)


def test_persistent_map_keeps_the_first_copy_of_a_wall() -> None:
    scan, pose = _box_scan(), np.zeros(3)
    m = PersistentScanMap(voxel=0.03, block=0.10, cell_scans=5, normal_agreement=0.7)
    m.add(scan, pose)
    first = m.local(pose, 100.0)
    n = len(m)
    assert n == len(first) > 50
    # the same walls seen again from a pose 4 cm off (drift): no second copy of them
    drifted = np.array([0.04, -0.03, 0.0])
    m.add(scan, drifted, _blocker(m, pose))
    assert len(m) == n
    # without the test the drifted copy is added beside the first
    free = PersistentScanMap(voxel=0.03, block=0.0, cell_scans=5, normal_agreement=0.7)
    free.add(scan, pose)
    free.add(scan, drifted, _blocker(free, pose))
    assert len(free) > 1.5 * n
    # a wall first seen from elsewhere is new: it is added
    behind = np.array([0.0, 0.0, np.pi])
    m.add(_box_scan((-1.5, -1.3, np.pi)), behind, _blocker(m, pose))
    assert len(m) > 1.5 * n


def test_persistent_map_cells_average_at_most_cell_scans_scans() -> None:
    scan, pose = _box_scan(), np.zeros(3)
    m = PersistentScanMap(voxel=0.03, block=0.10, cell_scans=2, normal_agreement=0.7)
    for _ in range(3):
        m.add(scan, pose, _blocker(m, pose) if len(m) else None)
    once = merge_scans([scan], [pose], 0.03)
    got = m.local(pose, 100.0)
    np.testing.assert_allclose(np.sort(got.weights), np.sort(2 * once.weights), rtol=1e-12)
    np.testing.assert_allclose(
        got.points[np.lexsort(got.points.T[::-1])],
        once.points[np.lexsort(once.points.T[::-1])],
        atol=1e-12,
    )


def test_persistent_map_local_is_the_cells_within_the_radius() -> None:
    scan, pose = _box_scan(), np.zeros(3)
    m = PersistentScanMap(voxel=0.03, block=0.10, cell_scans=5, normal_agreement=0.7)
    m.add(scan, pose)
    every = m.local(pose, 100.0)
    r = np.hypot(every.points[:, 0], every.points[:, 1])
    radius = float(np.median(r))
    near = m.local(pose, radius)
    assert len(near) == int(np.sum(r <= radius)) and 0 < len(near) < len(every)
    assert np.all(np.hypot(near.points[:, 0], near.points[:, 1]) <= radius)
    assert len(m.local(np.array([50.0, 0.0, 0.0]), 5.0)) == 0
    np.testing.assert_allclose(np.linalg.norm(every.normals, axis=1), 1.0)


def test_persistent_map_odometry_does_not_map_a_revisited_room_twice(
    box_episode: Episode,
) -> None:
    ep = box_episode
    half = (len(ep.depths) - 1) // 2  # the episode is two laps of the same loop
    params = PlanarParams(map_radius=8.0)
    lap = PlanarScanOdometry(ep.camera, params=params)
    first = Episode(ep.camera, ep.poses[: half + 1], ep.odometry[:half], ep.depths[: half + 1])
    _run(lap, first, first.odometry)
    both = PlanarScanOdometry(ep.camera, params=params)
    est = _run(both, ep, ep.odometry)
    assert _rmse(est, ep.poses) < 0.03
    assert lap._persistent is not None and both._persistent is not None
    # the second lap sees the first lap's walls: the map barely grows
    assert len(both._persistent) - len(lap._persistent) < 0.1 * len(lap._persistent)
    again = _run(PlanarScanOdometry(ep.camera, params=params), ep, ep.odometry)
    np.testing.assert_array_equal(again, est)  # deterministic


def test_persistent_map_settings_are_validated() -> None:
    for bad in (
        {"map_radius": -1.0},
        {"map_radius": float("nan")},
        {"map_block": -0.1},
        {"map_cell_scans": 0},
        {"map_radius": 8.0, "anchors": 3},
    ):
        with pytest.raises(LocalizationConfigError):
            PlanarParams(**bad)
        with pytest.raises(LocalizationConfigError):
            LocalizerConfig(planar=bad)


def _scan_with_normals(angles_deg: np.ndarray) -> Scan2D:
    a = np.radians(angles_deg)
    return Scan2D(np.zeros((len(a), 2)), np.c_[np.cos(a), np.sin(a)], np.ones(len(a)))


def test_wall_direction_is_the_right_angle_grid_of_the_normals() -> None:
    rng = np.random.default_rng(3)
    # two walls at right angles, seen from a heading 17° off the building's axes
    normals = np.r_[np.full(60, -17.0), np.full(40, 73.0), np.full(30, 163.0)]
    phi = wall_direction(_scan_with_normals(normals + rng.normal(0, 1.0, 130)), 0.8)
    assert phi is not None and abs(np.degrees(phi) + 17.0) < 0.5
    # the grid is only defined modulo 90°: a normal at 44° and one at −46° are the same line
    phi = wall_direction(_scan_with_normals(np.r_[np.full(50, 44.0), np.full(50, -46.0)]), 0.8)
    assert phi is not None and abs(np.degrees(phi) - 44.0) < 1e-9
    # walls at 0°, 30° and 60° are not on one right-angle grid; too few cells say nothing
    assert wall_direction(_scan_with_normals(np.repeat([0.0, 30.0, 60.0], 40)), 0.8) is None
    assert wall_direction(_scan_with_normals(np.zeros(WALL_MIN_POINTS - 1)), 0.8) is None
    # the box world's walls as the planar scan sees them, from a heading of 0.2 rad
    scan = _box_scan((-1.5, -1.3, 0.2))
    phi = wall_direction(scan, 0.8)
    assert phi is not None and abs(phi + 0.2) < np.radians(0.5)


def test_wall_update_is_a_kalman_step_on_the_heading_and_respects_the_gate() -> None:
    cam = CameraModel.from_hfov(64)
    odo = PlanarScanOdometry(cam, params=PlanarParams(wall_sigma=0.01, wall_gate=0.05))
    pose = np.array([1.0, 2.0, 0.3])
    assert np.array_equal(odo._wall_update(pose, 0.0, -0.3), pose)  # the grid
    var = 0.02**2
    drifted = np.array([1.5, 0.5, 0.3 + 0.03])  # 0.03 rad off the grid (inside the gate)
    out = odo._wall_update(drifted, var, -0.3)
    k = 0.02**2 / (0.02**2 + 0.01**2)
    np.testing.assert_allclose(out[2], drifted[2] - k * 0.03, atol=1e-12)
    assert np.array_equal(out[:2], drifted[:2])  # the translation stays
    # the nearest grid line is the measurement: 90° further round is the same grid
    turned = drifted + np.array([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(odo._wall_update(turned, var, -0.3)[2], out[2] + np.pi / 2)
    # an innovation beyond the gate (a wall off the grid) changes nothing
    off = np.array([1.5, 0.5, 0.3 + 0.08])
    assert np.array_equal(odo._wall_update(off, var, -0.3), off)


def test_refined_wall_grid_is_the_running_mean_of_its_measurements() -> None:
    cam = CameraModel.from_hfov(64)
    sigma = 0.01
    params = PlanarParams(wall_sigma=sigma, wall_grid_refine=True)
    odo = PlanarScanOdometry(cam, params=params)
    # the first direction is 0.02 rad off; every later frame measures the true grid (0.1)
    pose = np.array([0.0, 0.0, 0.0])
    odo._wall_update(pose, 0.0, 0.12)
    assert odo._wall_grid == pytest.approx(0.12) and odo._wall_grid_var == pytest.approx(sigma**2)
    for n in range(1, 6):
        # an exact heading (variance 0) leaves the pose and moves only the grid
        assert np.array_equal(odo._wall_update(pose, 0.0, 0.1), pose)
        assert odo._wall_grid == pytest.approx(0.1 + 0.02 / (n + 1), abs=1e-12)
        assert odo._wall_grid_var == pytest.approx(sigma**2 / (n + 1), rel=1e-12)
    # an uncertain heading shares the innovation with the grid in proportion to the variances
    var, grid, grid_var = 0.02**2, odo._wall_grid, odo._wall_grid_var
    assert grid is not None
    drifted = np.array([1.0, 2.0, 0.03])
    out = odo._wall_update(drifted, var, 0.1)
    nu = (grid - 0.1) - 0.03
    s = var + grid_var + sigma**2
    np.testing.assert_allclose(out[2], 0.03 + var / s * nu, atol=1e-12)
    assert odo._wall_grid == pytest.approx(grid - grid_var / s * nu, abs=1e-12)
    assert np.array_equal(out[:2], drifted[:2])
    # without the refinement the first direction stays the grid
    fixed = PlanarScanOdometry(cam, params=PlanarParams(wall_sigma=sigma))
    fixed._wall_update(pose, 0.0, 0.12)
    fixed._wall_update(pose, 0.0, 0.1)
    assert fixed._wall_grid == pytest.approx(0.12) and fixed._wall_grid_var == 0.0


def test_wall_grid_of_several_frames_is_their_mean_direction() -> None:
    cam = CameraModel.from_hfov(64)
    sigma = 0.01
    odo = PlanarScanOdometry(cam, params=PlanarParams(wall_sigma=sigma, wall_grid_frames=3))
    # three frames measure the grid (heading + φ) as 0.12, 0.09 and 0.09 + 90°: modulo 90°
    # their mean is 0.10, and no heading moves before the third
    for pose, phi in (
        (np.array([0.0, 0.0, 0.0]), 0.12),
        (np.array([0.5, 0.0, 0.3]), -0.21),
        (np.array([1.0, 0.2, 0.3 + np.pi / 2]), -0.21),
    ):
        assert np.array_equal(odo._wall_update(pose, 0.02**2, phi), pose)
    assert odo._wall_grid is not None
    assert np.degrees(odo._wall_grid) == pytest.approx(np.degrees(0.1), abs=1e-3)
    # from then on a direction corrects the heading against that grid
    var = 0.02**2
    drifted = np.array([1.5, 0.5, 0.13])
    out = odo._wall_update(drifted, var, 0.0)
    k = var / (var + sigma**2)
    np.testing.assert_allclose(out[2], 0.13 + k * (odo._wall_grid - 0.13), atol=1e-9)
    # one frame is the first frame's grid, as before
    one = PlanarScanOdometry(cam, params=PlanarParams(wall_sigma=sigma))
    one._wall_update(np.zeros(3), 0.0, 0.12)
    assert one._wall_grid == pytest.approx(0.12)
    with pytest.raises(LocalizationConfigError):
        PlanarParams(wall_grid_frames=0)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(planar={"wall_grid_frames": 0})


def test_wall_direction_bounds_the_heading_drift_of_a_forgetting_map(
    box_episode: Episode,
) -> None:
    # a map of one keyframe and a weak scan information leave the heading to a reported
    # motion that over-reports every turn by 0.03 rad
    ep = box_episode
    odometry = biased_odometry(ep.poses, np.random.default_rng(7), rot_bias=0.03)

    def run(wall_sigma: float) -> np.ndarray:
        params = PlanarParams(window=1, info_scale=0.05, wall_sigma=wall_sigma)
        return _run(PlanarScanOdometry(ep.camera, params=params), ep, odometry)

    off, on = run(0.0), run(0.01)
    heading_off = np.abs(wrap_angle(off[:, 2] - ep.poses[:, 2]))
    heading_on = np.abs(wrap_angle(on[:, 2] - ep.poses[:, 2]))
    assert heading_off.max() > np.radians(10.0)  # the drift is there without it
    assert heading_on.max() < np.radians(1.0)
    assert _rmse(on, ep.poses) < 0.05 < _rmse(off, ep.poses) / 4
    np.testing.assert_array_equal(run(0.01), on)  # deterministic


def test_wall_settings_are_validated() -> None:
    for name, value in (
        ("wall_sigma", -0.01),
        ("wall_sigma", float("inf")),
        ("wall_min_concentration", 0.0),
        ("wall_min_concentration", 1.5),
        ("wall_gate", 0.0),
        ("wall_gate", 1.0),
    ):
        bad = {name: value}
        with pytest.raises(LocalizationConfigError):
            PlanarParams(**bad)  # type: ignore[arg-type]
        with pytest.raises(LocalizationConfigError):
            LocalizerConfig(planar=bad)
