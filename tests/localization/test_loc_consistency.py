"""Pairwise consistency (PCM) of loop closures and the information-dominance test."""

from __future__ import annotations

import numpy as np
import pytest

from localization.consistency import (
    CHI2_3DOF_95,
    CHI2_3DOF_99,
    CHI2_3DOF_999,
    chain_consistency,
    chain_poses,
    chain_relative_covariance,
    max_consistent_set,
    pairwise_consistency,
)
from localization.errors import LocalizationConfigError, LoopClosureError
from localization.geometry import se2_between, se2_integrate
from localization.graph import LoopClosureRecord, PoseGraph

ODO_SIG = np.array([0.02, 0.02, 0.01])
ODO_COV = np.diag(ODO_SIG**2)
LC_SIG = np.array([0.01, 0.01, 0.005])
LC_COV = np.diag(LC_SIG**2)


def _square_loop(n_side: int = 10, laps: int = 3) -> np.ndarray:
    deltas = []
    for _ in range(laps * 4):
        deltas += [np.array([0.3, 0.0, 0.0])] * n_side + [np.array([0.0, 0.0, np.pi / 2])]
    return se2_integrate((0.0, 0.0, 0.0), np.array(deltas))


def _closures(truth: np.ndarray, rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    period = 44
    j = rng.integers(period, len(truth), n)
    i = j - period * rng.integers(1, 1 + j // period)
    i = np.maximum(i, 0)
    z = np.array([se2_between(truth[a], truth[b]) for a, b in zip(i, j, strict=True)])
    return i, j, z


def test_exact_cycles_have_zero_distance() -> None:
    truth = _square_loop()
    i, j, z = _closures(truth, np.random.default_rng(0), 12)
    steps = np.repeat(ODO_COV[None], len(truth) - 1, axis=0)
    d2 = pairwise_consistency(i, j, z, np.repeat(LC_COV[None], len(i), 0), truth, steps)
    assert d2.shape == (12, 12)
    np.testing.assert_allclose(d2, 0.0, atol=1e-8)
    rows = pairwise_consistency(
        i, j, z, np.repeat(LC_COV[None], len(i), 0), truth, steps, rows=[3, 5]
    )
    np.testing.assert_allclose(rows, d2[[3, 5]])


def test_cycle_distance_is_chi2_distributed_under_the_noise_model() -> None:
    """Monte Carlo: with odometry and closures drawn from their covariances, the cycle's
    squared Mahalanobis distance has mean ≈ 3 (χ², 3 dof) and ≈ 1 % above the 99 % quantile."""
    truth = _square_loop(laps=2)
    rel = se2_between(truth[:-1], truth[1:])
    rng = np.random.default_rng(1)
    pairs = [((0, 44), (10, 60)), ((5, 49), (30, 80)), ((2, 88), (20, 64)), ((0, 40), (44, 84))]
    vals = []
    for _ in range(300):
        chain = chain_poses(truth[0], rel + rng.normal(0, ODO_SIG, rel.shape))
        for (i1, j1), (i2, j2) in pairs:
            i, j = np.array([i1, i2]), np.array([j1, j2])
            z = np.array([se2_between(truth[a], truth[b]) for a, b in zip(i, j, strict=True)])
            z = z + rng.normal(0, LC_SIG, z.shape)
            d2 = pairwise_consistency(
                i,
                j,
                z,
                np.repeat(LC_COV[None], 2, 0),
                chain,
                np.repeat(ODO_COV[None], len(rel), 0),
            )
            vals.append(d2[0, 1])
    v = np.array(vals)
    assert 2.5 < v.mean() < 3.5
    assert np.mean(v > CHI2_3DOF_99) < 0.04


def test_max_consistent_set_finds_a_planted_clique() -> None:
    rng = np.random.default_rng(2)
    m = 40
    adj = rng.random((m, m)) < 0.3
    adj = adj | adj.T
    clique = rng.choice(m, 15, replace=False)
    adj[np.ix_(clique, clique)] = True
    assert max_consistent_set(adj) == sorted(clique.tolist())
    with pytest.raises(LoopClosureError):
        max_consistent_set(np.ones((3, 4), bool))


def _graph(truth: np.ndarray, seed: int) -> PoseGraph:
    rng = np.random.default_rng(seed)
    g = PoseGraph(truth[0], min_drift_ratio=0.0)
    d = se2_between(truth[:-1], truth[1:])
    for k, dk in enumerate(d + rng.normal(0, ODO_SIG, d.shape)):
        del k
        g.add_odometry(dk, ODO_COV)
    return g


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batch_check_keeps_true_closures_and_drops_false_ones(seed: int) -> None:
    truth = _square_loop()
    g = _graph(truth, seed)
    rng = np.random.default_rng(100 + seed)
    i, j, z = _closures(truth, rng, 15)
    true_ids: list[int] = []
    for a, b, zz in zip(i, j, z + rng.normal(0, LC_SIG, z.shape), strict=True):
        dec = g.add_loop_closure(int(a), int(b), zz, LC_COV, gate=False)
        assert dec.closure_id is not None
        true_ids.append(dec.closure_id)
    false_ids = []
    for _ in range(8):  # random poses, plausible-looking but wrong measurements
        a, b = sorted(rng.choice(len(truth), 2, replace=False).tolist())
        zz = se2_between(truth[a], truth[b]) + rng.uniform([0.4, 0.4, 0.3], [0.8, 0.8, 0.6])
        false_ids.append(g.add_loop_closure(a, b, zz, LC_COV, gate=False).closure_id)
    report = g.verify_loop_closures()
    assert set(false_ids) <= set(report.removed)
    assert set(true_ids) <= set(report.kept)
    assert set(report.inconsistent) <= set(false_ids) and report.inconsistent
    # the same graph with only the true closures
    clean = _graph(truth, seed)
    for cid in true_ids:
        rec = g.loop_closures[cid]
        clean.add_loop_closure(rec.i, rec.j, rec.measured, rec.covariance, gate=False)
    err = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1).max()
    err_clean = np.linalg.norm(clean.estimate()[:, :2] - truth[:, :2], axis=1).max()
    assert err <= 1.05 * err_clean + 1e-3


def test_online_check_counts_inconsistent_active_closures() -> None:
    truth = _square_loop()
    g = _graph(truth, 3)
    rng = np.random.default_rng(4)
    i, j, z = _closures(truth, rng, 6)
    for a, b, zz in zip(i, j, z, strict=True):
        assert g.add_loop_closure(int(a), int(b), zz, LC_COV, gate=False).accepted
    good = se2_between(truth[20], truth[108])
    assert g.consistency_with_active(20, 108, good, LC_COV) == (0, 6)
    bad, n = g.consistency_with_active(20, 108, good + np.array([0.5, -0.4, 0.3]), LC_COV)
    assert n == 6 and bad >= 1
    gross, _ = g.consistency_with_active(20, 108, good + np.array([2.0, -1.5, 1.2]), LC_COV)
    assert gross == 6


def test_closure_less_certain_than_the_drift_is_not_added() -> None:
    truth = _square_loop()
    g = _graph(truth, 5)
    z = se2_between(truth[80], truth[84])
    vague = np.diag([0.5**2, 0.5**2, 0.3**2])  # much noisier than 4 steps of drift
    g.min_drift_ratio = PoseGraph(truth[0]).min_drift_ratio  # the default
    assert g.min_drift_ratio > 0
    assert g.drift_ratio(80, 84, vague) < g.min_drift_ratio
    n, est = len(g.loop_closures), g.estimate()
    dec = g.add_loop_closure(80, 84, z, vague)
    assert not dec.accepted and "information" in dec.reason
    assert len(g.loop_closures) == n
    np.testing.assert_allclose(g.estimate(), est)
    # the same relative pose measured precisely, across a long loop, does carry information
    z_far = se2_between(truth[0], truth[88])
    assert g.drift_ratio(0, 88, LC_COV) > g.min_drift_ratio
    assert g.add_loop_closure(0, 88, z_far, LC_COV).accepted


def test_chain_relative_covariance_is_the_odometry_graphs_marginal() -> None:
    """Without closures the graph is the chain, so the chain's propagated covariance must be
    GTSAM's relative marginal (different step covariances, turning steps)."""
    rng = np.random.default_rng(1)
    g = PoseGraph((0.3, -0.2, 0.4))
    for _ in range(30):
        a = rng.normal(size=(3, 3)) * 0.01
        g.add_odometry(
            [0.2, 0.03 * rng.normal(), 0.2 * rng.normal()], a @ a.T + np.diag([1e-4, 2e-4, 1e-4])
        )
    steps = np.array(g._step_covs.view())
    for i, j in ((0, 30), (5, 17), (12, 13)):
        ref = g.relative_covariance(i, j)
        got = chain_relative_covariance(g.odometry_chain(), steps, i, j)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-15)
    with pytest.raises(LoopClosureError):
        chain_relative_covariance(g.odometry_chain(), steps, 5, 5)
    with pytest.raises(LoopClosureError):
        chain_relative_covariance(g.odometry_chain(), steps, 0, 31)
    with pytest.raises(LoopClosureError):
        chain_relative_covariance(g.odometry_chain(), steps[:-1], 0, 3)


