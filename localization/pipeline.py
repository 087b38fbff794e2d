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
from enum import Enum
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from localization.calibration import CalibrationParams
from localization.consistency import CHI2_3DOF_95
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
from localization.planar import PlanarParams, PlanarScanOdometry

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Either registration backend; both produce :class:`OdometryStep` from (depth, motion).
OdometryBackend = KissIcpOdometry | PlanarScanOdometry


class LocalizationMode(str, Enum):
    """Which estimator :class:`Localizer` runs."""

    ODOMETRY = "odometry"
    ICP = "icp"
    FILTER = "filter"
    POSE_GRAPH = "pose_graph"

    @classmethod
    def resolve(cls, mode: LocalizationMode | str) -> LocalizationMode:
        """Map a name (case-insensitive) or a member to the Enum; else
        :class:`LocalizationConfigError`."""
        if isinstance(mode, LocalizationMode):
            return mode
        if isinstance(mode, str):
            try:
                return cls(mode.strip().lower())
            except ValueError:
                pass
        raise LocalizationConfigError(
            f"unknown localization mode {mode!r}; expected one of {[m.value for m in cls]}"
        )


# ------------------------------------------------------------------------------------ config
#: The planar backend's accuracy-first setting (``LocalizerConfig(planar=PLANAR_SETTING)``),
#: used by the localisation experiment and the online pipeline's default: the correlative
#: search as a second start and the matched-fraction fallback at 0.2 instead of 0.3 (chosen
#: on seed-0 episodes), and the prior's own alignment as a rival minimum that widens the
#: step's covariance when its cost is no higher than the chosen one's (after held-out house
#: 2009, checked on seeds 0 and 1; docs/results/localization.md) — the graph and the filter
#: both weigh that wider covariance.
PLANAR_SETTING: dict[str, Any] = {
    "correlative": True,
    "min_fitness": 0.2,
    "prior_start": True,
    "ambiguity_ratio": 1.0,
}


class _Section(BaseModel):
    """A frozen pydantic section whose validation errors are :class:`LocalizationConfigError`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise LocalizationConfigError(f"{type(self).__name__}: {exc}") from exc
        # value checks that live in the component run now, not at make_odometry / Localizer
        try:
            self._check_values()
        except LocalizationConfigError as exc:
            raise LocalizationConfigError(f"{type(self).__name__}: {exc}") from exc

    def _check_values(self) -> None:
        """Build the section's component parameters to run their checks (none here)."""


class CloudConfig(_Section):
    """Depth → cloud: range limits (m), pixel stride (None = width // 56, at least 1) and the
    wall band (m above the floor) used for registration; ``depth_block``: the sensor's depth
    comes in blocks of that many pixels a side, each read along its first pixel's ray
    (:class:`~localization.odometry.CloudParams`; 2 for Habitat's Redwood depth noise)."""

    min_range: float = 0.1
    max_range: float = 10.0
    stride: int | None = None
    z_band: tuple[float, float] = (0.1, 2.0)
    pool: bool = False
    depth_block: int = Field(default=1, ge=1)


class IcpConfig(_Section):
    """Registration backend — ``"kiss"`` (KISS-ICP, :class:`KissIcpOdometry`) or ``"planar"``
    (point-to-line scan-to-map, :class:`~localization.planar.PlanarScanOdometry`, settings in
    :class:`PlanarConfig`) — and the KISS-ICP settings: map voxel (m), points per voxel,
    fixed kernel σ (m), heading offsets (rad), iterations, tolerance."""

    backend: Literal["kiss", "planar"] = "kiss"
    voxel_size: float = 0.1
    max_points_per_voxel: int = 20
    threshold: float = 0.1
    coarse_thresholds: tuple[float, ...] = ()
    heading_offsets: tuple[float, ...] = (0.1, -0.1, 0.2, -0.2, 0.3, -0.3)
    max_iterations: int = 100
    convergence: float = 1e-4


