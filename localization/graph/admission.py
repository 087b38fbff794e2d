"""Closure admission: the χ² gate against the drift, the information test, the online
consistency check, and the pool of parked closures the batch check may re-admit."""

from __future__ import annotations

import logging
import math

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.consistency import (
    chain_consistency,
    pairwise_consistency,
)
from localization.errors import GraphError
from localization.geometry import as_covariance, as_pose
from localization.graph.core import IsamGraph, _robust_closure, _whitened_max_eig
from localization.graph.records import LoopClosureDecision, LoopClosureRecord, PoseCorrection

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


class ClosureAdmission(IsamGraph):
    """Adds, parks, re-admits and removes loop closures (see :class:`PoseGraph`)."""

    def check_loop_closure(
        self, i: int, j: int, measured: ArrayLike, covariance: ArrayLike
    ) -> tuple[float, float]:
        """Gate statistics of a candidate closure without changing the graph:
        ``(mahalanobis2, kernel_k)`` (see the module docstring)."""
        self._check_closure_keys(i, j)
        z = as_pose(measured, "measured").reshape(3)
        cov = as_covariance(covariance, "loop-closure covariance")
        values = self._values_of(i, j)
        rel_cov, err = self._between_jacobians(i, j, z, cov, values)
        rel_cov = rel_cov * self.drift_scale
        total = rel_cov + cov
        d2 = float(err @ np.linalg.solve(total, err))
        lam = _whitened_max_eig(rel_cov, cov)
        self._last_drift_ratio = lam
        k = max(self.kernel_k_min, self.gate_sigmas * math.sqrt(max(lam, 0.0)))
        return d2, k

    def drift_ratio(self, i: int, j: int, covariance: ArrayLike) -> float:
        """Largest eigenvalue of the scaled drift covariance between poses i and j whitened
        by the closure ``covariance`` (3, 3): how much more uncertain the graph's relative
        pose is than the closure (1 = equally, in the most uncertain direction)."""
        self._check_closure_keys(i, j)
        self.check_loop_closure(i, j, self._relative(self._values_of(i, j), i, j), covariance)
        return self._last_drift_ratio

    def consistency_with_active(
        self, i: int, j: int, measured: ArrayLike, covariance: ArrayLike
    ) -> tuple[int, int]:
        """``(n_inconsistent, n_active)``: how many active closures fail the pairwise
        consistency gate with the candidate ``(i, j, measured, covariance)``."""
        self._check_closure_keys(i, j)
        z = as_pose(measured, "measured").reshape(3)
        cov = as_covariance(covariance, "loop-closure covariance")
        act = [rec for rec in self.loop_closures if rec.active]
        if not act or self.pcm_chi2 is None:
            return 0, len(act)
        d2 = self._pairwise([*act, LoopClosureRecord(int(i), int(j), z, cov, 0.0, -1)], [len(act)])
        return int(np.sum(d2[0, :-1] > self.pcm_chi2)), len(act)

    def _pairwise(self, recs: list[LoopClosureRecord], rows: list[int] | None = None) -> FloatArray:
        chain = self._chain.view()
        steps = self._step_covs.view()
        return pairwise_consistency(
            [r.i for r in recs],
            [r.j for r in recs],
            np.array([r.measured for r in recs]),
            np.array([r.covariance for r in recs]),
            chain,
            steps,
            self.drift_scale,
            rows,
        )

    def _chain_d2(self, recs: list[LoopClosureRecord]) -> FloatArray:
        return chain_consistency(
            [r.i for r in recs],
            [r.j for r in recs],
            np.array([r.measured for r in recs]),
            np.array([r.covariance for r in recs]),
            self._chain.view(),
            self._step_covs.view(),
            self.drift_scale,
        )

    def add_loop_closure(
        self, i: int, j: int, measured: ArrayLike, covariance: ArrayLike, gate: bool = True
    ) -> LoopClosureDecision:
        """Propose a loop closure: pose j seen from pose i is ``measured`` (3,) with
        ``covariance`` (3, 3). Gated (unless ``gate`` is False or the graph's gate is None),
        then added as a Huber-robust between factor. Raises :class:`GraphError` for unknown or
        equal keys and :class:`~localization.errors.PoseError` for a bad measurement; the graph
        is unchanged then (and when the closure is rejected)."""
        d2, k = self.check_loop_closure(i, j, measured, covariance)
        ratio = self._last_drift_ratio
        z = as_pose(measured, "measured").reshape(3)
        cov = as_covariance(covariance, "loop-closure covariance")
        if gate and self.gate_chi2 is not None and d2 > self.gate_chi2:
            return self._park(i, j, z, cov, k, d2, f"χ² gate: {d2:.1f} > {self.gate_chi2:.1f}")
        if gate and self.info_from_chain:  # only the information test below reads it
            ratio = self._chain_drift_ratio(int(i), int(j), cov)
        if gate and ratio < self.min_drift_ratio:
            return LoopClosureDecision(
                False,
                f"no information: drift/closure ratio {ratio:.2f} < {self.min_drift_ratio}",
                d2,
                k,
                None,
            )
        if gate and self.pcm_chi2 is not None:
            bad, n_act = self.consistency_with_active(i, j, z, cov)
            if n_act >= 3 and bad > self.pcm_online_fraction * n_act:
                return self._park(
                    i, j, z, cov, k, d2, f"pairwise inconsistent with {bad} of {n_act} active"
                )
        graph = gtsam.NonlinearFactorGraph()
        graph.add(_robust_closure(i, j, z, cov, k))
        before = self._estimate.view().copy()
        result = self._update(graph, gtsam.Values())
        idx = int(result.getNewFactorsIndices()[0])
        for _ in range(self.extra_updates):
            self._update()
        self.loop_closures.append(LoopClosureRecord(i, j, z, cov, k, idx))
        correction = self._correction(before, f"loop closure {i}-{j}")
        return LoopClosureDecision(True, "accepted", d2, k, len(self.loop_closures) - 1, correction)

    def _park(
        self,
        i: int,
        j: int,
        z: FloatArray,
        cov: FloatArray,
        k: float,
        d2: float,
        reason: str,
    ) -> LoopClosureDecision:
        # Online gates are greedy: a false closure accepted early bends the estimate, and the
        # true closures that arrive later then fail the χ² gate against it. Keeping them lets
        # the batch consistency check choose between the two groups (docs/results/localization.md).
        if self.max_parked == 0 or self.pcm_chi2 is None:
            return LoopClosureDecision(False, reason, d2, k, None)
        self._trim_pool(self.max_parked - 1)
        self.loop_closures.append(
            LoopClosureRecord(int(i), int(j), z, cov, k, -1, active=False, parked=True)
        )
        return LoopClosureDecision(False, f"parked: {reason}", d2, k, len(self.loop_closures) - 1)

    def _trim_pool(self, size: int) -> None:
        parked = [c for c, rec in enumerate(self.loop_closures) if rec.parked]
        for c in parked[: max(0, len(parked) - size)]:
            self.loop_closures[c].parked = False  # the oldest leave the pool

    def _repark(self, closure_ids: list[int]) -> None:
        if not self.repark_removed or self.max_parked == 0 or self.pcm_chi2 is None:
            return
        for c in closure_ids:
            self.loop_closures[c].parked, self.loop_closures[c].isam_index = True, -1
        self._trim_pool(self.max_parked)

    def _readmit(self, closure_ids: list[int]) -> None:
        graph = gtsam.NonlinearFactorGraph()
        for c in closure_ids:
            rec = self.loop_closures[c]
            graph.add(_robust_closure(rec.i, rec.j, rec.measured, rec.covariance, rec.kernel_k))
        result = self._update(graph, gtsam.Values())
        for c, idx in zip(closure_ids, result.getNewFactorsIndices(), strict=True):
            rec = self.loop_closures[c]
            rec.isam_index, rec.active, rec.parked = int(idx), True, False
        for _ in range(self.extra_updates):
            self._update()

    def remove_loop_closures(self, closure_ids: list[int]) -> PoseCorrection | None:
        """Remove active loop closures by id from iSAM2; :class:`GraphError` for unknown ids."""
        for cid in closure_ids:
            if not 0 <= cid < len(self.loop_closures) or not self.loop_closures[cid].active:
                raise GraphError(f"no active loop closure with id {cid}")
        if not closure_ids:
            return None
        before = self._estimate.view().copy()
        self._remove(closure_ids)
        return self._correction(before, f"removed loop closures {closure_ids}")

    def _remove(self, closure_ids: list[int]) -> None:
        idx = [self.loop_closures[c].isam_index for c in closure_ids]
        self._update(gtsam.NonlinearFactorGraph(), gtsam.Values(), idx)
        for _ in range(self.extra_updates):
            self._update()
        for c in closure_ids:
            self.loop_closures[c].active = False