@pytest.mark.parametrize("from_chain", [False, True])
def test_information_test_against_the_chain_keeps_a_revisits_second_closure(
    from_chain: bool,
) -> None:
    """Two precise registrations of one revisit (the same keyframe pair, as consecutive
    queries of a revisit give): with the marginals the first makes the second 'no
    information' and it is dropped for good; measured against the odometry chain both carry
    the drift they correct and both enter. Removing the first then leaves the revisit's
    information in the graph only in the second case."""
    truth = _square_loop()
    g = _graph(truth, 5)
    g.min_drift_ratio = PoseGraph(truth[0]).min_drift_ratio
    g.drift_scale = 1.0
    g.info_from_chain = from_chain
    z = se2_between(truth[0], truth[88])
    first = g.add_loop_closure(0, 88, z, LC_COV)
    assert first.accepted and first.closure_id is not None
    second = g.add_loop_closure(0, 88, z, LC_COV)
    assert second.accepted is from_chain
    if not from_chain:
        assert "information" in second.reason and second.closure_id is None
        return
    assert second.closure_id is not None
    g.remove_loop_closures([first.closure_id])
    assert g.loop_closures[second.closure_id].active
    err = np.linalg.norm(g.estimate()[88, :2] - truth[88, :2])
    chain_err = np.linalg.norm(g.odometry_chain()[88, :2] - truth[88, :2])
    assert err < 0.5 * chain_err


