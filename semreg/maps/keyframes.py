"""Keyframe store: egocentric maps kept compactly with the ids of their poses, for re-fusion.

Only the explored cells of an ego map carry evidence (the warp weights every channel by the
explored probability, so an unexplored cell contributes exactly zero), so a keyframe keeps
those cells only: a bit mask of the ``L x L`` cells with explored > 0 and their ``2 + C``
channel values in float16. When many cells share one value vector (the projection mappers
paint one distribution per frame, occupancy and explored are mostly 0 or 1), the values are
stored once in a palette with a per-cell index; otherwise per cell. Either way the float16
ego map, with zeros in the unexplored cells, is restored bit for bit, and the map fuses that
restored ego map, so a rebuild reproduces step-by-step integration exactly.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import MapError

#: Storage dtype of keyframe values (a dense float16 ego map is 326 kB at C = 14, L = 101).
KEYFRAME_DTYPE = np.float16


@dataclass(frozen=True)
class Keyframe:
    """One stored observation, compact.

    Attributes:
        id: keyframe id (e.g. the pose-graph node).
        pose: ``(3,)`` world ``(x, y, θ)`` it was fused at.
        shape: ``(2 + C, L, L)`` of the ego map.
        mask: packed bits (``numpy.packbits``) of the ``L x L`` cells with explored > 0.
        values: ``(U, 2 + C)`` float16: the palette (with ``index``) or one row per explored
            cell in row-major order (``index`` None).
        index: ``(n,)`` uint8/uint16 palette row of each explored cell, or None.
    """

    id: int
    pose: NDArray[np.float64]
    shape: tuple[int, int, int]
    mask: NDArray[np.uint8]
    values: NDArray[np.float16]
    index: NDArray[np.unsignedinteger] | None

    @property
    def ego_map(self) -> NDArray[np.float16]:
        """The ``(2 + C, L, L)`` float16 ego map (zeros in the unexplored cells)."""
        return self.restore(KEYFRAME_DTYPE)

    def restore(self, dtype: type[np.floating[Any]] = np.float32) -> NDArray[Any]:
        """The ``(2 + C, L, L)`` ego map in ``dtype`` (float16 → float32 is exact)."""
        k, size, _ = self.shape
        seen = np.unpackbits(self.mask, count=size * size).view(bool)
        # One gather from a table whose row 0 is zeros: cell -> row + 1, unexplored -> 0.
        table = np.zeros((k, self.values.shape[0] + 1), dtype=dtype)
        table[:, 1:] = self.values.T
        rows = np.zeros(size * size, dtype=np.intp)
        if self.index is None:
            rows[seen] = np.arange(1, self.values.shape[0] + 1)
        else:
            rows[seen] = self.index.astype(np.intp) + 1
        return table.take(rows, axis=1).reshape(k, size, size)

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays of this keyframe."""
        extra = 0 if self.index is None else self.index.nbytes
        return int(self.mask.nbytes + self.values.nbytes + extra + self.pose.nbytes)


#: Largest keyframe id: ids are stored as int64 in map files.
MAX_KEYFRAME_ID = 2**63 - 1


def quantize(ego_map: NDArray[np.float32]) -> NDArray[np.float16]:
    """Round an ego map to the keyframe dtype and zero its unexplored cells (what a rebuild
    will see; the zeroed cells carry no weight in the warp either way)."""
    q = ego_map.astype(KEYFRAME_DTYPE)
    q[:, q[1] == 0] = 0
    return q


