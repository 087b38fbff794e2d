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
outvote the two or three true ones of a sparse graph (measured, docs/localization.md).
With ``parked_chain_chi2`` a parked closure far from the odometry chain itself takes no part
(two false ones can confirm each other through a short cycle).

After any update that added or removed a loop closure, the estimate of every pose is
compared with the previous one; if some past pose moved by more than ``correction_threshold``
metres a :class:`PoseCorrection` is returned so the map layer can re-fuse keyframes.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.consistency import (
    CHI2_3DOF_99,
    CHI2_3DOF_999,
    chain_consistency,
    chain_poses,
    chain_relative_covariance,
    max_consistent_set,
    pairwise_consistency,
)
from localization.errors import GraphError, LocalizationConfigError
from localization.geometry import as_covariance, as_pose, se2_between

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PoseCorrection:
    """Past pose estimates moved: ``poses`` (N, 3) all current estimates (index = key),
    ``max_shift`` the largest translation change (m), ``moved`` the keys that moved by more than
    the threshold, ``reason`` what caused it."""

    poses: FloatArray
    max_shift: float
    moved: NDArray[np.int64]
    reason: str


@dataclass(frozen=True)
class LoopClosureDecision:
    """Outcome of :meth:`PoseGraph.add_loop_closure`: ``accepted``, why, the gate's squared
    Mahalanobis distance, the Huber threshold used (whitened units), the closure's id (its
    position in :attr:`PoseGraph.loop_closures`; None when rejected), and the correction event
    the update caused (if any). A closure the χ² gate or the online consistency check turned
    away is *parked* when the graph reconsiders closures (``max_parked`` > 0): ``accepted``
    is False, but it has an id (its record has ``parked`` True) and the batch check may
    re-admit it."""

    accepted: bool
    reason: str
    mahalanobis2: float
    kernel_k: float
    closure_id: int | None
    correction: PoseCorrection | None = None


@dataclass
class LoopClosureRecord:
    """A loop closure kept by the graph: ``active`` while its factor is in iSAM2 (False once
    GNC, the consistency check or the user removed it); ``parked`` while it waits, turned
    away by an online gate (or removed by GNC, with ``PoseGraph(repark_removed=True)``), for
    the batch check to reconsider it (``isam_index`` -1); ``gnc_rejections`` counts the
    batch checks whose GNC removed it."""

    i: int
    j: int
    measured: FloatArray
    covariance: FloatArray
    kernel_k: float
    isam_index: int
    active: bool = True
    parked: bool = False
    gnc_rejections: int = 0


@dataclass
class _Edge:
    i: int
    j: int
    measured: FloatArray
    covariance: FloatArray


@dataclass(frozen=True)
class GncReport:
    """Batch check: closure ids kept and removed (``removed`` includes ``inconsistent``, the
    ones the pairwise-consistency check dropped before GNC), GNC weights per closure GNC
    saw; ``readmitted``: parked closures the consistency check put back (they are in
    ``kept`` unless GNC then removed them). With ``repark_removed``, closures GNC removed
    for the first time are in ``removed`` and wait in the parked pool."""

    kept: list[int]
    removed: list[int]
    weights: dict[int, float] = field(default_factory=dict)
    correction: PoseCorrection | None = None
    inconsistent: list[int] = field(default_factory=list)
    readmitted: list[int] = field(default_factory=list)


class _Rows:
    """An append-only float array (N, *row shape) with amortised O(1) appends — the graph
    grows by one pose per step, and ``np.vstack`` / ``np.array(list)`` per step made every
    step O(N). :meth:`view` is a read-only view of the filled rows."""

    def __init__(self, rows: FloatArray) -> None:
        self._buf = np.array(rows, dtype=np.float64)
        self._n = len(self._buf)

    def __len__(self) -> int:
        return self._n

    def append(self, row: FloatArray) -> None:
        if self._n == len(self._buf):
            grown = np.empty((max(8, 2 * self._n), *self._buf.shape[1:]))
            grown[: self._n] = self._buf[: self._n]
            self._buf = grown
        self._buf[self._n] = row
        self._n += 1

    def view(self) -> FloatArray:
        v = self._buf[: self._n]
        v.flags.writeable = False
        return v

    def replace(self, rows: FloatArray) -> None:
        """Overwrite all rows (in place when they fit, so the spare room is kept)."""
        if rows.shape[1:] != self._buf.shape[1:]:
            raise ValueError(f"row shape {rows.shape[1:]} != {self._buf.shape[1:]}")
        if len(rows) > len(self._buf):
            self._buf = np.empty((2 * len(rows), *self._buf.shape[1:]))
        self._buf[: len(rows)] = rows
        self._n = len(rows)


