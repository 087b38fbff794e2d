"""Shared helpers of the hostile-input tests: small worlds, a state hash, file mutations."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path
from typing import Any

import numpy as np

# the box-world stream and the classifier double live beside the online tests
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "online"))

from online_helpers import TinyClassifier, box_stream

from semreg.online import OnlineConfig, OnlineRegionMapper

__all__ = ["STREAM", "TinyClassifier", "box_stream", "build_mapper", "mapper_hash"]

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
