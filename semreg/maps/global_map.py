"""The global region map: registration + occupancy layer + one fusion strategy.

Frames: the map is a :class:`~semreg.geometry.GridFrame` ``size x size`` with 5 cm cells by
default, its centre cell ``(size // 2, size // 2)`` on world ``center``; cell ``(r, c)`` is
centred on world ``(x0 + c · res, y0 - r · res)`` (``self.frame``). Every output and the
internal state are channels-first ``(C, H, W)`` float32 in that frame.

One step (:meth:`GlobalRegionMap.integrate`): validate the ego map and pose → precompute the
bilinear inverse warp for the pose (window = bounding box of the rotated ego map; never the
whole map) → warp all channels at once → occupancy layer and fusion update the window only.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import MapError
from semreg.geometry import EGO_MAP_SIZE, MAP_RESOLUTION, GridFrame
from semreg.labels import LABELS, NO_LABEL, colorize
from semreg.maps.base import F32, PROB_SUM_TOL, Fusion, FusionStrategy, Index, check_float
from semreg.maps.dirichlet import DirichletFusion
from semreg.maps.fused import Backend, FusedStepper, supports
from semreg.maps.keyframes import KeyframeStore, quantize
from semreg.maps.occupancy import OccupancyLayer, OccupancyMode
from semreg.maps.registration import (
    Warp,
    WarpGeometry,
    Window,
    check_ego_layout,
    check_window,
    compute_warp,
    crop_evidence,
    ego_support_window,
    validate_ego_map,
    validate_pose,
    warp_geometry,
)
from semreg.maps.strategies import make_fusion

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IntegrationResult:
    """What one :meth:`GlobalRegionMap.integrate` touched: the window and the keyframe id."""

    window: Window
    keyframe_id: int | None


def default_labels(num_classes: int) -> tuple[str, ...]:
    """semreg's labels for C = 14, otherwise ``("class_0", ...)``."""
    if num_classes == len(LABELS):
        return LABELS
    return tuple(f"class_{k}" for k in range(num_classes))


