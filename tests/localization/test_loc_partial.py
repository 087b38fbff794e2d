"""Partial loop closures: a registration that sees one wall direction keeps the heading and
the across-wall translation, and the closure's covariance is widened along the wall."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import Episode

from localization import Localizer, LocalizerConfig
from localization.errors import LocalizationConfigError, LoopClosureError
from localization.geometry import CameraModel, se2_between, wrap_angle
from localization.loop_closure import (
    KeyframeStore,
    LoopClosureParams,
    closure_covariance,
    weak_direction,
)
from localization.planar import PlanarScanOdometry, Scan2D, register_scans
from localization.synthetic import BoxWorld


def _wall_frames(poses: list[tuple[float, float, float]]) -> list:
    """Odometry steps (with scans) at ``poses`` facing one long wall at x = 1.5."""
    cam = CameraModel.from_hfov(64)
    world = BoxWorld(x0=-5.0, y0=-40.0, x1=1.5, y1=40.0, ceiling=30.0, boxes=())
    odo = PlanarScanOdometry(cam)
    out, prev = [], np.zeros(3)
    for p in poses:
        out.append(odo.step(world.render_depth(p, cam), se2_between(prev, np.array(p))))
        prev = np.array(p)
    return out


def test_weak_direction_is_the_wall_direction_in_the_registered_frame() -> None:
    # the information of a pose over (x, y) in i's frame and θ: x fixed by a wall at x = const
    info = np.diag([400.0, 0.0, 900.0])
    for theta in (0.0, 0.4, -1.2):
        v, ratio = weak_direction(np.array([0.3, -0.2, theta]), info)
        assert ratio == pytest.approx(0.0, abs=1e-12)
        # i's y axis seen from j's frame
        np.testing.assert_allclose(abs(v @ np.array([math.sin(theta), math.cos(theta)])), 1.0)
    v, ratio = weak_direction(np.zeros(3), np.diag([400.0, 100.0, 900.0]))
    assert ratio == pytest.approx(0.25)
    np.testing.assert_allclose(abs(v[1]), 1.0)
    # the heading is marginalised out: a y-θ coupling makes y weaker than its diagonal says
    coupled = np.array([[400.0, 0.0, 0.0], [0.0, 100.0, 90.0], [0.0, 90.0, 90.0]])
    assert weak_direction(np.zeros(3), coupled)[1] == pytest.approx(10.0 / 400.0)
    assert weak_direction(np.zeros(3), np.zeros((3, 3)))[1] == 0.0
    with pytest.raises(LoopClosureError, match="information"):
        weak_direction(np.zeros(3), np.eye(2))
    with pytest.raises(LoopClosureError, match="information"):
        weak_direction(np.zeros(3), np.full((3, 3), np.nan))


def test_closure_covariance_widens_only_a_weak_direction() -> None:
    info = np.diag([400.0, 2.0, 900.0])  # ratio 0.005
    plain = LoopClosureParams()
    cov, weak = closure_covariance(np.zeros(3), info, plain)
    np.testing.assert_array_equal(cov, plain.covariance())  # partial_ratio 0: off
    assert weak is None
    p = LoopClosureParams(partial_ratio=0.05, partial_sigma=3.0)
    cov, weak = closure_covariance(np.array([0.0, 0.0, 0.5]), info, p)
    assert weak is not None
    base = p.covariance()
    np.testing.assert_allclose(cov - base, np.pad(9.0 * np.outer(weak, weak), ((0, 1), (0, 1))))
    assert weak @ cov[:2, :2] @ weak == pytest.approx(9.0 + p.sigma_xy**2)
    assert cov[2, 2] == base[2, 2]  # the heading keeps its σ
    # well constrained, or no information at all (point-to-point ICP): not widened
    for i in (np.diag([400.0, 100.0, 900.0]), None):
        cov, weak = closure_covariance(np.zeros(3), i, p)
        np.testing.assert_array_equal(cov, base)
        assert weak is None
    for bad in (
        {"partial_ratio": -0.1},
        {"partial_ratio": 1.0},
        {"partial_sigma": 0.0},
        {"partial_sigma": float("inf")},
    ):
        with pytest.raises(LocalizationConfigError, match="partial"):
            LoopClosureParams(**bad)  # type: ignore[arg-type]
    with pytest.raises(LocalizationConfigError, match="partial"):
        LocalizerConfig(loop={"partial_ratio": 2.0})


def test_a_single_wall_closure_is_partial_and_keeps_the_heading() -> None:
    # frame 0 and frame 2 see the same wall; frame 2 stands 0.5 m along it, turned 0.1 rad
    truth = [(0.0, 0.0, 0.0), (0.0, 0.25, 0.05), (0.0, 0.5, 0.1)]
    steps = _wall_frames(truth)
    params = LoopClosureParams(min_points=10, partial_ratio=0.05)
    store = KeyframeStore(params)
    for k in (0, 2):
        assert steps[k].scan is not None
        assert steps[k].health.normal_spread < 0.02  # one wall direction
        store.add(k, steps[k].points, steps[k].health.normal_spread, steps[k].scan)
    rel = se2_between(np.array(truth[0]), np.array(truth[2]))
    # the guess is 0.3 m off along the wall, 4 cm across it and 0.04 rad in heading
    guess = rel + np.array([0.04, 0.3, 0.04])
    ver = store.verify(0, 2, guess)
    assert ver.accepted, ver.reason
    assert ver.weak is not None and "partial" in ver.reason
    err = se2_between(ver.measured, rel)  # truth in the measured frame
    assert abs(float(wrap_angle(err[2]))) < 0.005  # the heading is the scan's
    along = ver.weak @ err[:2]
    across = np.array([-ver.weak[1], ver.weak[0]]) @ err[:2]
    assert abs(across) < 0.01  # so is the translation across the wall
    assert abs(along) > 0.2  # along it the guess stays: that is what the widening is for
    assert ver.covariance is not None
    m2_partial = err @ np.linalg.solve(ver.covariance, err)
    m2_plain = err @ np.linalg.solve(params.covariance(), err)
    assert m2_partial < 1.0 < 10.0 < m2_plain
    # the same pair with the partial closures off: the plain covariance, no weak direction
    off = KeyframeStore(LoopClosureParams(min_points=10))
    for k in (0, 2):
        off.add(k, steps[k].points, steps[k].health.normal_spread, steps[k].scan)
    plain = off.verify(0, 2, guess)
    assert plain.accepted and plain.weak is None
    np.testing.assert_array_equal(plain.measured, ver.measured)
    assert plain.covariance is not None
    np.testing.assert_array_equal(plain.covariance, params.covariance())
    # the widened direction is the registration's own weak direction
    assert steps[2].scan is not None and steps[0].scan is not None
    pose, info, _, _ = register_scans(steps[2].scan, steps[0].scan, guess)
    v, ratio = weak_direction(pose, info)
    assert ratio < 0.05
    np.testing.assert_allclose(abs(v @ ver.weak), 1.0, atol=1e-9)


def test_localizer_adds_closures_with_the_verification_covariance(box_episode: Episode) -> None:
    ep = box_episode
    # partial_ratio near 1 makes every planar closure partial: the graph must carry the
    # widened covariance, not the plain one
    cfg = LocalizerConfig(
        mode="pose_graph",
        icp={"backend": "planar"},
        loop={"partial_ratio": 0.999, "partial_sigma": 2.0},
    )
    loc = Localizer(cfg, ep.camera, ep.poses[0])
    for k, d in enumerate(ep.depths):
        loc.step(d, ep.odometry[k - 1] if k else np.zeros(3))
    assert loc.graph is not None
    recs = loc.graph.loop_closures
    assert recs
    plain = LoopClosureParams().covariance()
    for rec in recs:
        widened = rec.covariance[:2, :2] - plain[:2, :2]
        assert np.trace(widened) == pytest.approx(4.0)  # σ² along one unit direction
        assert np.linalg.matrix_rank(widened, tol=1e-9) == 1
        assert rec.covariance[2, 2] == plain[2, 2]
    # off (the library default): every closure with the plain covariance
    loc = Localizer(
        LocalizerConfig(mode="pose_graph", icp={"backend": "planar"}), ep.camera, ep.poses[0]
    )
    for k, d in enumerate(ep.depths):
        loc.step(d, ep.odometry[k - 1] if k else np.zeros(3))
    assert loc.graph is not None and loc.graph.loop_closures
    for rec in loc.graph.loop_closures:
        np.testing.assert_array_equal(rec.covariance, plain)


def test_second_tier_keyframes_only_fill_free_candidate_slots() -> None:
    from localization.loop_closure import find_candidates

    est = np.zeros((40, 3))
    est[:, 0] = np.linspace(0.0, 0.39, 40)  # all within the radius of the query
    p = LoopClosureParams(min_gap=10, max_candidates=3)
    first = np.zeros(40, dtype=bool)
    second = np.zeros(40, dtype=bool)
    first[[2, 5]] = True
    second[[26, 27, 28, 29]] = True  # nearer the query (39) than any first-tier key
    assert find_candidates(est, 39, p, first) == [5, 2]
    # the nearest second-tier key takes the one free slot; it never displaces 5 or 2
    assert find_candidates(est, 39, p, first, second) == [5, 2, 29]
    # a key in both masks is ranked with the first tier only, and never listed twice
    second[5] = True
    assert find_candidates(est, 39, p, first, second) == [5, 2, 29]
    first[[8, 11]] = True
    assert find_candidates(est, 39, p, first, second) == [11, 8, 5]


def test_keyframe_tiers_follow_points_spread_and_scans() -> None:
    p = LoopClosureParams(
        min_points=100, min_normal_spread=0.05, partial_min_points=40, partial_ratio=0.05
    )
    store = KeyframeStore(p)
    rng = np.random.default_rng(0)
    scan = Scan2D(np.zeros((3, 2)), np.tile([1.0, 0.0], (3, 1)), np.ones(3))

    def cloud(n: int) -> np.ndarray:
        return rng.uniform(-3.0, 3.0, (n, 3)) * np.array([1.0, 1.0, 0.3])

    store.add(0, cloud(400), 0.3, scan)  # full: enough points, two directions
    store.add(1, cloud(400), 0.0, scan)  # one wall direction: second tier
    store.add(2, cloud(60), 0.3, scan)  # few points: second tier
    store.add(3, cloud(10), 0.3, scan)  # too few for either
    store.add(4, cloud(400), 0.0)  # no planar scan: no registration information, no tier
    full, second = store.tiers(6)
    assert full.tolist() == [True, False, False, False, False, False]
    assert second.tolist() == [False, True, True, False, False, False]
    assert store.tiers(2)[0].tolist() == [True, False]  # a shorter estimate: a prefix
    store.add(10, cloud(400), 0.3, scan)  # keys need not be consecutive
    store.add(0, cloud(60), 0.3, scan)  # re-adding a key replaces its tier
    full, second = store.tiers(12)
    assert np.flatnonzero(full).tolist() == [10]
    assert np.flatnonzero(second).tolist() == [0, 1, 2]
    with pytest.raises(LoopClosureError, match="key must be >= 0"):
        store.add(-1, cloud(400), 0.3, scan)
    assert len(store) == 6 and -1 not in store
    assert not KeyframeStore(LoopClosureParams()).tiers(3)[1].any()
    with pytest.raises(LocalizationConfigError, match="partial_min_points"):
        LoopClosureParams(partial_min_points=-1)
    with pytest.raises(LocalizationConfigError, match="needs partial_ratio"):
        LoopClosureParams(partial_min_points=60)
    with pytest.raises(LocalizationConfigError, match="must not exceed min_points"):
        LoopClosureParams(partial_min_points=500, partial_ratio=0.05)
    # below min_points a pair is verified only by scan registration (which knows what it
    # leaves open); without scans it is turned away
    bare = KeyframeStore(p)
    bare.add(0, cloud(60), 0.3)
    bare.add(1, cloud(60), 0.3)
    ver = bare.verify(0, 1, np.zeros(3))
    assert not ver.accepted and ver.reason == "too few keyframe points"
