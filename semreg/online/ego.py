"""Egocentric mappers: observation + classifier output → egocentric map (2 + C, L, L).

The ego map follows docs/ARCHITECTURE.md: float32, L x L cells of ``resolution`` metres, agent
in cell ``(L - 1, L // 2)`` facing up; channel 0 occupancy probability, 1 explored probability,
2.. region distribution (sums to one in every cell; uniform where nothing was seen, so that an
unexplored cell carries no evidence under any fusion).

:class:`EgoMapper` is the protocol the online pipeline calls; the learned neural mapper of a
later issue implements it too. Shipped here:

* :class:`ProjectionMapper` — occupancy/explored from the geometric top-down projection of the
  depth image (:func:`semreg.geometry.project_depth_to_egocentric`), the classifier's
  distribution painted over the depth-visible cells; ``soft=True`` paints the distribution,
  ``soft=False`` its one-hot argmax (the seed's "most probable class projected by depth").
* :class:`SceneLabelMapper` — the scene-classifier baseline (after Sünderhauf et al.): one
  label per frame, painted over the whole visible free-space frustum (every cell between the
  camera and the first depth return of each image column), not only over the cells where
  depth points fall.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from semreg.errors import PipelineError
from semreg.geometry import (
    DEFAULT_CAMERA_HEIGHT,
    EGO_MAP_SIZE,
    MAP_RESOLUTION,
    MAX_DEPTH,
    Intrinsics,
    ego_cell_to_base,
    project_depth_to_egocentric,
)
from semreg.labels import NUM_CLASSES

FloatMap = NDArray[np.float32]


@runtime_checkable
class EgoMapper(Protocol):
    """Turns one observation and the classifier's output into an egocentric map.

    Attributes: ``map_size`` (L), ``resolution`` (m per cell), ``num_classes`` (C) and
    ``feature_levels`` — the classifier feature levels (``RegionClassifier.features`` names)
    the mapper needs besides the region distribution; ``()`` when the distribution suffices.
    """

    map_size: int
    resolution: float
    num_classes: int
    feature_levels: tuple[str, ...]

    def __call__(
        self,
        rgb: NDArray[np.uint8],
        depth: NDArray[np.float32],
        region_proba: NDArray[np.float32],
        features: Mapping[str, NDArray[np.float32]] | None = None,
    ) -> FloatMap:
        """Return the (2 + C, L, L) float32 ego map for ``rgb`` (H, W, 3) uint8, ``depth``
        (H, W) float32 metres (0 = invalid), ``region_proba`` (C,) linear probabilities and
        optional classifier ``features``."""
        ...


def check_region_proba(proba: NDArray[np.floating], num_classes: int) -> NDArray[np.float32]:
    """Validate a (C,) linear probability vector (non-negative, finite, sums to one within
    1e-3) and return it renormalised as float32; PipelineError otherwise."""
    p = np.asarray(proba, dtype=np.float64)
    if p.shape != (num_classes,):
        raise PipelineError(f"region distribution must have shape ({num_classes},), got {p.shape}")
    if not np.all(np.isfinite(p)) or float(p.min()) < 0.0:
        raise PipelineError("region distribution must be finite and non-negative")
    total = float(p.sum())
    if abs(total - 1.0) > 1e-3:
        raise PipelineError(f"region distribution must sum to one, sums to {total:.6f}")
    return (p / total).astype(np.float32)


def _check_depth(depth: NDArray[np.floating], intrinsics: Intrinsics) -> NDArray[np.float32]:
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.shape != (intrinsics.height, intrinsics.width):
        raise PipelineError(
            f"depth shape {d.shape} does not match the camera "
            f"{intrinsics.height}x{intrinsics.width}"
        )
    return d.astype(np.float32, copy=False)


class ProjectionMapper:
    """Geometric ego mapper: depth projection + the classifier's distribution on visible cells.

    Parameters are plain: the camera ``intrinsics`` and ``camera_height`` (m), the ego map
    ``map_size`` (L) and ``resolution`` (m), ``num_classes`` (C), ``soft`` (paint the
    distribution, else its one-hot argmax), ``obstacle_height`` (low, high) metres above the
    floor counted as obstacles, ``max_depth`` (m), the depth subsampling ``stride`` and the
    camera's ``pitch`` (radians, positive down).
    """

    feature_levels: tuple[str, ...] = ()

    def __init__(
        self,
        intrinsics: Intrinsics,
        camera_height: float = DEFAULT_CAMERA_HEIGHT,
        map_size: int = EGO_MAP_SIZE,
        resolution: float = MAP_RESOLUTION,
        num_classes: int = NUM_CLASSES,
        soft: bool = True,
        obstacle_height: tuple[float, float] = (0.10, 1.50),
        max_depth: float = MAX_DEPTH,
        stride: int = 1,
        pitch: float = 0.0,
    ) -> None:
        if map_size < 3 or map_size % 2 != 1:
            raise PipelineError(f"map_size must be an odd integer >= 3, got {map_size}")
        if num_classes < 2:
            raise PipelineError(f"num_classes must be >= 2, got {num_classes}")
        if stride < 1:
            raise PipelineError(f"stride must be >= 1, got {stride}")
        self.intrinsics = intrinsics
        self.camera_height = float(camera_height)
        self.map_size = int(map_size)
        self.resolution = float(resolution)
        self.num_classes = int(num_classes)
        self.soft = bool(soft)
        self.obstacle_height = (float(obstacle_height[0]), float(obstacle_height[1]))
        self.max_depth = float(max_depth)
        self.stride = int(stride)
        self.pitch = float(pitch)

    def geometry(self, depth: NDArray[np.floating]) -> FloatMap:
        """(2, L, L) occupancy and explored (0/1) from the top-down depth projection."""
        d = _check_depth(depth, self.intrinsics)
        return project_depth_to_egocentric(
            d,
            self.intrinsics,
            camera_height=self.camera_height,
            map_size=self.map_size,
            resolution=self.resolution,
            obstacle_height=self.obstacle_height,
            max_depth=self.max_depth,
            stride=self.stride,
            pitch=self.pitch,
        )

    def paint(self, geometry: FloatMap, region_proba: NDArray[np.floating]) -> FloatMap:
        """Build the (2 + C, L, L) map from a (2, L, L) geometry and a (C,) distribution:
        explored cells get the distribution (or its one-hot argmax), others stay uniform."""
        p = check_region_proba(region_proba, self.num_classes)
        if not self.soft:
            onehot = np.zeros_like(p)
            onehot[int(np.argmax(p))] = 1.0
            p = onehot
        L, C = self.map_size, self.num_classes
        out = np.empty((2 + C, L, L), dtype=np.float32)
        out[:2] = geometry
        seen = geometry[1] > 0.5
        out[2:] = np.float32(1.0 / C)
        out[2:, seen] = p[:, None]
        return out

    def __call__(
        self,
        rgb: NDArray[np.uint8],
        depth: NDArray[np.float32],
        region_proba: NDArray[np.float32],
        features: Mapping[str, NDArray[np.float32]] | None = None,
    ) -> FloatMap:
        """See :meth:`EgoMapper.__call__`; ``rgb`` and ``features`` are not used."""
        return self.paint(self.geometry(depth), region_proba)


class SceneLabelMapper(ProjectionMapper):
    """Scene-classifier baseline: one label per frame over the visible free-space frustum.

    Occupancy comes from the depth projection; "explored" is every ego cell inside the
    horizontal field of view whose distance from the camera is at most the farthest valid
    return of the image column it falls in (free space up to the hit, plus the projected
    cells); the region channels hold the one-hot argmax of the frame's distribution there
    (``soft=True`` paints the distribution instead).
    """

    def __init__(self, intrinsics: Intrinsics, **kwargs: object) -> None:
        kwargs.setdefault("soft", False)
        super().__init__(intrinsics, **kwargs)  # type: ignore[arg-type]
        L = self.map_size
        rows, cols = np.meshgrid(np.arange(L), np.arange(L), indexing="ij")
        fwd, left = ego_cell_to_base(rows, cols, L, self.resolution)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.intrinsics.cx - self.intrinsics.fx * left / fwd
        ok = (fwd > 0) & np.isfinite(u) & (u >= 0) & (u < self.intrinsics.width)
        self._cell_col = np.where(ok, np.floor(np.where(ok, u, 0)).astype(np.int64), -1)
        self._cell_range = np.hypot(fwd, left)

    def geometry(self, depth: NDArray[np.floating]) -> FloatMap:
        """(2, L, L): projected occupancy, and the visible frustum as explored."""
        d = _check_depth(depth, self.intrinsics)
        geo = super().geometry(d)
        k = self.intrinsics
        us = (np.arange(k.width) + 0.5 - k.cx) / k.fx
        valid = (d > 1e-3) & (d <= self.max_depth)
        # Horizontal distance of each return: z * sqrt(1 + ((u - cx) / fx)^2).
        horiz = np.where(valid, d * np.sqrt(1.0 + us[None, :] ** 2), 0.0)
        col_range = horiz.max(axis=0)
        cols = self._cell_col
        inside = cols >= 0
        reach = np.zeros_like(self._cell_range)
        reach[inside] = col_range[cols[inside]]
        visible = inside & (self._cell_range <= reach)
        geo[1] = np.maximum(geo[1], visible.astype(np.float32))
        return geo
