"""Dense snapshots of the global region map (:class:`RegionMap`), for reports and metrics.

The map itself is sparse (tiles on a 5 cm lattice, ``semreg.maps``); a snapshot is a dense
block of it: the explored bounding box, the map's whole extent, or exactly a requested grid
(e.g. a house's ground-truth frame, on the same lattice).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.geometry import GridFrame
from semreg.labels import LABELS


@dataclass
class RegionMap:
    """A snapshot of the global region map, optionally cropped.

    ``probabilities`` (C, H, W) float32 linear, summing to one on explored cells; ``argmax``
    (H, W) int16 label ids, −1 where unexplored; ``uncertainty`` (H, W) float32 (normalised
    entropy in [0, 1] unless the fusion defines its own); ``explored`` (H, W) bool;
    ``occupancy`` (H, W) float32; ``frame`` the :class:`GridFrame` of these arrays.
    """

    probabilities: NDArray[np.float32]
    argmax: NDArray[np.int16]
    uncertainty: NDArray[np.float32]
    explored: NDArray[np.bool_]
    occupancy: NDArray[np.float32]
    frame: GridFrame
    labels: tuple[str, ...] = LABELS


def region_map_of(
    global_map: Any, crop: bool = True, margin: int = 10, frame: GridFrame | None = None
) -> RegionMap:
    """:class:`RegionMap` snapshot of a ``semreg.maps.GlobalRegionMap`` (see
    :meth:`OnlineRegionMapper.region_map`); uncertainty is the entropy divided by log C."""
    from semreg.maps.registration import Window

    if frame is not None:
        window = global_map.window_of(frame)
    elif not crop:
        window = global_map.extent()
    else:
        window = global_map.content_extent()
        explored_full = global_map.explored_mask(window)
        rr, cc = np.nonzero(explored_full)
        if rr.size:
            h, w = window.shape
            r0, r1 = max(int(rr.min()) - margin, 0), min(int(rr.max()) + margin + 1, h)
            c0, c1 = max(int(cc.min()) - margin, 0), min(int(cc.max()) + margin + 1, w)
            window = Window(window.r0 + r0, window.r0 + r1, window.c0 + c0, window.c0 + c1)
    c = int(global_map.num_classes)
    return RegionMap(
        probabilities=global_map.probabilities(window),
        argmax=global_map.argmax(window).astype(np.int16),
        uncertainty=(global_map.uncertainty(window) / np.float32(math.log(c))).astype(np.float32),
        explored=global_map.explored_mask(window),
        occupancy=np.asarray(global_map.occupancy(window), dtype=np.float32),
        frame=frame if frame is not None else global_map.frame_of(window),
        labels=tuple(global_map.labels),
    )


__all__ = ["RegionMap", "region_map_of"]
