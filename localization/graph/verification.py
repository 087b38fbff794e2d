"""Batch verification: the whole graph re-solved with GNC (truncated least squares, the
odometry as known inliers) and the consistency step over active and parked closures; the
front class :class:`PoseGraph`."""

from __future__ import annotations

import itertools
import logging
import math

import gtsam
import numpy as np
from numpy.typing import NDArray

from localization.consistency import (
    CHI2_3DOF_99,
    max_consistent_set,
)
from localization.errors import LocalizationConfigError
from localization.graph.admission import ClosureAdmission
from localization.graph.core import _gaussian, _pose2, _robust_closure
from localization.graph.records import GncReport, PoseCorrection

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


class PoseGraph(ClosureAdmission):
    """Incremental 2-D pose graph (see the module docstring).

    Args:
        initial_pose: pose 0 (x, y, θ) in the world frame.
        prior_sigmas: σ (m, m, rad) of the prior on pose 0.
        relinearize_threshold: iSAM2 relinearisation threshold (tangent-space units).
        relinearize_skip: relinearise every this many updates.
        extra_updates: additional ``ISAM2.update()`` iterations after a loop closure.
        gate_chi2: χ² gate on the closure residual (None disables gating).
        drift_scale: multiplier on the relative marginal covariance in the gate and kernel
            (odometry errors are partly systematic — biases — so the marginals understate the
            real drift; 4 doubles the σ).
        kernel_k_min, gate_sigmas: Huber threshold ``k = max(k_min, gate_sigmas·√λ_max)``.
        correction_threshold: metres a past pose must move to emit a :class:`PoseCorrection`.
        min_drift_ratio: information-dominance test: a closure is only added when the
            largest eigenvalue of the (scaled) drift covariance between its poses, whitened by
            the closure's own covariance, is at least this (4 = the drift σ is at least twice
            the closure's σ in some direction); 0 disables it.
        pcm_chi2: χ² gate of the pairwise-consistency check
            (:mod:`localization.consistency`); None disables it.
        pcm_online_fraction: a new closure is rejected before it enters the graph when it is
            inconsistent with more than this fraction of the active closures (checked once at
            least 3 are active); the batch check (:meth:`verify_loop_closures`) keeps only
            the largest consistent set.
        max_parked: closures turned away by the gate / online check kept for the batch check
            (0: none; see the module docstring).
        parked_cycle_steps: a parked closure is re-admitted only when a closure consistent
            with it forms a cycle of at most this many odometry steps with it.
        parked_confirm_chi2: the χ² gate of that confirming pair (default χ²(3, 99 %), the
            default of ``pcm_chi2``, and independent of it; 95 % kept a false closure out in
            one measured episode and lost a true one in another,
            docs/results/localization.md).
        repark_removed: a closure GNC removes for the first time goes back to the parked
            pool instead of leaving for good, so a later batch check with more closures may
            re-admit it (under the pool's short-cycle rule). A check early in a run sees few
            closures, and GNC started from the odometry chain can then reject the true
            closures that carry a large correction (measured: house 4006, 30 % false
            closures, docs/results/localization.md). A second removal is final, which bounds
            the re-admissions: a false closure that a short cycle cannot tell from a true one
            would otherwise come back, cost an iSAM2 update and move the estimate, at every
            later check (house 5005's did at three, each time removed again).
        condense_batch: the batch check solves only for pose 0 and the closures' end poses,
            each odometry stretch between them composed into one factor
            (:meth:`_condensed_batch`; the full graph when anchors make the odometry more
            than a chain). The batch re-solve is the step cost that grows most with the
            episode; at 2000 steps this makes the slowest check 2.9–3.2× faster
            (``benchmarks/localization_long.py``). Off by default: GNC's path depends on the
            problem it is given, and in 1 of the experiment's 400 episodes it kept a lone
            false closure that the full check removes (docs/results/localization.md).
        parked_chain_chi2: when set, a parked closure takes part in the batch check (to be
            re-admitted, or to confirm another parked closure) only while its cycle against
            the odometry chain alone (:func:`~localization.consistency.chain_consistency`,
            step covariances × ``drift_scale``) is within this χ²; None (default): every
            parked closure does. Two false closures can confirm each other through a short
            cycle and, being two, outvote a true closure that passed the gate; the consistency
            check's removal of that one is final (measured, docs/results/localization.md).
            Like the pool's short-cycle rule it acts in the consistency step, so it does
            nothing when ``pcm_chi2`` is None.
        info_from_chain: the information test (``min_drift_ratio``) measures the drift of
            the odometry chain alone between the closure's poses (the step covariances ×
            ``drift_scale``, :func:`~localization.consistency.chain_relative_covariance`)
            instead of the current marginals, which include the active closures: with the
            marginals, a closure that has just been accepted makes the closures of the same
            revisit redundant, and they are dropped for good even if a batch check later
            removes the first one (off by default; docs/results/localization.md).
    """

    def batch_graph(self, robust: bool = False) -> tuple[gtsam.NonlinearFactorGraph, list[int]]:
        """The whole graph as a ``NonlinearFactorGraph`` (prior, odometry, active closures;
        closures Gaussian unless ``robust``) and the factor indices of the closures."""
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.PriorFactorPose2(0, _pose2(self._initial_pose), _gaussian(self._prior_cov)))
        for e in self._odometry:
            g.add(gtsam.BetweenFactorPose2(e.i, e.j, _pose2(e.measured), _gaussian(e.covariance)))
        idx = []
        for rec in self.loop_closures:
            if not rec.active:
                continue
            idx.append(g.size())
            if robust:
                g.add(_robust_closure(rec.i, rec.j, rec.measured, rec.covariance, rec.kernel_k))
            else:
                g.add(
                    gtsam.BetweenFactorPose2(
                        rec.i, rec.j, _pose2(rec.measured), _gaussian(rec.covariance)
                    )
                )
        return g, idx

    def verify_loop_closures(
        self, min_weight: float = 0.5, inlier_chi2: float = CHI2_3DOF_99
    ) -> GncReport:
        """Batch re-solve with ``GncLMOptimizer`` (TLS) from the odometry chain, prior +
        odometry as known inliers;
        a closure is an inlier while its cost ``0.5 r^T Σ^-1 r`` stays below
        ``0.5 · inlier_chi2`` (default χ²(3) at 99 %, for closure covariances that match
        their errors; :class:`~localization.pipeline.Localizer`, whose closure covariance is
        deliberately wide, uses 95 %); closures whose final GNC weight is below
        ``min_weight`` are removed from iSAM2."""
        if not (math.isfinite(inlier_chi2) and inlier_chi2 > 0 and 0 <= min_weight <= 1):
            raise LocalizationConfigError(
                f"need inlier_chi2 > 0 and 0 <= min_weight <= 1, got {inlier_chi2}, {min_weight}"
            )
        active = [c for c, rec in enumerate(self.loop_closures) if rec.active]
        parked = [c for c, rec in enumerate(self.loop_closures) if rec.parked]
        if not active and not parked:
            return GncReport([], [], {})
        inconsistent: list[int] = []
        readmitted: list[int] = []
        pcm_correction: PoseCorrection | None = None
        if self.pcm_chi2 is not None and len(active) + len(parked) >= 2:
            pool = active + parked
            recs = [self.loop_closures[c] for c in pool]
            d2 = self._pairwise(recs)
            ok = d2 <= self.pcm_chi2
            # A parked closure was turned away once; it comes back only when another closure
            # confirms it through a short cycle. Across a long odometry stretch almost any
            # pair is "consistent", and uncorroborated false closures would outvote the true
            # closures of a sparse graph (docs/results/localization.md).
            lo = np.array([min(r.i, r.j) for r in recs])
            hi = np.array([max(r.i, r.j) for r in recs])
            common = np.clip(
                np.minimum(hi[:, None], hi[None]) - np.maximum(lo[:, None], lo[None]), 0, None
            )
            short = (hi - lo)[:, None] + (hi - lo)[None] - 2 * common <= self.parked_cycle_steps
            np.fill_diagonal(short, False)
            is_parked = np.arange(len(pool)) >= len(active)
            pooled = np.ones(len(pool), dtype=bool)
            if self.parked_chain_chi2 is not None and is_parked.any():
                # a parked closure far from the odometry chain itself neither returns nor
                # confirms another: two false ones can agree through a short cycle and outvote
                # a true closure that passed the gate (docs/results/localization.md, house 8000)
                parked_recs = recs[len(active) :]
                pooled[is_parked] = self._chain_d2(parked_recs) <= self.parked_chain_chi2
            confirm = (d2 <= self.parked_confirm_chi2) & short & pooled[None, :]
            use = ~is_parked | (pooled & confirm.any(axis=1))
            sel = np.flatnonzero(use)
            keep = {pool[sel[n]] for n in max_consistent_set(ok[np.ix_(sel, sel)])}
            inconsistent = [c for c in active if c not in keep]
            readmitted = [c for c in parked if c in keep]
            before = self._estimate.view().copy()
            if inconsistent:
                logger.info("pairwise consistency removed loop closures %s", inconsistent)
                self._remove(inconsistent)  # one correction event for the whole check, below
            if readmitted:
                logger.info("pairwise consistency re-admitted parked closures %s", readmitted)
                self._readmit(readmitted)
            if inconsistent or readmitted:
                pcm_correction = self._correction(before, "pairwise consistency check")
            # batch_graph adds the active closures in id order, and GNC's weights come back
            # in that order; re-admitted closures can be older than kept ones
            active = sorted([c for c in active if c in keep] + readmitted)
        if not active:
            return GncReport([], inconsistent, {}, pcm_correction, inconsistent)
        if self.condense_batch and self._is_chain():
            graph, idx, values = self._condensed_batch(active)
        else:
            graph, idx = self.batch_graph(robust=False)
            # start from the odometry chain: an estimate already bent by a false closure can
            # make GNC's convex start accept it (and reject the true ones)
            values = gtsam.Values()
            pose = _pose2(self._initial_pose)
            values.insert(0, pose)
            for key, step in enumerate(self._deltas, start=1):
                pose = pose.compose(_pose2(step))
                values.insert(key, pose)
        params = gtsam.GncLMParams()
        params.setKnownInliers(list(range(graph.size() - len(idx))))
        params.setVerbosityGNC(gtsam.GncLMParams.Verbosity.SILENT)
        opt = gtsam.GncLMOptimizer(graph, values, params)
        opt.setInlierCostThresholds(0.5 * inlier_chi2)
        opt.optimize()
        w = np.asarray(opt.getWeights())
        weights = {cid: float(w[fi]) for cid, fi in zip(active, idx, strict=True)}
        removed = [cid for cid in active if weights[cid] < min_weight]
        kept = [cid for cid in active if weights[cid] >= min_weight]
        correction = self.remove_loop_closures(removed) if removed else None
        if removed:
            logger.info("GNC removed loop closures %s", removed)
            for cid in removed:
                self.loop_closures[cid].gnc_rejections += 1
            self._repark([c for c in removed if self.loop_closures[c].gnc_rejections == 1])
        if correction is None:
            correction = pcm_correction
        return GncReport(
            kept, inconsistent + removed, weights, correction, inconsistent, readmitted
        )

    def _is_chain(self) -> bool:
        """Whether the odometry factors are one factor per step (no anchors)."""
        return len(self._odometry) == len(self._deltas)

    def _condensed_batch(
        self, closure_ids: list[int]
    ) -> tuple[gtsam.NonlinearFactorGraph, list[int], gtsam.Values]:
        """The batch problem on pose 0 and the closures' end poses only: each stretch of
        odometry between two consecutive such keys becomes one between factor, its steps
        composed and their covariances carried to its end (``Σ ← Ad(d⁻¹) Σ Ad(d⁻¹)ᵀ + Σ_d``,
        GTSAM's right-hand tangent convention). The inner poses of a stretch have no other
        factor, so this is the full problem with them marginalised at the chain (exact for
        the linearised problem); the closures' factors, in id order, come last, their indices
        returned as by :meth:`batch_graph`. Needs a pure chain (:meth:`_is_chain`).
        Returns (graph, closure factor indices, initial values: the stretches composed from
        pose 0, i.e. the odometry chain)."""
        recs = [self.loop_closures[c] for c in closure_ids]
        keys = sorted({0, *(r.i for r in recs), *(r.j for r in recs)})
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.PriorFactorPose2(0, _pose2(self._initial_pose), _gaussian(self._prior_cov)))
        values = gtsam.Values()
        pose = _pose2(self._initial_pose)
        values.insert(0, pose)
        for a, b in itertools.pairwise(keys):
            z = gtsam.Pose2()
            cov = np.zeros((3, 3))
            for e in self._odometry[a:b]:  # edge k - 1 is the step k - 1 → k
                d = _pose2(e.measured)
                ad = d.inverse().AdjointMap()
                cov = ad @ cov @ ad.T + e.covariance
                z = z.compose(d)
            g.add(gtsam.BetweenFactorPose2(a, b, z, _gaussian(0.5 * (cov + cov.T))))
            pose = pose.compose(z)
            values.insert(b, pose)
        idx = []
        for r in recs:
            idx.append(g.size())
            g.add(gtsam.BetweenFactorPose2(r.i, r.j, _pose2(r.measured), _gaussian(r.covariance)))
        return g, idx, values
