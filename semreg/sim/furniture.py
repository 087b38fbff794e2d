"""Furniture vocabulary, per-room-type furniture lists and placement.

Every object is a set of axis-aligned boxes ("parts") built in a local frame: ``u`` along the
wall it stands against (``0..w``), ``v`` away from that wall (``0..d``), ``z`` up from the
floor. Placement turns the local frame into world metres for one of the four walls (or the
room centre) and keeps objects inside their room, apart from each other and out of the
keep-out zones in front of doors.

The furniture lists overlap on purpose (desks in bedrooms, fridges in garages, shelves
anywhere); the ambiguity knob replaces each slot's category with a random one from the whole
vocabulary with probability ``a``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# (u0, v0, z0, u1, v1, z1, material slot)
Part = tuple[float, float, float, float, float, float, int]
Builder = Callable[[float, float, float, np.random.Generator], list[Part]]


@dataclass(frozen=True)
class Kind:
    """A furniture category: size ranges (metres), placement mode and material families."""

    name: str
    width: tuple[float, float]
    depth: tuple[float, float]
    height: tuple[float, float]
    placement: str  # "wall" | "center"
    families: tuple[str, ...]
    build: Builder


def _solid(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [(0.0, 0.0, 0.0, w, d, h, 0)]


def _raised(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    # cabinet on a plinth with a top of the second material
    return [(0.0, 0.0, 0.0, w, d, h - 0.04, 0), (0.0, 0.0, h - 0.04, w, d, h, 1)]


def _table(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    t, leg = 0.04, 0.06
    parts: list[Part] = [(0.0, 0.0, h - t, w, d, h, 0)]
    for u, v in ((0, 0), (w - leg, 0), (0, d - leg), (w - leg, d - leg)):
        parts.append((u, v, 0.0, u + leg, v + leg, h - t, 1))
    return parts


def _desk(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    t = 0.04
    return [
        (0.0, 0.0, h - t, w, d, h, 0),
        (0.0, 0.0, 0.0, 0.05, d, h - t, 1),
        (w - 0.45, 0.0, 0.0, w, d, h - t, 1),
    ]


def _bed(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [
        (0.0, 0.0, 0.0, w, d, 0.3, 0),
        (0.0, 0.05, 0.3, w, d, h, 1),
        (0.0, 0.0, 0.0, w, 0.06, h + rng.uniform(0.3, 0.6), 0),
        (0.1, 0.1, h, w - 0.1, 0.45, h + 0.12, 2),
    ]


def _sofa(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    arm = 0.18
    return [
        (0.0, 0.0, 0.0, w, d, 0.42, 0),
        (0.0, 0.0, 0.42, w, 0.22, h, 0),
        (0.0, 0.22, 0.42, arm, d, 0.62, 0),
        (w - arm, 0.22, 0.42, w, d, 0.62, 0),
        (arm, 0.22, 0.42, w - arm, d, 0.5, 1),
    ]


def _chair(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [(0.0, 0.0, 0.0, w, d, 0.46, 0), (0.0, 0.0, 0.46, w, 0.06, h, 0)]


def _toilet(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [(0.0, 0.0, 0.0, w, 0.2, h, 0), (0.04, 0.2, 0.0, w - 0.04, d, 0.42, 0)]


def _tub(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    r = 0.07
    return [
        (0.0, 0.0, 0.0, w, d, 0.12, 0),
        (0.0, 0.0, 0.12, w, r, h, 0),
        (0.0, d - r, 0.12, w, d, h, 0),
        (0.0, r, 0.12, r, d - r, h, 0),
        (w - r, r, 0.12, w, d - r, h, 0),
    ]


def _shower(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [(0.0, 0.0, 0.0, w, d, 0.08, 0), (0.0, d - 0.02, 0.08, w, d, h, 1)]


def _sink(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [
        (0.0, 0.0, 0.0, w, d, h - 0.05, 1),
        (0.0, 0.0, h - 0.05, w, d, h, 0),
        (w * 0.3, 0.0, 1.2, w * 0.7, 0.02, 1.8, 2),
    ]


def _counter(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    parts: list[Part] = [(0.0, 0.0, 0.0, w, d, h - 0.04, 0), (0.0, 0.0, h - 0.04, w, d, h, 1)]
    if rng.random() < 0.7:
        parts.append((0.0, 0.0, 1.5, w, 0.35, 2.15, 0))
    return parts


def _stove(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [
        (0.0, 0.0, 0.0, w, d, h - 0.03, 0),
        (0.0, 0.0, h - 0.03, w, d, h, 1),
        (0.05, 0.0, 1.55, w - 0.05, 0.45, 1.75, 0),
    ]


def _fridge(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    split = h * 0.62
    return [
        (0.0, 0.0, 0.0, w, d, split - 0.01, 0),
        (0.0, 0.0, split - 0.01, w, d - 0.02, split + 0.01, 1),
        (0.0, 0.0, split + 0.01, w, d, h, 0),
    ]


def _tv(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [(0.0, 0.0, 0.0, w, d, 0.5, 0), (0.1 * w, 0.05, 0.6, 0.9 * w, 0.1, 0.6 + h, 1)]


def _shelves(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [
        (0.0, 0.0, 0.0, w, d, 0.06, 0),
        (0.0, 0.0, 0.06, w, 0.04, h, 0),
        (0.0, 0.04, 0.06, 0.03, d, h, 0),
        (w - 0.03, 0.04, 0.06, w, d, h, 0),
        (0.03, 0.04, 0.06, w - 0.03, d - 0.05, h - 0.03, 1),
        (0.0, 0.0, h - 0.03, w, d, h, 0),
    ]


def _plant(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [(0.1 * w, 0.1 * d, 0.0, 0.9 * w, 0.9 * d, 0.3, 0), (0.0, 0.0, 0.3, w, d, h, 1)]


def _flat(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [(0.0, 0.0, 0.0, w, d, 0.015, 0)]


def _wall_deco(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    z0 = rng.uniform(1.1, 1.4)
    return [(0.0, 0.0, z0, w, d, z0 + h, 0)]


def _window(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    z0 = rng.uniform(0.85, 1.0)
    return [(0.0, 0.0, z0, w, d, z0 + h, 0)]


def _treadmill(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [
        (0.0, 0.0, 0.0, w, d, 0.22, 0),
        (0.0, 0.0, 0.22, 0.06, 0.25, h, 1),
        (w - 0.06, 0.0, 0.22, w, 0.25, h, 1),
        (0.0, 0.0, h - 0.1, w, 0.3, h, 1),
    ]


def _weights(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [
        (0.0, 0.0, 0.0, w, d, 0.1, 0),
        (0.0, 0.1, 0.1, w, d - 0.1, h, 1),
        (0.05, 0.0, h - 0.05, w - 0.05, d, h, 0),
    ]


def _bike(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [
        (0.0, 0.0, 0.0, w, d, 0.12, 0),
        (0.15, 0.0, 0.12, w - 0.15, 0.25, h, 0),
        (0.12, d - 0.35, 0.6, w - 0.12, d - 0.1, 0.72, 1),
    ]


def _car(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [
        (0.0, 0.0, 0.18, w, d, 0.95, 0),
        (0.08, d * 0.25, 0.95, w - 0.08, d * 0.75, h, 1),
        (0.05, 0.35, 0.0, w - 0.05, 0.95, 0.18, 2),
        (0.05, d - 0.95, 0.0, w - 0.05, d - 0.35, 0.18, 2),
    ]


def _workbench(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [*_table(w, d, h, rng), (0.0, 0.0, h, w, 0.03, h + 0.7, 1)]


def _boxes(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    parts: list[Part] = [(0.0, 0.0, 0.0, w, d, h, 0)]
    if rng.random() < 0.5:
        parts.append((0.05, 0.05, h, w - 0.05, d - 0.05, h + rng.uniform(0.2, 0.4), 0))
    return parts


def _grill(w: float, d: float, h: float, rng: np.random.Generator) -> list[Part]:
    return [(0.1, 0.1, 0.0, w - 0.1, d - 0.1, h - 0.3, 1), (0.0, 0.0, h - 0.3, w, d, h, 0)]


KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind("bed", (0.9, 1.8), (1.9, 2.1), (0.5, 0.6), "wall", ("wood", "fabric", "enamel"), _bed),
        Kind("wardrobe", (1.0, 2.0), (0.55, 0.65), (1.9, 2.2), "wall", ("wood",), _solid),
        Kind(
            "nightstand", (0.4, 0.5), (0.35, 0.45), (0.45, 0.6), "wall", ("wood", "wood"), _raised
        ),
        Kind("dresser", (0.9, 1.4), (0.45, 0.55), (0.75, 0.9), "wall", ("wood", "wood"), _raised),
        Kind("desk", (1.1, 1.6), (0.6, 0.75), (0.72, 0.76), "wall", ("wood", "metal"), _desk),
        Kind("chair", (0.42, 0.5), (0.42, 0.5), (0.85, 0.95), "wall", ("wood",), _chair),
        Kind("armchair", (0.8, 1.0), (0.8, 0.95), (0.8, 1.0), "wall", ("fabric", "fabric"), _sofa),
        Kind("sofa", (1.7, 2.5), (0.85, 1.0), (0.8, 0.95), "wall", ("fabric", "fabric"), _sofa),
        Kind(
            "coffee_table", (0.8, 1.2), (0.5, 0.7), (0.4, 0.48), "center", ("wood", "wood"), _table
        ),
        Kind(
            "dining_table",
            (1.3, 2.2),
            (0.85, 1.1),
            (0.73, 0.77),
            "center",
            ("wood", "wood"),
            _table,
        ),
        Kind("tv", (1.0, 1.6), (0.4, 0.5), (0.55, 0.8), "wall", ("wood", "screen"), _tv),
        Kind("shelves", (0.7, 1.4), (0.3, 0.4), (1.6, 2.2), "wall", ("wood", "books"), _shelves),
        Kind("cabinet", (0.6, 1.2), (0.4, 0.55), (0.8, 1.0), "wall", ("wood", "wood"), _raised),
        Kind(
            "plant",
            (0.35, 0.6),
            (0.35, 0.6),
            (0.6, 1.6),
            "wall",
            ("terracotta_pot", "plant"),
            _plant,
        ),
        Kind("rug", (1.4, 2.4), (1.0, 1.8), (0.01, 0.02), "center", ("fabric",), _flat),
        Kind("mirror", (0.5, 1.0), (0.05, 0.06), (0.5, 0.9), "wall", ("glass",), _wall_deco),
        Kind("painting", (0.5, 1.2), (0.05, 0.06), (0.4, 0.8), "wall", ("fabric",), _wall_deco),
        Kind("window", (0.8, 1.8), (0.05, 0.06), (1.1, 1.3), "wall", ("window",), _window),
        Kind("toilet", (0.38, 0.45), (0.65, 0.75), (0.75, 0.85), "wall", ("enamel",), _toilet),
        Kind("bathtub", (1.5, 1.8), (0.7, 0.8), (0.5, 0.6), "wall", ("enamel",), _tub),
        Kind("shower", (0.8, 1.0), (0.8, 1.0), (1.9, 2.1), "wall", ("enamel", "glass"), _shower),
        Kind(
            "sink",
            (0.5, 1.0),
            (0.45, 0.55),
            (0.82, 0.9),
            "wall",
            ("enamel", "wood", "glass"),
            _sink,
        ),
        Kind(
            "counter",
            (1.2, 2.8),
            (0.58, 0.65),
            (0.88, 0.92),
            "wall",
            ("wood", "stone_top"),
            _counter,
        ),
        Kind(
            "stove",
            (0.58, 0.62),
            (0.58, 0.65),
            (0.88, 0.92),
            "wall",
            ("appliance", "screen"),
            _stove,
        ),
        Kind(
            "fridge", (0.6, 0.8), (0.65, 0.75), (1.7, 1.9), "wall", ("appliance", "metal"), _fridge
        ),
        Kind(
            "island", (1.2, 2.0), (0.8, 1.0), (0.88, 0.92), "center", ("wood", "stone_top"), _raised
        ),
        Kind("washer", (0.58, 0.62), (0.58, 0.62), (0.84, 0.88), "wall", ("enamel",), _solid),
        Kind(
            "treadmill",
            (0.75, 0.9),
            (1.7, 1.9),
            (1.2, 1.4),
            "wall",
            ("rubber", "metal"),
            _treadmill,
        ),
        Kind("weights", (1.0, 1.4), (0.45, 0.6), (0.9, 1.2), "wall", ("metal", "rubber"), _weights),
        Kind(
            "exercise_bike", (0.5, 0.6), (1.0, 1.2), (1.1, 1.3), "wall", ("metal", "rubber"), _bike
        ),
        Kind("bench", (1.1, 1.4), (0.35, 0.45), (0.42, 0.48), "wall", ("rubber",), _solid),
        Kind("gym_mat", (0.6, 0.8), (1.7, 1.9), (0.01, 0.02), "center", ("rubber",), _flat),
        Kind(
            "car",
            (1.75, 1.9),
            (4.2, 4.7),
            (1.4, 1.55),
            "wall",
            ("car_paint", "glass", "rubber"),
            _car,
        ),
        Kind(
            "workbench", (1.4, 2.0), (0.6, 0.75), (0.88, 0.92), "wall", ("wood", "wood"), _workbench
        ),
        Kind(
            "storage_shelves",
            (1.0, 1.8),
            (0.45, 0.55),
            (1.7, 2.0),
            "wall",
            ("metal", "books"),
            _shelves,
        ),
        Kind("boxes", (0.4, 0.7), (0.4, 0.7), (0.35, 0.6), "wall", ("cardboard",), _boxes),
        Kind(
            "console_table", (0.8, 1.3), (0.3, 0.4), (0.75, 0.85), "wall", ("wood", "wood"), _table
        ),
        Kind("grill", (0.6, 0.9), (0.5, 0.6), (1.0, 1.1), "wall", ("metal", "appliance"), _grill),
        Kind(
            "patio_table",
            (0.9, 1.4),
            (0.8, 1.0),
            (0.72, 0.76),
            "center",
            ("metal", "metal"),
            _table,
        ),
    )
}

# (kind, probability of the slot being used, min count, max count)
Slot = tuple[str, float, int, int]
ROOM_FURNITURE: dict[str, tuple[Slot, ...]] = {
    "bathroom": (
        ("toilet", 1.0, 1, 1),
        ("sink", 0.95, 1, 2),
        ("bathtub", 0.5, 1, 1),
        ("shower", 0.4, 1, 1),
        ("cabinet", 0.3, 1, 1),
        ("washer", 0.1, 1, 1),
        ("plant", 0.1, 1, 1),
    ),
    "bedroom": (
        ("bed", 1.0, 1, 1),
        ("nightstand", 0.7, 1, 2),
        ("wardrobe", 0.6, 1, 1),
        ("dresser", 0.4, 1, 1),
        ("desk", 0.3, 1, 1),
        ("chair", 0.3, 1, 1),
        ("tv", 0.15, 1, 1),
        ("shelves", 0.25, 1, 1),
        ("armchair", 0.15, 1, 1),
        ("rug", 0.4, 1, 1),
        ("painting", 0.4, 1, 2),
        ("plant", 0.2, 1, 1),
    ),
    "closet": (
        ("shelves", 0.6, 1, 2),
        ("wardrobe", 0.3, 1, 1),
        ("boxes", 0.4, 1, 3),
    ),
    "dining room": (
        ("dining_table", 1.0, 1, 1),
        ("cabinet", 0.5, 1, 2),
        ("shelves", 0.2, 1, 1),
        ("plant", 0.4, 1, 2),
        ("painting", 0.5, 1, 2),
        ("rug", 0.2, 1, 1),
    ),
    "garage": (
        ("car", 0.75, 1, 1),
        ("workbench", 0.5, 1, 1),
        ("storage_shelves", 0.6, 1, 2),
        ("boxes", 0.5, 1, 4),
        ("fridge", 0.25, 1, 1),
        ("washer", 0.2, 1, 1),
        ("exercise_bike", 0.05, 1, 1),
    ),
    "gym": (
        ("treadmill", 0.7, 1, 2),
        ("weights", 0.6, 1, 1),
        ("exercise_bike", 0.5, 1, 2),
        ("bench", 0.5, 1, 1),
        ("gym_mat", 0.5, 1, 2),
        ("mirror", 0.4, 1, 2),
        ("tv", 0.2, 1, 1),
        ("shelves", 0.2, 1, 1),
    ),
    "hallway": (
        ("console_table", 0.3, 1, 1),
        ("plant", 0.3, 1, 1),
        ("painting", 0.5, 1, 3),
        ("rug", 0.3, 1, 1),
        ("shelves", 0.1, 1, 1),
    ),
    "kitchen": (
        ("counter", 1.0, 1, 2),
        ("stove", 1.0, 1, 1),
        ("fridge", 0.95, 1, 1),
        ("sink", 0.5, 1, 1),
        ("island", 0.35, 1, 1),
        ("dining_table", 0.25, 1, 1),
        ("cabinet", 0.3, 1, 1),
        ("plant", 0.1, 1, 1),
    ),
    "library": (
        ("shelves", 1.0, 2, 5),
        ("armchair", 0.6, 1, 2),
        ("desk", 0.3, 1, 1),
        ("coffee_table", 0.3, 1, 1),
        ("rug", 0.4, 1, 1),
        ("sofa", 0.2, 1, 1),
        ("plant", 0.2, 1, 1),
    ),
    "living room": (
        ("sofa", 1.0, 1, 2),
        ("armchair", 0.5, 1, 2),
        ("coffee_table", 0.8, 1, 1),
        ("tv", 0.8, 1, 1),
        ("shelves", 0.4, 1, 2),
        ("plant", 0.5, 1, 2),
        ("rug", 0.5, 1, 1),
        ("painting", 0.5, 1, 2),
        ("cabinet", 0.3, 1, 1),
    ),
    "office": (
        ("desk", 1.0, 1, 2),
        ("chair", 0.9, 1, 1),
        ("shelves", 0.5, 1, 2),
        ("cabinet", 0.4, 1, 2),
        ("plant", 0.3, 1, 1),
        ("armchair", 0.2, 1, 1),
        ("sofa", 0.1, 1, 1),
    ),
    "other room": (
        ("washer", 0.5, 1, 2),
        ("storage_shelves", 0.5, 1, 1),
        ("boxes", 0.5, 1, 3),
        ("cabinet", 0.4, 1, 1),
        ("sink", 0.2, 1, 1),
        ("workbench", 0.15, 1, 1),
    ),
    "outdoor": (
        ("plant", 0.9, 2, 5),
        ("patio_table", 0.5, 1, 1),
        ("bench", 0.3, 1, 1),
        ("grill", 0.3, 1, 1),
    ),
    "stairs": (("plant", 0.2, 1, 1), ("painting", 0.3, 1, 1)),
}

#: Furniture that is plausible in any room: what a slot turns into under ambiguity.
GENERIC_POOL: tuple[str, ...] = (
    "armchair",
    "bench",
    "boxes",
    "cabinet",
    "chair",
    "coffee_table",
    "console_table",
    "desk",
    "dresser",
    "mirror",
    "painting",
    "plant",
    "rug",
    "shelves",
    "storage_shelves",
    "tv",
)
#: Wall decorations: flush with the wall, drawn but not obstacles.
DECORATIONS: frozenset[str] = frozenset({"mirror", "painting", "window"})


def sample_room_slots(label: str, ambiguity: float, rng: np.random.Generator) -> list[str]:
    """The categories to try to place in a room of type ``label`` (in placement order).

    Each slot of the type's list is used with its probability and count; with probability
    ``ambiguity`` an (indoor) item is replaced by a uniform draw from :data:`GENERIC_POOL`
    (furniture found in any room), so at ``ambiguity = 1`` furniture carries no type cue.
    """
    out: list[str] = []
    for kind, p, lo, hi in ROOM_FURNITURE.get(label, ()):
        if rng.random() >= p:
            continue
        for _ in range(int(rng.integers(lo, hi + 1))):
            name = kind
            if label != "outdoor" and rng.random() < ambiguity:
                name = GENERIC_POOL[int(rng.integers(len(GENERIC_POOL)))]
            out.append(name)
    return out
