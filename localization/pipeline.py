"""The front class: :class:`Localizer` turns (depth, reported odometry) into poses.

Modes (:class:`LocalizationMode`):

* ``odometry`` — dead reckoning on the reported motion (the baseline; depth may be None).
* ``icp`` — KISS-ICP odometry driven by the reported motion, with the health-check fallback.
* ``filter`` — UKF: predict with the reported motion, update with the ICP relative pose.
* ``pose_graph`` — ICP odometry into a GTSAM iSAM2 pose graph with verified loop closures,
  χ²-gated drift-sized robust kernels and a GNC batch check; emits :class:`PoseCorrection`
  when past poses move.

Step ``k`` (the ``k``-th call of :meth:`Localizer.step`, from 0) estimates the pose after the
motion ``odometry`` reported since step ``k - 1``; the first call's odometry is ignored and
its pose is ``initial_pose``. :meth:`Localizer.trajectory` returns every step's current
estimate (index = step).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.calibration import CalibrationParams
from localization.config import (
    LocalizationMode,
    LocalizerConfig,
    _calibration_params,
    _loop_params,
    _planar_params,
)
from localization.errors import DepthError, GraphError, LocalizationConfigError, PoseError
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
from localization.loop_closure import KeyframeStore, LoopClosureParams, find_candidates
from localization.odometry import (
    SOURCE_PRIOR,
    CloudParams,
    HealthParams,
    HealthReport,
    KissIcpOdometry,
    MotionNoise,
    OdometryStep,
)
from localization.planar import PlanarScanOdometry
from localization.transaction import LocalizerCheckpoint, checkpoint_of, rollback_to, transactional

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Either registration backend; both produce :class:`OdometryStep` from (depth, motion).
OdometryBackend = KissIcpOdometry | PlanarScanOdometry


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


# --------------------------------------------------------------------------------- factories
def make_odometry(config: LocalizerConfig, camera: CameraModel) -> OdometryBackend:
    """The configured registration backend (``icp.backend``) from the config's sections."""
    c, i, h = config.cloud, config.icp, config.health
    if i.backend == "planar":
        seed, pstride = config.planar.kiss_seed, config.planar.stride
        pstride = pstride if pstride is not None else max(1, camera.width // 112)
        return PlanarScanOdometry(
            camera,
            cloud=CloudParams(
                c.min_range, c.max_range, pstride, c.z_band, depth_block=c.depth_block
            ),
            params=_planar_params(config.planar),
            health=HealthParams(**h.model_dump()),
            noise=make_noise(config),
            calibration=make_calibration(config),
            # the seed is fed the already-calibrated prior: calibrating it again would learn
            # near-zero offsets and replace the prior's covariance with its own estimate
            kiss_seed=_make_kiss(config, camera, calibrated=False) if seed else None,
        )
    return _make_kiss(config, camera)


def _make_kiss(
    config: LocalizerConfig, camera: CameraModel, calibrated: bool = True
) -> KissIcpOdometry:
    c, i, h = config.cloud, config.icp, config.health
    stride = c.stride if c.stride is not None else max(1, camera.width // 56)
    return KissIcpOdometry(
        camera,
        cloud=CloudParams(
            c.min_range, c.max_range, stride, c.z_band, pool=c.pool, depth_block=c.depth_block
        ),
        voxel_size=i.voxel_size,
        max_points_per_voxel=i.max_points_per_voxel,
        threshold=i.threshold,
        max_iterations=i.max_iterations,
        convergence=i.convergence,
        coarse_thresholds=i.coarse_thresholds,
        heading_offsets=i.heading_offsets,
        health=HealthParams(**h.model_dump()),
        noise=make_noise(config),
        calibration=make_calibration(config) if calibrated else None,
    )


def make_calibration(config: LocalizerConfig) -> CalibrationParams | None:
    """Calibration parameters from the config, or None when it is disabled."""
    return _calibration_params(config.calibration) if config.calibration.enabled else None


def make_noise(config: LocalizerConfig) -> MotionNoise:
    """Per-step covariances from the config."""
    return MotionNoise(**config.noise.model_dump())


def make_graph(config: LocalizerConfig, initial_pose: ArrayLike) -> PoseGraph:
    """iSAM2 pose graph from the config."""
    g = config.graph.model_dump()
    g.pop("report_covariance")
    g.pop("step_heading_scale")  # the Localizer's: it scales the steps it adds
    return PoseGraph(initial_pose, **g)


def make_loop_params(config: LocalizerConfig) -> LoopClosureParams:
    """Loop-closure search/verification parameters from the config."""
    return _loop_params(config.loop)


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
        if self._graph is not None:
            if self._step == 0:
                return np.zeros((0, 3))
            return self._graph.estimate()
        return np.array(self._poses).reshape(-1, 3)

    # ------------------------------------------------------------------------------- step
    @transactional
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
        if self.mode is LocalizationMode.ODOMETRY or d is None or self._odo is None:
            res = self._step_dead_reckoning(
                u, first, "no depth" if d is None and self._odo else None
            )
        else:
            res = self._consume(self._odo.step(d, u), u, first)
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
        if self.mode is LocalizationMode.ODOMETRY:
            res = self._step_dead_reckoning(u, first, None)
        else:
            res = self._consume(od, u, first)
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

    def _consume(self, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        if self.mode is LocalizationMode.ICP:
            return self._step_icp(od, u, first)
        if self.mode is LocalizationMode.FILTER:
            return self._step_filter(od, u, first)
        return self._step_graph(od, u, first)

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

    def _step_dead_reckoning(self, u: FloatArray, first: bool, fallback: str | None) -> StepResult:
        if self._odo is not None:
            self._odo.advance(u)
        if first:
            self._poses.append(self._initial.copy())
            cov0 = self._graph_cov(0) if self._graph is not None else self._cov.copy()
            return StepResult(0, self._initial.copy(), cov0, SOURCE_PRIOR, fallback)
        cov = self._noise.prior_covariance(u)
        if self._filter is not None:
            self._filter.predict(u, cov)
            pose = self._filter.pose
            self._poses.append(pose)
            return StepResult(self._step, pose, self._filter.covariance, SOURCE_PRIOR, fallback)
        if self._graph is not None:
            # the reported motion's prior: not heading-scaled (see _heading_scaled)
            k = self._graph.add_odometry(u, cov)
            return StepResult(k, self._graph.latest(), self._graph_cov(k), SOURCE_PRIOR, fallback)
        pose = self._accumulate(u, cov)
        return StepResult(self._step, pose, self._cov.copy(), SOURCE_PRIOR, fallback)

    def _step_icp(self, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        if first:
            self._poses.append(self._initial.copy())
            return StepResult(
                0, self._initial.copy(), self._cov.copy(), od.source, None, None, od.health
            )
        pose = self._accumulate(od.delta, od.covariance)
        return StepResult(
            self._step, pose, self._cov.copy(), od.source, od.fallback, None, od.health
        )

    def _step_filter(self, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        assert self._filter is not None
        if first:
            self._poses.append(self._initial.copy())
            return StepResult(
                0, self._initial.copy(), self._filter.covariance, od.source, None, None, od.health
            )
        # the step's own prior is the reported motion after the odometer calibration
        if od.prior is not None and od.prior_covariance is not None:
            self._filter.predict(od.prior, od.prior_covariance)
        else:
            self._filter.predict(u, self._noise.prior_covariance(u))
        if od.source != SOURCE_PRIOR:
            self._filter.update_relative(od.delta, od.covariance)
        pose = self._filter.pose
        self._poses.append(pose)
        return StepResult(
            self._step, pose, self._filter.covariance, od.source, od.fallback, None, od.health
        )

    def _graph_cov(self, key: int) -> FloatArray | None:
        assert self._graph is not None
        if not self.config.graph.report_covariance:
            return None
        # body-frame marginal → world frame
        cov = self._graph.marginal_covariance(key)
        j = se2_rotation_jacobian(self._graph.latest())
        return j @ cov @ j.T

    def _heading_scaled(self, cov: FloatArray, source: str) -> FloatArray:
        f = self.config.graph.step_heading_scale
        # the reported motion's heading σ is not too wide: its errors run at 1.5 σ rms, a
        # slip at 3 σ (docs/results/localization.md, house 4017), where scan-matched steps run at
        # 0.26-0.40 σ
        if f == 1.0 or source == SOURCE_PRIOR:
            return cov
        s = np.array([1.0, 1.0, math.sqrt(f)])
        return np.asarray(cov * np.outer(s, s), dtype=np.float64)

    def _step_covariance(self, od: OdometryStep) -> FloatArray:
        """The step's (3, 3) covariance in the graph: heading-scaled, with the planar turn
        check's widening added after the scale, not scaled with it. The widening is the
        measured offset of the step from the frame-to-frame registration, i.e. about its
        error, where the scale's premise is a σ several times the error."""
        off = od.health.turn_offset
        if off is None:
            return self._heading_scaled(od.covariance, od.source)
        widening = np.outer(off, off)
        return self._heading_scaled(od.covariance - widening, od.source) + widening

    def _step_graph(self, od: OdometryStep, u: FloatArray, first: bool) -> StepResult:
        assert self._graph is not None and self._keyframes is not None
        if first:
            self._keyframes.add(0, od.points, od.health.normal_spread, od.scan)
            return StepResult(
                0, self._initial.copy(), self._graph_cov(0), od.source, None, None, od.health
            )
        k = self._graph.n_poses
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
            seq = (od.delta, self._heading_scaled(od.sequential_covariance, od.source))
        self._graph.add_odometry(od.delta, self._step_covariance(od), anchors, seq)
        self._keyframes.add(k, od.points, od.health.normal_spread, od.scan)
        events: list[LoopClosureEvent] = []
        correction: PoseCorrection | None = None
        lp = self._loop_params
        if self.config.loop.enabled and k % lp.check_every == 0 and k >= lp.min_gap:
            events, correction = self._close_loops(k)
        return StepResult(
            k,
            self._graph.latest(),
            self._graph_cov(k),
            od.source,
            od.fallback,
            correction,
            od.health,
            events,
        )

    def _close_loops(self, k: int) -> tuple[list[LoopClosureEvent], PoseCorrection | None]:
        assert self._graph is not None and self._keyframes is not None
        est = self._graph.estimate()
        eligible, second = self._keyframes.tiers(len(est))
        if not (eligible[k] or second[k]):
            return [], None
        events: list[LoopClosureEvent] = []
        correction: PoseCorrection | None = None
        accepted = False
        before = est.copy()
        w = self._loop_params.submap
        lp = self._loop_params
        cands = [
            (j, se2_between(est[j], est[k])) for j in find_candidates(est, k, lp, eligible, second)
        ]
        # a false closure can bend the estimate until the revisit's true closures are neither
        # candidates nor registered from its guess; the odometry chain is independent of
        # every closure (docs/results/localization.md, house 3009)
        chain = self._graph.odometry_chain() if self.config.loop.chain_guess else None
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
                for m in range(max(0, j - w), min(j + w, k - self._loop_params.min_gap) + 1)
                if m != j and self._keyframes.has_scan(m)
            }
            ver = self._keyframes.verify(j, k, guess, near or None)
            if not ver.accepted and chain is not None:
                alt = se2_between(chain[j], chain[k])
                if _differs(guess, alt):
                    ver2 = self._keyframes.verify(j, k, alt, near or None)
                    if ver2.accepted:
                        ver = ver2
            if not ver.accepted:
                events.append(LoopClosureEvent(j, k, False, ver.reason, None))
                continue
            assert ver.covariance is not None  # every accepted verification carries one
            dec = self._graph.add_loop_closure(j, k, ver.measured, ver.covariance)
            events.append(LoopClosureEvent(j, k, True, ver.reason, dec))
            accepted |= dec.accepted
            # accepted or parked (a parked closure contradicts the current estimate): either
            # is worth a batch check
            self._pending_gnc |= dec.closure_id is not None
        if (
            self._pending_gnc
            and self.config.loop.gnc
            and k - self._last_gnc >= self.config.loop.gnc_every
        ):
            self._graph.verify_loop_closures(inlier_chi2=self.config.loop.gnc_inlier_chi2)
            self._pending_gnc, self._last_gnc = False, k
            accepted = True
        if accepted:
            correction = self._correction_since(before, f"loop closures at step {k}")
        return events, correction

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
