"""The :class:`LocalizerConfig` sections and :class:`LocalizationMode` (imports no gtsam).

Every section is a frozen pydantic model whose validation errors are
:class:`~localization.errors.LocalizationConfigError`; sections that mirror a component's
parameter dataclass take their defaults from it, so the two cannot drift apart. Named sensor
profiles built from these sections live in :mod:`localization.presets`.
"""

from __future__ import annotations

import dataclasses
from enum import Enum
from typing import TYPE_CHECKING, Any, ClassVar, Literal, cast, get_type_hints

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from localization.calibration import CalibrationParams
from localization.consistency import CHI2_3DOF_95
from localization.errors import LocalizationConfigError
from localization.loop_closure import LoopClosureParams
from localization.odometry import CloudParams, HealthParams, MotionNoise
from localization.planar import PlanarParams
from localization.presets import PLANAR_SETTING, PROFILES, resolve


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


class _ParamsSection(_Section):
    """A section whose fields are a component's parameter dataclass (:data:`_PARAMS`), each
    declared once, there: :func:`_params_section` adds them to the fields the section
    declares itself (the factory's own, or a default the config chooses differently).

    A type checker does not see the generated fields, hence ``__getattr__`` here and a
    keyword ``__init__`` in each section for it; at run time pydantic has them as ordinary
    typed, validated fields."""

    #: the dataclass the section mirrors, and the fields of it the section leaves out
    _PARAMS: ClassVar[type[Any]]
    _EXCLUDE: ClassVar[tuple[str, ...]] = ()
    #: defaults the library chooses differently from the component's (a measured setting)
    _DEFAULTS: ClassVar[dict[str, Any]] = {}

    if TYPE_CHECKING:

        def __getattr__(self, name: str) -> Any: ...

    def params(self, **given: Any) -> Any:
        """The component's parameters from this section (``given`` replaces fields, e.g. a
        resolved ``stride``); raises :class:`LocalizationConfigError` like the component."""
        names = {f.name for f in dataclasses.fields(self._PARAMS) if f.init}
        d = {k: v for k, v in self.model_dump().items() if k in names}
        return self._PARAMS(**{**d, **given})

    def _check_values(self) -> None:
        self.params()


def _params_section(section: type[_ParamsSection]) -> Any:
    """``section`` with every init field of its ``_PARAMS`` dataclass that it neither
    declares nor excludes, with the dataclass's type and default (or the section's
    ``_DEFAULTS``), in the dataclass's order after the section's own fields. Used as a class
    decorator."""
    hints = get_type_hints(section._PARAMS)
    own = set(section.model_fields)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(section._PARAMS):
        if not f.init or f.name in own or f.name in section._EXCLUDE:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"{section._PARAMS.__name__}.{f.name} has no default")
        fields[f.name] = (hints[f.name], section._DEFAULTS.get(f.name, default))
    return create_model(
        section.__name__,
        __base__=section,
        __module__=section.__module__,
        __doc__=section.__doc__,
        **fields,
    )


@_params_section
class CloudConfig(_ParamsSection):
    """Depth → cloud (:class:`~localization.odometry.CloudParams`): range limits (m), pixel
    stride (None = width // 56 for KISS-ICP, ``PlanarConfig.stride`` for the planar
    backend), the wall band (m above the floor) used for registration, ``pool``, and
    ``depth_block``: the sensor's depth comes in blocks of that many pixels a side, each read
    along its first pixel's ray (2 for Habitat's Redwood depth noise). The cloud's voxel is
    the backend's own, not a config field."""

    if TYPE_CHECKING:  # the generated fields are keywords too

        def __init__(self, **data: Any) -> None: ...

    _PARAMS = CloudParams
    _EXCLUDE = ("voxel",)

    stride: int | None = None

    def _check_values(self) -> None:
        self.params(stride=self.stride or 1)


class IcpConfig(_Section):
    """Registration backend — ``"kiss"`` (KISS-ICP, :class:`KissIcpOdometry`) or ``"planar"``
    (point-to-line scan-to-map, :class:`~localization.planar.PlanarScanOdometry`, settings in
    :class:`PlanarConfig`) — and the KISS-ICP settings: map voxel (m), points per voxel,
    fixed kernel σ (m), heading offsets (rad), iterations, tolerance."""

    # the planar backend is the default: with the library's prior it was measured more
    # accurate than KISS-ICP under both noisy presets (docs/results/localization.md,
    # "The default")
    backend: Literal["kiss", "planar"] = "planar"
    voxel_size: float = 0.1
    max_points_per_voxel: int = 20
    threshold: float = 0.1
    coarse_thresholds: tuple[float, ...] = ()
    heading_offsets: tuple[float, ...] = (0.1, -0.1, 0.2, -0.2, 0.3, -0.3)
    max_iterations: int = 100
    convergence: float = 1e-4


