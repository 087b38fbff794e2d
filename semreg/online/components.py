"""Building the online pipeline's components from an :class:`~semreg.online.config.OnlineConfig`:
the classifier and ego mapper (sharing the neural mapper's tower when they can), the global
map, the localiser factory, and the map's byte form inside a run file. The front class
(:class:`semreg.online.mapper.OnlineRegionMapper`) calls these; they are public so that
experiments can build one component the way the pipeline does.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import ConfigError, PipelineError
from semreg.geometry import Intrinsics, as_pose, base_from_camera_matrix
from semreg.online.config import EgoMapperKind, LocalizationMode, OnlineConfig
from semreg.online.ego import EgoMapper, ProjectionMapper, SceneLabelMapper

__all__ = [
    "RegionClassifierLike",
    "build_classifier_and_ego",
    "build_ego_mapper",
    "build_global_map",
    "camera_intrinsics",
    "is_localizer",
    "keeps_keyframes",
    "load_classifier",
    "localizer_factory",
    "map_from_bytes",
    "map_to_bytes",
]


@runtime_checkable
class RegionClassifierLike(Protocol):
    """What the pipeline needs from a region classifier (``semreg.classify``'s conforms)."""

    def predict_proba(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """(H, W, 3) uint8 → (C,) linear probabilities over the region labels."""
        ...


def camera_intrinsics(config: OnlineConfig) -> Intrinsics:
    """Intrinsics of the configured camera (full pinhole, or the hfov shorthand)."""
    return config.camera.intrinsics()


def build_ego_mapper(config: OnlineConfig) -> EgoMapper:
    """The ego mapper named by ``config.ego.kind`` with the configured camera."""
    e, cam = config.ego, config.camera
    kwargs: dict[str, Any] = dict(
        camera_height=cam.camera_height,
        pitch=cam.pitch,
        map_size=e.map_size,
        resolution=e.resolution,
        num_classes=config.map.num_classes,
        obstacle_height=(e.obstacle_low, e.obstacle_high),
        max_depth=cam.max_depth,
        stride=e.depth_stride,
    )
    k = camera_intrinsics(config)
    kind = EgoMapperKind.resolve(e.kind)
    if kind is EgoMapperKind.NEURAL:
        from semreg.mapper.neural import NeuralMapper

        mapper = NeuralMapper.from_pretrained(
            e.checkpoint, intrinsics=k, camera_height=cam.camera_height, pitch=cam.pitch
        )
        if mapper.map_size != e.map_size or abs(mapper.resolution - e.resolution) > 1e-9:
            raise PipelineError(
                f"the mapper checkpoint makes {mapper.map_size}² maps of {mapper.resolution} m "
                f"cells; the config asks for {e.map_size}² of {e.resolution} m"
            )
        return mapper
    if kind is EgoMapperKind.PROJECTION_SOFT:
        return ProjectionMapper(k, soft=True, **kwargs)
    if kind is EgoMapperKind.PROJECTION_ARGMAX:
        return ProjectionMapper(k, soft=False, **kwargs)
    if kind is EgoMapperKind.SCENE_LABEL:
        return SceneLabelMapper(k, **kwargs)
    raise PipelineError(f"no ego mapper for kind {kind!r}")  # pragma: no cover


def build_classifier_and_ego(
    config: OnlineConfig, classifier: RegionClassifierLike | None = None
) -> tuple[RegionClassifierLike, EgoMapper]:
    """The configured classifier (or ``classifier``) and ego mapper. When the ego mapper is
    a neural mapper whose injected tower is the configured classifier itself (same weights,
    temperature and input size), the mapper's tower serves the classify stage too, so each
    step runs it once (benchmarks/mapper.py); a caller's own ``classifier`` is kept as is."""
    ego = build_ego_mapper(config)
    if classifier is not None:
        return classifier, ego
    clf = load_classifier(config)
    from semreg.mapper.neural import NeuralMapper, SharedTowerClassifier

    if isinstance(ego, NeuralMapper) and ego.shares_classifier_with(clf):
        return SharedTowerClassifier(ego), ego
    return clf, ego


def load_classifier(config: OnlineConfig) -> RegionClassifierLike:
    """The region classifier named by ``config.classifier.checkpoint``."""
    from semreg.classify import RegionClassifier

    return RegionClassifier.from_pretrained(config.classifier.checkpoint)


def build_global_map(config: OnlineConfig, initial_pose: ArrayLike | None = None) -> Any:
    """A fresh ``semreg.maps.GlobalRegionMap`` from ``config.map``.

    Without a configured ``center`` the map's lattice is anchored at ``initial_pose`` (3,)
    rounded to a multiple of the resolution (the origin by default), so that any start works
    and ground truth on the same 5 cm lattice shares its cells.
    """
    from semreg.maps import GlobalRegionMap

    m = config.map
    center = m.center
    if center is None:
        start = np.zeros(3) if initial_pose is None else as_pose(initial_pose, "initial_pose")
        res = float(m.resolution)
        center = (round(float(start[0]) / res) * res, round(float(start[1]) / res) * res)
    return GlobalRegionMap(
        size=m.size,
        resolution=m.resolution,
        num_classes=m.num_classes,
        fusion=m.fusion.value,
        center=center,
        keep_keyframes=keeps_keyframes(config),
        fusion_params=dict(m.fusion_params),
    )


def keeps_keyframes(config: OnlineConfig) -> bool:
    """Whether the map stores keyframes: ``config.map.keep_keyframes``, or when that is None,
    only in the ``pose_graph`` mode (the one that corrects past poses)."""
    keep = config.map.keep_keyframes
    if keep is None:
        return LocalizationMode.resolve(config.localization.mode) is LocalizationMode.POSE_GRAPH
    return bool(keep)


def is_localizer(loc: Any) -> bool:
    """Whether ``loc`` is a :class:`~localization.Localizer` (imported here: its module
    loads gtsam, which ground-truth and odometry runs never need)."""
    if loc is None:
        return False
    from localization.pipeline import Localizer

    return isinstance(loc, Localizer)


def localizer_factory(config: OnlineConfig) -> Any:
    """``initial_pose -> Localizer`` for the filter/icp/pose_graph modes, else None."""
    mode = LocalizationMode.resolve(config.localization.mode)
    if mode in (LocalizationMode.GROUND_TRUTH, LocalizationMode.ODOMETRY):
        return None
    from localization import CameraModel, Localizer

    k = camera_intrinsics(config)
    cam = config.camera
    camera = CameraModel(
        k.width,
        k.height,
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        float(cam.camera_height),
        T_base_cam=base_from_camera_matrix(cam.camera_height, cam.pitch),
    )
    try:
        loc_config = config.localization.localizer_config()
    except ValueError as exc:
        raise ConfigError(f"invalid localization options: {exc}") from exc

    def factory(initial_pose: NDArray[np.float64]) -> Any:
        return Localizer(loc_config, camera, initial_pose=np.asarray(initial_pose, np.float64))

    factory(np.zeros(3))  # fail here, at construction, on a bad camera or options
    return factory


def map_to_bytes(global_map: Any) -> bytes:
    """The bytes of the global map's own file format."""
    from semreg.online.io import bytes_via_file

    return bytes_via_file(global_map.save)


def map_from_bytes(data: bytes) -> Any:
    """Inverse of :func:`map_to_bytes`."""
    from semreg.maps import GlobalRegionMap
    from semreg.online.io import call_with_file

    return call_with_file(GlobalRegionMap.load, data)