class GlobalRegionMap:
    """A ``size x size`` global map of occupancy, explored and region distributions.

    Args:
        size: cells per side G (odd keeps ``center`` on a cell centre), > 0.
        resolution: metres per cell (the ego map's resolution too), default 0.05.
        num_classes: C, the number of region channels.
        fusion: ``"moving_average" | "bayesian" | "dirichlet"``, a :class:`Fusion`, or a
            :class:`FusionStrategy` instance (the map takes ownership and resets it).
        center: world ``(x, y)`` metres of the centre cell.
        occupancy: ``"moving_average"`` (OccupancyAnticipation, β = ``momentum``) or
            ``"log_odds"``.
        keep_keyframes: store every integrated ego map (float16) for :meth:`rebuild`. The map
            then fuses the float16-rounded ego map, so a rebuild reproduces it bit for bit.
        ego_size: L of the egocentric maps accepted.
        explored_threshold: explored probability from which a cell counts as explored.
        fusion_params: keyword arguments of the fusion strategy (e.g. ``{"alpha0": 0.01}``).
        occupancy_params: keyword arguments of :class:`OccupancyLayer` other than the mode.
        labels: label names (default :data:`semreg.labels.LABELS` when C = 14).
        backend: ``"numba"`` (one fused compiled pass per step, for the built-in strategies
            except the Dirichlet spatial kernel), ``"numpy"`` (the reference implementation),
            or None: numba when it imports, else numpy (logged, never an error). Both give
            the same state to float32 rounding (tested to rtol 1e-5).

    Raises:
        MapError: on bad arguments.
    """

    def __init__(
        self,
        size: int = 2001,
        resolution: float = MAP_RESOLUTION,
        num_classes: int = len(LABELS),
        fusion: str | Fusion | FusionStrategy = "moving_average",
        center: tuple[float, float] = (0.0, 0.0),
        occupancy: str | OccupancyMode = "moving_average",
        keep_keyframes: bool = False,
        ego_size: int = EGO_MAP_SIZE,
        explored_threshold: float = 0.5,
        fusion_params: Mapping[str, Any] | None = None,
        occupancy_params: Mapping[str, Any] | None = None,
        labels: Sequence[str] | None = None,
        backend: str | Backend | None = None,
    ) -> None:
        if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
            raise MapError(f"size must be a positive int, got {size!r}")
        if isinstance(ego_size, bool) or not isinstance(ego_size, int | np.integer):
            raise MapError(f"ego_size must be an int, got {ego_size!r}")
        if ego_size < 1:
            raise MapError(f"ego_size must be >= 1, got {ego_size}")
        res = check_float(resolution, "resolution", 0.0, 1e3, open_low=True)
        if isinstance(num_classes, bool) or not isinstance(num_classes, int | np.integer):
            raise MapError(f"num_classes must be an int, got {num_classes!r}")
        try:
            cx, cy = (float(v) for v in center)
        except (TypeError, ValueError) as exc:
            raise MapError(f"center must be (x, y) metres, got {center!r}") from exc
        if not (math.isfinite(cx) and math.isfinite(cy)):
            raise MapError(f"center must be finite, got {center!r}")
        self.frame = GridFrame.centered(int(size), res, (cx, cy))
        self.center = (cx, cy)
        self.num_classes = int(num_classes)
        self.ego_size = int(ego_size)
        self.explored_threshold = check_float(explored_threshold, "explored_threshold", 0, 1)
        self.labels = tuple(labels) if labels is not None else default_labels(self.num_classes)
        if len(self.labels) != self.num_classes:
            raise MapError(f"{len(self.labels)} labels given for {self.num_classes} classes")
        self.fusion: FusionStrategy = make_fusion(
            fusion, self.num_classes, res, dict(fusion_params or {})
        )
        self.occupancy_layer = OccupancyLayer(occupancy, **dict(occupancy_params or {}))
        self.keep_keyframes = bool(keep_keyframes)
        self.keyframes = KeyframeStore()
        self.num_integrated = 0
        self.backend = Backend.resolve(backend)
        self._stepper = FusedStepper()
        self.reset()

    # ----------------------------------------------------------------------- properties
    @property
    def size(self) -> int:
        return self.frame.rows

    @property
    def resolution(self) -> float:
        return self.frame.resolution

    @property
    def shape(self) -> tuple[int, int]:
        return self.frame.shape

    def reset(self) -> None:
        """Forget all evidence and keyframes (lazy zero state)."""
        self.fusion.reset(self.frame.shape)
        self.occupancy_layer.reset(self.frame.shape)
        self.keyframes.clear()
        self.num_integrated = 0

    # --------------------------------------------------------------------------- update
    def window_for(self, pose: ArrayLike) -> Window:
        """The window :meth:`integrate` would touch for ``pose`` (may lie outside the map)."""
        p = validate_pose(pose)
        return ego_support_window(
            p, self.frame, self.ego_size, self.resolution, pad=self.fusion.margin
        )

    def integrate(
        self, ego_map: NDArray[np.float32], pose: ArrayLike, keyframe_id: int | None = None
    ) -> IntegrationResult:
        """Fuse one egocentric map observed at ``pose``; only the window under it changes.

        Args:
            ego_map: ``(2 + C, L, L)`` float32: occupancy probability, explored probability,
                C region probabilities summing to one (±:data:`PROB_SUM_TOL`) where
                explored > 0. Agent in cell ``(L - 1, L // 2)`` facing up, 5 cm cells.
            pose: ``(x, y, θ)`` of the agent in the world frame (metres, radians).
            keyframe_id: id of the pose (e.g. the pose-graph node); stored with the ego map
                when ``keep_keyframes`` (default: one more than the largest stored id);
                ignored otherwise.

        Returns:
            The window touched and the keyframe id stored (None without keyframes).

        Raises:
            MapError: bad shapes/dtypes, NaN/inf, probabilities out of range or not summing to
                one, a label-count mismatch, a duplicate keyframe id, or a window outside the
                map. The map is unchanged when it raises.
        """
        # numba path without keyframes: one compiled pass builds the warp's input and screens
        # the values; the numpy validator runs (and names the problem) only if it flags any.
        preloaded = (
            not self.keep_keyframes
            and self.backend is Backend.NUMBA
            and supports(self.fusion, self.occupancy_layer)
        )
        if preloaded:
            ego = check_ego_layout(ego_map, self.num_classes, self.ego_size)
            if self._stepper.load(ego, PROB_SUM_TOL):
                validate_ego_map(ego, self.num_classes, self.ego_size, PROB_SUM_TOL)
        else:
            ego = validate_ego_map(ego_map, self.num_classes, self.ego_size, PROB_SUM_TOL)
        p = validate_pose(pose)
        kid: int | None = None
        if self.keep_keyframes:
            kid = self.keyframes.next_id() if keyframe_id is None else keyframe_id
            kid = self.keyframes.check_new_id(kid)
        # raises MapError if the window is outside, before any change
        warp = self._prepare(p, self.occupancy_layer, self.fusion)
        stored = None
        if self.keep_keyframes:
            stored = quantize(ego)
            ego = stored.astype(np.float32)
        if preloaded and isinstance(warp, WarpGeometry):
            self._stepper.run(warp, self.occupancy_layer, self.fusion)
        else:
            self._apply(warp, ego, self.occupancy_layer, self.fusion)
        if kid is not None and stored is not None:
            self.keyframes.add(kid, stored, p)
        self.num_integrated += 1
        return IntegrationResult(warp.window, kid)

    def _warp(self, pose: NDArray[np.float64]) -> Warp:
        return compute_warp(pose, self.frame, self.ego_size, self.resolution, self.fusion.margin)

    def _prepare(
        self, pose: NDArray[np.float64], occupancy: OccupancyLayer, fusion: FusionStrategy
    ) -> Warp | WarpGeometry:
        """The numba path's warp constants or the numpy path's warp matrix for ``pose``."""
        if self.backend is Backend.NUMBA and supports(fusion, occupancy):
            return warp_geometry(pose, self.frame, self.ego_size, self.resolution, fusion.margin)
        return self._warp(pose)

    def _apply(
        self,
        warp: Warp | WarpGeometry,
        ego: F32,
        occupancy: OccupancyLayer,
        fusion: FusionStrategy,
    ) -> None:
        if isinstance(warp, WarpGeometry):
            self._stepper.step(warp, ego, occupancy, fusion)
            return
        evidence = warp.apply(ego)
        occupancy.integrate(warp.window, evidence)
        window = warp.window
        if getattr(fusion, "zero_weight_noop", False) and fusion.margin == 0:
            # Cells with weight 0 would not change: fuse only their bounding box (often half
            # of a rotated window; bit-identical result).
            evidence, window = crop_evidence(evidence, window)
        fusion.integrate(window, evidence, validate=False)

    def rebuild(self, poses: Mapping[int, ArrayLike] | ArrayLike) -> None:
        """Recompute the map from the stored keyframes at corrected poses.

        Args:
            poses: either ``{keyframe_id: (x, y, θ)}`` covering every stored id (extra ids are
                ignored), or an ``(N, 3)`` array whose row ``k`` is the pose of id ``k``
                (e.g. all pose-graph nodes; every stored id must be ``< N``).

        The keyframes are re-fused in their original order; the result equals integrating the
        same ego maps step by step at these poses. The stored poses are updated.

        Raises:
            MapError: no keyframes kept, a missing id, a bad pose, or a window outside the
                map; the map is unchanged then.
        """
        if not self.keep_keyframes:
            raise MapError("rebuild needs keep_keyframes=True")
        ids = self.keyframes.ids
        new_poses: dict[int, NDArray[np.float64]] = {}
        if isinstance(poses, Mapping):
            for kid in ids:
                if kid not in poses:
                    raise MapError(f"rebuild poses lack keyframe id {kid}")
                new_poses[kid] = validate_pose(poses[kid])
        else:
            try:
                arr = np.asarray(poses, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise MapError("rebuild poses must be a mapping or an (N, 3) array") from exc
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise MapError(f"rebuild poses must have shape (N, 3), got {arr.shape}")
            if ids and max(ids) >= arr.shape[0]:
                raise MapError(f"rebuild poses have {arr.shape[0]} rows; keyframe id {max(ids)}")
            for kid in ids:
                new_poses[kid] = validate_pose(arr[kid])
        for p in new_poses.values():
            window = ego_support_window(
                p, self.frame, self.ego_size, self.resolution, self.fusion.margin
            )
            check_window(window, self.frame, p)
        fusion = self.fusion.spawn()
        fusion.reset(self.frame.shape)
        occupancy = self.occupancy_layer.spawn()
        occupancy.reset(self.frame.shape)
        for frame in self.keyframes:
            warp = self._prepare(new_poses[frame.id], occupancy, fusion)
            self._apply(warp, frame.ego_map.astype(np.float32), occupancy, fusion)
        self.fusion = fusion
        self.occupancy_layer = occupancy
        self.keyframes.set_poses(new_poses)
        log.debug("rebuilt map from %d keyframes", len(ids))

    # -------------------------------------------------------------------------- outputs
    def _index(self, window: Window | None) -> Index:
        if window is None:
            return (slice(None), slice(None))
        if (
            window.r0 < 0
            or window.c0 < 0
            or window.r1 > self.frame.rows
            or window.c1 > self.frame.cols
            or window.r0 >= window.r1
            or window.c0 >= window.c1
        ):
            raise MapError(f"window {window} is empty or outside the {self.shape} map")
        return window.slices

    def _explored_at(self, index: Index) -> NDArray[np.bool_]:
        explored = self.occupancy_layer.explored(index) >= self.explored_threshold
        return np.asarray(explored & self.fusion.observed(index))

    def explored_mask(self, window: Window | None = None) -> NDArray[np.bool_]:
        """``(H, W)`` cells counted explored: explored probability ≥ ``explored_threshold``
        and some region evidence received."""
        return self._explored_at(self._index(window))

    def explored(self, window: Window | None = None) -> F32:
        """``(H, W)`` explored probability."""
        return self.occupancy_layer.explored(self._index(window))

    def occupancy(self, window: Window | None = None) -> F32:
        """``(H, W)`` occupancy probability (0 where never explored)."""
        return self.occupancy_layer.occupancy(self._index(window))

    def probabilities(self, window: Window | None = None) -> F32:
        """``(C, H, W)`` fused region distribution; sums to one where explored, zeros
        elsewhere (``window`` None: the whole map)."""
        index = self._index(window)
        probs = self.fusion.probabilities(index)
        probs = np.where(self._explored_at(index), probs, np.float32(0.0))
        return np.ascontiguousarray(probs, dtype=np.float32)

    def argmax(self, window: Window | None = None) -> NDArray[np.int64]:
        """``(H, W)`` most probable label id, ``-1`` (NO_LABEL) where unexplored."""
        index = self._index(window)
        labels = self.fusion.probabilities(index).argmax(axis=0)
        return np.where(self._explored_at(index), labels, NO_LABEL).astype(np.int64)

    def uncertainty(self, window: Window | None = None) -> F32:
        """``(H, W)`` entropy (nats) of the fused distribution; ``log C`` where unexplored."""
        index = self._index(window)
        h = self.fusion.uncertainty(index)
        return np.where(self._explored_at(index), h, np.float32(math.log(self.num_classes)))

    def variance(self, window: Window | None = None) -> F32:
        """``(C, H, W)`` Dirichlet predictive variance ``E(1 - E)/(Σα + 1)`` (Dirichlet only)."""
        if not isinstance(self.fusion, DirichletFusion):
            raise MapError(f"variance needs Dirichlet fusion, this map uses {self.fusion.name}")
        return self.fusion.variance(self._index(window))

    def confidence(self, window: Window | None = None) -> F32:
        """``(H, W)`` total Dirichlet evidence ``Σ n`` (Dirichlet only)."""
        if not isinstance(self.fusion, DirichletFusion):
            raise MapError(f"confidence needs Dirichlet fusion, this map uses {self.fusion.name}")
        return self.fusion.confidence(self._index(window))

    def as_ego_layout(self, window: Window | None = None) -> F32:
        """``(2 + C, H, W)``: occupancy, explored probability, region distribution."""
        return np.concatenate(
            [self.occupancy(window)[None], self.explored(window)[None], self.probabilities(window)]
        ).astype(np.float32)

    def to_rgb(self, window: Window | None = None) -> NDArray[np.uint8]:
        """``(H, W, 3)`` uint8: label colours (:func:`semreg.labels.colorize`) of the argmax,
        white where unexplored. Needs C = 14 (semreg's palette)."""
        if self.num_classes != len(LABELS):
            raise MapError("to_rgb needs semreg's 14 labels (its colour palette)")
        return colorize(self.argmax(window))

    # -------------------------------------------------------------------------- queries
    def _points_index(self, xy: ArrayLike) -> tuple[Index, NDArray[np.bool_]]:
        try:
            pts = np.asarray(xy, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise MapError("points must be numeric (N, 2) world metres") from exc
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise MapError(f"points must have shape (N, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise MapError("points must be finite")
        rc = self.frame.world_to_cell(pts)
        inside = self.frame.contains(rc)
        r = np.where(inside, rc[:, 0], 0).astype(np.intp)
        c = np.where(inside, rc[:, 1], 0).astype(np.intp)
        return (r, c), inside

    def probabilities_at(self, xy: ArrayLike) -> F32:
        """``(N, C)`` distribution of the cells nearest world points ``xy (N, 2)`` metres;
        zeros where unexplored or outside the map."""
        index, inside = self._points_index(xy)
        probs = self.fusion.probabilities(index)
        ok = inside & self._explored_at(index)
        return np.where(ok, probs, np.float32(0.0)).T.astype(np.float32)

    def labels_at(self, xy: ArrayLike) -> NDArray[np.int64]:
        """``(N,)`` argmax label id at world points ``xy (N, 2)``; -1 unexplored/outside."""
        index, inside = self._points_index(xy)
        labels = self.fusion.probabilities(index).argmax(axis=0)
        ok = inside & self._explored_at(index)
        return np.where(ok, labels, NO_LABEL).astype(np.int64)

    def explored_at(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """``(N,)`` whether the cells nearest world points ``xy (N, 2)`` are explored."""
        index, inside = self._points_index(xy)
        return inside & self._explored_at(index)

    def sample_cells(self, rows: NDArray[np.intp], cols: NDArray[np.intp]) -> F32:
        """``(2 + C, *rows.shape)`` ego-layout values at integer cells (zeros outside)."""
        r = np.asarray(rows)
        c = np.asarray(cols)
        inside = (r >= 0) & (r < self.frame.rows) & (c >= 0) & (c < self.frame.cols)
        rr = np.where(inside, r, 0).astype(np.intp).ravel()
        cc = np.where(inside, c, 0).astype(np.intp).ravel()
        index: Index = (rr, cc)
        ok = inside.ravel() & self._explored_at(index)
        out = np.zeros((2 + self.num_classes, rr.size), dtype=np.float32)
        out[0] = np.where(inside.ravel(), self.occupancy_layer.occupancy(index), 0.0)
        out[1] = np.where(inside.ravel(), self.occupancy_layer.explored(index), 0.0)
        out[2:] = np.where(ok, self.fusion.probabilities(index), 0.0)
        return out.reshape(2 + self.num_classes, *r.shape)

    def crop(self, pose: ArrayLike, size: int = EGO_MAP_SIZE, rotate: bool = True) -> F32:
        """A ``(2 + C, size, size)`` ego-layout crop around ``pose`` (nearest cells).

        The agent sits in the centre cell ``(size // 2, size // 2)``. With ``rotate`` the crop
        is egocentric (agent facing up, column decreasing = left); otherwise north-up (world
        +y up, +x right, like the global map). Cells outside the map read as unexplored.
        """
        p = validate_pose(pose)
        if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
            raise MapError(f"crop size must be a positive int, got {size!r}")
        half = size // 2
        a = np.arange(size, dtype=np.float64)
        up = (half - a)[:, None] * self.resolution  # metres "up" in the crop, per row
        right = (a - half)[None, :] * self.resolution  # metres "right", per column
        if rotate:
            c, s = math.cos(p[2]), math.sin(p[2])
            # up = forward (base +x), right = -left (base -y)
            x = p[0] + c * up + s * right
            y = p[1] + s * up - c * right
        else:
            x = np.broadcast_to(p[0] + right, (size, size))
            y = np.broadcast_to(p[1] + up, (size, size))
        rc = self.frame.world_to_cell(np.stack([x.ravel(), y.ravel()], axis=1))
        return self.sample_cells(
            rc[:, 0].reshape(size, size).astype(np.intp),
            rc[:, 1].reshape(size, size).astype(np.intp),
        )

    def on_frame(self, frame: GridFrame) -> tuple[F32, NDArray[np.bool_]]:
        """The map sampled (nearest cell) on another grid ``frame`` (e.g. a house's ground
        truth): ``(C, H, W)`` probabilities and ``(H, W)`` explored mask; outside → unexplored."""
        rows = np.arange(frame.rows, dtype=np.float64)
        cols = np.arange(frame.cols, dtype=np.float64)
        ys = frame.y0 - rows * frame.resolution
        xs = frame.x0 + cols * frame.resolution
        r = np.floor((self.frame.y0 - ys) / self.resolution + 0.5).astype(np.intp)
        c = np.floor((xs - self.frame.x0) / self.resolution + 0.5).astype(np.intp)
        rr, cc = np.meshgrid(r, c, indexing="ij")
        sampled = self.sample_cells(rr, cc)
        explored = self.sample_explored_mask(rr, cc)
        return sampled[2:], explored

    def sample_explored_mask(
        self, rows: NDArray[np.intp], cols: NDArray[np.intp]
    ) -> NDArray[np.bool_]:
        """Explored mask at integer cells (False outside the map)."""
        r = np.asarray(rows)
        c = np.asarray(cols)
        inside = (r >= 0) & (r < self.frame.rows) & (c >= 0) & (c < self.frame.cols)
        rr = np.where(inside, r, 0).astype(np.intp)
        cc = np.where(inside, c, 0).astype(np.intp)
        index: Index = (rr, cc)
        return np.asarray(inside & self._explored_at(index))

    # ------------------------------------------------------------------------------ I/O
    def state_arrays(self) -> dict[str, NDArray[Any]]:
        """All state arrays, prefixed ``fusion/`` and ``occupancy/`` (views)."""
        out: dict[str, NDArray[Any]] = {}
        for k, v in self.fusion.state().items():
            out[f"fusion/{k}"] = v
        for k, v in self.occupancy_layer.state().items():
            out[f"occupancy/{k}"] = v
        return out

    def save(self, path: str | os.PathLike[str], compress: bool = True) -> None:
        """Write the map to one versioned ``.npz`` file atomically (see :mod:`semreg.maps.io`)."""
        from semreg.maps.io import save_map

        save_map(self, path, compress=compress)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GlobalRegionMap:
        """Read a map written by :meth:`save`; :class:`~semreg.errors.FormatError` if foreign."""
        from semreg.maps.io import load_map

        return load_map(path)


__all__ = ["GlobalRegionMap", "IntegrationResult", "default_labels"]