@_params_section
class PlanarConfig(_ParamsSection):
    """Planar backend: every field of :class:`localization.planar.PlanarParams`, plus the
    factory's own: ``stride`` None = ``max(1, width // 112)`` (full resolution up to 223
    columns: 1 at 128², 2 at 224²); ``kiss_seed`` also runs KISS-ICP and aligns from its
    motion too. (``correlative`` also aligns from the best pose of an exhaustive search
    around the prior, :func:`localization.planar.correlative_search`.)"""

    if TYPE_CHECKING:  # the generated fields are keywords too

        def __init__(self, **data: Any) -> None: ...

    _PARAMS = PlanarParams
    # the planar setting every profile shares (table "Planar settings")
    _DEFAULTS = PLANAR_SETTING

    stride: int | None = None
    kiss_seed: bool = False


def _planar_params(planar: PlanarConfig) -> PlanarParams:
    """The component's parameters: every field but the factory's own (``kiss_seed``,
    ``stride``)."""
    return cast(PlanarParams, planar.params())


@_params_section
class CalibrationConfig(_ParamsSection):
    """Online odometer calibration: every field of
    :class:`localization.calibration.CalibrationParams`, and ``enabled``; off by default —
    enable it for an odometer with a systematic error (the seed's noisy pose sensor); under
    bare commanded motion it was measured to hurt (docs/results/localization.md).
    ``initial_offsets``: a stored calibration, the ``class_offsets`` of an earlier run
    (:attr:`localization.calibration.OdometerCalibration.class_offsets`), applied until the
    online estimate exists; ``initial_sigma``: its prior's ``(σ_xy, σ_θ)``
    (:attr:`localization.calibration.OdometerCalibration.prior_sigma`), the prior's σ until
    then; ``pool_classes``: a class short of samples takes the other class's offset."""

    if TYPE_CHECKING:  # the generated fields are keywords too

        def __init__(self, **data: Any) -> None: ...

    _PARAMS = CalibrationParams

    enabled: bool = False


def _calibration_params(calibration: CalibrationConfig) -> CalibrationParams:
    return cast(CalibrationParams, calibration.params())


@_params_section
class HealthConfig(_ParamsSection):
    """Fallback thresholds: the fields of :class:`localization.odometry.HealthParams`."""

    if TYPE_CHECKING:  # the generated fields are keywords too

        def __init__(self, **data: Any) -> None: ...

    _PARAMS = HealthParams


@_params_section
class NoiseConfig(_ParamsSection):
    """Per-step σ: the fields of :class:`localization.odometry.MotionNoise`."""

    if TYPE_CHECKING:  # the generated fields are keywords too

        def __init__(self, **data: Any) -> None: ...

    _PARAMS = MotionNoise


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


@_params_section
class LoopConfig(_ParamsSection):
    """Loop closures: search/verification (every field of :class:`LoopClosureParams`) and
    the GNC check. ``chain_guess``: also look for candidates around the odometry chain alone
    (no closure) and register from the chain's relative pose, where it differs from the
    estimate's by more than :data:`CHAIN_GUESS_TOLERANCE` (a closure the gate then turns
    away waits in the graph's parked pool, ``GraphConfig.max_parked``)."""

    if TYPE_CHECKING:  # the generated fields are keywords too

        def __init__(self, **data: Any) -> None: ...

    _PARAMS = LoopClosureParams

    enabled: bool = True
    gnc: bool = True
    chain_guess: bool = True
    # χ²(3) at 95 %, not the graph's 99 %: the closure covariance (sigma_xy, sigma_theta) is
    # far wider than verified closures' errors, and at 99 % a false closure survived a
    # 30 %-outlier run (docs/results/localization.md)
    gnc_inlier_chi2: float = Field(default=CHI2_3DOF_95, gt=0)
    gnc_every: int = 30


def _loop_params(loop: LoopConfig) -> LoopClosureParams:
    return cast(LoopClosureParams, loop.params())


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
