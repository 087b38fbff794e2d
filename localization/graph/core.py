"""The iSAM2 wrapper: a GTSAM Pose2 graph of a prior, odometry steps and anchors, solved
incrementally, with its estimate, marginals and the odometry chain; closure admission
(:mod:`localization.graph.admission`) and batch verification
(:mod:`localization.graph.verification`) build on it."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.consistency import (
    CHI2_3DOF_99,
    CHI2_3DOF_999,
    chain_poses,
    chain_relative_covariance,
)
from localization.errors import GraphError, LocalizationConfigError
from localization.geometry import as_covariance, as_pose, se2_between
from localization.graph.records import LoopClosureRecord, PoseCorrection, _Edge

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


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

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` rows (rows are written only past the filled ones by
        :meth:`append`, so the kept rows are as they were)."""
        self._n = min(self._n, int(n))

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


@dataclass(frozen=True)
class _Update:
    """One ``ISAM2.update`` call: new factors, new values, indices of factors to remove
    (all None: a bare ``update()``, one more relinearisation pass)."""

    graph: gtsam.NonlinearFactorGraph | None
    values: gtsam.Values | None
    remove: list[int] | None


def _apply(isam: gtsam.ISAM2, u: _Update) -> gtsam.ISAM2Result:
    if u.graph is None:
        return isam.update()
    values = u.values if u.values is not None else gtsam.Values()
    if u.remove is None:
        return isam.update(u.graph, values)
    return isam.update(u.graph, values, u.remove)


@dataclass(frozen=True)
class GraphCheckpoint:
    """A pose graph's state (:meth:`IsamGraph.checkpoint`); opaque to callers."""

    journal: int
    odometry: int
    deltas: int
    chain: int
    step_covs: int
    estimate: FloatArray
    loop_closures: int
    closure_flags: list[tuple[int, bool, bool, int]]
    last_drift_ratio: float


def _flags(rec: LoopClosureRecord) -> tuple[int, bool, bool, int]:
    """The fields of a closure record the graph changes after adding it (the measurement,
    covariance and keys never change): a tuple per record is 10x cheaper than a copy."""
    return rec.isam_index, rec.active, rec.parked, rec.gnc_rejections


class IsamGraph:
    """The incremental graph's state and queries (see :class:`~localization.graph.PoseGraph`
    for the arguments)."""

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
        self._params = params
        self._isam = gtsam.ISAM2(params)
        # every iSAM2 update in order, so a failed step can rebuild the solver as it was: an
        # ISAM2 copy is O(N) per step (6 ms at 1 000 poses), a replay costs only on failure
        self._journal: list[_Update] = []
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
        self._update(graph, values)
        self._estimate = _Rows(p0.reshape(1, 3))
        self._last_drift_ratio = 0.0

    def odometry_chain(self) -> FloatArray:
        """Every pose (N, 3) along the odometry chain alone — where the poses are without
        any loop closure (so without a false one); a read-only view, no copy."""
        return self._chain.view()

    @property
    def n_poses(self) -> int:
        """Number of poses (keys 0 .. n_poses - 1)."""
        return len(self._estimate)

    # ------------------------------------------------------------------- transactions
    def _update(
        self,
        graph: gtsam.NonlinearFactorGraph | None = None,
        values: gtsam.Values | None = None,
        remove: list[int] | None = None,
    ) -> gtsam.ISAM2Result:
        """``ISAM2.update`` through the journal. The entry is written first: an update that
        throws half-way has still touched the solver, and :meth:`rollback` must rebuild it."""
        self._journal.append(_Update(graph, values, remove))
        return _apply(self._isam, self._journal[-1])

    def checkpoint(self) -> GraphCheckpoint:
        """The graph's state now, for :meth:`rollback`: lengths of the append-only parts,
        copies of the parts updated in place (estimates, the closure records' flags). O(N)
        copies of (N, 3) floats, no copy of the solver."""
        return GraphCheckpoint(
            journal=len(self._journal),
            odometry=len(self._odometry),
            deltas=len(self._deltas),
            chain=len(self._chain),
            step_covs=len(self._step_covs),
            estimate=self._estimate.view().copy(),
            loop_closures=len(self.loop_closures),
            closure_flags=[_flags(r) for r in self.loop_closures],
            last_drift_ratio=self._last_drift_ratio,
        )

    def rollback(self, saved: GraphCheckpoint) -> None:
        """Return to the state of ``saved`` (a :meth:`checkpoint` of this graph, taken since
        no earlier rollback past it). iSAM2 is rebuilt by replaying its journal only when an
        update ran since; the replay repeats the same calls in the same order, so the solver
        is bit for bit the one that made the checkpoint."""
        if len(self._journal) != saved.journal:
            del self._journal[saved.journal :]
            isam = gtsam.ISAM2(self._params)
            for entry in self._journal:
                _apply(isam, entry)
            self._isam = isam
        del self._odometry[saved.odometry :]
        del self._deltas[saved.deltas :]
        self._chain.truncate(saved.chain)
        self._step_covs.truncate(saved.step_covs)
        self._estimate.replace(saved.estimate)
        del self.loop_closures[saved.loop_closures :]
        for rec, flags in zip(self.loop_closures, saved.closure_flags, strict=True):
            rec.isam_index, rec.active, rec.parked, rec.gnc_rejections = flags
        self._last_drift_ratio = saved.last_drift_ratio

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
        self._update(graph, values)
        self._odometry.extend(edges)
        self._deltas.append(d)
        self._step_covs.append(cov)
        self._chain.append(chain_poses(self._chain.view()[-1], d.reshape(1, 3))[1])
        latest = self._isam.calculateEstimatePose2(k)
        self._estimate.append(np.array([latest.x(), latest.y(), latest.theta()]))
        return k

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
