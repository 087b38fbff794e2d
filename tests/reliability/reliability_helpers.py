"""Shared helpers of the hostile-input tests: small worlds, a state hash, file mutations."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

# the box-world stream and the classifier double live beside the online tests
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "online"))

from online_helpers import TinyClassifier, box_stream

from localization.graph.core import _Rows
from localization.odometry import KissIcpOdometry
from localization.pipeline import Localizer
from semreg.online import OnlineConfig, OnlineRegionMapper
from semreg.online.components import localizer_factory

__all__ = [
    "STREAM",
    "TinyClassifier",
    "box_stream",
    "build_localizer",
    "build_mapper",
    "localizer_hash",
    "mapper_hash",
]

#: 12 observations of the box-world loop at 48² (exact odometry), built once.
STREAM: list[dict[str, Any]] = box_stream(48, 12)


def build_mapper(mode: str = "pose_graph", **localization: Any) -> OnlineRegionMapper:
    """A mapper on the 48² box stream with the tiny classifier double."""
    cfg = OnlineConfig.build(
        camera={"width": 48, "height": 48},
        map={"fusion": "dirichlet"},
        localization={"mode": mode, **localization},
    )
    return OnlineRegionMapper.from_config(
        cfg, classifier=TinyClassifier(), initial_pose=STREAM[0]["pose"]
    )


def build_localizer(mode: str, backend: str = "planar") -> Localizer:
    """A :class:`Localizer` for the 48² box stream in ``mode``, with the online default
    odometry (``"planar"``: point-to-line scans, a KISS-ICP seed, the odometer calibration)
    or KISS-ICP alone (``"kiss"``)."""
    # no options: the online default; KISS-ICP alone named as the backend
    options: dict[str, Any] = {"options": {"icp": {"backend": "kiss"}}} if backend == "kiss" else {}
    cfg = OnlineConfig.build(
        camera={"width": 48, "height": 48}, localization={"mode": "pose_graph", **options}
    )
    factory = localizer_factory(cfg)
    loc = factory(STREAM[0]["pose"])
    config = loc.config.model_copy(update={"mode": mode})
    return Localizer(config, loc.camera, initial_pose=STREAM[0]["pose"])


def _feed(h: Any, value: Any) -> None:
    a = np.ascontiguousarray(np.asarray(value))
    h.update(str((a.dtype, a.shape)).encode())
    h.update(a.tobytes())


def mapper_hash(m: OnlineRegionMapper) -> str:
    """Hash of everything a step changes: step count, trajectories, events, timings, every
    map state array, the keyframe ids and the localiser's step count and graph size."""
    h = hashlib.sha256()
    h.update(str(m.num_steps).encode())
    for name, arr in sorted(m.trajectories.as_arrays().items()):
        h.update(name.encode())
        _feed(h, arr)
    h.update(repr([e.to_json() for e in m.events]).encode())
    h.update(repr(sorted(m.timings.items())).encode())
    for name, arr in sorted(m.global_map.state_arrays().items()):
        h.update(name.encode())
        _feed(h, arr)
    h.update(repr(m.global_map.keyframes.ids).encode())
    h.update(str(m.global_map.num_integrated).encode())
    loc = m.localizer
    if loc is not None:
        graph = loc.graph
        h.update(f"{id(loc)} {loc.n_steps} {None if graph is None else graph.n_poses}".encode())
        _feed(h, loc.trajectory())
    return h.hexdigest()


def _feed_state(h: Any, value: Any, seen: set[int]) -> None:
    """Feed everything reachable from ``value`` that is data: arrays, numbers, strings and
    the containers and plain objects holding them (solver objects count by what they say
    of themselves: the graph's estimate and factor count are fed by the caller)."""
    if id(value) in seen:  # a cycle (an object shared by two owners is fed twice)
        return
    seen.add(id(value))
    _feed_value(h, value, seen)
    seen.discard(id(value))


def _feed_value(h: Any, value: Any, seen: set[int]) -> None:
    if isinstance(value, np.ndarray):
        _feed(h, value)
    elif value is None or isinstance(value, bool | int | float | str | np.generic):
        h.update(repr(value).encode())
    elif isinstance(value, _Rows):  # only the filled rows are state, not the spare room
        _feed(h, value.view())
    elif isinstance(value, list | tuple):
        h.update(f"{type(value).__name__}{len(value)}".encode())
        for v in value:
            _feed_state(h, v, seen)
    elif isinstance(value, dict):
        h.update(f"dict{len(value)}".encode())
        for k in sorted(value, key=repr):
            h.update(repr(k).encode())
            _feed_state(h, value[k], seen)
    elif hasattr(value, "__dict__") and type(value).__module__.startswith("localization"):
        h.update(type(value).__name__.encode())
        for k, v in sorted(vars(value).items()):
            if k not in _CACHES:
                h.update(k.encode())
                _feed_state(h, v, seen)


#: Not fed: lazily built search trees (caches a rollback may drop), solver objects (fed by
#: what they say, below) and the localiser's record of its previous state.
_CACHES = frozenset(
    {
        "_trees",
        "_scan_trees",
        "_tree",
        "_isam",
        "_journal",
        "_params",
        "_kiss",
        "_kiss_points",
        "_last_checkpoint",
    }
)


def localizer_hash(loc: Localizer) -> str:
    """Hash of a localiser's whole state: every attribute of it and of its components
    (odometry front end, its KISS-ICP voxel map's points, filter, keyframes, pose graph
    records, counters), the graph's iSAM2 estimate, factor count and marginal of the newest
    pose."""
    h = hashlib.sha256()
    _feed_state(h, loc, set())
    odo = loc._odo
    for kiss_owner in (odo, getattr(odo, "kiss_seed", None)):
        if isinstance(kiss_owner, KissIcpOdometry):
            pts = kiss_owner._kiss_icp().local_map.point_cloud()
            _feed(h, pts[np.lexsort(pts.T)] if len(pts) else pts)
    graph = loc.graph
    if graph is not None:
        isam = graph.isam
        h.update(str(isam.getFactorsUnsafe().size()).encode())
        _feed(h, gtsam.utilities.extractPose2(isam.calculateEstimate()))
        _feed(h, graph.marginal_covariance(graph.n_poses - 1))
        _feed(h, graph.odometry_chain())
    return h.hexdigest()
