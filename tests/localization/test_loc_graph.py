"""iSAM2 pose graph: recovery, loop closures, gating, GNC, corrections, typed errors."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from localization.errors import GraphError, PoseError
from localization.geometry import se2_between, se2_compose, se2_integrate
from localization.graph import PoseGraph
from localization.io import optimize_batch

ODO_COV = np.diag([0.02**2, 0.02**2, 0.01**2])
LC_COV = np.diag([0.01**2, 0.01**2, 0.005**2])


def _square_loop(n_side: int = 10, laps: int = 2) -> np.ndarray:
    deltas = []
    for _ in range(laps * 4):
        deltas += [np.array([0.3, 0.0, 0.0])] * n_side + [np.array([0.0, 0.0, np.pi / 2])]
    return se2_integrate((0.0, 0.0, 0.0), np.array(deltas))


def _noisy_graph(truth: np.ndarray, seed: int = 0) -> tuple[PoseGraph, np.ndarray]:
    rng = np.random.default_rng(seed)
    g = PoseGraph(truth[0])
    d = se2_between(truth[:-1], truth[1:])
    noisy = d + rng.normal(0, [0.02, 0.02, 0.01], d.shape)
    for k in range(len(d)):
        g.add_odometry(noisy[k], ODO_COV)
    return g, noisy


def test_loop_closures_recover_truth_and_emit_correction() -> None:
    truth = _square_loop()
    g, _ = _noisy_graph(truth)
    before = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1).max()
    period = 44  # poses per lap
    corrections = []
    for j in range(period, len(truth)):
        dec = g.add_loop_closure(j - period, j, se2_between(truth[j - period], truth[j]), LC_COV)
        assert dec.accepted, dec.reason
        if dec.correction is not None:
            corrections.append(dec.correction)
    after = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1).max()
    assert after < before / 2
    assert corrections and corrections[0].poses.shape == (len(truth), 3)
    assert corrections[0].max_shift > g.correction_threshold


def test_isam2_matches_batch_lm() -> None:
    truth = _square_loop(laps=1)
    g, _ = _noisy_graph(truth, seed=3)
    g.add_loop_closure(0, len(truth) - 1, se2_between(truth[0], truth[-1]), LC_COV)
    graph, _ = g.batch_graph()
    init = gtsam.Values()
    for k, p in enumerate(se2_integrate(truth[0], np.zeros((len(truth) - 1, 3)))):
        init.insert(k, gtsam.Pose2(*p))
    batch = optimize_batch(graph, g.isam.calculateEstimate(), add_prior=False)
    np.testing.assert_allclose(g.estimate(), batch.poses, atol=1e-4)


def test_gate_rejects_false_closure_and_keeps_state() -> None:
    truth = _square_loop()
    g, _ = _noisy_graph(truth)
    est = g.estimate()
    n_lc = len(g.loop_closures)
    dec = g.add_loop_closure(5, 60, (0.0, 0.0, 0.0), LC_COV)  # the two poses are ~2 m apart
    assert not dec.accepted and "gate" in dec.reason
    # the graph is unchanged; the closure only waits, parked, for the batch check
    assert len(g.loop_closures) == n_lc + 1 and dec.closure_id == n_lc
    rec = g.loop_closures[n_lc]
    assert rec.parked and not rec.active and rec.isam_index == -1
    np.testing.assert_allclose(g.estimate(), est)
    g.max_parked = 0
    dec0 = g.add_loop_closure(5, 60, (0.0, 0.0, 0.0), LC_COV)
    assert not dec0.accepted and dec0.closure_id is None and len(g.loop_closures) == n_lc + 1


def test_gnc_removes_a_forced_false_closure() -> None:
    truth = _square_loop()
    g, _ = _noisy_graph(truth)
    true_dec = g.add_loop_closure(0, 88, se2_between(truth[0], truth[88]), LC_COV)
    assert true_dec.accepted
    false_dec = g.add_loop_closure(10, 70, (0.0, 0.5, 1.0), LC_COV, gate=False)
    assert false_dec.accepted
    report = g.verify_loop_closures()
    assert false_dec.closure_id in report.removed
    assert true_dec.closure_id in report.kept
    assert not g.loop_closures[false_dec.closure_id].active
    err = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1).max()
    assert err < 0.5


def test_drift_sized_kernel_grows_with_drift() -> None:
    truth = _square_loop()
    g, _ = _noisy_graph(truth)
    _, k_near = g.check_loop_closure(80, 84, se2_between(truth[80], truth[84]), LC_COV)
    _, k_far = g.check_loop_closure(0, 88, se2_between(truth[0], truth[88]), LC_COV)
    assert k_far > k_near >= g.kernel_k_min


def test_marginals_grow_along_the_chain() -> None:
    truth = _square_loop(laps=1)
    g, _ = _noisy_graph(truth)
    m = g.marginals([1, 20, 40])
    assert m.shape == (3, 3, 3)
    assert np.all(np.linalg.eigvalsh(m) > 0)
    assert np.trace(m[0]) < np.trace(m[1]) < np.trace(m[2])


def test_bad_updates_raise_and_leave_graph_unchanged() -> None:
    truth = _square_loop(laps=1)
    g, _ = _noisy_graph(truth)
    n, est = g.n_poses, g.estimate()
    with pytest.raises(GraphError):
        g.add_loop_closure(0, n, (0.0, 0.0, 0.0), LC_COV)
    with pytest.raises(GraphError):
        g.add_loop_closure(-1, 3, (0.0, 0.0, 0.0), LC_COV)
    with pytest.raises(GraphError):
        g.add_loop_closure(3, 3, (0.0, 0.0, 0.0), LC_COV)
    with pytest.raises(PoseError):
        g.add_loop_closure(0, 5, (0.0, np.nan, 0.0), LC_COV)
    with pytest.raises(PoseError):
        g.add_odometry((0.1, 0.0, np.inf), ODO_COV)
    with pytest.raises(PoseError):
        g.add_odometry((0.1, 0.0, 0.0), -ODO_COV)
    with pytest.raises(PoseError):
        g.add_odometry((0.1, 0.0, 0.0), np.eye(2))
    with pytest.raises(GraphError):
        g.marginal_covariance(n + 3)
    with pytest.raises(GraphError):
        g.remove_loop_closures([0])
    assert g.n_poses == n
    np.testing.assert_allclose(g.estimate(), est)
    # still usable
    k = g.add_odometry((0.1, 0.0, 0.0), ODO_COV)
    assert k == n
    np.testing.assert_allclose(g.latest(), se2_compose(est[-1], (0.1, 0.0, 0.0)), atol=1e-6)


def test_estimate_reads_every_pose_in_key_order() -> None:
    truth = _square_loop(laps=1)
    g, _ = _noisy_graph(truth, seed=5)
    g.add_loop_closure(0, len(truth) - 1, se2_between(truth[0], truth[-1]), LC_COV)
    values = g.isam.calculateEstimate()
    one_by_one = np.array(
        [
            [values.atPose2(k).x(), values.atPose2(k).y(), values.atPose2(k).theta()]
            for k in range(g.n_poses)
        ]
    )
    est = g.estimate()
    assert est.flags.c_contiguous  # the experiment's sums then round as before
    np.testing.assert_array_equal(est, one_by_one)
    np.testing.assert_array_equal(g.latest(), one_by_one[-1])


def _graph_with_closures(condense: bool) -> tuple[PoseGraph, list[int], list[int]]:
    truth = _square_loop(laps=3)
    rng = np.random.default_rng(11)
    d = se2_between(truth[:-1], truth[1:]) + rng.normal(0, [0.02, 0.02, 0.01], (len(truth) - 1, 3))
    g = PoseGraph(truth[0], condense_batch=condense)
    for step in d:
        g.add_odometry(step, ODO_COV)
    period = 44
    true_ids = []
    for j in range(period, len(truth), 5):
        dec = g.add_loop_closure(j - period, j, se2_between(truth[j - period], truth[j]), LC_COV)
        assert dec.closure_id is not None
        true_ids.append(dec.closure_id)
    false_ids = []
    for i, j in ((3, 70), (20, 120), (50, 101)):
        dec = g.add_loop_closure(i, j, (0.4, -0.3, 0.8), LC_COV, gate=False)
        assert dec.accepted and dec.closure_id is not None
        false_ids.append(dec.closure_id)
    return g, true_ids, false_ids


def test_condensed_batch_check_decides_as_the_full_one() -> None:
    full, true_ids, false_ids = _graph_with_closures(condense=False)
    cond, _, _ = _graph_with_closures(condense=True)
    active = [c for c, r in enumerate(cond.loop_closures) if r.active]
    graph, idx, values = cond._condensed_batch(active)
    assert idx == list(range(graph.size() - len(active), graph.size()))
    keys = {
        0,
        *(cond.loop_closures[c].i for c in active),
        *(cond.loop_closures[c].j for c in active),
    }
    # prior + one factor per stretch between consecutive keys + the closures
    assert graph.size() == 1 + (len(keys) - 1) + len(active) and values.size() == len(keys)
    assert graph.size() < full.batch_graph()[0].size()
    rep_full = full.verify_loop_closures()
    rep_cond = cond.verify_loop_closures()
    assert set(false_ids) <= set(rep_full.removed)
    assert not set(true_ids) & set(rep_full.removed)
    assert rep_cond.kept == rep_full.kept and rep_cond.removed == rep_full.removed
    for c, w in rep_full.weights.items():
        assert rep_cond.weights[c] == pytest.approx(w, abs=1e-6)
    np.testing.assert_allclose(cond.estimate(), full.estimate(), atol=1e-9)


def test_condensed_stretch_carries_the_chain_marginal() -> None:
    truth = _square_loop(laps=1)
    g, _ = _noisy_graph(truth, seed=2)
    a, b = 7, 38
    drift = g.relative_covariance(a, b)  # iSAM2's joint marginal, before any closure
    dec = g.add_loop_closure(a, b, se2_between(truth[a], truth[b]), LC_COV, gate=False)
    assert dec.closure_id is not None
    graph, idx, _ = g._condensed_batch([dec.closure_id])
    assert idx == [3]  # prior, 0 -> a, a -> b, then the closure
    stretch = graph.at(2)
    assert isinstance(stretch, gtsam.BetweenFactorPose2)
    assert list(stretch.keys()) == [a, b]
    noise = stretch.noiseModel()
    assert isinstance(noise, gtsam.noiseModel.Gaussian)
    cov = np.asarray(noise.covariance())
    np.testing.assert_allclose(cov, drift, rtol=1e-6, atol=1e-12)
    chain = g.odometry_chain()
    z = stretch.measured()
    measured = np.array([z.x(), z.y(), z.theta()], dtype=np.float64)
    np.testing.assert_allclose(measured, np.asarray(se2_between(chain[a], chain[b])), atol=1e-12)


def test_condensed_batch_needs_a_chain() -> None:
    g = PoseGraph(condense_batch=True)
    cov = np.eye(3) * 1e-4
    g.add_odometry((0.1, 0.0, 0.0), cov)
    assert g._is_chain()
    g.add_odometry((0.1, 0.0, 0.0), cov, [(0, (0.2, 0.0, 0.0), cov)])
    assert not g._is_chain()  # an anchor: the batch check solves the full graph
    dec = g.add_loop_closure(0, 2, (0.2, 0.0, 0.0), cov, gate=False)
    assert g.verify_loop_closures().kept == [dec.closure_id]
