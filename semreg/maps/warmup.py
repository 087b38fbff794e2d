"""Compiling the numba kernels ahead of a timed run: :func:`warm_up` builds one map of every
fusion and occupancy kind and integrates one ego map into each (a module of its own: it
needs the map, which needs the kernels)."""

from __future__ import annotations

import time

import numpy as np

from semreg.maps.fused import _KERNELS
from semreg.maps.global_map import GlobalRegionMap


def warm_up(num_classes: int = 14, ego_size: int = 9) -> float:
    """Compile (or load from the cache) every kernel specialisation; returns seconds taken.

    Returns 0.0 without numba.
    """
    if _KERNELS is None:
        return 0.0
    t0 = time.perf_counter()
    ego = np.zeros((2 + num_classes, ego_size, ego_size), dtype=np.float32)
    for occ_mode in ("moving_average", "log_odds"):
        for fusion, params in (
            ("moving_average", {}),
            ("bayesian", {"max_log_ratio": 5.0}),
            ("dirichlet", {}),
        ):
            gmap = GlobalRegionMap(
                num_classes=num_classes,
                fusion=fusion,
                fusion_params=params,
                occupancy=occ_mode,
                ego_size=ego_size,
                backend="numba",
            )
            gmap.integrate(ego, np.zeros(3))
    return time.perf_counter() - t0