def test_bad_consistency_input_raises() -> None:
    truth = _square_loop(laps=1)
    steps = np.repeat(ODO_COV[None], len(truth) - 1, axis=0)
    cov = np.repeat(LC_COV[None], 2, 0)
    with pytest.raises(LoopClosureError):
        pairwise_consistency([0, 1], [5, len(truth)], np.zeros((2, 3)), cov, truth, steps)
    with pytest.raises(LoopClosureError):
        pairwise_consistency([0, 1], [5, 6], np.zeros((2, 3)), cov, truth, steps[:-1])
    with pytest.raises(LocalizationConfigError):
        PoseGraph(min_drift_ratio=-1.0)
    with pytest.raises(LocalizationConfigError):
        PoseGraph(pcm_chi2=0.0)


def _two_closure_graph(offset: float) -> tuple[PoseGraph, int, int]:
    """Two laps of drifting odometry, one true closure and one whose heading is ``offset``
    rad wrong (gating and PCM off, so only the batch GNC decides)."""
    truth = _square_loop(laps=2)
    d = se2_between(truth[:-1], truth[1:])
    noisy = d + np.random.default_rng(0).normal(0, ODO_SIG, d.shape)
    g = PoseGraph(truth[0], min_drift_ratio=0.0, pcm_chi2=None)
    for dk in noisy:
        g.add_odometry(dk, ODO_COV)
    t = g.add_loop_closure(0, 88, se2_between(truth[0], truth[88]), LC_COV, gate=False)
    z = se2_between(truth[20], truth[64]) + np.array([0.0, 0.0, offset])
    f = g.add_loop_closure(20, 64, z, LC_COV, gate=False)
    assert t.closure_id is not None and f.closure_id is not None
    return g, t.closure_id, f.closure_id


