"""The global region map: registration + occupancy layer + one fusion strategy, on tiles.

Frames: the map lives on a lattice of ``resolution`` cells (``self.lattice``): lattice cell
``(R, C)`` is centred on world ``(ax + C · res, ay - R · res)``, any sign, with the anchor
``(ax, ay)`` = ``center`` (or, for a map given a ``size``, the centre of the top-left cell of
its ``size x size`` :class:`~semreg.geometry.GridFrame`, so that windows are that frame's
cells). The state is stored in tiles of ``T x T`` cells allocated on first write
(:mod:`semreg.maps.tiles`): the map grows with what was seen, in every direction, with no
size to choose. Every output and the internal state are channels-first float32.

One step (:meth:`GlobalRegionMap.integrate`): validate the ego map and pose → precompute the
inverse warp for the pose (window = bounding box of the rotated ego map; never the whole
map) → allocate the tiles under the window → warp all channels and update the occupancy
layer and the fusion in the window only (one compiled pass over the touched tiles, or the
numpy reference path on a dense copy of the window).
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

from semreg.errors import FormatError, MapError, SemregError
from semreg.geometry import EGO_MAP_SIZE, MAP_RESOLUTION, GridFrame
from semreg.labels import LABELS
from semreg.maps.base import F32, PROB_SUM_TOL, BaseFusion, Fusion, FusionStrategy, check_float
from semreg.maps.fused import MISSING, Backend, FusedStepper, KernelArgs, kernel_args, supports
from semreg.maps.keyframes import Keyframe, KeyframeStore, compress, quantize
from semreg.maps.map_file import FORMAT_VERSION, _is_state, read_map_file, write_map_file
from semreg.maps.occupancy import OccupancyLayer, OccupancyMode
from semreg.maps.readout import MapReadout
from semreg.maps.registration import (
    WarpGeometry,
    Window,
    check_ego_layout,
    compute_warp,
    crop_evidence,
    validate_ego_map,
    validate_pose,
    warp_geometry,
)
from semreg.maps.strategies import make_fusion
from semreg.maps.tiles import TileStore, tile_size_for

log = logging.getLogger(__name__)

#: A pose (or map centre) farther than this from the map's anchor, in x or y, is refused
#: (metres): no indoor run gets there, and a pose that does is a bug upstream, not a place.
MAX_EXTENT_M = 10_000.0
#: The anchor itself may be anywhere on Earth-sized coordinates (e.g. UTM), up to this.
MAX_CENTER_M = 1.0e7


@dataclass(frozen=True)
class IntegrationResult:
    """What one :meth:`GlobalRegionMap.integrate` touched: the window (lattice cells) and the
    keyframe id."""

    window: Window
    keyframe_id: int | None


def default_labels(num_classes: int) -> tuple[str, ...]:
    """semreg's labels for C = 14, otherwise ``("class_0", ...)``."""
    if num_classes == len(LABELS):
        return LABELS
    return tuple(f"class_{k}" for k in range(num_classes))


