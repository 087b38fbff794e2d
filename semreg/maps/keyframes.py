"""Keyframe store: egocentric maps kept (float16) with the ids of their poses, for re-fusion."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from semreg.errors import MapError

#: Storage dtype of keyframe ego maps (half the memory of float32: 326 kB at C = 14, L = 101).
KEYFRAME_DTYPE = np.float16


@dataclass(frozen=True)
class Keyframe:
    """One stored observation: ``ego_map (2 + C, L, L)`` float16 and the pose it was fused at."""

    id: int
    ego_map: NDArray[np.float16]
    pose: NDArray[np.float64]


def quantize(ego_map: NDArray[np.float32]) -> NDArray[np.float16]:
    """Round an ego map to the keyframe dtype (what a rebuild will see)."""
    return ego_map.astype(KEYFRAME_DTYPE)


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

    def next_id(self) -> int:
        """The id an unnamed keyframe gets: one more than the largest so far (0 if empty)."""
        return max(self._frames, default=-1) + 1

    def check_new_id(self, keyframe_id: object) -> int:
        """Validate a new id (non-negative int, unused) and return it."""
        if isinstance(keyframe_id, bool) or not isinstance(keyframe_id, int | np.integer):
            raise MapError(f"keyframe_id must be an int, got {keyframe_id!r}")
        kid = int(keyframe_id)
        if kid < 0:
            raise MapError(f"keyframe_id must be >= 0, got {kid}")
        if kid in self._frames:
            raise MapError(f"keyframe id {kid} is already stored")
        return kid

    def add(
        self, keyframe_id: int, ego_map: NDArray[np.float16], pose: NDArray[np.float64]
    ) -> None:
        """Store a quantised ego map (no validation: the map validated it)."""
        self._frames[keyframe_id] = Keyframe(keyframe_id, ego_map, np.array(pose, np.float64))

    def get(self, keyframe_id: int) -> Keyframe:
        if keyframe_id not in self._frames:
            raise MapError(f"no keyframe with id {keyframe_id}")
        return self._frames[keyframe_id]

    def set_poses(self, poses: dict[int, NDArray[np.float64]]) -> None:
        """Replace the stored poses (ids must be stored)."""
        for kid, pose in poses.items():
            frame = self._frames[kid]
            self._frames[kid] = Keyframe(kid, frame.ego_map, np.array(pose, np.float64))

    def clear(self) -> None:
        self._frames.clear()

    def to_arrays(self) -> dict[str, NDArray[np.generic]]:
        """``ids (N,)`` int64, ``ego_maps (N, K, L, L)`` float16, ``poses (N, 3)`` float64."""
        frames = list(self._frames.values())
        if not frames:
            return {
                "ids": np.zeros(0, np.int64),
                "ego_maps": np.zeros((0, 0, 0, 0), KEYFRAME_DTYPE),
                "poses": np.zeros((0, 3)),
            }
        return {
            "ids": np.array([f.id for f in frames], np.int64),
            "ego_maps": np.stack([f.ego_map for f in frames]),
            "poses": np.stack([f.pose for f in frames]),
        }

    @classmethod
    def from_arrays(
        cls, ids: NDArray[np.generic], ego_maps: NDArray[np.generic], poses: NDArray[np.generic]
    ) -> KeyframeStore:
        """Inverse of :meth:`to_arrays` (validates shapes, dtypes and unique ids)."""
        store = cls()
        n = len(ids)
        if ego_maps.dtype != KEYFRAME_DTYPE or len(ego_maps) != n or poses.shape != (n, 3):
            raise MapError("keyframe arrays are inconsistent")
        if len(set(int(i) for i in ids)) != n:
            raise MapError("keyframe ids are not unique")
        for kid, ego, pose in zip(ids, ego_maps, poses, strict=True):
            store.add(int(kid), np.array(ego), np.array(pose, np.float64))
        return store