def test_gnc_threshold_at_95_percent_removes_what_99_percent_keeps() -> None:
    """A closure 0.14 rad wrong that the drifting chain can half absorb: GNC keeps it with
    the inlier threshold at χ²(3, 99 %) and removes it at 95 % (the Localizer's default);
    the true closure stays in both."""
    g99, true99, false99 = _two_closure_graph(0.14)
    rep99 = g99.verify_loop_closures(inlier_chi2=CHI2_3DOF_99)
    assert {true99, false99} <= set(rep99.kept)
    g95, true95, false95 = _two_closure_graph(0.14)
    rep95 = g95.verify_loop_closures(inlier_chi2=CHI2_3DOF_95)
    assert true95 in rep95.kept and false95 in rep95.removed
    assert not g95.loop_closures[false95].active
    # a closure within the threshold's reach of the chain's drift stays at 95 % too
    g_ok, _, small = _two_closure_graph(0.05)
    assert small in g_ok.verify_loop_closures(inlier_chi2=CHI2_3DOF_95).kept


@pytest.mark.parametrize(("chi2", "weight"), [(0.0, 0.5), (-1.0, 0.5), (np.inf, 0.5), (7.8, 2.0)])
def test_gnc_rejects_bad_thresholds_before_touching_the_graph(chi2: float, weight: float) -> None:
    g, _, _ = _two_closure_graph(0.14)
    est = g.estimate()
    with pytest.raises(LocalizationConfigError):
        g.verify_loop_closures(min_weight=weight, inlier_chi2=chi2)
    assert all(c.active for c in g.loop_closures)
    np.testing.assert_allclose(g.estimate(), est)


def _bent_graph(max_parked: int) -> tuple[PoseGraph, int, list, np.ndarray]:
    """Drifting odometry over three laps; a false closure forced in first (as a greedy
    online gate would let one through while no closure constrains the drift), then true
    closures proposed through the gates."""
    truth = _square_loop()
    g = _graph(truth, 6)
    g.max_parked = max_parked
    z_false = se2_between(truth[30], truth[118]) + np.array([0.6, -0.5, 0.4])
    false_id = g.add_loop_closure(30, 118, z_false, LC_COV, gate=False).closure_id
    assert false_id is not None
    decisions = []
    for a, b in ((0, 88), (10, 98), (20, 108), (44, 132), (2, 90), (66, 110)):
        decisions.append(g.add_loop_closure(a, b, se2_between(truth[a], truth[b]), LC_COV))
    return g, false_id, decisions, truth


