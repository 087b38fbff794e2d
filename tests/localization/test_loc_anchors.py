"""Keyframe anchors: the planar step's scan information as factors to the map's keyframes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import Episode

from localization import Localizer, LocalizerConfig
from localization.errors import GraphError, LocalizationConfigError, PoseError
from localization.geometry import se2_between, se2_integrate
from localization.graph import PoseGraph
from localization.odometry import SOURCE_ICP, MotionNoise, OdometryStep
from localization.planar import PlanarParams, PlanarScanOdometry, Scan2D, merge_scans_labelled


def _steps(ep: Episode, **params: object) -> list[OdometryStep]:
    odo = PlanarScanOdometry(ep.camera, params=PlanarParams(window=60, **params))  # type: ignore[arg-type]
    return [odo.step(d, ep.odometry[k - 1] if k else np.zeros(3)) for k, d in enumerate(ep.depths)]


@pytest.fixture(scope="module")
def anchored(box_episode: Episode) -> list[OdometryStep]:
    return _steps(box_episode, anchors=3)


def test_merged_points_carry_the_label_of_their_heaviest_input() -> None:
    pts = np.array([[0.01, 0.01], [0.02, 0.01], [1.0, 1.0]])
    nrm = np.tile([1.0, 0.0], (3, 1))
    a = Scan2D(pts[:2], nrm[:2], np.array([1.0, 3.0]))
    b = Scan2D(pts[:2], nrm[:2], np.array([2.0, 1.0]))
    c = Scan2D(pts[2:], nrm[2:], np.array([0.5]))
    merged, labels = merge_scans_labelled([a, b, c], [np.zeros(3)] * 3, 0.03, [7, 8, 9])
    assert len(merged) == 2 and len(labels) == 2
    by_x = dict(zip(np.round(merged.points[:, 0], 1).tolist(), labels.tolist(), strict=True))
    assert by_x == {0.0: 7, 1.0: 9}  # a's 3.0 is the heaviest point of the first cell
    _, none = merge_scans_labelled([a], [np.zeros(3)], 0.03, None)
    assert len(none) == 0


def test_anchors_never_change_the_odometry(
    box_episode: Episode, anchored: list[OdometryStep]
) -> None:
    plain = _steps(box_episode)
    np.testing.assert_array_equal(
        np.array([s.delta for s in plain]), np.array([s.delta for s in anchored])
    )
    assert all(not s.anchors for s in plain)


def test_anchor_measurements_follow_the_odometry_chain(
    box_episode: Episode, anchored: list[OdometryStep]
) -> None:
    chain = se2_integrate(np.zeros(3), np.array([s.delta for s in anchored[1:]]))
    n = 0
    for k, s in enumerate(anchored):
        if s.source == SOURCE_ICP:
            assert 1 <= len(s.anchors) <= 3
        for a in s.anchors:
            assert 1 <= a.frames_back <= k
            rel = se2_between(chain[k - a.frames_back], chain[k])
            np.testing.assert_allclose(a.measured, rel, atol=1e-9)
            np.testing.assert_allclose(a.covariance, a.covariance.T)
            assert np.all(np.linalg.eigvalsh(a.covariance) > 0)
            n += 1
    assert n > len(anchored)  # most steps split over several keyframes
    assert max(a.frames_back for s in anchored for a in s.anchors) > 1


def test_the_split_keeps_the_scan_information(box_episode: Episode) -> None:
    one, three, wide = (
        _steps(box_episode, anchors=1),
        _steps(box_episode, anchors=3),
        _steps(box_episode, anchors=3, anchor_inflation=4.0),
    )
    checked = 0
    for a, b, c in zip(one, three, wide, strict=True):
        if not a.anchors:
            assert not b.anchors
            continue
        info_one = np.linalg.inv(a.anchors[0].covariance)
        info_three = sum(np.linalg.inv(x.covariance) for x in b.anchors)
        info_wide = sum(np.linalg.inv(x.covariance) for x in c.anchors)
        np.testing.assert_allclose(info_three, info_one, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(info_wide, info_one / 4.0, rtol=1e-6, atol=1e-6)
        checked += 1
    assert checked > 10


def test_anchor_settings_are_validated() -> None:
    with pytest.raises(LocalizationConfigError, match="anchors"):
        PlanarParams(anchors=-1)
    with pytest.raises(LocalizationConfigError):
        PlanarParams(anchor_inflation=0.0)
    with pytest.raises(LocalizationConfigError, match="PlanarConfig"):
        LocalizerConfig(planar={"anchor_inflation": float("nan")})


def test_graph_with_anchors_is_the_chain_until_a_closure() -> None:
    rng = np.random.default_rng(3)
    deltas = np.column_stack(
        [rng.uniform(0.1, 0.2, 30), rng.normal(0, 0.02, 30), rng.normal(0, 0.1, 30)]
    )
    chain = se2_integrate(np.zeros(3), deltas)
    g = PoseGraph()
    cov = np.diag([1e-4, 1e-4, 1e-4])
    for k, d in enumerate(deltas, start=1):
        anchors = [
            (j, se2_between(chain[j], chain[k]), cov) for j in (max(0, k - 5), max(0, k - 9))
        ]
        g.add_odometry(d, cov, anchors, (d, 4 * cov))
    np.testing.assert_allclose(g.estimate(), chain, atol=1e-9)
    np.testing.assert_allclose(g.odometry_chain(), chain, atol=1e-12)
    graph, idx = g.batch_graph()
    assert graph.size() == 1 + 3 * 30 and idx == []
    # the anchors shorten the paths through the graph: less drift than the sequence alone
    seq = PoseGraph()
    for d in deltas:
        seq.add_odometry(d, cov)
    assert np.trace(g.relative_covariance(0, 30)) < np.trace(seq.relative_covariance(0, 30))
    # a closure and the batch check still work; GNC starts from the chain
    dec = g.add_loop_closure(0, 30, se2_between(chain[0], chain[30]), cov, gate=False)
    assert dec.accepted
    rep = g.verify_loop_closures()
    assert rep.kept == [dec.closure_id]


def test_bad_anchor_leaves_the_graph_unchanged() -> None:
    g = PoseGraph()
    g.add_odometry((0.1, 0.0, 0.0), np.eye(3) * 1e-4)
    for anchors in (
        [(2, (0.2, 0.0, 0.0), np.eye(3))],
        [(-1, (0.2, 0.0, 0.0), np.eye(3))],
        [(0, (np.nan, 0.0, 0.0), np.eye(3))],
        [(0, (0.2, 0.0, 0.0), -np.eye(3))],
    ):
        with pytest.raises((GraphError, PoseError)):
            g.add_odometry((0.1, 0.0, 0.0), np.eye(3) * 1e-4, anchors, None)
        assert g.n_poses == 2 and g.batch_graph()[0].size() == 2


def test_localizer_takes_the_anchors(box_episode: Episode) -> None:
    ep = box_episode
    planar = {"window": 60, "anchors": 3, "anchor_inflation": 16.0}
    base = {"icp": {"backend": "planar"}, "planar": planar}
    graph = Localizer(LocalizerConfig(mode="pose_graph", **base), ep.camera, ep.poses[0])
    quiet = Localizer(
        LocalizerConfig(mode="pose_graph", loop={"enabled": False}, **base), ep.camera, ep.poses[0]
    )
    icp = Localizer(LocalizerConfig(mode="icp", **base), ep.camera, ep.poses[0])
    for k, d in enumerate(ep.depths):
        u = ep.odometry[k - 1] if k else np.zeros(3)
        for loc in (graph, quiet, icp):
            loc.step(d, u)
    assert graph.graph is not None and quiet.graph is not None
    n_poses = len(ep.depths)
    assert quiet.graph.batch_graph()[0].size() > n_poses  # anchors beyond the sequence
    np.testing.assert_allclose(quiet.trajectory(), icp.trajectory(), atol=1e-6)
    assert any(c.active for c in graph.graph.loop_closures)
    rmse = np.sqrt(np.mean(np.sum((graph.trajectory()[:, :2] - ep.poses[:, :2]) ** 2, axis=1)))
    assert rmse < 0.05


def test_a_step_without_anchors_is_unchanged(box_episode: Episode) -> None:
    ep = box_episode
    steps = _steps(ep, anchors=3)
    stripped = [dataclasses.replace(s, anchors=()) for s in steps]
    cfg = LocalizerConfig(mode="pose_graph", icp={"backend": "planar"}, loop={"enabled": False})
    a = Localizer(cfg, ep.camera, ep.poses[0])
    for k, s in enumerate(stripped):
        a.step_odometry(s, ep.odometry[k - 1] if k else np.zeros(3))
    assert a.graph is not None and a.graph.batch_graph()[0].size() == len(steps)


def test_no_anchor_spans_a_widened_step(box_episode: Episode) -> None:
    # the rival-minima slip of test_loc_planar: step 21 is widened, so it has no anchors and
    # no later step anchors to a keyframe before it (that would undo the widening)
    ep = box_episode
    loose = MotionNoise(prior_xy=0.1, prior_theta=0.12, prior_theta_per_rad=0.2)
    params = PlanarParams(
        window=60, correlative=True, ambiguity_ratio=1e9, prior_start=True, anchors=3
    )
    odo = PlanarScanOdometry(ep.camera, params=params, noise=loose)
    steps = []
    for k, d in enumerate(ep.depths[:40]):
        u = se2_between(ep.poses[k - 1], ep.poses[k]) if k else np.zeros(3)
        if k == 21:
            u = u + np.array([0.0, 0.3, 0.2])
        steps.append(odo.step(d, u))
    assert any(s.anchors and max(a.frames_back for a in s.anchors) > 1 for s in steps[:21])
    widened = [k for k, s in enumerate(steps) if s.health.rivals and not s.anchors]
    assert 21 in widened
    last = max(widened)
    for k in range(last + 1, 40):
        assert all(k - a.frames_back >= last for a in steps[k].anchors)
    assert any(steps[k].anchors for k in range(last + 1, 40))


def test_the_sequential_factor_follows_the_split(box_episode: Episode) -> None:
    split, on_top = (
        _steps(box_episode, anchors=3),
        _steps(box_episode, anchors=3, anchor_split=False),
    )
    n = 0
    for a, b in zip(split, on_top, strict=True):
        if not a.anchors:
            assert a.sequential_covariance is None and b.sequential_covariance is None
            continue
        np.testing.assert_array_equal(a.sequential_covariance, a.prior_covariance)
        np.testing.assert_array_equal(b.sequential_covariance, b.covariance)
        n += 1
    assert n > 10
