"""The front class: :class:`Localizer` turns (depth, reported odometry) into poses.

Modes (:class:`LocalizationMode`):

* ``odometry`` — dead reckoning on the reported motion (the baseline; depth may be None).
* ``icp`` — KISS-ICP odometry driven by the reported motion, with the health-check fallback.
* ``filter`` — UKF: predict with the reported motion, update with the ICP relative pose.
* ``pose_graph`` — ICP odometry into a GTSAM iSAM2 pose graph with verified loop closures,
  χ²-gated drift-sized robust kernels and a GNC batch check; emits :class:`PoseCorrection`
  when past poses move.

Each mode is one small class behind the :class:`ModeEstimator` protocol (:data:`MODES`), so the
front class holds the shared state and checks while the modes only differ in how a step's
motion becomes a pose.

Step ``k`` (the ``k``-th call of :meth:`Localizer.step`, from 0) estimates the pose after the
motion ``odometry`` reported since step ``k - 1``; the first call's odometry is ignored and
its pose is ``initial_pose``. :meth:`Localizer.trajectory` returns every step's current
estimate (index = step).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.config import LocalizationMode, LocalizerConfig
from localization.errors import DepthError, GraphError, LocalizationConfigError, PoseError
from localization.factories import (
    OdometryBackend,
    make_graph,
    make_loop_params,
    make_noise,
    make_odometry,
)
from localization.filter import UkfFilter
from localization.geometry import (
    CameraModel,
    as_covariance,
    as_depth,
    as_pose,
    se2_between,
    se2_compose,
    se2_rotation_jacobian,
    se2_within,
)
from localization.graph import GncReport, LoopClosureDecision, PoseCorrection, PoseGraph
from localization.loop_closure import KeyframeStore, find_candidates
from localization.odometry import SOURCE_PRIOR, HealthReport, OdometryStep
from localization.transaction import (
    LocalizerCheckpoint,
    checkpoint_of,
    rollback_to,
    transactional,
    transactional_after,
)

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


# ----------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class LoopClosureEvent:
    """A loop closure tried at this step: keys, verification reason, graph decision."""

    i: int
    j: int
    verified: bool
    reason: str
    decision: LoopClosureDecision | None


@dataclass(frozen=True)
class StepResult:
    """One :meth:`Localizer.step`: ``pose`` (3,) current estimate, ``covariance`` (3, 3) or
    None, ``source`` ("icp", "icp_partial", "prior", "filter", "graph" …: where the step's
    relative motion came from), ``fallback`` (why ICP was not used or only partly; None when
    it was used or the mode does not use it), ``correction`` (past poses moved), the health
    report of ICP (None in odometry mode), loop closures tried."""

    step: int
    pose: FloatArray
    covariance: FloatArray | None
    source: str
    fallback: str | None
    correction: PoseCorrection | None = None
    health: HealthReport | None = None
    loop_closures: list[LoopClosureEvent] = field(default_factory=list)


# ------------------------------------------------------------------------------------- front
#: (m, rad): an odometry-chain guess this far from the estimate's is worth its own attempt.
CHAIN_GUESS_TOLERANCE = (0.2, 0.1)


def _differs(a: FloatArray, b: FloatArray) -> bool:
    return not se2_within(se2_between(a, b), CHAIN_GUESS_TOLERANCE)


class Localizer:
    """Online localisation front end (see the module docstring).

    Args:
        config: a :class:`LocalizerConfig` (mode and sections).
        camera: the depth camera model (intrinsics, height, ``T_base_cam``).
        initial_pose: (3,) world pose of step 0.
    """

    def __init__(
        self,
        config: LocalizerConfig | None = None,
        camera: CameraModel | None = None,
        initial_pose: ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        self.config = config or LocalizerConfig()
        if not isinstance(self.config, LocalizerConfig):
            raise LocalizationConfigError(f"config must be a LocalizerConfig, got {config!r}")
        if camera is None or not isinstance(camera, CameraModel):
            raise LocalizationConfigError(f"camera must be a CameraModel, got {camera!r}")
        self.camera = camera
        self.mode = LocalizationMode.resolve(self.config.mode)
        self._initial = as_pose(initial_pose, "initial_pose").reshape(3).copy()
        self._noise = make_noise(self.config)
        self._odo: OdometryBackend | None = None
        if self.mode is not LocalizationMode.ODOMETRY:
            self._odo = make_odometry(self.config, camera)
        self._filter: UkfFilter | None = None
        if self.mode is LocalizationMode.FILTER:
            f = self.config.filter
            self._filter = UkfFilter(self._initial, None, f.alpha, f.beta, f.kappa)
        self._graph: PoseGraph | None = None
        self._keyframes: KeyframeStore | None = None
        self._loop_params = make_loop_params(self.config)
        if self.mode is LocalizationMode.POSE_GRAPH:
            self._graph = make_graph(self.config, self._initial)
            self._keyframes = KeyframeStore(self._loop_params)
        self._poses: list[FloatArray] = []
        self._pending_gnc = False
        self._last_gnc = -(10**9)
        self._cov = np.diag([1e-6, 1e-6, 1e-6])
        self._step = 0
        self._estimator: ModeEstimator = MODES[self.mode]()
        self._last_checkpoint: LocalizerCheckpoint | None = None

    # --------------------------------------------------------------------------- accessors
    @property
    def n_steps(self) -> int:
        """Number of steps taken so far."""
        return self._step

    @property
    def graph(self) -> PoseGraph | None:
        """The pose graph (``pose_graph`` mode only)."""
        return self._graph

    def trajectory(self) -> FloatArray:
        """Current estimates (N, 3) of every step's pose (index = step)."""
        return self._estimator.trajectory(self)

    # ------------------------------------------------------------------------------- step
    @transactional_after(lambda self, depth, odometry: self._check_motion(odometry))
    def step(self, depth: ArrayLike | None, odometry: ArrayLike) -> StepResult:
        """Process one observation.

        Args:
            depth: z-depth (H, W) or (H, W, 1) float32 metres, 0 = invalid; None = no depth
                this step (dead reckoning, ``fallback = "no depth"``).
            odometry: (3,) reported relative motion (dx, dy, dθ) since the previous step in
                the previous base frame (ignored at step 0).

        Raises :class:`~localization.errors.DepthError` (wrong shape, NaN/inf, no valid
        return), :class:`~localization.errors.PoseError` (bad odometry, or a step beyond
        ``config.limits``) before any state changes. A failure after the checks (inside the
        odometry, the keyframe store or GTSAM) is rolled back first, so the localiser is as
        it was; it is re-raised as :class:`~localization.errors.StepError` unless it is a
        ``LocalizationError`` already.
        """
        u = self._check_motion(odometry)
        if depth is not None:
            d = as_depth(depth, self.camera)
            c = self.config.cloud
            if not np.any((d > 0) & (d >= c.min_range) & (d <= c.max_range)):
                raise DepthError("depth has no valid return inside the range limits")
        else:
            d = None
        first = self._step == 0
        if first:
            u = np.zeros(3)
        if d is None or self._odo is None:
            res = self._dead_reckon(u, first, "no depth" if d is None and self._odo else None)
        else:
            res = self._estimator.consume(self, self._odo.step(d, u), u, first)
        self._step += 1
        return res

    @transactional
    def step_odometry(self, od: OdometryStep, odometry: ArrayLike) -> StepResult:
        """Process one step whose ICP odometry was computed elsewhere (e.g. one
        :class:`KissIcpOdometry` run replayed into several estimators). ``od`` must come from
        a :class:`KissIcpOdometry` with this camera; in ``odometry`` mode it is ignored.
        Raises :class:`~localization.errors.PoseError` on a malformed step."""
        u = self._check_motion(odometry)
        as_pose(od.delta, "od.delta")
        as_covariance(od.covariance, "od.covariance")
        pts = np.asarray(od.points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise PoseError(f"od.points must be (N, 3), got {pts.shape}")
        first = self._step == 0
        if first:
            u = np.zeros(3)
        res = self._estimator.consume(self, od, u, first)
        self._step += 1
        return res

    # ------------------------------------------------------------------------ transactions
    def checkpoint(self) -> LocalizerCheckpoint:
        """The localiser's state now (odometry front end, filter, pose graph, keyframes,
        poses, counters), for :meth:`rollback`. Every public call that changes the state
        takes one first and rolls back when it fails, so a caller needs this only to undo a
        step that succeeded (e.g. when a later stage of its own pipeline fails)."""
        return checkpoint_of(self)

    def rollback(self, saved: LocalizerCheckpoint) -> None:
        """Return to the state of ``saved``, a :meth:`checkpoint` of this localiser: the same
        state hash, and the next step gives what it would have given at the checkpoint. The
        checkpoint stays valid (a rollback can be repeated). Raises
        :class:`~localization.errors.LocalizationError` for another localiser's checkpoint."""
        rollback_to(self, saved)

    @property
    def last_checkpoint(self) -> LocalizerCheckpoint | None:
        """The checkpoint taken before the latest call that succeeded (None before any):
        ``rollback(last_checkpoint)`` undoes that call, so a caller whose own later stage
        fails needs no checkpoint of its own (one per step is enough)."""
        return self._last_checkpoint

    def _check_motion(self, odometry: ArrayLike) -> FloatArray:
        """The reported motion as (3,) float64; :class:`PoseError` when malformed, not finite
        or beyond ``config.limits`` (ignored at step 0, whose motion is not used). Constant
        time: a glitch is refused before it reaches the odometry or the graph."""
        u = as_pose(odometry, "odometry").reshape(3)
        if self._step == 0:
            return u
        lim = self.config.limits
        dist, turn = math.hypot(float(u[0]), float(u[1])), abs(float(u[2]))
        if dist > lim.max_step_m or turn > lim.max_step_rad:
            raise PoseError(
                f"odometry step ({dist:.3g} m, {turn:.3g} rad) is beyond the plausible "
                f"{lim.max_step_m:g} m / {lim.max_step_rad:g} rad per step (config.limits)"
            )
        return u

    def _dead_reckon(self, u: FloatArray, first: bool, fallback: str | None) -> StepResult:
        """The step on the reported motion alone; the registration backend still follows it."""
        if self._odo is not None:
            self._odo.advance(u)
        return self._estimator.dead_reckon(self, u, first, fallback)

    def _accumulate(self, delta: FloatArray, cov: FloatArray) -> FloatArray:
        prev = self._poses[-1]
        new = se2_compose(prev, delta)
        # first-order propagation of the world-frame covariance
        c, s = math.cos(prev[2]), math.sin(prev[2])
        jx = np.array(
            [
                [1.0, 0.0, -s * delta[0] - c * delta[1]],
                [0.0, 1.0, c * delta[0] - s * delta[1]],
                [0.0, 0.0, 1.0],
            ]
        )
        ju = se2_rotation_jacobian(prev)
        self._cov = jx @ self._cov @ jx.T + ju @ cov @ ju.T
        self._poses.append(new)
        return new

    def _graph_cov(self, key: int) -> FloatArray | None:
        assert self._graph is not None
        if not self.config.graph.report_covariance:
            return None
        # body-frame marginal → world frame
        cov = self._graph.marginal_covariance(key)
        j = se2_rotation_jacobian(self._graph.latest())
        return j @ cov @ j.T

    def _correction_since(self, before: FloatArray, reason: str) -> PoseCorrection | None:
        assert self._graph is not None
        after = self._graph.estimate()
        shift = np.linalg.norm(after[: len(before), :2] - before[:, :2], axis=1)
        moved = np.flatnonzero(shift > self.config.graph.correction_threshold)
        if len(moved) == 0:
            return None
        return PoseCorrection(after, float(shift.max()), moved.astype(np.int64), reason)

    # ------------------------------------------------------------------------ graph extras
    @transactional
    def add_loop_closure(
        self,
        i: int,
        j: int,
        measured: ArrayLike,
        covariance: ArrayLike,
        run_gnc: bool | None = None,
    ) -> tuple[LoopClosureDecision, PoseCorrection | None]:
        """Add an external loop closure (pose j seen from pose i) to the pose graph, gated as
        verified ones are; GNC runs afterwards when the config enables it (or ``run_gnc``).
        Raises :class:`GraphError` outside ``pose_graph`` mode or for unknown keys."""
        if self._graph is None:
            raise GraphError(f"loop closures need the pose_graph mode, not {self.mode.value}")
        as_covariance(covariance, "loop-closure covariance")
        before = self._graph.estimate()
        dec = self._graph.add_loop_closure(i, j, measured, covariance)
        gnc = self.config.loop.gnc if run_gnc is None else run_gnc
        if dec.accepted and gnc:
            self._graph.verify_loop_closures(inlier_chi2=self.config.loop.gnc_inlier_chi2)
        elif dec.closure_id is not None:
            self._pending_gnc = True  # parked: the next scheduled batch check reconsiders it
        return dec, self._correction_since(before, f"external loop closure {i}-{j}")

    @transactional
    def verify_loop_closures(self) -> GncReport:
        """Batch GNC check of every active closure (``pose_graph`` mode)."""
        if self._graph is None:
            raise GraphError(f"loop closures need the pose_graph mode, not {self.mode.value}")
        return self._graph.verify_loop_closures(inlier_chi2=self.config.loop.gnc_inlier_chi2)


# ------------------------------------------------------------------------------------- modes
class ModeEstimator(Protocol):
    """What one :class:`LocalizationMode` does with a step; the :class:`Localizer` it is given
    holds the state (poses, covariance, filter, graph, keyframes), so a mode is stateless.

    ``u`` is the (3,) reported motion (zero at step 0), ``first`` whether this is step 0,
    ``fallback`` why no registration is used this step (None when none was tried)."""

    def dead_reckon(
        self, loc: Localizer, u: FloatArray, first: bool, fallback: str | None
    ) -> StepResult:
        """The step on the reported motion alone (no registration this step)."""
        ...

    def consume(self, loc: Localizer, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        """The step from a registration's :class:`OdometryStep`."""
        ...

    def trajectory(self, loc: Localizer) -> FloatArray:
        """Current estimates (N, 3) of every step's pose."""
        ...


class _Chained:
    """Dead reckoning by chaining the reported motion onto the last pose (odometry, icp)."""

    def dead_reckon(
        self, loc: Localizer, u: FloatArray, first: bool, fallback: str | None
    ) -> StepResult:
        if first:
            loc._poses.append(loc._initial.copy())
            return StepResult(0, loc._initial.copy(), loc._cov.copy(), SOURCE_PRIOR, fallback)
        pose = loc._accumulate(u, loc._noise.prior_covariance(u))
        return StepResult(loc._step, pose, loc._cov.copy(), SOURCE_PRIOR, fallback)

    def trajectory(self, loc: Localizer) -> FloatArray:
        return np.array(loc._poses).reshape(-1, 3)


class OdometryMode(_Chained):
    """``odometry``: dead reckoning on the reported motion; a registration is ignored."""

    def consume(self, loc: Localizer, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        return self.dead_reckon(loc, u, first, None)


class IcpMode(_Chained):
    """``icp``: chains the registration's relative poses (its own health-check fallback
    included)."""

    def consume(self, loc: Localizer, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        if first:
            loc._poses.append(loc._initial.copy())
            return StepResult(
                0, loc._initial.copy(), loc._cov.copy(), od.source, None, None, od.health
            )
        pose = loc._accumulate(od.delta, od.covariance)
        return StepResult(loc._step, pose, loc._cov.copy(), od.source, od.fallback, None, od.health)


class FilterMode(_Chained):
    """``filter``: UKF predicted with the reported motion, updated with the registration."""

    def dead_reckon(
        self, loc: Localizer, u: FloatArray, first: bool, fallback: str | None
    ) -> StepResult:
        assert loc._filter is not None
        if first:
            return super().dead_reckon(loc, u, first, fallback)
        loc._filter.predict(u, loc._noise.prior_covariance(u))
        pose = loc._filter.pose
        loc._poses.append(pose)
        return StepResult(loc._step, pose, loc._filter.covariance, SOURCE_PRIOR, fallback)

    def consume(self, loc: Localizer, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        f = loc._filter
        assert f is not None
        if first:
            loc._poses.append(loc._initial.copy())
            return StepResult(
                0, loc._initial.copy(), f.covariance, od.source, None, None, od.health
            )
        # the step's own prior is the reported motion after the odometer calibration
        if od.prior is not None and od.prior_covariance is not None:
            f.predict(od.prior, od.prior_covariance)
        else:
            f.predict(u, loc._noise.prior_covariance(u))
        if od.source != SOURCE_PRIOR:
            f.update_relative(od.delta, od.covariance)
        pose = f.pose
        loc._poses.append(pose)
        return StepResult(loc._step, pose, f.covariance, od.source, od.fallback, None, od.health)


class PoseGraphMode:
    """``pose_graph``: the registration's steps into the iSAM2 graph, verified loop closures
    every ``loop.check_every`` steps, and the scheduled GNC batch check."""

    def dead_reckon(
        self, loc: Localizer, u: FloatArray, first: bool, fallback: str | None
    ) -> StepResult:
        g = loc._graph
        assert g is not None
        if first:
            loc._poses.append(loc._initial.copy())
            return StepResult(0, loc._initial.copy(), loc._graph_cov(0), SOURCE_PRIOR, fallback)
        # the reported motion's prior: not heading-scaled (see _heading_scaled)
        k = g.add_odometry(u, loc._noise.prior_covariance(u))
        return StepResult(k, g.latest(), loc._graph_cov(k), SOURCE_PRIOR, fallback)

    def trajectory(self, loc: Localizer) -> FloatArray:
        assert loc._graph is not None
        if loc._step == 0:
            return np.zeros((0, 3))
        return loc._graph.estimate()

    def consume(self, loc: Localizer, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        assert loc._graph is not None and loc._keyframes is not None
        if first:
            loc._keyframes.add(0, od.points, od.health.normal_spread, od.scan)
            return StepResult(
                0, loc._initial.copy(), loc._graph_cov(0), od.source, None, None, od.health
            )
        k = loc._graph.n_poses
        anchors = [
            (k - a.frames_back, a.measured, a.covariance)
            for a in od.anchors
            if k - a.frames_back >= 0
        ]
        # the scan's information goes to the keyframes it was matched against
        # (PlanarParams.anchors); every factor's measurement is the odometry's, so without
        # closures the graph is the odometry
        seq = None
        if anchors and od.sequential_covariance is not None:
            seq = (od.delta, self._heading_scaled(loc, od.sequential_covariance, od.source))
        loc._graph.add_odometry(od.delta, self._step_covariance(loc, od), anchors, seq)
        loc._keyframes.add(k, od.points, od.health.normal_spread, od.scan)
        events: list[LoopClosureEvent] = []
        correction: PoseCorrection | None = None
        lp = loc._loop_params
        if loc.config.loop.enabled and k % lp.check_every == 0 and k >= lp.min_gap:
            events, correction = self._close_loops(loc, k)
        return StepResult(
            k,
            loc._graph.latest(),
            loc._graph_cov(k),
            od.source,
            od.fallback,
            correction,
            od.health,
            events,
        )

    def _heading_scaled(self, loc: Localizer, cov: FloatArray, source: str) -> FloatArray:
        f = loc.config.graph.step_heading_scale
        # the reported motion's heading σ is not too wide: its errors run at 1.5 σ rms, a
        # slip at 3 σ (docs/results/localization.md, house 4017), where scan-matched steps run at
        # 0.26-0.40 σ
        if f == 1.0 or source == SOURCE_PRIOR:
            return cov
        s = np.array([1.0, 1.0, math.sqrt(f)])
        return np.asarray(cov * np.outer(s, s), dtype=np.float64)

    def _step_covariance(self, loc: Localizer, od: OdometryStep) -> FloatArray:
        """The step's (3, 3) covariance in the graph: heading-scaled, with the planar turn
        check's widening added after the scale, not scaled with it. The widening is the
        measured offset of the step from the frame-to-frame registration, i.e. about its
        error, where the scale's premise is a σ several times the error."""
        off = od.health.turn_offset
        if off is None:
            return self._heading_scaled(loc, od.covariance, od.source)
        widening = np.outer(off, off)
        return self._heading_scaled(loc, od.covariance - widening, od.source) + widening

    def _close_loops(
        self, loc: Localizer, k: int
    ) -> tuple[list[LoopClosureEvent], PoseCorrection | None]:
        assert loc._graph is not None and loc._keyframes is not None
        est = loc._graph.estimate()
        eligible, second = loc._keyframes.tiers(len(est))
        if not (eligible[k] or second[k]):
            return [], None
        events: list[LoopClosureEvent] = []
        correction: PoseCorrection | None = None
        accepted = False
        before = est.copy()
        w = loc._loop_params.submap
        lp = loc._loop_params
        cands = [
            (j, se2_between(est[j], est[k])) for j in find_candidates(est, k, lp, eligible, second)
        ]
        # a false closure can bend the estimate until the revisit's true closures are neither
        # candidates nor registered from its guess; the odometry chain is independent of
        # every closure (docs/results/localization.md, house 3009)
        chain = loc._graph.odometry_chain() if loc.config.loop.chain_guess else None
        if chain is not None:
            seen = {j for j, _ in cands}
            for j in find_candidates(chain, k, lp, eligible, second):
                g2 = se2_between(chain[j], chain[k])
                if j not in seen and _differs(se2_between(est[j], est[k]), g2):
                    cands.append((j, g2))
        for j, guess in cands:
            # the submap's neighbours all lie before the gap, so none shares the query's drift
            near = {
                m: se2_between(est[j], est[m])
                for m in range(max(0, j - w), min(j + w, k - loc._loop_params.min_gap) + 1)
                if m != j and loc._keyframes.has_scan(m)
            }
            ver = loc._keyframes.verify(j, k, guess, near or None)
            if not ver.accepted and chain is not None:
                alt = se2_between(chain[j], chain[k])
                if _differs(guess, alt):
                    ver2 = loc._keyframes.verify(j, k, alt, near or None)
                    if ver2.accepted:
                        ver = ver2
            if not ver.accepted:
                events.append(LoopClosureEvent(j, k, False, ver.reason, None))
                continue
            assert ver.covariance is not None  # every accepted verification carries one
            dec = loc._graph.add_loop_closure(j, k, ver.measured, ver.covariance)
            events.append(LoopClosureEvent(j, k, True, ver.reason, dec))
            accepted |= dec.accepted
            # accepted or parked (a parked closure contradicts the current estimate): either
            # is worth a batch check
            loc._pending_gnc |= dec.closure_id is not None
        if (
            loc._pending_gnc
            and loc.config.loop.gnc
            and k - loc._last_gnc >= loc.config.loop.gnc_every
        ):
            loc._graph.verify_loop_closures(inlier_chi2=loc.config.loop.gnc_inlier_chi2)
            loc._pending_gnc, loc._last_gnc = False, k
            accepted = True
        if accepted:
            correction = loc._correction_since(before, f"loop closures at step {k}")
        return events, correction


#: The estimator of each mode.
MODES: dict[LocalizationMode, type[ModeEstimator]] = {
    LocalizationMode.ODOMETRY: OdometryMode,
    LocalizationMode.ICP: IcpMode,
    LocalizationMode.FILTER: FilterMode,
    LocalizationMode.POSE_GRAPH: PoseGraphMode,
}