def test_closures_the_online_gate_turns_away_are_parked_and_can_win_the_batch_check() -> None:
    g, false_id, decisions, truth = _bent_graph(max_parked=100)
    parked = [d.closure_id for d in decisions if not d.accepted and d.closure_id is not None]
    assert len(parked) >= 3, [d.reason for d in decisions]
    for cid in parked:
        rec = g.loop_closures[cid]
        assert rec.parked and not rec.active and rec.isam_index == -1
    before = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1).max()
    report = g.verify_loop_closures()
    assert false_id in report.inconsistent and not g.loop_closures[false_id].active
    assert set(parked) <= set(report.readmitted) and set(parked) <= set(report.kept)
    assert all(g.loop_closures[c].active and not g.loop_closures[c].parked for c in parked)
    after = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1).max()
    assert after < 0.5 * before, (before, after)
    # without the pool the same closures are simply rejected: the batch check can only
    # choose among what got in, and the estimate stays worse
    g0, _, dec0, _ = _bent_graph(max_parked=0)
    assert all(d.closure_id is None for d in dec0 if not d.accepted)
    g0.verify_loop_closures()
    assert sum(r.active for r in g0.loop_closures) < sum(r.active for r in g.loop_closures)
    after0 = np.linalg.norm(g0.estimate()[:, :2] - truth[:, :2], axis=1).max()
    assert after < after0, (after, after0)
    # and the pool's result is the graph with only the true closures
    clean = _graph(truth, 6)
    for rec in g.loop_closures:
        if rec.active:
            clean.add_loop_closure(rec.i, rec.j, rec.measured, rec.covariance, gate=False)
    err_clean = np.linalg.norm(clean.estimate()[:, :2] - truth[:, :2], axis=1).max()
    assert after <= 1.05 * err_clean + 1e-3, (after, err_clean)


def test_parked_pool_keeps_the_newest_and_rejects_bad_sizes() -> None:
    g, _, decisions, _ = _bent_graph(max_parked=2)
    parked_ids = [d.closure_id for d in decisions if not d.accepted and d.closure_id is not None]
    still = [c for c, rec in enumerate(g.loop_closures) if rec.parked]
    assert len(parked_ids) >= 3 and still == parked_ids[-2:]
    for bad in (-1, 1.5):
        with pytest.raises(LocalizationConfigError):
            PoseGraph(max_parked=bad)  # type: ignore[arg-type]
        with pytest.raises(LocalizationConfigError):
            PoseGraph(parked_cycle_steps=bad)  # type: ignore[arg-type]


def test_a_parked_closure_nothing_confirms_stays_out() -> None:
    """A false closure turned away by the gate, and one true closure far from it in time:
    their cycle spans a long odometry stretch, so it cannot vouch for the false one, and the
    batch check must not bring it back (it would only give GNC a second wrong choice)."""
    truth = _square_loop()
    g = _graph(truth, 7)
    z_false = se2_between(truth[10], truth[40]) + np.array([0.5, 0.4, 0.3])
    dec = g.add_loop_closure(10, 40, z_false, LC_COV)
    assert not dec.accepted and dec.closure_id is not None and "parked" in dec.reason
    true_id = g.add_loop_closure(88, 132, se2_between(truth[88], truth[132]), LC_COV).closure_id
    assert true_id is not None and g.loop_closures[true_id].active
    report = g.verify_loop_closures()
    assert report.readmitted == [] and true_id in report.kept
    assert g.loop_closures[dec.closure_id].parked and not g.loop_closures[dec.closure_id].active