class PlanarConfig(_Section):
    """Planar backend (see :class:`localization.planar.PlanarParams`); ``stride`` None =
    ``max(1, width // 112)`` (full resolution up to 223 columns: 1 at 128², 2 at 224²);
    ``kiss_seed`` also runs KISS-ICP and aligns from its motion too; ``correlative`` also
    aligns from the best pose of an exhaustive search around the prior
    (:func:`localization.planar.correlative_search`)."""

    stride: int | None = None
    kiss_seed: bool = False
    voxel: float = PlanarParams.voxel
    window: int = PlanarParams.window
    keyframe_distance: float = PlanarParams.keyframe_distance
    keyframe_angle: float = PlanarParams.keyframe_angle
    kernel: float = PlanarParams.kernel
    info_scale: float = PlanarParams.info_scale
    max_iterations: int = PlanarParams.max_iterations
    gate: float = PlanarParams.gate
    min_gate: float = PlanarParams.min_gate
    heading_step: float = PlanarParams.heading_step
    tangent_baseline: int = PlanarParams.tangent_baseline
    range_sigma: tuple[float, float] = PlanarParams.range_sigma
    min_points: int = PlanarParams.min_points
    min_fitness: float = PlanarParams.min_fitness
    normal_agreement: float = PlanarParams.normal_agreement
    cov_inflation: float = PlanarParams.cov_inflation
    cov_floor_xy: float = PlanarParams.cov_floor_xy
    cov_floor_theta: float = PlanarParams.cov_floor_theta
    seed_tolerance: tuple[float, float] = PlanarParams.seed_tolerance
    inflate_prior: bool = PlanarParams.inflate_prior
    correlative: bool = PlanarParams.correlative
    correlative_step: tuple[float, float] = PlanarParams.correlative_step
    correlative_max_span: tuple[float, float] = PlanarParams.correlative_max_span
    correlative_points: int = PlanarParams.correlative_points
    correlative_cap: float = PlanarParams.correlative_cap
    ambiguity_ratio: float = PlanarParams.ambiguity_ratio
    prior_start: bool = PlanarParams.prior_start
    anchors: int = PlanarParams.anchors
    anchor_inflation: float = PlanarParams.anchor_inflation
    anchor_split: bool = PlanarParams.anchor_split
    map_radius: float = PlanarParams.map_radius
    map_block: float = PlanarParams.map_block
    map_cell_scans: int = PlanarParams.map_cell_scans
    wall_sigma: float = PlanarParams.wall_sigma
    wall_min_concentration: float = PlanarParams.wall_min_concentration
    wall_gate: float = PlanarParams.wall_gate
    wall_grid_refine: bool = PlanarParams.wall_grid_refine
    wall_grid_frames: int = Field(default=PlanarParams.wall_grid_frames, ge=1)
    turn_chi2: float = PlanarParams.turn_chi2
    turn_sigma: float = PlanarParams.turn_sigma

    def _check_values(self) -> None:
        _planar_params(self)


def _planar_params(planar: PlanarConfig) -> PlanarParams:
    """The component's parameters: every field but the factory's own (``kiss_seed``,
    ``stride``)."""
    d = planar.model_dump()
    del d["kiss_seed"], d["stride"]
    return PlanarParams(**d)


class CalibrationConfig(_Section):
    """Online odometer calibration (see :class:`localization.calibration.CalibrationParams`);
    off by default — enable it for an odometer with a systematic error (the seed's noisy
    pose sensor); under bare commanded motion it was measured to hurt (docs/localization.md).
    ``initial_offsets``: a stored calibration, the ``class_offsets`` of an earlier run
    (:attr:`localization.calibration.OdometerCalibration.class_offsets`), applied until the
    online estimate exists; ``initial_sigma``: its prior's ``(σ_xy, σ_θ)``
    (:attr:`localization.calibration.OdometerCalibration.prior_sigma`), the prior's σ until
    then; ``pool_classes``: a class short of samples takes the other class's offset."""

    enabled: bool = False
    window: int = CalibrationParams.window
    min_samples: int = CalibrationParams.min_samples
    refit_every: int = CalibrationParams.refit_every
    sigma_inflation: float = CalibrationParams.sigma_inflation
    floor_xy: float = CalibrationParams.floor_xy
    floor_theta: float = CalibrationParams.floor_theta
    max_offset_m: float = CalibrationParams.max_offset_m
    max_offset_rad: float = CalibrationParams.max_offset_rad
    move_threshold: float = CalibrationParams.move_threshold
    turn_threshold: float = CalibrationParams.turn_threshold
    initial_offsets: tuple[float, float, float, float] | None = CalibrationParams.initial_offsets
    initial_sigma: tuple[float, float] | None = CalibrationParams.initial_sigma
    pool_classes: bool = CalibrationParams.pool_classes

    def _check_values(self) -> None:
        _calibration_params(self)