def compress(keyframe_id: int, ego_map: NDArray[np.float16], pose: NDArray[np.float64]) -> Keyframe:
    """The compact :class:`Keyframe` of a quantised ``(2 + C, L, L)`` float16 ego map."""
    k, size, _ = ego_map.shape
    seen = (ego_map[1] != 0).ravel()
    rows = np.ascontiguousarray(ego_map.reshape(k, -1)[:, seen].T)  # (n, K)
    index: NDArray[np.unsignedinteger] | None = None
    values = rows
    if rows.shape[0] > 1:
        # Rows as opaque byte strings: unique by bits, NaN-safe and sign-of-zero exact.
        keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * k))).ravel()
        uniq, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        n, u = rows.shape[0], uniq.shape[0]
        idx_dtype = np.uint8 if u <= 256 else np.uint16
        palette_bytes = u * k * 2 + n * np.dtype(idx_dtype).itemsize
        if u <= 65536 and palette_bytes < rows.nbytes:
            values = np.ascontiguousarray(rows[first])
            index = inverse.reshape(-1).astype(idx_dtype)
    return Keyframe(
        int(keyframe_id),
        np.array(pose, np.float64),
        (int(k), int(size), int(size)),
        np.packbits(seen),
        values,
        index,
    )


class KeyframeStore:
    """Insertion-ordered ``id → Keyframe``; ids are non-negative ints, unique."""

    def __init__(self) -> None:
        self._frames: dict[int, Keyframe] = {}

    def __len__(self) -> int:
        return len(self._frames)

    def __contains__(self, keyframe_id: object) -> bool:
        return keyframe_id in self._frames

    def __iter__(self) -> Iterator[Keyframe]:
        return iter(list(self._frames.values()))

    @property
    def ids(self) -> list[int]:
        """Keyframe ids in insertion (= fusion) order."""
        return list(self._frames)

    @property
    def nbytes(self) -> int:
        """Bytes held by all stored keyframes."""
        return sum(f.nbytes for f in self._frames.values())

    def next_id(self) -> int:
        """The id an unnamed keyframe gets: one more than the largest so far (0 if empty)."""
        return max(self._frames, default=-1) + 1

    def check_new_id(self, keyframe_id: object) -> int:
        """Validate a new id (non-negative int, unused) and return it."""
        if isinstance(keyframe_id, bool) or not isinstance(keyframe_id, int | np.integer):
            raise MapError(f"keyframe_id must be an int, got {keyframe_id!r}")
        kid = int(keyframe_id)
        # ids are saved as int64: a larger one would make the map unsavable later
        if not 0 <= kid <= MAX_KEYFRAME_ID:
            raise MapError(f"keyframe_id must be in [0, {MAX_KEYFRAME_ID}], got {kid}")
        if kid in self._frames:
            raise MapError(f"keyframe id {kid} is already stored")
        return kid

    def add(self, frame: Keyframe) -> None:
        """Store a compressed keyframe (no validation: the map validated it)."""
        self._frames[frame.id] = frame

    def get(self, keyframe_id: int) -> Keyframe:
        if keyframe_id not in self._frames:
            raise MapError(f"no keyframe with id {keyframe_id}")
        return self._frames[keyframe_id]

    def set_poses(self, poses: dict[int, NDArray[np.float64]]) -> None:
        """Replace the stored poses (ids must be stored)."""
        for kid, pose in poses.items():
            f = self._frames[kid]
            self._frames[kid] = Keyframe(
                kid, np.array(pose, np.float64), f.shape, f.mask, f.values, f.index
            )

    def clear(self) -> None:
        self._frames.clear()

    def to_arrays(self) -> dict[str, NDArray[np.generic]]:
        """Flat arrays of the compact form: ``ids (N,)``, ``poses (N, 3)``, ``shape (3,)``,
        ``masks (N, B)`` uint8, ``values`` ``(ΣU, K)`` float16 with ``value_offsets (N + 1,)``,
        ``index`` ``(Σn,)`` uint16 with ``index_offsets (N + 1,)`` (-1 row start: no index)."""
        frames = list(self._frames.values())
        k = frames[0].shape[0] if frames else 0
        size = frames[0].shape[1] if frames else 0
        v_off = np.zeros(len(frames) + 1, np.int64)
        i_off = np.zeros(len(frames) + 1, np.int64)
        has_index = np.zeros(len(frames), bool)
        for n, f in enumerate(frames):
            v_off[n + 1] = v_off[n] + f.values.shape[0]
            i_off[n + 1] = i_off[n] + (0 if f.index is None else f.index.size)
            has_index[n] = f.index is not None
        return {
            "ids": np.array([f.id for f in frames], np.int64),
            "poses": np.stack([f.pose for f in frames]) if frames else np.zeros((0, 3)),
            "shape": np.array([k, size, size], np.int64),
            "masks": (np.stack([f.mask for f in frames]) if frames else np.zeros((0, 0), np.uint8)),
            "values": (
                np.concatenate([f.values for f in frames])
                if frames
                else np.zeros((0, 0), KEYFRAME_DTYPE)
            ),
            "value_offsets": v_off,
            "index": np.concatenate(
                [np.zeros(0, np.uint16)]
                + [f.index.astype(np.uint16) for f in frames if f.index is not None]
            ),
            "index_offsets": i_off,
            "has_index": has_index,
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, NDArray[np.generic]]) -> KeyframeStore:
        """Inverse of :meth:`to_arrays` (validates shapes, dtypes and unique ids)."""
        store = cls()
        try:
            ids, poses, masks = arrays["ids"], arrays["poses"], arrays["masks"]
            values, v_off = arrays["values"], arrays["value_offsets"]
            index, i_off, has_index = arrays["index"], arrays["index_offsets"], arrays["has_index"]
            k, size, _ = (int(v) for v in arrays["shape"])
        except (KeyError, ValueError, TypeError) as exc:
            raise MapError(f"keyframe arrays are incomplete: {exc}") from exc
        n = len(ids)
        if (
            poses.shape != (n, 3)
            or len(masks) != n
            or v_off.shape != (n + 1,)
            or i_off.shape != (n + 1,)
            or has_index.shape != (n,)
            or (n and values.dtype != KEYFRAME_DTYPE)
        ):
            raise MapError("keyframe arrays are inconsistent")
        if len(set(int(i) for i in ids)) != n:
            raise MapError("keyframe ids are not unique")
        if n and (ids.dtype.kind not in "iu" or int(ids.min()) < 0):
            raise MapError("keyframe ids must be non-negative integers")
        if n and (poses.dtype.kind != "f" or not np.all(np.isfinite(poses))):
            raise MapError("keyframe poses must be finite floats")
        for m in range(n):
            vals = np.array(values[v_off[m] : v_off[m + 1]])
            idx = np.array(index[i_off[m] : i_off[m + 1]]) if has_index[m] else None
            if idx is not None and vals.shape[0] <= 256:
                idx = idx.astype(np.uint8)
            frame = Keyframe(
                int(ids[m]), np.array(poses[m], np.float64), (k, size, size),
                np.array(masks[m], np.uint8), vals, idx,
            )  # fmt: skip
            seen = int(np.unpackbits(frame.mask, count=size * size).sum())
            rows = seen if idx is None else idx.size
            if rows != seen or (idx is not None and idx.size and int(idx.max()) >= len(vals)):
                raise MapError(f"keyframe {frame.id}: values do not match its mask")
            store.add(frame)
        return store

    @classmethod
    def from_dense(
        cls, ids: NDArray[np.generic], ego_maps: NDArray[np.generic], poses: NDArray[np.generic]
    ) -> KeyframeStore:
        """A store from dense ``ego_maps (N, K, L, L)`` float16 (the previous map format)."""
        n = len(ids)
        if ego_maps.dtype != KEYFRAME_DTYPE or len(ego_maps) != n or poses.shape != (n, 3):
            raise MapError("keyframe arrays are inconsistent")
        if len(set(int(i) for i in ids)) != n:
            raise MapError("keyframe ids are not unique")
        store = cls()
        for kid, ego, pose in zip(ids, ego_maps, poses, strict=True):
            q = np.array(ego)
            q[:, q[1] == 0] = 0
            store.add(compress(int(kid), q, np.array(pose, np.float64)))
        return store
