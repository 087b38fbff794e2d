"""Sparse tiled storage of the global map state on the shared lattice.

Global cells are addressed by integer lattice coordinates ``(R, C)`` (rows grow towards -y,
any sign). The lattice is cut into square tiles of ``T x T`` cells (:data:`TILE_SIZE`); tile
``(I, J)`` holds cells ``R in [I T, (I + 1) T)``, ``C in [J T, (J + 1) T)`` and is allocated on
first write. Unallocated cells read as the strategy's fresh state (unexplored).

Every state array of the fusion strategy and of the occupancy layer lives in one pool per
name, ``(capacity, *lead, T, T)``; a tile is a slot of the pools. Slot 0 is a blank tile that
is never written: reads of unallocated cells gather from it, so reads never allocate. One
pool per name (instead of one array per tile) lets the compiled kernel update every tile a
window touches in a single call.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import MapError
from semreg.maps.registration import Window

#: Cells per tile side for the default 101-cell ego map (8 m at 5 cm): ``tile_size_for(101)``.
#: A tile at least as wide as any window means a window touches at most 2 x 2 tiles, so the
#: fused step visits at most four tiles; the price is memory at the fringe of what was seen
#: (docs/results/maps.md, "Tile size", measures both).
TILE_SIZE = 160

#: Tile sides are rounded up to a multiple of this many cells.
_TILE_QUANTUM = 16


def max_window_side(ego_size: int, scale: float = 1.0, pad: int = 0) -> int:
    """An upper bound (lattice cells) on either side of the window an ``L``-cell ego map
    touches at any pose (:func:`~semreg.maps.registration.ego_support_window`).

    The bilinear support spans ``(L + 1) · scale`` cells per ego axis; rotated, its bounding
    box spans at most ``√2`` times that, and the window rounds outwards (one more cell) and is
    padded by ``pad`` on both sides. ``scale`` is ego resolution / global resolution.
    """
    span = (int(ego_size) + 1) * float(scale) * math.sqrt(2.0)
    return math.floor(span + 1e-6) + 2 + 2 * int(pad)


def tile_size_for(ego_size: int, scale: float = 1.0, pad: int = 0) -> int:
    """The smallest tile side (a multiple of 16 cells) at least :func:`max_window_side`: with
    it any window of that ego map overlaps at most two tiles per axis, four in all."""
    side = max_window_side(ego_size, scale, pad)
    return max(_TILE_QUANTUM, -(-side // _TILE_QUANTUM) * _TILE_QUANTUM)


#: Slot of the blank tile in every pool (read-only).
BLANK_SLOT = 0

# Pools grow by this factor; untouched capacity is never written, so the OS does not back it.
_GROWTH = 1.5


def tile_range(lo: int, hi: int, size: int) -> range:
    """Tile indices covering cells ``[lo, hi)`` along one axis (``hi > lo``)."""
    return range(lo // size, (hi - 1) // size + 1)


class TileStore:
    """Pools of tile state, keyed by tile coordinates ``(I, J)``.

    Args:
        blank: the fresh state of one tile by name, e.g. ``{"fusion/mean": (C, T, T),
            "fusion/weight": (T, T), "occupancy/explored": (T, T), ...}``; the last two axes
            are ``(T, T)``.
        tile_size: ``T``.
        capacity: slots to reserve up front (the blank tile included).
    """

    def __init__(
        self, blank: dict[str, NDArray[Any]], tile_size: int = TILE_SIZE, capacity: int = 4
    ) -> None:
        if isinstance(tile_size, bool) or not isinstance(tile_size, int) or tile_size < 4:
            raise MapError(f"tile_size must be an int >= 4, got {tile_size!r}")
        for key, arr in blank.items():
            if arr.shape[-2:] != (tile_size, tile_size):
                raise MapError(f"blank tile {key} has shape {arr.shape}, not (..., T, T)")
        self.tile_size = tile_size
        self.blank = {k: np.array(v, copy=True) for k, v in blank.items()}
        self.slots: dict[tuple[int, int], int] = {}
        self.pools: dict[str, NDArray[Any]] = {}
        self._reserve(max(int(capacity), 2))

    # ------------------------------------------------------------------------ allocation
    def _reserve(self, capacity: int) -> None:
        for key, blank in self.blank.items():
            old = self.pools.get(key)
            pool = np.empty((capacity, *blank.shape), dtype=blank.dtype)
            if old is None:
                pool[BLANK_SLOT] = blank
            else:
                pool[: old.shape[0]] = old
            self.pools[key] = pool

    @property
    def capacity(self) -> int:
        return int(next(iter(self.pools.values())).shape[0])

    def __len__(self) -> int:
        return len(self.slots)

    def allocate(self, keys: list[tuple[int, int]]) -> None:
        """Allocate the tiles ``keys`` that are not yet allocated (fresh state)."""
        new = [k for k in dict.fromkeys(keys) if k not in self.slots]
        if not new:
            return
        needed = len(self.slots) + 1 + len(new)
        if needed > self.capacity:
            self._reserve(max(needed, int(self.capacity * _GROWTH) + 1))
        for key in new:
            slot = len(self.slots) + 1
            for name, pool in self.pools.items():
                pool[slot] = self.blank[name]
            self.slots[key] = slot

    def keys_over(self, window: Window) -> list[tuple[int, int]]:
        """Every tile key a non-empty window overlaps (row-major)."""
        t = self.tile_size
        return [
            (i, j)
            for i in tile_range(window.r0, window.r1, t)
            for j in tile_range(window.c0, window.c1, t)
        ]

    def lut(
        self, window: Window, only: set[tuple[int, int]] | None = None, missing: int = -1
    ) -> NDArray[np.int64]:
        """``(n_i, n_j)`` slot of every tile over ``window``; ``missing`` for unallocated
        tiles, and -1 (skip) for tiles not in ``only`` when it is given."""
        t = self.tile_size
        rows = tile_range(window.r0, window.r1, t)
        cols = tile_range(window.c0, window.c1, t)
        out = np.full((len(rows), len(cols)), -1, dtype=np.int64)
        for a, i in enumerate(rows):
            for b, j in enumerate(cols):
                if only is not None and (i, j) not in only:
                    continue
                out[a, b] = self.slots.get((i, j), missing)
        return out

    def keys_written(
        self, window: Window, weight: NDArray[np.float32], only: set[tuple[int, int]] | None
    ) -> list[tuple[int, int]]:
        """Tiles over ``window`` (in ``only`` when given) holding a cell with ``weight > 0``
        (``weight`` window-shaped)."""
        t = self.tile_size
        out = []
        for _slot, (rs, cs), _local in self.pieces(window):
            key = ((window.r0 + rs.start) // t, (window.c0 + cs.start) // t)
            if (only is None or key in only) and bool((weight[rs, cs] > 0.0).any()):
                out.append(key)
        return out

    # ---------------------------------------------------------------------- block access
    def pieces(self, window: Window) -> Iterator[tuple[int, tuple[slice, slice], Window]]:
        """For every tile over ``window``: its slot (:data:`BLANK_SLOT` if unallocated), the
        ``(rows, cols)`` slices of the window-shaped array it covers, and the tile-local
        window."""
        t = self.tile_size
        for i in tile_range(window.r0, window.r1, t):
            ra, rb = max(window.r0, i * t), min(window.r1, (i + 1) * t)
            for j in tile_range(window.c0, window.c1, t):
                ca, cb = max(window.c0, j * t), min(window.c1, (j + 1) * t)
                slot = self.slots.get((i, j), BLANK_SLOT)
                out = (slice(ra - window.r0, rb - window.r0), slice(ca - window.c0, cb - window.c0))
                local = Window(ra - i * t, rb - i * t, ca - j * t, cb - j * t)
                yield slot, out, local

    def gather(self, window: Window, names: list[str] | None = None) -> dict[str, NDArray[Any]]:
        """Dense copies ``(*lead, h, w)`` of the state over a non-empty ``window``."""
        h, w = window.shape
        keys = list(self.pools) if names is None else names
        out = {k: np.empty((*self.blank[k].shape[:-2], h, w), self.blank[k].dtype) for k in keys}
        for slot, (rs, cs), local in self.pieces(window):
            lr, lc = local.slices
            for k in keys:
                out[k][..., rs, cs] = self.pools[k][slot, ..., lr, lc]
        return out

    def scatter(
        self,
        window: Window,
        arrays: dict[str, NDArray[Any]],
        only: set[tuple[int, int]] | None = None,
    ) -> None:
        """Write window-shaped ``arrays`` back into the allocated tiles over ``window`` (those
        in ``only`` when given); blank and unallocated tiles are never written."""
        t = self.tile_size
        for slot, (rs, cs), local in self.pieces(window):
            if slot == BLANK_SLOT:
                continue
            if only is not None:
                key = ((window.r0 + rs.start) // t, (window.c0 + cs.start) // t)
                if key not in only:
                    continue
            lr, lc = local.slices
            for k, arr in arrays.items():
                self.pools[k][slot, ..., lr, lc] = arr[..., rs, cs]

    def gather_points(self, rows: NDArray[np.int64], cols: NDArray[np.int64]) -> dict[str, Any]:
        """State at lattice cells ``rows, cols (N,)`` as ``(*lead, 1, N)`` arrays (a 1 x N
        block, so the strategies' block reads apply)."""
        t = self.tile_size
        ti, tj = rows // t, cols // t
        slots = np.full(rows.shape, BLANK_SLOT, dtype=np.int64)
        if rows.size and self.slots:
            pairs = np.stack([ti, tj], axis=1)
            uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
            lookup = np.array(
                [self.slots.get((int(a), int(b)), BLANK_SLOT) for a, b in uniq], dtype=np.int64
            )
            slots = lookup[inverse.reshape(-1)]
        lr, lc = rows - ti * t, cols - tj * t
        out: dict[str, Any] = {}
        for k, pool in self.pools.items():
            vals = pool[slots, ..., lr, lc]  # (N, *lead)
            out[k] = np.moveaxis(vals, 0, -1)[..., None, :].copy()
        return out

    # -------------------------------------------------------------------------- summaries
    def extent(self) -> Window | None:
        """Bounding box (lattice cells) of the allocated tiles; None when none is."""
        if not self.slots:
            return None
        keys = np.array(list(self.slots), dtype=np.int64)
        t = self.tile_size
        return Window(
            int(keys[:, 0].min()) * t,
            (int(keys[:, 0].max()) + 1) * t,
            int(keys[:, 1].min()) * t,
            (int(keys[:, 1].max()) + 1) * t,
        )

    @property
    def tile_nbytes(self) -> int:
        """Bytes of state per tile."""
        return int(sum(a.nbytes for a in self.blank.values()))

    @property
    def nbytes(self) -> int:
        """Bytes of state of the allocated tiles (the blank tile and spare capacity aside)."""
        return len(self.slots) * self.tile_nbytes

    def sorted_keys(self) -> list[tuple[int, int]]:
        return sorted(self.slots)

    def to_arrays(self) -> dict[str, NDArray[Any]]:
        """``keys (N, 2)`` int64 sorted, and every pool's allocated slots ``(N, ...)`` in that
        order (the sparse form saved in map files and compared by tests)."""
        keys = self.sorted_keys()
        idx = np.array([self.slots[k] for k in keys], dtype=np.int64)
        out: dict[str, NDArray[Any]] = {"tiles/keys": np.array(keys, np.int64).reshape(-1, 2)}
        for name, pool in self.pools.items():
            out[name] = pool[idx]
        return out

    def load_arrays(self, keys: NDArray[Any], arrays: dict[str, NDArray[Any]]) -> None:
        """Replace the tiles by ``keys (N, 2)`` with state ``arrays[name] (N, ...)``.

        Raises:
            MapError: missing or extra names, wrong shapes/dtypes, duplicate keys, NaN/inf.
        """
        k = np.asarray(keys)
        if k.ndim != 2 or k.shape[1] != 2 or not np.issubdtype(k.dtype, np.integer):
            raise MapError(f"tile keys must be (N, 2) integers, got {k.dtype}{k.shape}")
        n = k.shape[0]
        if set(arrays) != set(self.blank):
            raise MapError(f"tile state must hold {sorted(self.blank)}, got {sorted(arrays)}")
        for name, arr in arrays.items():
            expect = (n, *self.blank[name].shape)
            if arr.shape != expect or arr.dtype != self.blank[name].dtype:
                raise MapError(f"tile state {name} must be {self.blank[name].dtype}{expect}")
            if not np.all(np.isfinite(arr)):
                raise MapError(f"tile state {name} holds NaN or inf")
        pairs = [(int(a), int(b)) for a, b in k]
        if len(set(pairs)) != n:
            raise MapError("tile keys are not unique")
        self.slots = {}
        self.pools = {}
        self._reserve(n + 1)
        for slot, key in enumerate(pairs, start=1):
            self.slots[key] = slot
        for name, arr in arrays.items():
            self.pools[name][1 : n + 1] = arr

    def clone_empty(self, capacity: int = 4) -> TileStore:
        """A store with the same blank tile, no tiles, and room for ``capacity - 1``."""
        return TileStore(self.blank, self.tile_size, capacity)


__all__ = [
    "BLANK_SLOT",
    "TILE_SIZE",
    "TileStore",
    "max_window_side",
    "tile_range",
    "tile_size_for",
]