class GlobalRegionMap(MapReadout):
    """A global map of occupancy, explored and region distributions that grows with the path.

    Args:
        size: None (the default): no extent; reads with ``window=None`` cover the allocated
            tiles. An int G: a ``G x G`` view frame centred on ``center`` (``self.frame``);
            windows are that frame's cells and ``window=None`` reads it. Either way the map
            grows past it without error.
        resolution: metres per cell (the ego map's resolution too), default 0.05.
        num_classes: C, the number of region channels.
        fusion: ``"moving_average" | "bayesian" | "dirichlet"``, a :class:`Fusion`, or a
            :class:`FusionStrategy` instance (the map takes its parameters and resets it).
        center: world ``(x, y)`` metres of the lattice anchor (the view frame's centre);
            poses within :data:`MAX_EXTENT_M` of it are accepted.
        occupancy: ``"moving_average"`` (OccupancyAnticipation, β = ``momentum``) or
            ``"log_odds"``.
        keep_keyframes: store every integrated ego map (explored cells, float16) for
            :meth:`rebuild`. The map then fuses the float16-rounded ego map, so a rebuild
            reproduces it bit for bit.
        ego_size: L of the egocentric maps accepted.
        explored_threshold: explored probability from which a cell counts as explored.
        fusion_params: keyword arguments of the fusion strategy (e.g. ``{"alpha0": 0.01}``).
        occupancy_params: keyword arguments of :class:`OccupancyLayer` other than the mode.
        labels: label names (default :data:`semreg.labels.LABELS` when C = 14).
        backend: ``"numba"`` (one fused compiled pass per step, for the built-in strategies
            except the Dirichlet spatial kernel), ``"numpy"`` (the reference implementation),
            or None: numba when it imports, else numpy (logged, never an error).
        tile_size: cells per tile side, an int >= 8; None: :func:`~semreg.maps.tiles.
            tile_size_for` the ego size and the fusion's margin (160 for L = 101), so that
            a step touches at most four tiles.

    Raises:
        MapError: on bad arguments.
    """

    def __init__(
        self,
        size: int | None = None,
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
        tile_size: int | None = None,
    ) -> None:
        if size is not None and (
            isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1
        ):
            raise MapError(f"size must be None or a positive int, got {size!r}")
        if isinstance(ego_size, bool) or not isinstance(ego_size, int | np.integer):
            raise MapError(f"ego_size must be an int, got {ego_size!r}")
        if ego_size < 1:
            raise MapError(f"ego_size must be >= 1, got {ego_size}")
        if tile_size is not None and (
            isinstance(tile_size, bool)
            or not isinstance(tile_size, int | np.integer)
            or tile_size < 8
        ):
            raise MapError(f"tile_size must be an int >= 8, got {tile_size!r}")
        res = check_float(resolution, "resolution", 0.0, 1e3, open_low=True)
        if isinstance(num_classes, bool) or not isinstance(num_classes, int | np.integer):
            raise MapError(f"num_classes must be an int, got {num_classes!r}")
        try:
            cx, cy = (float(v) for v in center)
        except (TypeError, ValueError) as exc:
            raise MapError(f"center must be (x, y) metres, got {center!r}") from exc
        if not (math.isfinite(cx) and math.isfinite(cy)):
            raise MapError(f"center must be finite, got {center!r}")
        if max(abs(cx), abs(cy)) > MAX_CENTER_M:
            # float64 still resolves the 5 cm lattice to 1e-9 cells out there
            raise MapError(f"center {center!r} is beyond {MAX_CENTER_M:g} m")
        self.center = (cx, cy)
        self._size = None if size is None else int(size)
        if self._size is None:
            self._view_frame: GridFrame | None = None
            self.lattice = GridFrame(1, 1, res, cx, cy)
        else:
            self._view_frame = GridFrame.centered(self._size, res, (cx, cy))
            self.lattice = GridFrame(1, 1, res, self._view_frame.x0, self._view_frame.y0)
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
        if tile_size is None:
            tile_size = tile_size_for(self.ego_size, 1.0, self.fusion.margin)
        self.tile_size = int(tile_size)
        self._max_cells = math.ceil(MAX_EXTENT_M / res) + 2 * self.ego_size + self.fusion.margin
        self._stepper = FusedStepper()
        self._kernel_args: KernelArgs | None = None
        self._scratch_fusion = self.fusion.spawn()
        self._scratch_occupancy = self.occupancy_layer.spawn()
        self._tiles = TileStore(self._blank_tile(), self.tile_size)
        self.fusion.reset((1, 1))
        self.occupancy_layer.reset((1, 1))

    def _blank_tile(self) -> dict[str, NDArray[Any]]:
        """The fresh state of one tile, by ``fusion/<name>`` / ``occupancy/<name>``."""
        t = self.tile_size
        fusion = self.fusion.spawn()
        fusion.reset((t, t))
        occ = self.occupancy_layer.spawn()
        occ.reset((t, t))
        out = {f"fusion/{k}": np.asarray(v) for k, v in fusion.state().items()}
        out.update({f"occupancy/{k}": np.asarray(v) for k, v in occ.state().items()})
        return out

    # ----------------------------------------------------------------------- properties
    @property
    def size(self) -> int | None:
        """G of the view frame, or None for a map without one."""
        return self._size

    @property
    def frame(self) -> GridFrame:
        """The :class:`GridFrame` of ``window=None`` reads: the view frame of a sized map,
        else the bounding box of the allocated tiles (it grows with the map)."""
        if self._view_frame is not None:
            return self._view_frame
        return self.frame_of(self.extent())

    @property
    def shape(self) -> tuple[int, int]:
        return self.frame.shape

    def extent(self) -> Window:
        """Lattice window of ``window=None`` reads: the view frame's cells for a sized map,
        else the bounding box of the allocated tiles (the tile at the anchor when empty)."""
        if self._size is not None:
            return Window(0, self._size, 0, self._size)
        return self.content_extent()

    def content_extent(self) -> Window:
        """Lattice bounding box of the allocated tiles (past a view frame too); the tile at
        the anchor when nothing was integrated."""
        ext = self._tiles.extent()
        return Window(0, self.tile_size, 0, self.tile_size) if ext is None else ext

    @property
    def num_tiles(self) -> int:
        """Tiles allocated so far."""
        return len(self._tiles)

    @property
    def nbytes(self) -> int:
        """Bytes of map state in the allocated tiles (keyframes aside: ``keyframes.nbytes``)."""
        return self._tiles.nbytes

    def reset(self) -> None:
        """Forget all evidence, tiles and keyframes."""
        self._tiles = self._tiles.clone_empty()
        self.keyframes.clear()
        self.num_integrated = 0

    # --------------------------------------------------------------------------- update
    def check_pose(self, pose: ArrayLike) -> NDArray[np.float64]:
        """``pose`` as a ``(3,)`` float64 ``(x, y, θ)``.

        Raises:
            MapError: malformed, not finite, or farther than :data:`MAX_EXTENT_M` from the
                map's anchor in x or y.
        """
        p = validate_pose(pose)
        dx, dy = p[0] - self.lattice.x0, p[1] - self.lattice.y0
        if max(abs(dx), abs(dy)) > MAX_EXTENT_M:
            raise MapError(
                f"pose {tuple(float(v) for v in p)} is beyond the {MAX_EXTENT_M:g} m sanity "
                "bound of the map"
            )
        return p

    def _geometry(self, pose: NDArray[np.float64]) -> WarpGeometry:
        return warp_geometry(
            pose, self.lattice, self.ego_size, self.resolution, self.fusion.margin, False
        )

    def window_for(self, pose: ArrayLike) -> Window:
        """The window (lattice cells) :meth:`integrate` would touch for ``pose``."""
        return self._geometry(self.check_pose(pose)).window

    def integrate(
        self, ego_map: NDArray[np.float32], pose: ArrayLike, keyframe_id: int | None = None
    ) -> IntegrationResult:
        """Fuse one egocentric map observed at ``pose``; only the window under it changes.

        Args:
            ego_map: ``(2 + C, L, L)`` float32: occupancy probability, explored probability,
                C region probabilities summing to one (±:data:`PROB_SUM_TOL`) where
                explored > 0. Agent in cell ``(L - 1, L // 2)`` facing up, 5 cm cells.
            pose: ``(x, y, θ)`` of the agent in the world frame (metres, radians), within
                :data:`MAX_EXTENT_M` of the anchor.
            keyframe_id: id of the pose (e.g. the pose-graph node); stored with the ego map
                when ``keep_keyframes`` (default: one more than the largest stored id);
                ignored otherwise.

        Returns:
            The window touched (lattice cells) and the keyframe id stored (None without
            keyframes).

        Raises:
            MapError: bad shapes/dtypes, NaN/inf, probabilities out of range or not summing to
                one, a label-count mismatch, a duplicate keyframe id, or a pose that is not
                finite or beyond the sanity bound. The map is unchanged when it raises.
        """
        fast = self.backend is Backend.NUMBA and supports(self.fusion, self.occupancy_layer)
        # numba path without keyframes: one compiled pass builds the warp's input and screens
        # the values; the numpy validator runs (and names the problem) only if it flags any.
        preloaded = fast and not self.keep_keyframes
        if preloaded:
            ego = check_ego_layout(ego_map, self.num_classes, self.ego_size)
            if self._stepper.load(ego, PROB_SUM_TOL):
                validate_ego_map(ego, self.num_classes, self.ego_size, PROB_SUM_TOL)
        else:
            ego = validate_ego_map(ego_map, self.num_classes, self.ego_size, PROB_SUM_TOL)
        p = self.check_pose(pose)
        kid: int | None = None
        if self.keep_keyframes:
            kid = self.keyframes.next_id() if keyframe_id is None else keyframe_id
            kid = self.keyframes.check_new_id(kid)
        geometry = self._geometry(p)
        # ---- state changes start here (every check above passed) ----
        frame: Keyframe | None = None
        if kid is not None:
            stored = quantize(ego)
            frame = compress(kid, stored, p)
            ego = stored.astype(np.float32)
        self._fuse(self._tiles, p, geometry, ego, loaded=preloaded)
        if frame is not None:
            self.keyframes.add(frame)
        self.num_integrated += 1
        return IntegrationResult(geometry.window, kid)

    def _fuse(
        self,
        tiles: TileStore,
        pose: NDArray[np.float64],
        geometry: WarpGeometry,
        ego: F32,
        *,
        loaded: bool = False,
        only: set[tuple[int, int]] | None = None,
    ) -> None:
        """Fuse a validated ego map at ``pose`` into ``tiles`` under the window (only into
        the tiles in ``only`` when given; other cells are left unchanged). A tile is
        allocated when some cell of it gets a visibility weight > 0 (a tile with none would
        stay bit for bit fresh under every built-in strategy), so the tiles follow what was
        seen rather than the window's bounding box."""
        window = geometry.window
        t = self.tile_size
        origin = ((window.r0 // t) * t, (window.c0 // t) * t)
        if self.backend is Backend.NUMBA and supports(self.fusion, self.occupancy_layer):
            if not loaded:
                self._stepper.load(ego, 0.0)
            lut = tiles.lut(window, only, MISSING)
            flags = np.zeros(lut.shape, dtype=np.uint8)
            if self._kernel_args is None:
                self._kernel_args = kernel_args(self.occupancy_layer, self.fusion)
            args = (self.tile_size, self._kernel_args)
            self._stepper.run(geometry, tiles.pools, lut, flags, origin, *args)
            if flags.any():
                # New tiles: allocate them and run the step on them alone.
                new = {
                    (origin[0] // t + int(a), origin[1] // t + int(b))
                    for a, b in np.argwhere(flags)
                }
                tiles.allocate(sorted(new))
                lut = tiles.lut(window, new)
                self._stepper.run(geometry, tiles.pools, lut, flags, origin, *args)
            return
        # The numpy reference path: the strategies' own update on a dense copy of the window.
        warp = compute_warp(
            pose, self.lattice, self.ego_size, self.resolution, self.fusion.margin, False
        )
        evidence = warp.apply(ego)
        fusion, occupancy = self._scratch_fusion, self._scratch_occupancy
        if getattr(fusion, "zero_weight_noop", False) and fusion.margin == 0:
            tiles.allocate(tiles.keys_written(window, evidence.weight, only))
        else:  # the update may reach cells of weight 0: every tile under the window
            keys = tiles.keys_over(window)
            tiles.allocate([k for k in keys if only is None or k in only])
        arrays = tiles.gather(window)
        h, w = window.shape
        fusion, occupancy = self._bind(arrays, (h, w))
        local = Window(0, h, 0, w)
        occupancy.integrate(local, evidence)
        target = local
        if getattr(fusion, "zero_weight_noop", False) and fusion.margin == 0:
            # Cells with weight 0 would not change: fuse only their bounding box (often half
            # of a rotated window; bit-identical result).
            evidence, target = crop_evidence(evidence, local)
        fusion.integrate(target, evidence, validate=False)
        if not isinstance(fusion, BaseFusion):
            arrays.update({f"fusion/{k}": np.asarray(v) for k, v in fusion.state().items()})
        tiles.scatter(window, arrays, only)

    def rebuild(self, poses: Mapping[int, ArrayLike] | ArrayLike) -> None:
        """Recompute the map from the stored keyframes at corrected poses.

        Args:
            poses: either ``{keyframe_id: (x, y, θ)}`` covering every stored id (extra ids are
                ignored), or an ``(N, 3)`` array whose row ``k`` is the pose of id ``k``
                (e.g. all pose-graph nodes; every stored id must be ``< N``).

        Only the tiles under the old or new window of a keyframe whose pose changed are
        rebuilt, from the keyframes (in their original order) whose new window touches them;
        the result equals integrating the same ego maps step by step at these poses (tiles no
        window touches any more are dropped). The stored poses are updated.

        Raises:
            MapError: no keyframes kept, a missing id, or a bad pose; the map is unchanged.
        """
        if not self.keep_keyframes:
            raise MapError("rebuild needs keep_keyframes=True")
        ids = self.keyframes.ids
        new_poses: dict[int, NDArray[np.float64]] = {}
        if isinstance(poses, Mapping):
            for kid in ids:
                if kid not in poses:
                    raise MapError(f"rebuild poses lack keyframe id {kid}")
                new_poses[kid] = self.check_pose(poses[kid])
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
                new_poses[kid] = self.check_pose(arr[kid])
        frames = list(self.keyframes)
        geometries = {f.id: self._geometry(new_poses[f.id]) for f in frames}
        keys_of = {f.id: set(self._tiles.keys_over(geometries[f.id].window)) for f in frames}
        dirty: set[tuple[int, int]] = set()
        for f in frames:
            if not np.array_equal(f.pose, new_poses[f.id]):
                dirty |= keys_of[f.id]
                dirty |= set(self._tiles.keys_over(self._geometry(f.pose).window))
        # The new tiles are built beside the old ones and swapped in at the end. A tile no
        # moved pose touches, then or now, got its state from unmoved keyframes only.
        # Room for as many tiles as now (a rebuild moves tiles, it rarely adds many).
        tiles = self._tiles.clone_empty(len(self._tiles) + 1 + len(dirty))
        keep = sorted(k for k in self._tiles.slots if k not in dirty)
        tiles.allocate(keep)
        src = np.array([self._tiles.slots[k] for k in keep], dtype=np.int64)
        dst = np.array([tiles.slots[k] for k in keep], dtype=np.int64)
        for name, pool in tiles.pools.items():
            pool[dst] = self._tiles.pools[name][src]
        for f in frames:
            if dirty & keys_of[f.id]:
                ego = f.restore(np.float32)
                self._fuse(tiles, new_poses[f.id], geometries[f.id], ego, only=dirty)
        self._tiles = tiles
        self.keyframes.set_poses(new_poses)
        log.debug("rebuilt %d tiles from %d keyframes", len(dirty), len(ids))

    # ------------------------------------------------------------------------------ I/O
    def state_arrays(self) -> dict[str, NDArray[Any]]:
        """The sparse state: ``tiles/keys (N, 2)`` int64 tile coordinates (sorted) and every
        state array of those tiles, ``fusion/<name> (N, ..., T, T)`` and
        ``occupancy/<name> (N, T, T)`` (copies). Dense arrays over a window:
        :meth:`state_over`."""
        return self._tiles.to_arrays()

    def load_state_arrays(self, arrays: Mapping[str, NDArray[Any]]) -> None:
        """Replace the tiles by ``arrays`` as returned by :meth:`state_arrays`.

        Raises:
            MapError: missing or extra names, wrong shapes/dtypes, duplicate keys, NaN/inf;
                the map is unchanged then.
        """
        if "tiles/keys" not in arrays:
            raise MapError("state arrays lack tiles/keys")
        tiles = self._tiles.clone_empty()
        tiles.load_arrays(
            np.asarray(arrays["tiles/keys"]),
            {k: np.asarray(v) for k, v in arrays.items() if k != "tiles/keys"},
        )
        self._tiles = tiles

    def save(self, path: str | os.PathLike[str], compress: bool = True) -> None:
        """Write the map to one versioned ``.npz`` file atomically (the format is
        :mod:`semreg.maps.map_file`'s)."""
        meta: dict[str, Any] = {
            "size": self.size,
            "resolution": self.resolution,
            "center": list(self.center),
            "anchor": [self.lattice.x0, self.lattice.y0],
            "tile_size": self.tile_size,
            "labels": list(self.labels),
            "num_classes": self.num_classes,
            "ego_size": self.ego_size,
            "explored_threshold": self.explored_threshold,
            "fusion": {"name": self.fusion.name, "params": self.fusion.params()},
            "occupancy": self.occupancy_layer.params(),
            "keep_keyframes": self.keep_keyframes,
            "num_integrated": self.num_integrated,
        }
        keyframes = self.keyframes.to_arrays() if self.keep_keyframes else None
        write_map_file(path, meta, self.labels, self.state_arrays(), keyframes, compress)

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], expected_labels: Sequence[str] | None = LABELS
    ) -> GlobalRegionMap:
        """Read a map written by :meth:`save` (or a dense file of the previous format).

        Args:
            path: the ``.npz`` file.
            expected_labels: the label set the caller works with (default semreg's); a file
                with another set is refused. None accepts the file's labels.

        Raises:
            FormatError: unreadable/corrupt file, another format or version, another label
                set, or inconsistent contents.
        """
        f = read_map_file(path, expected_labels)
        p, meta, labels = f.path, f.meta, f.labels
        try:
            fusion_params = dict(meta["fusion"]["params"])
            occ_params = dict(meta["occupancy"])
            mode = occ_params.pop("mode")
            size = meta["size"]
            gmap = cls(
                size=None if size is None else int(size),
                resolution=float(meta["resolution"]),
                num_classes=int(meta["num_classes"]),
                fusion=str(meta["fusion"]["name"]),
                center=(float(meta["center"][0]), float(meta["center"][1])),
                occupancy=mode,
                keep_keyframes=bool(meta["keep_keyframes"]),
                ego_size=int(meta["ego_size"]),
                explored_threshold=float(meta["explored_threshold"]),
                fusion_params=fusion_params,
                occupancy_params=occ_params,
                labels=labels,
                tile_size=int(meta["tile_size"]) if "tile_size" in meta else None,
            )
            anchor = meta["anchor"] if f.version == FORMAT_VERSION else meta["origin"]
            if [gmap.lattice.x0, gmap.lattice.y0] != list(anchor):
                raise FormatError(f"{p}: lattice anchor {anchor} disagrees with size/centre")
            if f.version == FORMAT_VERSION:
                gmap.load_state_arrays(f.state())
            else:
                _load_dense(gmap, f.files)
            if gmap.keep_keyframes:
                kf = f.keyframes()
                if f.version == FORMAT_VERSION:
                    gmap.keyframes = KeyframeStore.from_arrays(kf)
                else:
                    gmap.keyframes = KeyframeStore.from_dense(
                        kf["ids"], kf["ego_maps"], kf["poses"]
                    )
            gmap.num_integrated = int(meta["num_integrated"])
        except FormatError:
            raise
        except (KeyError, TypeError, ValueError, SemregError) as exc:
            raise FormatError(f"{p}: inconsistent map file: {exc}") from exc
        except Exception as exc:  # the schema was checked: anything left is a corrupt file too
            raise FormatError(f"{p}: inconsistent map file: {type(exc).__name__}: {exc}") from exc
        return gmap


def _load_dense(gmap: GlobalRegionMap, files: dict[str, NDArray[Any]]) -> None:
    """Cut the dense ``(..., G, G)`` state of a version-1 file into tiles."""
    dense = {k.replace("__", "/", 1): v for k, v in files.items() if _is_state(k)}
    blank = gmap._tiles.blank
    if set(dense) != set(blank):
        raise FormatError(f"dense state holds {sorted(dense)}, expected {sorted(blank)}")
    g = gmap.size
    assert g is not None
    for key, arr in dense.items():
        if arr.shape != (*blank[key].shape[:-2], g, g) or arr.dtype != blank[key].dtype:
            raise FormatError(f"dense state {key} {arr.dtype}{arr.shape} does not match the map")
        if not np.all(np.isfinite(arr)):
            raise FormatError(f"dense state {key} holds NaN or inf")
    t = gmap.tile_size
    window = Window(0, g, 0, g)
    keys: list[tuple[int, int]] = []
    for tile_key in gmap._tiles.keys_over(window):
        i, j = tile_key
        rs = slice(i * t, min((i + 1) * t, g))
        cs = slice(j * t, min((j + 1) * t, g))
        h, w = rs.stop - rs.start, cs.stop - cs.start
        # A tile that holds only fresh state stays unallocated (reads give the same).
        if any(np.any(a[..., rs, cs] != blank[k][..., :h, :w]) for k, a in dense.items()):
            keys.append(tile_key)
    gmap._tiles.allocate(keys)
    gmap._tiles.scatter(window, dense, set(keys))


__all__ = ["MAX_EXTENT_M", "GlobalRegionMap", "IntegrationResult", "default_labels"]
