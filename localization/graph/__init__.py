"""GTSAM Pose2 pose graph solved incrementally with iSAM2, with gated robust loop closures.

Keys are step indices ``0 .. n - 1`` (pose ``k`` is the agent after step ``k``). The graph
holds a prior on pose 0, one ``BetweenFactorPose2`` per odometry step (the step's relative
motion and covariance), optionally *anchor* factors from earlier poses (a step registered
against a local map of several keyframes measures the pose relative to those keyframes;
:class:`~localization.odometry.StepAnchor`), and loop closures. The consistency checks'
drift model is always the chain of the steps' own covariances.

Loop closures (:meth:`PoseGraph.add_loop_closure`) are checked against the current estimate
before they enter the graph: the residual of the measured relative pose is tested with a χ²
gate whose covariance is the closure's own plus the *relative marginal covariance* of the two
poses (the drift accumulated between them, from iSAM2's joint marginal). An accepted closure
enters as a Huber-robust factor whose threshold ``k`` (in the closure's whitened units) is
sized to that drift: a kernel narrower than the drift silently down-weights true closures
(measured in the feasibility checks), so ``k = max(k_min, gate_sigmas · sqrt(λ_max))`` where
``λ_max`` is the largest eigenvalue of the drift covariance whitened by the closure's.
:meth:`PoseGraph.verify_loop_closures` re-solves the whole graph in batch with
``GncLMOptimizer`` (truncated least squares), the prior and odometry factors marked as known
inliers, and removes the closures it rejects from iSAM2. A closure is not added at all when it
carries no information (``min_drift_ratio``: the drift between its poses is small against its
own covariance); that drift is the relative marginal too, or with ``info_from_chain`` the
odometry chain's alone, so that the closures of one revisit do not make each other redundant.

Online gating is greedy: a false closure that arrives while no closure constrains the stretch
it spans passes the gate (the drift there is large), bends the estimate, and the true
closures that arrive later then fail the gate against the bent estimate. So a closure the χ²
gate or the online consistency check turns away is *parked* (at most ``max_parked``, the
oldest leave first) rather than dropped, and the batch check's consistency step chooses among
the active *and* the parked closures: active ones outside the largest consistent set are
removed, parked ones inside it re-admitted — but only a parked closure that another closure
confirms through a short cycle (at most ``parked_cycle_steps`` odometry steps, gated at
``parked_confirm_chi2``), because across
a long stretch almost any pair is "consistent" and a few uncorroborated false closures would
outvote the two or three true ones of a sparse graph (measured, docs/results/localization.md).
With ``parked_chain_chi2`` a parked closure far from the odometry chain itself takes no part
(two false ones can confirm each other through a short cycle).

After any update that added or removed a loop closure, the estimate of every pose is
compared with the previous one; if some past pose moved by more than ``correction_threshold``
metres a :class:`PoseCorrection` is returned so the map layer can re-fuse keyframes.
"""

from __future__ import annotations

from localization.graph.records import (
    GncReport,
    LoopClosureDecision,
    LoopClosureRecord,
    PoseCorrection,
)
from localization.graph.verification import PoseGraph

__all__ = [
    "GncReport",
    "LoopClosureDecision",
    "LoopClosureRecord",
    "PoseCorrection",
    "PoseGraph",
]