def _calibration_params(calibration: CalibrationConfig) -> CalibrationParams:
    d = calibration.model_dump()
    d.pop("enabled")
    return CalibrationParams(**d)


class HealthConfig(_Section):
    """Fallback thresholds (see :class:`localization.odometry.HealthParams`)."""

    min_points: int = 30
    min_normal_spread: float = 0.02
    max_correction_m: float = 0.40
    max_correction_rad: float = 0.40
    max_correction_chi2: float = 16.266


class NoiseConfig(_Section):
    """Per-step σ (see :class:`localization.odometry.MotionNoise`)."""

    prior_xy: float = 0.02
    prior_xy_per_m: float = 0.10
    prior_theta: float = 0.01
    prior_theta_per_rad: float = 0.10
    prior_theta_per_m: float = 0.02
    icp_xy: float = 0.02
    icp_theta: float = 0.015


class GraphConfig(_Section):
    """iSAM2 and loop-closure gating (see :class:`localization.graph.PoseGraph`; ``max_parked``
    0 turns the parked pool off). ``step_heading_scale``: each scan-matched odometry step's
    heading variance, and its covariances with x and y, × this factor as the step enters
    the graph (``S Σ S``, ``S = diag(1, 1, √f)``; the odometry itself is unchanged, anchor
    factors keep their own covariance, and so do steps on the reported motion's prior,
    whose errors run at 1.45 σ rms): in an ``actuation_only`` house the planar steps'
    heading σ was ten times their measured error, and a false closure within that claimed
    drift passed every check (docs/localization.md)."""

    prior_sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    extra_updates: int = 2
    gate_chi2: float | None = 16.266
    drift_scale: float = 4.0
    kernel_k_min: float = 3.0
    gate_sigmas: float = 3.0
    correction_threshold: float = 0.05
    min_drift_ratio: float = 4.0
    pcm_chi2: float | None = 11.345
    pcm_online_fraction: float = 0.5
    max_parked: int = 100
    parked_cycle_steps: int = 60
    parked_confirm_chi2: float = 11.345
    repark_removed: bool = True
    condense_batch: bool = False
    info_from_chain: bool = False
    parked_chain_chi2: float | None = None
    step_heading_scale: float = Field(default=1.0, gt=0, allow_inf_nan=False)
    report_covariance: bool = True


