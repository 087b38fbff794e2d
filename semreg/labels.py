"""The 14 region labels, their ids, colours and the Matterport3D category table.

Ids are the positions in :data:`LABELS` (the seed's filtered label set, alphabetical) and are
stable: checkpoints, datasets and map files store the label tuple and refuse a mismatch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from semreg.errors import LabelError

LABELS: tuple[str, ...] = (
    "bathroom",
    "bedroom",
    "closet",
    "dining room",
    "garage",
    "gym",
    "hallway",
    "kitchen",
    "library",
    "living room",
    "office",
    "other room",
    "outdoor",
    "stairs",
)
NUM_CLASSES: int = len(LABELS)
#: Id used in label grids for cells outside every region (outside the house, walls).
NO_LABEL: int = -1

LABEL_TO_ID: dict[str, int] = {name: i for i, name in enumerate(LABELS)}

#: Display colours (RGB uint8), chosen to stay distinguishable side by side.
LABEL_COLORS: NDArray[np.uint8] = np.array(
    [
        [31, 119, 180],  # bathroom
        [255, 127, 14],  # bedroom
        [140, 86, 75],  # closet
        [214, 39, 40],  # dining room
        [127, 127, 127],  # garage
        [188, 189, 34],  # gym
        [23, 190, 207],  # hallway
        [44, 160, 44],  # kitchen
        [148, 103, 189],  # library
        [255, 187, 120],  # living room
        [227, 119, 194],  # office
        [199, 199, 199],  # other room
        [152, 223, 138],  # outdoor
        [66, 66, 150],  # stairs
    ],
    dtype=np.uint8,
)
#: Colour of cells with no label (outside the house or unexplored).
NO_LABEL_COLOR: NDArray[np.uint8] = np.array([255, 255, 255], dtype=np.uint8)

#: Matterport3D region category codes (house_segmentations ``.house`` files) and names.
MP3D_CATEGORY_NAMES: dict[str, str] = {
    "a": "bathroom",
    "b": "bedroom",
    "c": "closet",
    "d": "dining room",
    "e": "entryway/foyer/lobby",
    "f": "familyroom",
    "g": "garage",
    "h": "hallway",
    "i": "library",
    "j": "laundryroom/mudroom",
    "k": "kitchen",
    "l": "living room",
    "m": "meetingroom/conferenceroom",
    "n": "lounge",
    "o": "office",
    "p": "porch/terrace/deck/driveway",
    "r": "rec/game",
    "s": "stairs",
    "t": "toilet",
    "u": "utilityroom/toolroom",
    "v": "tv",
    "w": "workout/gym/exercise",
    "x": "outdoor",
    "y": "balcony",
    "z": "other room",
    "B": "bar",
    "C": "classroom",
    "D": "dining booth",
    "S": "spa/sauna",
    "Z": "junk",
    "-": "no label",
}

# Raw categories collapsed onto the 14. Categories absent here map to "other room", except the
# two that carry no region at all ("junk", "no label"), which are dropped (NO_LABEL).
_MP3D_TO_LABEL: dict[str, str] = {
    "bathroom": "bathroom",
    "toilet": "bathroom",
    "bedroom": "bedroom",
    "closet": "closet",
    "dining room": "dining room",
    "dining booth": "dining room",
    "garage": "garage",
    "workout/gym/exercise": "gym",
    "hallway": "hallway",
    "entryway/foyer/lobby": "hallway",
    "kitchen": "kitchen",
    "library": "library",
    "living room": "living room",
    "familyroom": "living room",
    "lounge": "living room",
    "tv": "living room",
    "office": "office",
    "porch/terrace/deck/driveway": "outdoor",
    "balcony": "outdoor",
    "outdoor": "outdoor",
    "stairs": "stairs",
}
_MP3D_DROPPED: frozenset[str] = frozenset({"junk", "no label"})


def label_id(name: str) -> int:
    """Return the stable integer id of a region label name (case-insensitive)."""
    key = name.strip().lower()
    if key not in LABEL_TO_ID:
        raise LabelError(f"unknown region label {name!r}; expected one of {LABELS}")
    return LABEL_TO_ID[key]


def label_name(idx: int) -> str:
    """Return the label name for an id in ``[0, NUM_CLASSES)``."""
    if not isinstance(idx, int | np.integer) or not 0 <= int(idx) < NUM_CLASSES:
        raise LabelError(f"label id must be an int in [0, {NUM_CLASSES}), got {idx!r}")
    return LABELS[int(idx)]


def mp3d_to_label(category: str) -> int:
    """Collapse a Matterport3D region category (code like ``"t"`` or name like ``"toilet"``).

    Returns the label id, or :data:`NO_LABEL` for the categories that carry no region
    ("junk", "no label"). Unknown codes/names raise :class:`LabelError`.
    """
    name = MP3D_CATEGORY_NAMES.get(category, category.strip().lower())
    if name in _MP3D_DROPPED:
        return NO_LABEL
    known = set(MP3D_CATEGORY_NAMES.values())
    if name not in known:
        raise LabelError(f"unknown Matterport3D region category {category!r}")
    return LABEL_TO_ID[_MP3D_TO_LABEL.get(name, "other room")]


def check_label_set(labels: Sequence[str], what: str = "label set") -> None:
    """Raise :class:`LabelError` unless ``labels`` equals :data:`LABELS` in order."""
    if tuple(labels) != LABELS:
        raise LabelError(f"{what} {tuple(labels)} does not match semreg's labels {LABELS}")


def colorize(label_grid: NDArray[np.integer]) -> NDArray[np.uint8]:
    """Map an (H, W) grid of label ids (``NO_LABEL`` allowed) to an (H, W, 3) RGB image."""
    grid = np.asarray(label_grid)
    if grid.ndim != 2:
        raise LabelError(f"label grid must be 2-D (H, W), got shape {grid.shape}")
    if grid.size and (grid.min() < NO_LABEL or grid.max() >= NUM_CLASSES):
        raise LabelError("label grid holds ids outside [-1, NUM_CLASSES)")
    palette = np.vstack([LABEL_COLORS, NO_LABEL_COLOR[None]])
    return palette[np.where(grid < 0, NUM_CLASSES, grid)]