def test_a_parked_closure_needs_a_clear_confirmation() -> None:
    """``parked_confirm_chi2`` gates the short cycle that confirms a parked closure: a
    closure consistent with its partner at χ²(3, 99 %) (the default, the pairwise gate's)
    but not at 95 % comes back under the first and stays out under the second. (Tuning
    house 1009 had a false closure 0.8 m off confirmed at a squared distance of 10.9; 95 %
    cost a true closure in house 3014, so the default stays at 99 %.)"""
    truth = _square_loop()

    def setup(confirm: float) -> tuple[PoseGraph, int]:
        g = _graph(truth, 7)
        g.parked_confirm_chi2 = confirm
        a = g.add_loop_closure(88, 132, se2_between(truth[88], truth[132]), LC_COV)
        assert a.accepted
        return g, len(g.loop_closures)

    g, _ = setup(CHI2_3DOF_95)
    rec_a = g.loop_closures[0]
    z0 = se2_between(truth[90], truth[130])
    direction = np.array([0.05, 0.05, 0.02])
    # size the error so the pair's squared distance lands between the two gates (both ways)
    scales = np.linspace(0.0, 20.0, 401)
    d2 = np.array(
        [
            g._pairwise([rec_a, LoopClosureRecord(90, 130, z0 + s * direction, LC_COV, 0.0, -1)])
            for s in scales
        ]
    )
    band = (np.minimum(d2[:, 0, 1], d2[:, 1, 0]) > CHI2_3DOF_95 + 0.5) & (
        np.maximum(d2[:, 0, 1], d2[:, 1, 0]) < CHI2_3DOF_99 - 0.5
    )
    assert band.any(), d2[:, 0, 1]
    z_false = z0 + scales[np.flatnonzero(band)[0]] * direction
    readmitted = {}
    for confirm in (CHI2_3DOF_95, CHI2_3DOF_99):
        g, cid = setup(confirm)
        dec = g._park(90, 130, z_false, LC_COV, 3.0, 20.0, "test")
        assert dec.closure_id == cid and g.loop_closures[cid].parked
        report = g.verify_loop_closures()
        readmitted[confirm] = cid in report.readmitted
    assert readmitted == {CHI2_3DOF_95: False, CHI2_3DOF_99: True}
    with pytest.raises(LocalizationConfigError):
        PoseGraph(parked_confirm_chi2=0.0)
    with pytest.raises(LocalizationConfigError):
        PoseGraph(parked_confirm_chi2=float("nan"))


def test_removed_closures_return_to_the_pool_only_with_repark() -> None:
    """With ``repark_removed`` a closure a batch check removes waits in the parked pool, and
    a later check that sees a confirming closure through a short cycle brings it back;
    without it the removal is final. (An over-strict first check stands in for the early
    checks of a run, which see few closures and can reject true ones: house 4006.)"""
    truth = _square_loop()

    def run(repark: bool) -> tuple[PoseGraph, int, int]:
        g = _graph(truth, 6)
        g.repark_removed = repark
        a = g.add_loop_closure(0, 88, se2_between(truth[0], truth[88]), LC_COV).closure_id
        assert a is not None and g.loop_closures[a].active
        first = g.verify_loop_closures(inlier_chi2=1e-4)
        assert a in first.removed and not g.loop_closures[a].active
        assert g.loop_closures[a].parked is repark
        b = g.add_loop_closure(2, 90, se2_between(truth[2], truth[90]), LC_COV).closure_id
        assert b is not None
        g.verify_loop_closures()
        return g, a, b

    g, a, b = run(repark=True)
    assert g.loop_closures[a].active and not g.loop_closures[a].parked
    assert g.loop_closures[b].active and g.loop_closures[a].gnc_rejections == 1
    g0, a0, _ = run(repark=False)
    assert not g0.loop_closures[a0].active and not g0.loop_closures[a0].parked
    err = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1).max()
    err0 = np.linalg.norm(g0.estimate()[:, :2] - truth[:, :2], axis=1).max()
    assert err <= err0 + 1e-9, (err, err0)


def test_a_second_gnc_removal_is_final() -> None:
    """A re-admitted closure that GNC removes again leaves the pool for good, so a false
    closure cannot alternate with a true one it is short-cycle consistent with (5005)."""
    truth = _square_loop()
    g = _graph(truth, 6)
    g.repark_removed = True
    a = g.add_loop_closure(0, 88, se2_between(truth[0], truth[88]), LC_COV).closure_id
    b = g.add_loop_closure(2, 90, se2_between(truth[2], truth[90]), LC_COV).closure_id
    assert a is not None and b is not None
    g.verify_loop_closures(inlier_chi2=1e-4)
    assert all(g.loop_closures[c].parked for c in (a, b))
    g.verify_loop_closures()
    assert all(g.loop_closures[c].active for c in (a, b))
    g.verify_loop_closures(inlier_chi2=1e-4)
    for c in (a, b):
        rec = g.loop_closures[c]
        assert rec.gnc_rejections == 2 and not rec.active and not rec.parked
    assert g.verify_loop_closures().kept == []