class LoopConfig(_Section):
    """Loop closures: search/verification (see :class:`LoopClosureParams`) and GNC check.
    ``chain_guess``: also look for candidates around the odometry chain alone (no closure)
    and register from the chain's relative pose, where it differs from the estimate's by
    more than :data:`CHAIN_GUESS_TOLERANCE` (a closure the gate then turns away waits in the
    graph's parked pool, ``GraphConfig.max_parked``)."""

    enabled: bool = True
    # Defaults come from the component so the two cannot drift apart.
    min_gap: int = LoopClosureParams.min_gap
    radius: float = LoopClosureParams.radius
    max_angle: float = LoopClosureParams.max_angle
    check_every: int = LoopClosureParams.check_every
    max_candidates: int = LoopClosureParams.max_candidates
    keyframe_voxel: float = LoopClosureParams.keyframe_voxel
    min_fitness: float = LoopClosureParams.min_fitness
    max_rmse: float = LoopClosureParams.max_rmse
    max_correction_m: float = LoopClosureParams.max_correction_m
    max_correction_rad: float = LoopClosureParams.max_correction_rad
    min_points: int = LoopClosureParams.min_points
    min_normal_spread: float = LoopClosureParams.min_normal_spread
    sigma_xy: float = LoopClosureParams.sigma_xy
    sigma_theta: float = LoopClosureParams.sigma_theta
    submap: int = LoopClosureParams.submap
    partial_ratio: float = LoopClosureParams.partial_ratio
    partial_sigma: float = LoopClosureParams.partial_sigma
    partial_min_points: int = LoopClosureParams.partial_min_points
    restart_below: float = LoopClosureParams.restart_below
    restart_xy: float = LoopClosureParams.restart_xy
    restart_theta: float = LoopClosureParams.restart_theta
    restart_margin: float = LoopClosureParams.restart_margin
    gnc: bool = True
    chain_guess: bool = True
    # χ²(3) at 95 %, not the graph's 99 %: the closure covariance (sigma_xy, sigma_theta) is
    # far wider than verified closures' errors, and at 99 % a false closure survived a
    # 30 %-outlier run (docs/localization.md)
    gnc_inlier_chi2: float = Field(default=CHI2_3DOF_95, gt=0)
    gnc_every: int = 30

    def _check_values(self) -> None:
        _loop_params(self)


def _loop_params(loop: LoopConfig) -> LoopClosureParams:
    d = loop.model_dump()
    for k in ("enabled", "gnc", "gnc_inlier_chi2", "gnc_every", "chain_guess"):
        d.pop(k)
    return LoopClosureParams(**d)


class FilterConfig(_Section):
    """UKF sigma-point parameters."""

    alpha: float = 0.3
    beta: float = 2.0
    kappa: float = 0.0


class LocalizerConfig(_Section):
    """Everything :class:`Localizer` needs, in sections; ``mode`` accepts a name."""

    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)

    mode: LocalizationMode = LocalizationMode.POSE_GRAPH
    cloud: CloudConfig = CloudConfig()
    icp: IcpConfig = IcpConfig()
    planar: PlanarConfig = PlanarConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    health: HealthConfig = HealthConfig()
    noise: NoiseConfig = NoiseConfig()
    graph: GraphConfig = GraphConfig()
    loop: LoopConfig = LoopConfig()
    filter: FilterConfig = FilterConfig()

    def __init__(self, **data: Any) -> None:
        if "mode" in data:
            data["mode"] = LocalizationMode.resolve(data["mode"])
        super().__init__(**data)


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
    def step(self, depth: ArrayLike | None, odometry: ArrayLike) -> StepResult:
        """Process one observation.

        Args:
            depth: z-depth (H, W) or (H, W, 1) float32 metres, 0 = invalid; None = no depth
                this step (dead reckoning, ``fallback = "no depth"``).
            odometry: (3,) reported relative motion (dx, dy, dθ) since the previous step in
                the previous base frame (ignored at step 0).

        Raises :class:`~localization.errors.DepthError` (wrong shape, NaN/inf, no valid
        return), :class:`~localization.errors.PoseError` (bad odometry) before any state
        changes.
        """
        u = as_pose(odometry, "odometry").reshape(3)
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

    def step_odometry(self, od: OdometryStep, odometry: ArrayLike) -> StepResult:
        """Process one step whose ICP odometry was computed elsewhere (e.g. one
        :class:`KissIcpOdometry` run replayed into several estimators). ``od`` must come from
        a :class:`KissIcpOdometry` with this camera; in ``odometry`` mode it is ignored.
        Raises :class:`~localization.errors.PoseError` on a malformed step."""
        u = as_pose(odometry, "odometry").reshape(3)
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
        # slip at 3 σ (docs/localization.md, house 4017), where scan-matched steps run at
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
        # every closure (docs/localization.md, house 3009)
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

    def verify_loop_closures(self) -> GncReport:
        """Batch GNC check of every active closure (``pose_graph`` mode)."""
        if self._graph is None:
            raise GraphError(f"loop closures need the pose_graph mode, not {self.mode.value}")
        return self._graph.verify_loop_closures(inlier_chi2=self.config.loop.gnc_inlier_chi2)
