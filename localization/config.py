"""The :class:`LocalizerConfig` sections and :class:`LocalizationMode` (imports no gtsam).

Every section is a frozen pydantic model whose validation errors are
:class:`~localization.errors.LocalizationConfigError`; sections that mirror a component's
parameter dataclass take their defaults from it, so the two cannot drift apart. Named sensor
profiles built from these sections live in :mod:`localization.presets`.
"""

from __future__ import annotations

from enum import Enum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from localization.calibration import CalibrationParams
from localization.consistency import CHI2_3DOF_95
from localization.errors import LocalizationConfigError
from localization.loop_closure import LoopClosureParams
from localization.planar import PlanarParams
from localization.presets import PROFILES, resolve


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
    partial_info: float = PlanarParams.partial_info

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
    pose sensor); under bare commanded motion it was measured to hurt
    (docs/results/localization.md).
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

    def _check_values(self) -> None:
        # the σ checks live in MotionNoise; run them at construction, not at Localizer()
        from localization.odometry import MotionNoise

        MotionNoise(**self.model_dump())


#: Largest commanded step of the action space: ``forward`` 0.25 m, ``left``/``right`` 10°.
COMMANDED_STEP = (0.25, 0.17453292519943295)


class LimitsConfig(_Section):
    """Per-step plausibility bound on the reported odometry, checked before any state changes
    (a step beyond it raises :class:`~localization.errors.PoseError` in constant time).

    Derived from the motion model: the largest commanded step (0.25 m, 10°) plus the worst
    per-step error of the noisiest profile (``commanded_motion``: up to 0.23 m / 0.31 rad),
    about 0.48 m / 0.49 rad, times two for margin: 1.0 m and 1.0 rad. A stream whose frames
    are farther apart (a bag replayed at a low rate) raises both fields."""

    max_step_m: float = Field(default=1.0, gt=0.0, allow_inf_nan=False)
    max_step_rad: float = Field(default=1.0, gt=0.0, allow_inf_nan=False)


class GraphConfig(_Section):
    """iSAM2 and loop-closure gating (see :class:`localization.graph.PoseGraph`; ``max_parked``
    0 turns the parked pool off). ``step_heading_scale``: each scan-matched odometry step's
    heading variance, and its covariances with x and y, × this factor as the step enters
    the graph (``S Σ S``, ``S = diag(1, 1, √f)``; the odometry itself is unchanged, anchor
    factors keep their own covariance, and so do steps on the reported motion's prior,
    whose errors run at 1.45 σ rms): in an ``actuation_only`` house the planar steps'
    heading σ was ten times their measured error, and a false closure within that claimed
    drift passed every check (docs/results/localization.md)."""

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
    # 30 %-outlier run (docs/results/localization.md)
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
    limits: LimitsConfig = LimitsConfig()
    graph: GraphConfig = GraphConfig()
    loop: LoopConfig = LoopConfig()
    filter: FilterConfig = FilterConfig()

    def __init__(self, **data: Any) -> None:
        if "mode" in data:
            data["mode"] = LocalizationMode.resolve(data["mode"])
        super().__init__(**data)

    @classmethod
    def preset(cls, name: str, **sections: Any) -> LocalizerConfig:
        """The named sensor profile of :mod:`localization.presets` (``"exact"``,
        ``"biased_odometer"``, ``"commanded_motion"``; case-insensitive), with ``sections``
        replacing its fields section by section (see :meth:`updated`);
        :class:`LocalizationConfigError` for an unknown name or a bad override."""
        return cls(**PROFILES[resolve(name)]).updated(**sections)

    def updated(self, **sections: Any) -> LocalizerConfig:
        """A copy with each section's given fields replaced, e.g.
        ``cfg.updated(mode="icp", loop={"enabled": False})`` (``mode`` replaced whole);
        :class:`LocalizationConfigError` for an unknown section or a bad value."""
        if not sections:
            return self
        data = self.model_dump()
        for name, fields in sections.items():
            if name == "mode":
                data["mode"] = fields
                continue
            if name not in data or not isinstance(data[name], dict):
                raise LocalizationConfigError(f"no LocalizerConfig section {name!r}")
            if not isinstance(fields, dict):
                raise LocalizationConfigError(f"section {name!r} must be a dict, got {fields!r}")
            data[name] = {**data[name], **fields}
        return LocalizerConfig(**data)