def test_gnc_weights_belong_to_their_own_closures_after_a_readmission() -> None:
    """A parked closure re-admitted by the consistency check is older (lower id) than the
    closures kept, while the batch graph lists closures by id: GNC's weights must still be
    matched to the closure they were computed for. Here GNC must drop the closure 0.14 rad
    wrong and keep the two true ones (matched by position, the re-admitted true closure
    was dropped and the wrong one kept)."""
    truth = _square_loop(laps=2)
    d = se2_between(truth[:-1], truth[1:])
    g = PoseGraph(truth[0], min_drift_ratio=0.0, pcm_chi2=1e6)  # PCM keeps every closure
    for dk in d + np.random.default_rng(0).normal(0, ODO_SIG, d.shape):
        g.add_odometry(dk, ODO_COV)
    old = g._park(0, 88, se2_between(truth[0], truth[88]), LC_COV, 3.0, 20.0, "test")
    true_id = g.add_loop_closure(2, 86, se2_between(truth[2], truth[86]), LC_COV, gate=False)
    z = se2_between(truth[20], truth[64]) + np.array([0.0, 0.0, 0.14])
    wrong = g.add_loop_closure(20, 64, z, LC_COV, gate=False)
    assert old.closure_id == 0 and true_id.closure_id == 1 and wrong.closure_id == 2
    report = g.verify_loop_closures(inlier_chi2=CHI2_3DOF_95)
    assert report.readmitted == [0]
    assert sorted(report.kept) == [0, 1] and report.removed == [2], report
    assert report.weights[2] < 0.5 <= min(report.weights[0], report.weights[1])


def test_chain_consistency_is_the_closures_distance_from_the_odometry_chain() -> None:
    """Against the chain alone: an exact closure is at 0; a small error e (in j's frame)
    is at eᵀ (s·C + Σ_z)⁻¹ e to first order, C the chain's relative covariance
    (:func:`chain_relative_covariance`) and s the drift scale; under the noise model the
    distance is χ²(3)-distributed."""
    truth = _square_loop()
    rel = se2_between(truth[:-1], truth[1:])
    steps = np.repeat(ODO_COV[None], len(rel), 0)
    i, j = np.array([0, 5, 30, 90]), np.array([44, 60, 31, 2])
    z = np.array([se2_between(truth[a], truth[b]) for a, b in zip(i, j, strict=True)])
    covs = np.repeat(LC_COV[None], len(i), 0)
    np.testing.assert_allclose(chain_consistency(i, j, z, covs, truth, steps), 0.0, atol=1e-9)
    e = np.array([0.01, -0.02, 0.004])
    zs = z.copy()
    for n in range(len(z)):  # perturb on the right: z ⊕ e
        c, sn = np.cos(z[n, 2]), np.sin(z[n, 2])
        zs[n] = z[n] + np.array([c * e[0] - sn * e[1], sn * e[0] + c * e[1], e[2]])
    got = chain_consistency(i, j, zs, covs, truth, steps, drift_scale=2.0)
    for n, (a, b) in enumerate(zip(i, j, strict=True)):
        if a < b:  # chain_relative_covariance takes i < j
            cov = 2.0 * chain_relative_covariance(truth, steps, a, b) + LC_COV
            want = float(e @ np.linalg.solve(cov, e))
            np.testing.assert_allclose(got[n], want, rtol=0.05)
    assert got[3] > 0  # i > j is measured as well
    rng = np.random.default_rng(3)
    vals = []
    for _ in range(300):
        chain = chain_poses(truth[0], rel + rng.normal(0, ODO_SIG, rel.shape))
        vals.append(chain_consistency(i, j, z + rng.normal(0, LC_SIG, z.shape), covs, chain, steps))
    v = np.concatenate(vals)
    assert 2.5 < v.mean() < 3.5 and np.mean(v > CHI2_3DOF_99) < 0.04


