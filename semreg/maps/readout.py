"""Reading the tiled global map: dense outputs over any window, values at world points.

Every read gathers a dense copy of the state over the requested block (or points) from the
tiles, binds a scratch copy of the fusion strategy and occupancy layer to it, and asks them
for the output; unallocated cells are read from the blank tile, so a read never allocates a
tile. Windows are in lattice cells (``GlobalRegionMap.lattice``: cell ``(R, C)`` centred on
world ``(ax + C · res, ay - R · res)``, any sign); ``window=None`` reads :meth:`extent`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import MapError
from semreg.geometry import EGO_MAP_SIZE, GridFrame
from semreg.labels import LABELS, NO_LABEL, colorize
from semreg.maps.base import F32, BaseFusion, FusionStrategy, Index
from semreg.maps.dirichlet import DirichletFusion
from semreg.maps.occupancy import OccupancyLayer
from semreg.maps.registration import Window, validate_pose
from semreg.maps.tiles import TileStore

ALL: Index = (slice(None), slice(None))

#: Largest block one read may ask for (cells): a guard against a window meant in metres.
MAX_READ_CELLS = 200_000_000


class MapReadout:
    """The read side of :class:`~semreg.maps.global_map.GlobalRegionMap` (a mixin)."""

    fusion: FusionStrategy
    occupancy_layer: OccupancyLayer
    num_classes: int
    explored_threshold: float
    lattice: GridFrame
    _tiles: TileStore
    _scratch_fusion: FusionStrategy
    _scratch_occupancy: OccupancyLayer
    _max_cells: int

    def extent(self) -> Window:
        """The block ``window=None`` reads (lattice cells)."""
        raise NotImplementedError

    @property
    def resolution(self) -> float:
        return self.lattice.resolution

    # ----------------------------------------------------------------------- frames
    def frame_of(self, window: Window) -> GridFrame:
        """The :class:`GridFrame` of the dense arrays a read of ``window`` returns."""
        h, w = window.shape
        res = self.lattice.resolution
        return GridFrame(
            h, w, res, self.lattice.x0 + window.c0 * res, self.lattice.y0 - window.r0 * res
        )

    def window_of(self, frame: GridFrame) -> Window:
        """The lattice window whose cells are those of ``frame`` (same resolution, cell
        centres on the map's lattice within 1e-6 cells), e.g. a house's ground truth.

        Raises:
            MapError: ``frame`` is not on the map's lattice.
        """
        res = self.lattice.resolution
        c = (frame.x0 - self.lattice.x0) / res
        r = (self.lattice.y0 - frame.y0) / res
        if (
            abs(frame.resolution - res) > 1e-9 * res
            or abs(c - round(c)) > 1e-6
            or abs(r - round(r)) > 1e-6
        ):
            raise MapError(f"frame {frame} is not on the map's {res} m lattice")
        r0, c0 = round(r), round(c)
        return Window(r0, r0 + frame.rows, c0, c0 + frame.cols)

    # ------------------------------------------------------------------------ views
    def _bind(
        self, arrays: dict[str, NDArray[Any]], shape: tuple[int, int]
    ) -> tuple[FusionStrategy, OccupancyLayer]:
        """The scratch strategy and layer holding ``arrays`` (window-shaped, by name)."""
        fusion_state = {k[7:]: v for k, v in arrays.items() if k.startswith("fusion/")}
        occ_state = {k[10:]: v for k, v in arrays.items() if k.startswith("occupancy/")}
        fusion = self._scratch_fusion
        if isinstance(fusion, BaseFusion):
            # The arrays are fresh copies: binding them directly skips load_state's copy.
            fusion._arrays = fusion_state
            fusion._shape = shape
        else:
            fusion.load_state(fusion_state)
        occ = self._scratch_occupancy
        occ._arrays = occ_state
        occ._shape = shape
        return fusion, occ

    def _check_window(self, window: Window | None) -> Window:
        win = self.extent() if window is None else window
        if not isinstance(win, Window):
            raise MapError(f"window must be a Window, got {type(win).__name__}")
        h, w = win.shape
        if h <= 0 or w <= 0:
            raise MapError(f"window {win} is empty")
        if h * w > MAX_READ_CELLS or max(abs(v) for v in (win.r0, win.r1, win.c0, win.c1)) > (
            self._max_cells
        ):
            raise MapError(f"window {win} is beyond the map's sanity bound")
        return win

    def _view(self, window: Window | None) -> tuple[FusionStrategy, OccupancyLayer]:
        win = self._check_window(window)
        return self._bind(self._tiles.gather(win), win.shape)

    def state_over(self, window: Window | None = None) -> dict[str, NDArray[Any]]:
        """Dense copies of every state array over ``window`` (``fusion/<name>`` ``(..., h,
        w)``, ``occupancy/<name>`` ``(h, w)``); unallocated cells hold the fresh state."""
        return self._tiles.gather(self._check_window(window))

    def _explored_in(self, fusion: FusionStrategy, occ: OccupancyLayer) -> NDArray[np.bool_]:
        explored = occ.explored(ALL) >= self.explored_threshold
        return np.asarray(explored & fusion.observed(ALL))

    # ---------------------------------------------------------------------- outputs
    def explored_mask(self, window: Window | None = None) -> NDArray[np.bool_]:
        """``(H, W)`` cells counted explored: explored probability ≥ ``explored_threshold``
        and some region evidence received."""
        return self._explored_in(*self._view(window))

    def explored(self, window: Window | None = None) -> F32:
        """``(H, W)`` explored probability."""
        win = self._check_window(window)
        arrays = self._tiles.gather(win, ["occupancy/explored"])
        return np.asarray(arrays["occupancy/explored"], dtype=np.float32)

    def occupancy(self, window: Window | None = None) -> F32:
        """``(H, W)`` occupancy probability (0 where never explored)."""
        _, occ = self._view(window)
        return occ.occupancy(ALL)

    def probabilities(self, window: Window | None = None) -> F32:
        """``(C, H, W)`` fused region distribution; sums to one where explored, zeros
        elsewhere (``window`` None: :meth:`extent`)."""
        fusion, occ = self._view(window)
        probs = np.where(self._explored_in(fusion, occ), fusion.probabilities(ALL), 0.0)
        return np.ascontiguousarray(probs, dtype=np.float32)

    def argmax(self, window: Window | None = None) -> NDArray[np.int64]:
        """``(H, W)`` most probable label id, ``-1`` (NO_LABEL) where unexplored."""
        fusion, occ = self._view(window)
        labels = fusion.probabilities(ALL).argmax(axis=0)
        return np.where(self._explored_in(fusion, occ), labels, NO_LABEL).astype(np.int64)

    def uncertainty(self, window: Window | None = None) -> F32:
        """``(H, W)`` entropy (nats) of the fused distribution; ``log C`` where unexplored."""
        fusion, occ = self._view(window)
        h = fusion.uncertainty(ALL)
        out = np.where(self._explored_in(fusion, occ), h, np.float32(math.log(self.num_classes)))
        return out.astype(np.float32)

    def _dirichlet(self, window: Window | None, what: str) -> DirichletFusion:
        if not isinstance(self.fusion, DirichletFusion):
            raise MapError(f"{what} needs Dirichlet fusion, this map uses {self.fusion.name}")
        fusion, _ = self._view(window)
        assert isinstance(fusion, DirichletFusion)
        return fusion

    def variance(self, window: Window | None = None) -> F32:
        """``(C, H, W)`` Dirichlet predictive variance ``E(1 - E)/(Σα + 1)`` (Dirichlet only)."""
        return self._dirichlet(window, "variance").variance(ALL)

    def confidence(self, window: Window | None = None) -> F32:
        """``(H, W)`` total Dirichlet evidence ``Σ n`` (Dirichlet only)."""
        return self._dirichlet(window, "confidence").confidence(ALL)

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

    # ---------------------------------------------------------------------- points
    def _cells_of(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        try:
            pts = np.asarray(xy, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise MapError("points must be numeric (N, 2) world metres") from exc
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise MapError(f"points must have shape (N, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise MapError("points must be finite")
        # Points beyond the sanity bound read as unexplored; clipping keeps the ints exact.
        bound = float(self._max_cells + self._tiles.tile_size)
        res = self.lattice.resolution
        col = np.clip((pts[:, 0] - self.lattice.x0) / res, -bound, bound)
        row = np.clip((self.lattice.y0 - pts[:, 1]) / res, -bound, bound)
        return np.floor(row + 0.5).astype(np.int64), np.floor(col + 0.5).astype(np.int64)

    def _point_view(
        self, rows: NDArray[np.int64], cols: NDArray[np.int64]
    ) -> tuple[FusionStrategy, OccupancyLayer]:
        arrays = self._tiles.gather_points(rows.ravel(), cols.ravel())
        return self._bind(arrays, (1, int(rows.size)))

    def probabilities_at(self, xy: ArrayLike) -> F32:
        """``(N, C)`` distribution of the cells nearest world points ``xy (N, 2)`` metres;
        zeros where unexplored."""
        fusion, occ = self._point_view(*self._cells_of(xy))
        probs = np.where(self._explored_in(fusion, occ), fusion.probabilities(ALL), 0.0)
        return np.ascontiguousarray(probs[:, 0].T, dtype=np.float32)

    def labels_at(self, xy: ArrayLike) -> NDArray[np.int64]:
        """``(N,)`` argmax label id at world points ``xy (N, 2)``; -1 unexplored."""
        fusion, occ = self._point_view(*self._cells_of(xy))
        labels = fusion.probabilities(ALL).argmax(axis=0)
        return np.where(self._explored_in(fusion, occ), labels, NO_LABEL)[0].astype(np.int64)

    def explored_at(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """``(N,)`` whether the cells nearest world points ``xy (N, 2)`` are explored."""
        return self._explored_in(*self._point_view(*self._cells_of(xy)))[0]

    def sample_cells(self, rows: NDArray[np.intp], cols: NDArray[np.intp]) -> F32:
        """``(2 + C, *rows.shape)`` ego-layout values at integer lattice cells (unexplored
        cells: zeros)."""
        r = np.asarray(rows, dtype=np.int64)
        c = np.asarray(cols, dtype=np.int64)
        fusion, occ = self._point_view(r, c)
        out = np.zeros((2 + self.num_classes, r.size), dtype=np.float32)
        out[0] = occ.occupancy(ALL)[0]
        out[1] = occ.explored(ALL)[0]
        out[2:] = np.where(self._explored_in(fusion, occ), fusion.probabilities(ALL), 0.0)[:, 0]
        return out.reshape(2 + self.num_classes, *r.shape)

    def sample_explored_mask(
        self, rows: NDArray[np.intp], cols: NDArray[np.intp]
    ) -> NDArray[np.bool_]:
        """Explored mask at integer lattice cells."""
        r = np.asarray(rows, dtype=np.int64)
        c = np.asarray(cols, dtype=np.int64)
        return self._explored_in(*self._point_view(r, c))[0].reshape(r.shape)

    def crop(self, pose: ArrayLike, size: int = EGO_MAP_SIZE, rotate: bool = True) -> F32:
        """A ``(2 + C, size, size)`` ego-layout crop around ``pose`` (nearest cells).

        The agent sits in the centre cell ``(size // 2, size // 2)``. With ``rotate`` the crop
        is egocentric (agent facing up, column decreasing = left); otherwise north-up (world
        +y up, +x right, like the global map). Cells never seen read as unexplored.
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
        rows, cols = self._cells_of(np.stack([x.ravel(), y.ravel()], axis=1))
        return self.sample_cells(rows.reshape(size, size), cols.reshape(size, size))

    def on_frame(self, frame: GridFrame) -> tuple[F32, NDArray[np.bool_]]:
        """The map sampled (nearest cell) on another grid ``frame`` (e.g. a house's ground
        truth): ``(C, H, W)`` probabilities and ``(H, W)`` explored mask."""
        rows = np.arange(frame.rows, dtype=np.float64)
        cols = np.arange(frame.cols, dtype=np.float64)
        ys = frame.y0 - rows * frame.resolution
        xs = frame.x0 + cols * frame.resolution
        res = self.lattice.resolution
        r = np.floor((self.lattice.y0 - ys) / res + 0.5).astype(np.int64)
        c = np.floor((xs - self.lattice.x0) / res + 0.5).astype(np.int64)
        rr, cc = np.meshgrid(r, c, indexing="ij")
        sampled = self.sample_cells(rr, cc)
        explored = self.sample_explored_mask(rr, cc)
        return sampled[2:], explored


__all__ = ["ALL", "MAX_READ_CELLS", "MapReadout"]
