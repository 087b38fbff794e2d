"""The Localizer front class in every mode, on an exactly rendered box-world loop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import Episode

from localization import (
    CameraModel,
    DepthError,
    GraphError,
    LocalizationConfigError,
    LocalizationMode,
    Localizer,
    LocalizerConfig,
    PoseError,
)
from localization.geometry import se2_between
from localization.odometry import SOURCE_PRIOR
from localization.trajectory import ate


def _run(mode: str, ep: Episode, **cfg: object) -> tuple[Localizer, list]:
    loc = Localizer(LocalizerConfig(mode=mode, **cfg), ep.camera, initial_pose=ep.poses[0])
    results = []
    for k, d in enumerate(ep.depths):
        results.append(loc.step(d[..., None], ep.odometry[k - 1] if k else np.zeros(3)))
    return loc, results


@pytest.fixture(scope="module")
def runs(box_episode: Episode) -> dict[str, tuple[Localizer, list]]:
    return {m.value: _run(m.value, box_episode) for m in LocalizationMode}


def test_every_mode_returns_a_full_trajectory(runs: dict, box_episode: Episode) -> None:
    n = len(box_episode.poses)
    for mode, (loc, results) in runs.items():
        assert loc.trajectory().shape == (n, 3), mode
        assert [r.step for r in results] == list(range(n))
        np.testing.assert_allclose(results[0].pose, box_episode.poses[0])
        for r in results:
            assert r.pose.shape == (3,)
            if r.covariance is not None:
                assert r.covariance.shape == (3, 3)
                assert np.all(np.linalg.eigvalsh(r.covariance) > 0)


def test_accuracy_ordering(runs: dict, box_episode: Episode) -> None:
    gt = box_episode.poses
    err = {m: ate(loc.trajectory(), gt).rmse for m, (loc, _) in runs.items()}
    assert err["pose_graph"] <= err["odometry"] / 3
    assert err["icp"] <= err["odometry"] / 3
    # on this exact-depth box loop the closures barely change an already good ICP track
    # (measured 0.071 vs 0.064 m); they must not make it markedly worse
    assert err["pose_graph"] <= 1.25 * err["icp"]
    assert err["filter"] <= err["odometry"] / 2


def test_pose_graph_closes_loops_and_reports_sources(runs: dict) -> None:
    loc, results = runs["pose_graph"]
    accepted = [e for r in results for e in r.loop_closures if e.decision and e.decision.accepted]
    assert accepted, "the second lap revisits the first: closures expected"
    assert all(e.j - e.i >= loc.config.loop.min_gap for e in accepted)
    assert {r.source for r in results[1:]} <= {"icp", "icp_partial", "prior"}
    for r in results:
        assert (r.fallback is None) == (r.source == "icp") or r.step == 0


def test_correction_event_on_a_large_shift(box_episode: Episode) -> None:
    # ICP forced off (a correction gate nothing passes): the biased odometry drifts over one
    # lap; a true closure back to the start must move the past poses and say so
    ep = box_episode
    loc = Localizer(
        LocalizerConfig(
            mode="pose_graph", health={"max_correction_m": 1e-6}, loop={"enabled": False}
        ),
        ep.camera,
        ep.poses[0],
    )
    n = 81
    for k in range(n):
        r = loc.step(ep.depths[k], ep.odometry[k - 1] if k else np.zeros(3))
        assert r.source == "prior"
    drifted = loc.trajectory()
    meas = se2_between(ep.poses[0], ep.poses[n - 1])
    dec, ev = loc.add_loop_closure(0, n - 1, meas, np.diag([0.01**2, 0.01**2, 0.005**2]))
    assert dec.accepted, dec.reason
    assert ev is not None
    assert ev.max_shift > loc.config.graph.correction_threshold
    assert ev.poses.shape == (n, 3) and len(ev.moved) > 0
    np.testing.assert_allclose(ev.poses, loc.trajectory())
    assert ate(loc.trajectory(), ep.poses[:n]).rmse < ate(drifted, ep.poses[:n]).rmse


def test_no_depth_falls_back_and_bad_inputs_raise(box_episode: Episode) -> None:
    ep = box_episode
    loc = Localizer(LocalizerConfig(mode="pose_graph"), ep.camera, ep.poses[0])
    loc.step(ep.depths[0], np.zeros(3))
    r = loc.step(None, ep.odometry[0])
    assert r.source == "prior" and r.fallback == "no depth"
    n = loc.n_steps
    traj = loc.trajectory()
    bad = ep.depths[1].copy()
    bad[0, 0] = np.inf
    for depth, odo, err in [
        (bad, ep.odometry[1], DepthError),
        (np.zeros_like(ep.depths[1]), ep.odometry[1], DepthError),
        (ep.depths[1][:10], ep.odometry[1], DepthError),
        (ep.depths[1], (0.0, np.nan, 0.0), PoseError),
        (ep.depths[1], (0.0, 0.0), PoseError),
    ]:
        with pytest.raises(err):
            loc.step(depth, odo)
    assert loc.n_steps == n
    np.testing.assert_allclose(loc.trajectory(), traj)
    with pytest.raises(GraphError):
        loc.add_loop_closure(0, 99, (0.0, 0.0, 0.0), np.eye(3))
    assert loc.graph is not None and loc.graph.n_poses == n


def test_config_errors() -> None:
    cam = CameraModel.from_hfov(32)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(mode="slam")
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(icp={"voxel_size": "big"})
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(unknown=1)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(loop={"gnc_inlier_chi2": 0.0})
    with pytest.raises(LocalizationConfigError):
        Localizer(LocalizerConfig(), None)
    for bad in ({"max_parked": -1}, {"parked_cycle_steps": -5}, {"parked_confirm_chi2": 0.0}):
        with pytest.raises(LocalizationConfigError):
            Localizer(LocalizerConfig(mode="pose_graph", graph=bad), cam)
    assert LocalizationMode.resolve("Pose_Graph") is LocalizationMode.POSE_GRAPH
    loc = Localizer(LocalizerConfig(mode="odometry"), cam)
    with pytest.raises(GraphError):
        loc.add_loop_closure(0, 1, (0.0, 0.0, 0.0), np.eye(3))


def test_replayed_odometry_equals_direct_run(box_episode: Episode) -> None:
    from localization.pipeline import make_odometry

    ep = box_episode
    n = 50
    direct = Localizer(LocalizerConfig(mode="filter"), ep.camera, ep.poses[0])
    replay = Localizer(LocalizerConfig(mode="filter"), ep.camera, ep.poses[0])
    odo = make_odometry(replay.config, ep.camera)
    for k in range(n):
        u = ep.odometry[k - 1] if k else np.zeros(3)
        a = direct.step(ep.depths[k], u)
        b = replay.step_odometry(odo.step(ep.depths[k], u), u)
        np.testing.assert_allclose(a.pose, b.pose)
    np.testing.assert_allclose(direct.trajectory(), replay.trajectory())


def test_missing_depth_keeps_the_icp_prior_in_step(box_episode: Episode) -> None:
    ep = box_episode
    loc = Localizer(LocalizerConfig(mode="icp"), ep.camera, ep.poses[0])
    n = 30
    for k in range(n):
        u = ep.odometry[k - 1] if k else np.zeros(3)
        loc.step(None if k in (0, 5, 6) else ep.depths[k], u)
    err = ate(loc.trajectory(), ep.poses[:n]).rmse
    assert err < 0.1


def test_localizer_gnc_uses_the_configured_threshold(
    monkeypatch: pytest.MonkeyPatch, box_episode: Episode
) -> None:
    """The Localizer's batch check runs at its config's χ² (default 95 %, not the graph
    method's 99 %)."""
    from localization.consistency import CHI2_3DOF_95
    from localization.graph import GncReport, PoseGraph

    seen: list[float] = []
    original = PoseGraph.verify_loop_closures

    def spy(self: PoseGraph, min_weight: float = 0.5, inlier_chi2: float = 0.0) -> GncReport:
        seen.append(inlier_chi2)
        return original(self, min_weight, inlier_chi2)

    monkeypatch.setattr(PoseGraph, "verify_loop_closures", spy)
    assert LocalizerConfig().loop.gnc_inlier_chi2 == CHI2_3DOF_95
    for chi2 in (CHI2_3DOF_95, 5.0):
        loc, _ = _run("pose_graph", box_episode, loop={"gnc_inlier_chi2": chi2})
        seen.clear()
        loc.verify_loop_closures()
        assert seen == [chi2]


def test_step_heading_scale_scales_the_steps_heading_variance_in_the_graph(
    box_episode: Episode,
) -> None:
    """``graph={"step_heading_scale": f}``: the graph's scan-matched step factors carry
    ``S Σ S`` with ``S = diag(1, 1, √f)`` (heading variance × f, its covariances with x, y ×
    √f); steps on the reported motion's prior (a fallback, or no depth) keep theirs; the
    odometry, and so the graph's poses without closures, are unchanged. Bad values raise
    when the config is built."""
    from localization.pipeline import make_odometry

    ep = box_episode
    n = 12
    base = LocalizerConfig(mode="pose_graph", loop={"enabled": False})
    scaled = LocalizerConfig(
        mode="pose_graph", loop={"enabled": False}, graph={"step_heading_scale": 0.25}
    )
    odo = make_odometry(base, ep.camera)
    steps = [odo.step(ep.depths[k], ep.odometry[k - 1] if k else np.zeros(3)) for k in range(n)]
    locs = [Localizer(c, ep.camera, ep.poses[0]) for c in (base, scaled)]
    for k, st in enumerate(steps):
        u = ep.odometry[k - 1] if k else np.zeros(3)
        for loc in locs:
            loc.step_odometry(st, u)
    # a step on the reported motion's prior (the odometry's fallback), and one without depth
    prior = replace(steps[3], source=SOURCE_PRIOR, fallback="test: ICP not used")
    for loc in locs:
        loc.step_odometry(prior, ep.odometry[n - 1])
        loc.step(None, ep.odometry[n])
    g0, g1 = (loc.graph for loc in locs)
    assert g0 is not None and g1 is not None
    c0, c1 = g0._step_covs.view(), g1._step_covs.view()
    assert len(c0) == n + 1
    assert all(st.source != SOURCE_PRIOR for st in steps[1:])
    s = np.array([1.0, 1.0, 0.5])
    np.testing.assert_allclose(c1[: n - 1], c0[: n - 1] * np.outer(s, s), rtol=1e-12)
    assert np.all(c1[: n - 1, 2, 2] < c0[: n - 1, 2, 2])
    np.testing.assert_array_equal(c1[n - 1 :], c0[n - 1 :])
    np.testing.assert_array_equal(c1[n - 1], prior.covariance)
    np.testing.assert_allclose(locs[1].trajectory(), locs[0].trajectory(), atol=1e-9)
    assert locs[0].graph is not None and locs[0].graph.n_poses == n + 2
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(LocalizationConfigError):
            LocalizerConfig(graph={"step_heading_scale": bad})


def test_the_turn_checks_widening_is_added_after_the_heading_scale(
    box_episode: Episode,
) -> None:
    """A step the planar turn check widened (``HealthReport.turn_offset`` d) enters the
    graph as ``S (Σ − d dᵀ) S + d dᵀ``: the scale applies to the step's own covariance, and
    the widening, the step's measured offset, stays whole."""
    from localization.pipeline import make_odometry

    ep = box_episode
    config = LocalizerConfig(
        mode="pose_graph", loop={"enabled": False}, graph={"step_heading_scale": 0.25}
    )
    odo = make_odometry(config, ep.camera)
    steps = [odo.step(ep.depths[k], ep.odometry[k - 1] if k else np.zeros(3)) for k in range(3)]
    d = np.array([0.03, -0.02, 0.2])
    widened = replace(
        steps[2],
        covariance=steps[2].covariance + np.outer(d, d),
        health=replace(steps[2].health, turn_disagreement=0.2, turn_offset=d),
    )
    loc = Localizer(config, ep.camera, ep.poses[0])
    for k, st in enumerate([*steps[:2], widened]):
        loc.step_odometry(st, ep.odometry[k - 1] if k else np.zeros(3))
    assert loc.graph is not None
    got = loc.graph._step_covs.view()[1]
    s = np.array([1.0, 1.0, 0.5])
    np.testing.assert_allclose(got, steps[2].covariance * np.outer(s, s) + np.outer(d, d))
    assert got[2, 2] > d[2] ** 2
