"""Factories that unpack a :class:`LocalizerConfig` into the components :class:`Localizer`
runs: the registration backend, the motion noise, the calibration, the pose graph and the
loop-closure parameters (the components themselves take plain arguments)."""

from __future__ import annotations

from numpy.typing import ArrayLike

from localization.calibration import CalibrationParams
from localization.config import (
    LocalizerConfig,
    _calibration_params,
    _loop_params,
    _planar_params,
)
from localization.geometry import CameraModel
from localization.graph import PoseGraph
from localization.loop_closure import LoopClosureParams
from localization.odometry import CloudParams, HealthParams, KissIcpOdometry, MotionNoise
from localization.planar import PlanarScanOdometry

#: Either registration backend; both produce :class:`OdometryStep` from (depth, motion).
OdometryBackend = KissIcpOdometry | PlanarScanOdometry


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
