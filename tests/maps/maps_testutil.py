"""Shared builders for the map tests (imported by the test modules in this folder)."""

from __future__ import annotations

import hashlib

import numpy as np
from numpy.typing import NDArray

from semreg.maps import GlobalRegionMap


def random_ego(
    rng: np.random.Generator,
    num_classes: int = 14,
    size: int = 101,
    explored_fraction: float = 0.6,
    soft_explored: bool = True,
) -> NDArray[np.float32]:
    """A valid random ego map (2 + C, L, L): random occupancy, partly explored, softmax probs."""
    ego = np.zeros((2 + num_classes, size, size), dtype=np.float32)
    explored = rng.random((size, size)) < explored_fraction
    ego[1] = explored * (rng.uniform(0.5, 1.0, (size, size)) if soft_explored else 1.0)
    ego[0] = explored * (rng.random((size, size)) < 0.2)
    logits = rng.normal(0.0, 2.0, (num_classes, size, size))
    p = np.exp(logits - logits.max(axis=0))
    p /= p.sum(axis=0)
    ego[2:] = p.astype(np.float32)
    # Renormalise in float32 so sums are one to float32 precision.
    ego[2:] /= ego[2:].sum(axis=0)
    return ego


def one_hot_ego(
    label: int, num_classes: int = 14, size: int = 101, explored: float = 1.0
) -> NDArray[np.float32]:
    """An ego map fully explored (value ``explored``), free, every cell one-hot ``label``."""
    ego = np.zeros((2 + num_classes, size, size), dtype=np.float32)
    ego[1] = explored
    ego[2 + label] = 1.0
    return ego


def state_digest(gmap: GlobalRegionMap) -> str:
    """SHA-256 over every state array, the keyframes and the step count."""
    h = hashlib.sha256()
    for key, arr in sorted(gmap.state_arrays().items()):
        h.update(key.encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    for frame in gmap.keyframes:
        h.update(str(frame.id).encode())
        h.update(frame.ego_map.tobytes())
        h.update(frame.pose.tobytes())
    h.update(str(gmap.num_integrated).encode())
    return h.hexdigest()


def lattice_pose(gmap: GlobalRegionMap, row: int, col: int, theta: float) -> NDArray[np.float64]:
    """World pose on the centre of global cell (row, col) with heading ``theta``."""
    xy = gmap.frame.cell_to_world([[row, col]])[0]
    return np.array([xy[0], xy[1], theta])