def test_bad_chain_consistency_input_raises() -> None:
    truth = _square_loop()
    steps = np.repeat(ODO_COV[None], len(truth) - 1, 0)
    z = np.zeros((1, 3))
    with pytest.raises(LoopClosureError):
        chain_consistency([0], [len(truth)], z, LC_COV[None], truth, steps)
    with pytest.raises(LoopClosureError):
        chain_consistency([3], [3], z, LC_COV[None], truth, steps)
    with pytest.raises(LoopClosureError):
        chain_consistency([0, 1], [5], z, LC_COV[None], truth, steps)
    with pytest.raises(LoopClosureError):
        chain_consistency([0], [5], z, LC_COV[None], truth, steps, drift_scale=0.0)
    assert chain_consistency([], [], np.zeros((0, 3)), np.zeros((0, 3, 3)), truth, steps).shape == (
        0,
    )


def _two_false_confirm_each_other(chain_chi2: float | None) -> tuple[PoseGraph, int, list[int]]:
    """A true closure 0 → 44 that passes the gate, then two false ones, 1 → 22 and 11 → 33,
    measured as if every pose from 22 on were 1 m further along x: each is far from the
    odometry (parked by the gate), but their short cycle is exact, so they confirm each
    other and, being two, are the largest consistent set of the batch check."""
    truth = _square_loop()
    g = _graph(truth, 6)
    g.parked_chain_chi2 = chain_chi2
    true_id = g.add_loop_closure(0, 44, se2_between(truth[0], truth[44]), LC_COV).closure_id
    assert true_id is not None and g.loop_closures[true_id].active
    bent = truth.copy()
    bent[22:, 0] += 1.0
    false_ids = []
    for a, b in ((1, 22), (11, 33)):
        dec = g.add_loop_closure(a, b, se2_between(bent[a], bent[b]), LC_COV)
        assert not dec.accepted and dec.closure_id is not None and "parked" in dec.reason
        false_ids.append(dec.closure_id)
    return g, true_id, false_ids


def test_parked_closures_far_from_the_chain_cannot_outvote_an_accepted_one() -> None:
    """``parked_chain_chi2``: a parked closure takes part in the batch check only while it
    is within that χ² of the odometry chain alone. Without it the two false closures of
    :func:`_two_false_confirm_each_other` are re-admitted and the true one is removed for
    good; with it the true one stays and the false ones stay parked."""
    g, true_id, false_ids = _two_false_confirm_each_other(None)
    report = g.verify_loop_closures()
    assert true_id in report.inconsistent and set(false_ids) <= set(report.readmitted)
    g, true_id, false_ids = _two_false_confirm_each_other(CHI2_3DOF_999)
    recs = [g.loop_closures[c] for c in (true_id, *false_ids)]
    d2 = g._chain_d2(recs)
    assert d2[0] < CHI2_3DOF_999 < min(d2[1:]), d2
    report = g.verify_loop_closures()
    assert true_id in report.kept and report.readmitted == [] and report.inconsistent == []
    assert all(g.loop_closures[c].parked and not g.loop_closures[c].active for c in false_ids)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(LocalizationConfigError):
            PoseGraph(parked_chain_chi2=bad)


def test_the_chain_test_leaves_a_parked_closure_near_the_chain_to_its_confirmation() -> None:
    """A parked closure that agrees with the odometry chain is still re-admitted by its short
    cycle (the pool's purpose: the gate turned it away against a bent estimate)."""
    g, false_id, decisions, _ = _bent_graph(max_parked=100)
    g.parked_chain_chi2 = CHI2_3DOF_999
    parked = [d.closure_id for d in decisions if not d.accepted and d.closure_id is not None]
    assert len(parked) >= 3
    report = g.verify_loop_closures()
    assert set(parked) <= set(report.readmitted) and false_id in report.inconsistent
