"""Coverage: the fraction of a house's navigable cells the depth camera has seen.

A cell counts as seen when a floor point of some depth image (a valid pixel whose back-projected
height is below ``floor_height``) falls into it. Evaluation only: it uses the true pose.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import ExploreError
from semreg.geometry import GridFrame, Intrinsics, depth_to_world_points


class CoverageTracker:
    """Accumulates seen navigable cells of a house.

    Args:
        frame: the house grid frame.
        navigable: (H, W) bool navigable cells on ``frame``.
        intrinsics: depth camera intrinsics.
        camera_height: metres.
        stride: pixel subsampling.
        floor_height: metres; points below are floor.
    """

    def __init__(
        self,
        frame: GridFrame,
        navigable: NDArray[np.bool_],
        intrinsics: Intrinsics,
        camera_height: float = 1.25,
        stride: int = 2,
        floor_height: float = 0.05,
    ) -> None:
        nav = np.asarray(navigable, dtype=bool)
        if nav.shape != frame.shape:
            raise ExploreError(f"navigable shape {nav.shape} != frame shape {frame.shape}")
        if not nav.any():
            raise ExploreError("the house has no navigable cell")
        self.frame = frame
        self.navigable = nav
        self.intrinsics = intrinsics
        self.camera_height = camera_height
        self.stride = stride
        self.floor_height = floor_height
        self.seen = np.zeros(frame.shape, dtype=bool)

    def update(self, depth: ArrayLike, pose: ArrayLike) -> None:
        """Add the floor cells seen by ``depth`` ((H, W[, 1]) metres) from the true ``pose``."""
        pts = depth_to_world_points(
            depth, self.intrinsics, pose, self.camera_height, stride=self.stride
        )
        pts = pts[pts[:, 2] < self.floor_height]
        rc = self.frame.world_to_cell(pts[:, :2])
        rc = rc[self.frame.contains(rc)]
        self.seen[rc[:, 0], rc[:, 1]] = True

    @property
    def fraction(self) -> float:
        """Seen navigable cells / navigable cells, in [0, 1]."""
        return float((self.seen & self.navigable).sum() / self.navigable.sum())