def _pose2(p: FloatArray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _gaussian(cov: FloatArray) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, dtype=np.float64))


def _robust_closure(
    i: int, j: int, z: FloatArray, cov: FloatArray, k: float
) -> gtsam.BetweenFactorPose2:
    """A loop closure as a Huber-robust between factor (threshold ``k``, whitened units)."""
    noise = gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.Huber.Create(k), _gaussian(cov)
    )
    return gtsam.BetweenFactorPose2(int(i), int(j), _pose2(z), noise)


def _whitened_max_eig(rel: FloatArray, cov: FloatArray) -> float:
    """Largest eigenvalue of the drift covariance ``rel`` (3, 3) whitened by the closure
    covariance ``cov`` (3, 3): of L⁻¹ rel L⁻ᵀ with L Lᵀ = cov."""
    lc = np.linalg.cholesky(cov)
    w = np.linalg.solve(lc, np.linalg.solve(lc, rel).T)
    return float(np.linalg.eigvalsh(0.5 * (w + w.T)).max())


class PoseGraph:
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

    def __init__(
        self,
        initial_pose: ArrayLike = (0.0, 0.0, 0.0),
        prior_sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-3),
        relinearize_threshold: float = 0.01,
        relinearize_skip: int = 1,
        extra_updates: int = 2,
        gate_chi2: float | None = CHI2_3DOF_999,
        drift_scale: float = 4.0,
        kernel_k_min: float = 3.0,
        gate_sigmas: float = 3.0,
        correction_threshold: float = 0.05,
        min_drift_ratio: float = 4.0,
        pcm_chi2: float | None = CHI2_3DOF_99,
        pcm_online_fraction: float = 0.5,
        max_parked: int = 100,
        parked_cycle_steps: int = 60,
        parked_confirm_chi2: float = CHI2_3DOF_99,
        repark_removed: bool = True,
        condense_batch: bool = False,
        info_from_chain: bool = False,
        parked_chain_chi2: float | None = None,
    ) -> None:
        p0 = as_pose(initial_pose, "initial_pose").reshape(3)
        if not all(math.isfinite(s) and s > 0 for s in prior_sigmas) or len(prior_sigmas) != 3:
            raise LocalizationConfigError(
                f"prior_sigmas must be 3 positive values, got {prior_sigmas}"
            )
        if relinearize_threshold <= 0 or relinearize_skip < 1 or extra_updates < 0:
            raise LocalizationConfigError(
                "need relinearize_threshold > 0, relinearize_skip >= 1, extra_updates >= 0"
            )
        if gate_chi2 is not None and gate_chi2 <= 0:
            raise LocalizationConfigError(f"gate_chi2 must be positive or None, got {gate_chi2}")
        if drift_scale <= 0 or not math.isfinite(drift_scale):
            raise LocalizationConfigError(f"drift_scale must be positive, got {drift_scale}")
        self.drift_scale = drift_scale
        if not (min_drift_ratio >= 0 and math.isfinite(min_drift_ratio)):
            raise LocalizationConfigError(f"min_drift_ratio must be >= 0, got {min_drift_ratio}")
        if pcm_chi2 is not None and not pcm_chi2 > 0:
            raise LocalizationConfigError(f"pcm_chi2 must be positive or None, got {pcm_chi2}")
        if not 0 < pcm_online_fraction <= 1:
            raise LocalizationConfigError(
                f"pcm_online_fraction must be in (0, 1], got {pcm_online_fraction}"
            )
        for name, v in (("max_parked", max_parked), ("parked_cycle_steps", parked_cycle_steps)):
            if not isinstance(v, int) or v < 0:
                raise LocalizationConfigError(f"{name} must be an int >= 0, got {v}")
        self.max_parked = max_parked
        self.parked_cycle_steps = parked_cycle_steps
        if not (math.isfinite(parked_confirm_chi2) and parked_confirm_chi2 > 0):
            raise LocalizationConfigError(
                f"parked_confirm_chi2 must be finite and > 0, got {parked_confirm_chi2}"
            )
        self.parked_confirm_chi2 = parked_confirm_chi2
        if parked_chain_chi2 is not None and not (
            math.isfinite(parked_chain_chi2) and parked_chain_chi2 > 0
        ):
            raise LocalizationConfigError(
                f"parked_chain_chi2 must be finite and > 0 or None, got {parked_chain_chi2}"
            )
        self.parked_chain_chi2 = parked_chain_chi2
        self.repark_removed = bool(repark_removed)
        self.condense_batch = bool(condense_batch)
        self.info_from_chain = bool(info_from_chain)
        self.min_drift_ratio = min_drift_ratio
        self.pcm_chi2 = pcm_chi2
        self.pcm_online_fraction = pcm_online_fraction
        if kernel_k_min <= 0 or gate_sigmas <= 0 or correction_threshold < 0:
            raise LocalizationConfigError("kernel_k_min, gate_sigmas must be > 0")
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = relinearize_skip
        self.relinearize_threshold = relinearize_threshold
        self.relinearize_skip = relinearize_skip
        self.extra_updates = extra_updates
        self.gate_chi2 = gate_chi2
        self.kernel_k_min = kernel_k_min
        self.gate_sigmas = gate_sigmas
        self.correction_threshold = correction_threshold
        self._isam = gtsam.ISAM2(params)
        self._prior_cov = np.diag(np.square(np.asarray(prior_sigmas, dtype=np.float64)))
        self._initial_pose = p0
        self._odometry: list[_Edge] = []  # every factor but the prior and the closures
        self._deltas: list[FloatArray] = []  # the odometry steps (the chain's)
        self._chain = _Rows(p0.reshape(1, 3))  # dead-reckoned odometry chain
        self._step_covs = _Rows(np.zeros((0, 3, 3)))  # the odometry edges' covariances
        self.loop_closures: list[LoopClosureRecord] = []
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose2(0, _pose2(p0), _gaussian(self._prior_cov)))
        values = gtsam.Values()
        values.insert(0, _pose2(p0))
        self._isam.update(graph, values)
        self._estimate = _Rows(p0.reshape(1, 3))
        self._last_drift_ratio = 0.0

    # ------------------------------------------------------------------------------ queries
    def odometry_chain(self) -> FloatArray:
        """Every pose (N, 3) along the odometry chain alone — where the poses are without
        any loop closure (so without a false one); a read-only view, no copy."""
        return self._chain.view()

    @property
    def n_poses(self) -> int:
        """Number of poses (keys 0 .. n_poses - 1)."""
        return len(self._estimate)

    @property
    def isam(self) -> gtsam.ISAM2:
        """The underlying ``gtsam.ISAM2`` (read-only use)."""
        return self._isam

    def latest(self) -> FloatArray:
        """Current estimate (3,) of the newest pose."""
        return self._estimate.view()[-1].copy()

    def estimate(self) -> FloatArray:
        """Current estimates (N, 3) of all poses (index = key), recomputed from iSAM2."""
        # extractPose2 reads every pose in C++, in key order (keys are 0..N-1); a Python
        # loop over the poses was the largest per-step cost that grew with the episode
        est = np.ascontiguousarray(gtsam.utilities.extractPose2(self._isam.calculateEstimate()))
        self._estimate.replace(est)
        return est

    def marginal_covariance(self, key: int) -> FloatArray:
        """Marginal covariance (3, 3) of pose ``key`` in its own body frame (GTSAM's
        convention: x, y, θ tangent at the pose)."""
        self._check_key(key, "key")
        return np.asarray(self._isam.marginalCovariance(key))

    def marginals(self, keys: ArrayLike | None = None) -> FloatArray:
        """Marginal covariances (K, 3, 3) of ``keys`` (all poses by default)."""
        ks = range(self.n_poses) if keys is None else [int(k) for k in np.asarray(keys).ravel()]
        for k in ks:
            self._check_key(k, "key")
        return np.array([self.marginal_covariance(k) for k in ks])

    def relative_covariance(self, i: int, j: int) -> FloatArray:
        """Covariance (3, 3) of the relative pose ``x_i^-1 x_j`` from the joint marginal (the
        drift accumulated between the two poses), in x_j's tangent space."""
        self._check_key(i, "i")
        self._check_key(j, "j")
        values = self._values_of(i, j)
        # linearised where the between error is zero: at any other measurement the Logmap's
        # Jacobian bends the propagation (the identity gave 10-25 % off in x, y over 31 steps)
        jac = self._between_jacobians(i, j, self._relative(values, i, j), np.eye(3), values)
        return jac[0]

    # ------------------------------------------------------------------------------ updates
    def add_odometry(
        self,
        delta: ArrayLike,
        covariance: ArrayLike,
        anchors: Sequence[tuple[int, ArrayLike, ArrayLike]] = (),
        sequential: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> int:
        """Append a pose ``newest ⊕ delta`` with a between factor of ``covariance`` (3, 3);
        returns its key.

        ``delta`` and ``covariance`` are the odometry step: they extend the odometry chain
        and its drift model (the consistency checks). By default they are also the factor
        to the previous pose; ``sequential = (measured, covariance)`` replaces that factor
        (e.g. by the prior's share of the step's information). ``anchors``: more between
        factors ``(key, measured, covariance)`` from earlier poses to the new one (a scan
        registered against several keyframes, :class:`~localization.odometry.StepAnchor`).
        Every measurement is (3,) x, y [m], θ [rad]; every covariance (3, 3) is that of the
        factor's error, which GTSAM takes in the tangent space of the newer pose. Raises
        :class:`~localization.errors.PoseError` / :class:`GraphError` on bad input (the
        graph is unchanged then)."""
        d = as_pose(delta, "delta").reshape(3)
        cov = as_covariance(covariance, "odometry covariance")
        k = self.n_poses
        seq = (d, cov)
        if sequential is not None:
            seq = (
                as_pose(sequential[0], "sequential measurement").reshape(3),
                as_covariance(sequential[1], "sequential covariance"),
            )
        extra: list[_Edge] = []
        for key, z, c in anchors:
            if not isinstance(key, int | np.integer) or not 0 <= int(key) < k:
                raise GraphError(f"anchor key {key!r} is not an existing pose (0..{k - 1})")
            extra.append(
                _Edge(
                    int(key),
                    k,
                    as_pose(z, "anchor measurement").reshape(3),
                    as_covariance(c, "anchor covariance"),
                )
            )
        guess = self._estimate.view()[-1]
        c, s = math.cos(guess[2]), math.sin(guess[2])
        init = np.array(
            [guess[0] + c * d[0] - s * d[1], guess[1] + s * d[0] + c * d[1], guess[2] + d[2]]
        )
        graph = gtsam.NonlinearFactorGraph()
        edges = [_Edge(k - 1, k, *seq), *extra]
        for e in edges:
            graph.add(
                gtsam.BetweenFactorPose2(e.i, e.j, _pose2(e.measured), _gaussian(e.covariance))
            )
        values = gtsam.Values()
        values.insert(k, _pose2(init))
        self._isam.update(graph, values)
        self._odometry.extend(edges)
        self._deltas.append(d)
        self._step_covs.append(cov)
        self._chain.append(chain_poses(self._chain.view()[-1], d.reshape(1, 3))[1])
        latest = self._isam.calculateEstimatePose2(k)
        self._estimate.append(np.array([latest.x(), latest.y(), latest.theta()]))
        return k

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
        result = self._isam.update(graph, gtsam.Values())
        idx = int(result.getNewFactorsIndices()[0])
        for _ in range(self.extra_updates):
            self._isam.update()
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
        # the batch consistency check choose between the two groups (docs/localization.md).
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
        result = self._isam.update(graph, gtsam.Values())
        for c, idx in zip(closure_ids, result.getNewFactorsIndices(), strict=True):
            rec = self.loop_closures[c]
            rec.isam_index, rec.active, rec.parked = int(idx), True, False
        for _ in range(self.extra_updates):
            self._isam.update()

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
        self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), idx)
        for _ in range(self.extra_updates):
            self._isam.update()
        for c in closure_ids:
            self.loop_closures[c].active = False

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
            # closures of a sparse graph (docs/localization.md).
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
                # a true closure that passed the gate (docs/localization.md, house 8000)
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

    # ------------------------------------------------------------------------------ helpers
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

    @staticmethod
    def _relative(values: gtsam.Values, i: int, j: int) -> FloatArray:
        """Pose j in pose i's frame (3,) at ``values``."""
        r = values.atPose2(int(i)).between(values.atPose2(int(j)))
        return np.array([r.x(), r.y(), r.theta()])

    def _values_of(self, *keys: int) -> gtsam.Values:
        """The current estimates of ``keys`` only: iSAM2 solves for a single variable the way
        it solves for all (the same delta), without retracting every pose."""
        values = gtsam.Values()
        for k in dict.fromkeys(int(k) for k in keys):  # a key once, in order
            values.insert(k, self._isam.calculateEstimatePose2(k))
        return values

    def _chain_drift_ratio(self, i: int, j: int, cov: FloatArray) -> float:
        """Largest eigenvalue of the odometry chain's scaled drift between poses i and j
        whitened by the closure covariance ``cov`` (3, 3)."""
        lo, hi = min(i, j), max(i, j)
        rel = self.drift_scale * chain_relative_covariance(
            self._chain.view(), self._step_covs.view(), lo, hi
        )
        if i > j:  # the closure's tangent is pose j's = lo's: carry the drift there
            ad = _pose2(se2_between(self._chain.view()[lo], self._chain.view()[hi])).AdjointMap()
            rel = ad @ rel @ ad.T
        return _whitened_max_eig(rel, cov)

    def _check_key(self, k: int, name: str) -> None:
        if not isinstance(k, int | np.integer) or not 0 <= int(k) < self.n_poses:
            raise GraphError(
                f"{name}={k!r} is not a pose key (graph has keys 0..{self.n_poses - 1})"
            )

    def _check_closure_keys(self, i: int, j: int) -> None:
        self._check_key(i, "i")
        self._check_key(j, "j")
        if int(i) == int(j):
            raise GraphError(f"a loop closure needs two different poses, got {i} twice")

    def _between_jacobians(
        self, i: int, j: int, z: FloatArray, cov: FloatArray, values: gtsam.Values
    ) -> tuple[FloatArray, FloatArray]:
        """Relative covariance of (i, j) propagated through the between error's Jacobians,
        and the (unwhitened) error of measurement ``z`` at ``values``."""
        f = gtsam.BetweenFactorPose2(int(i), int(j), _pose2(z), gtsam.noiseModel.Unit.Create(3))
        lin = f.linearize(values)
        a, _b = lin.jacobian()
        a = np.asarray(a)
        keys = list(lin.keys())
        kv = gtsam.KeyVector([int(i), int(j)])
        jm = self._isam.jointMarginalCovariance(kv)
        blocks = {
            (p, q): np.asarray(jm.at(p, q)) for p in (int(i), int(j)) for q in (int(i), int(j))
        }
        sigma = np.block(
            [
                [blocks[(keys[0], keys[0])], blocks[(keys[0], keys[1])]],
                [blocks[(keys[1], keys[0])], blocks[(keys[1], keys[1])]],
            ]
        )
        rel = a @ sigma @ a.T
        err = np.asarray(f.unwhitenedError(values))
        del cov
        return 0.5 * (rel + rel.T), err

    def _correction(self, before: FloatArray, reason: str) -> PoseCorrection | None:
        after = self.estimate()
        shift = np.linalg.norm(after[: len(before), :2] - before[:, :2], axis=1)
        if len(shift) == 0:
            return None
        moved = np.flatnonzero(shift > self.correction_threshold)
        if len(moved) == 0:
            return None
        return PoseCorrection(after, float(shift.max()), moved.astype(np.int64), reason)
