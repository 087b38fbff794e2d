"""Room-type floor-plan sampling on the 5 cm lattice (pure integer geometry, no rendering).

A plan is a list of axis-aligned room rectangles in *lattice cells* (20 per metre; lattice
``x`` grows east, ``y`` grows north), painted in order (later rooms overwrite earlier ones,
which is how closets are carved out of bedrooms), plus door rectangles (the wall cells to
clear, two cells thick across the boundary) and the set of room pairs that are open-plan (no
wall between them).

The usual plan is a public zone (living room, kitchen, dining room, optionally open-plan)
next to a private zone (a hallway corridor with bedrooms, bathrooms and the rarer rooms on
both sides), with an optional garage on the perimeter beside the public zone, an optional
fenced outdoor area off the living room, closets carved from bedrooms or at the corridor's
end and stairs as a room off the corridor. The "ranch" variant puts the public rooms in a row
along one facade, the corridor behind them and a band of private rooms along the other
facade. A random symmetry of the square (rotation or mirror) then orients the plan.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

CELLS_PER_M = 20
#: Door clear width in cells (0.9 m).
DOOR_CELLS = 18

Rect = tuple[int, int, int, int]  # x0, y0, x1, y1 (half-open, lattice cells)


@dataclass
class PlanRoom:
    label: str
    rect: Rect
    band: str = ""  # "south" / "north" for private-zone rooms (exterior side known)


@dataclass
class PlanDoor:
    a: int
    b: int
    rect: Rect  # cells to clear (2 thick across the boundary)


@dataclass
class Plan:
    rooms: list[PlanRoom] = field(default_factory=list)
    doors: list[PlanDoor] = field(default_factory=list)
    open_pairs: set[frozenset[int]] = field(default_factory=set)
    #: one representative passage per open-plan pair (kept clear of furniture like a door)
    links: list[PlanDoor] = field(default_factory=list)

    def add(self, label: str, rect: Rect, band: str = "") -> int:
        self.rooms.append(PlanRoom(label, rect, band))
        return len(self.rooms) - 1


# Room widths along the corridor (metres) and how often the optional rooms appear.
_WIDTH: dict[str, tuple[float, float]] = {
    "bedroom": (3.0, 4.4),
    "bathroom": (1.8, 2.6),
    "office": (2.4, 3.4),
    "gym": (3.0, 4.2),
    "library": (2.8, 4.0),
    "other room": (1.8, 2.8),
    "stairs": (1.5, 2.0),
}
OPTIONAL_ROOM_PROB: dict[str, float] = {
    "office": 0.35,
    "gym": 0.10,
    "library": 0.10,
    "other room": 0.35,
    "stairs": 0.35,
}


def _cells(rng: np.random.Generator, lo: float, hi: float) -> int:
    return round(rng.uniform(lo, hi) * CELLS_PER_M)


def shared_boundary(a: Rect, b: Rect) -> tuple[str, int, int, int] | None:
    """The boundary two touching rectangles share: (axis, coord, lo, hi) or None.

    ``axis`` "x" means a vertical boundary at lattice x = coord spanning y in [lo, hi).
    """
    ax0, ay0, ax1, ay1 = a
    bx0, by0, bx1, by1 = b
    for coord in ({ax1} & {bx0}) | ({ax0} & {bx1}):
        lo, hi = max(ay0, by0), min(ay1, by1)
        if hi > lo:
            return ("x", coord, lo, hi)
    for coord in ({ay1} & {by0}) | ({ay0} & {by1}):
        lo, hi = max(ax0, bx0), min(ax1, bx1)
        if hi > lo:
            return ("y", coord, lo, hi)
    return None


def door_rect(
    axis: str, coord: int, lo: int, hi: int, width: int, rng: np.random.Generator, margin: int = 3
) -> Rect | None:
    """A door of ``width`` cells somewhere on a boundary, ``margin`` cells from its ends."""
    span = hi - lo - 2 * margin - width
    if span < 0:
        return None
    s = lo + margin + int(rng.integers(span + 1))
    if axis == "x":
        return (coord - 1, s, coord + 1, s + width)
    return (s, coord - 1, s + width, coord + 1)


def _connect(
    plan: Plan, a: int, b: int, rng: np.random.Generator, width: int = DOOR_CELLS, margin: int = 3
) -> bool:
    sb = shared_boundary(plan.rooms[a].rect, plan.rooms[b].rect)
    if sb is None:
        return False
    rect = door_rect(*sb, width=width, rng=rng, margin=margin)
    if rect is None:
        rect = door_rect(*sb, width=DOOR_CELLS, rng=rng, margin=2)
        if rect is None:
            return False
    plan.doors.append(PlanDoor(a, b, rect))
    return True


def sample_plan(
    rng: np.random.Generator,
    open_plan_prob: float = 0.45,
    outdoor_prob: float = 0.55,
    garage_prob: float = 0.45,
) -> Plan:
    """Sample a canonical plan (see module docstring), then orient it randomly."""
    plan = Plan()
    # ---- private zone rooms along a corridor
    n_bed = int(rng.choice([1, 2, 3, 4], p=[0.15, 0.35, 0.35, 0.15]))
    n_bath = 1 + int(n_bed >= 2 and rng.random() < 0.6) + int(n_bed >= 4 and rng.random() < 0.4)
    labels = ["bedroom"] * n_bed + ["bathroom"] * n_bath
    for lab, p in OPTIONAL_ROOM_PROB.items():
        if rng.random() < p:
            labels.append(lab)
    order = [int(i) for i in rng.permutation(len(labels))]
    labels = [labels[i] for i in order]
    if "stairs" in labels:  # stairs near the public zone
        labels.remove("stairs")
        labels.insert(0, "stairs")
    if len(labels) <= 6 and rng.random() < 0.35:
        _linear_plan(plan, rng, labels, open_plan_prob, outdoor_prob, garage_prob)
        return _finish(plan, rng)
    # small houses sometimes have a single band of rooms along a corridor on the facade
    single = len(labels) <= 4 and rng.random() < 0.4
    bands: list[list[list]] = [[], []]  # south, north: [label, width]
    lengths = [0, 0]
    for lab in labels:
        b = 1 if single else int(np.argmin(lengths))
        w = _cells(rng, *_WIDTH[lab])
        bands[b].append([lab, w])
        lengths[b] += w
    length = max(lengths)
    for b in range(1 if single else 0, 2):
        extra = length - lengths[b]
        if extra >= 2 * CELLS_PER_M:
            fill = ["other room", "office", "bathroom", "bedroom"]
            lab = fill[int(rng.choice(4, p=[0.35, 0.25, 0.2, 0.2]))]
            bands[b].append([lab, extra])
        elif extra > 0 and bands[b]:
            bands[b][int(rng.integers(len(bands[b])))][1] += extra
        elif extra > 0:
            bands[b].append(["other room", extra])
    d_south = 0 if single else _cells(rng, 3.0, 4.4)
    d_north = _cells(rng, 3.0, 4.4)
    cw = _cells(rng, 1.1, 1.5)
    depth = d_south + cw + d_north
    # ---- public zone (deeper than a single band of rooms: it sticks out on the south)
    y_pub = -_cells(rng, 2.2, 3.5) if single else 0
    l_pub = _cells(rng, 4.5, 7.5)
    ys = y_pub + round((depth - y_pub) * rng.uniform(0.45, 0.6))
    if d_south - 4 < ys < d_south + cw + 4:  # let the corridor end face one public room
        ys = d_south - 4 if ys - d_south < d_south + cw - ys else d_south + cw + 4
    living = plan.add("living room", (0, ys, l_pub, depth))
    has_dining = rng.random() < 0.75
    if has_dining:
        kx = round(l_pub * rng.uniform(0.4, 0.6))
        if rng.random() < 0.5:
            kitchen = plan.add("kitchen", (0, y_pub, kx, ys))
            dining = plan.add("dining room", (kx, y_pub, l_pub, ys))
        else:
            dining = plan.add("dining room", (0, y_pub, kx, ys))
            kitchen = plan.add("kitchen", (kx, y_pub, l_pub, ys))
        pairs = [
            (kitchen, dining, 0.3, True),
            (dining, living, 0.35, True),
            (kitchen, living, 0.2, False),
        ]
    else:
        kitchen = plan.add("kitchen", (0, y_pub, l_pub, ys))
        dining = -1
        pairs = [(kitchen, living, 0.35, True)]
    for a, b, p_open, required in pairs:
        if shared_boundary(plan.rooms[a].rect, plan.rooms[b].rect) is None:
            continue
        if rng.random() < p_open * open_plan_prob / 0.45:
            plan.open_pairs.add(frozenset((a, b)))
        elif required or rng.random() < 0.5:
            _connect(plan, a, b, rng, width=_cells(rng, 0.9, 1.6))
    # ---- corridor and its rooms
    xp = l_pub
    closet_end = rng.random() < 0.35
    cl = _cells(rng, 0.9, 1.3) if closet_end else 0
    hall = plan.add("hallway", (xp, d_south, xp + length - cl, d_south + cw))
    if closet_end:
        c = plan.add("closet", (xp + length - cl, d_south, xp + length, d_south + cw))
        _connect(plan, hall, c, rng, margin=2)
    # corridor to the public zone: the public room with the largest overlap
    best, best_len = -1, 0
    for r in (living, kitchen, dining):
        if r < 0:
            continue
        sb = shared_boundary(plan.rooms[r].rect, plan.rooms[hall].rect)
        if sb is not None and sb[3] - sb[2] > best_len:
            best, best_len = r, sb[3] - sb[2]
    if best_len >= cw * 0.8 and rng.random() < 0.3:
        plan.open_pairs.add(frozenset((best, hall)))
    elif not _connect(plan, best, hall, rng, margin=2):
        # the corridor's end straddles two rooms: open it to the bigger overlap
        plan.open_pairs.add(frozenset((best, hall)))
    for b, (y0, y1, band) in enumerate(((0, d_south, "south"), (d_south + cw, depth, "north"))):
        if y1 > y0:
            _band_rooms(plan, rng, bands[b], xp, y0, y1, band, hall)
    # ---- garage on the perimeter beside the public zone
    if rng.random() < garage_prob:
        lg = _cells(rng, 3.2, 6.5)
        dg = min(depth - y_pub, _cells(rng, 5.2, 6.8))
        g = plan.add("garage", (-lg, y_pub, 0, y_pub + dg))
        cands = [kitchen, dining, living] if rng.random() < 0.7 else [dining, kitchen, living]
        for r in cands:
            if r >= 0 and _connect(plan, g, r, rng):
                break
        else:
            plan.rooms.pop()
    # ---- fenced outdoor area off the living room
    if rng.random() < outdoor_prob:
        lx0, _, lx1, ly1 = plan.rooms[living].rect
        lo_len = min(lx1 - lx0, _cells(rng, 3.0, 7.0))
        ox = lx0 + int(rng.integers(lx1 - lx0 - lo_len + 1))
        o = plan.add("outdoor", (ox, ly1, ox + lo_len, ly1 + _cells(rng, 2.5, 4.5)))
        if not _connect(plan, living, o, rng, width=_cells(rng, 1.2, 2.0)):
            _connect(plan, living, o, rng)
    return _finish(plan, rng)


def _band_rooms(
    plan: Plan,
    rng: np.random.Generator,
    rooms: list[list],
    x: int,
    y0: int,
    y1: int,
    band: str,
    hall: int,
) -> None:
    """Place a band of rooms ``[label, width]`` from ``x`` along a corridor, each with a door
    onto it; bedrooms may get a closet and an ensuite bathroom carved out."""
    prev = -1
    for lab, w in rooms:
        r = plan.add(lab, (x, y0, x + w, y1), band)
        x += w
        if not _connect(plan, r, hall, rng) and prev >= 0:
            # beyond the corridor's end (a closet took it): enter through the neighbour
            _connect(plan, r, prev, rng)
        prev = r
        if lab != "bedroom":
            continue
        end = int(rng.integers(2))
        left = w
        if w >= 3.6 * CELLS_PER_M and y1 - y0 >= 3.4 * CELLS_PER_M and rng.random() < 0.3:
            left -= _carve(plan, r, rng, "bathroom", (1.6, 2.3), (1.8, 2.2), end)
        if left >= 3 * CELLS_PER_M and rng.random() < 0.5:
            _carve(
                plan,
                r,
                rng,
                "closet",
                (1.3, min(2.0, (left - 32) / CELLS_PER_M)),
                (1.0, 1.4),
                1 - end,
            )


def _linear_plan(
    plan: Plan,
    rng: np.random.Generator,
    labels: list[str],
    open_plan_prob: float,
    outdoor_prob: float,
    garage_prob: float,
) -> None:
    """The "ranch" variant: public rooms in a row along one facade, a corridor behind them
    and one band of private rooms along the other facade."""
    widths = [_cells(rng, *_WIDTH[lab]) for lab in labels]
    has_dining = rng.random() < 0.7
    names = ["living room", "kitchen"] + (["dining room"] if has_dining else [])
    pub_len = _cells(rng, 8.5, 11.0) if has_dining else _cells(rng, 6.5, 8.5)
    length = max(sum(widths), pub_len)  # the row of public rooms may be the shorter one
    widths[-1] += length - sum(widths)
    d_pub = _cells(rng, 4.0, 6.0)
    cw = _cells(rng, 1.1, 1.5)
    d_band = _cells(rng, 3.0, 4.4)
    order = [names[int(i)] for i in rng.permutation(len(names))]
    w_liv = round(pub_len * rng.uniform(0.35, 0.5))
    rest = (pub_len - w_liv) // (len(names) - 1)
    ids: dict[str, int] = {}
    x = 0
    for k, name in enumerate(order):
        w = w_liv if name == "living room" else rest
        if k == len(order) - 1:
            w = pub_len - x
        ids[name] = plan.add(name, (x, 0, x + w, d_pub))
        x += w
    scale = open_plan_prob / 0.45
    for a_name, b_name in itertools.pairwise(order):
        a, b = ids[a_name], ids[b_name]
        if rng.random() < 0.3 * scale:
            plan.open_pairs.add(frozenset((a, b)))
        else:
            _connect(plan, a, b, rng, width=_cells(rng, 0.9, 1.6))
    closet_end = rng.random() < 0.35
    cl = _cells(rng, 0.9, 1.3) if closet_end else 0
    hall = plan.add("hallway", (0, d_pub, length - cl, d_pub + cw))
    if closet_end:
        c = plan.add("closet", (length - cl, d_pub, length, d_pub + cw))
        _connect(plan, hall, c, rng, margin=2)
    living = ids["living room"]
    if rng.random() < 0.3 * scale:
        plan.open_pairs.add(frozenset((living, hall)))
    elif not _connect(plan, living, hall, rng):
        plan.open_pairs.add(frozenset((living, hall)))
    for name in order:
        if name != "living room" and rng.random() < 0.4:
            _connect(plan, ids[name], hall, rng)
    band = [[lab, w] for lab, w in zip(labels, widths, strict=True)]
    _band_rooms(plan, rng, band, 0, d_pub + cw, d_pub + cw + d_band, "north", hall)
    depth = d_pub + cw + d_band
    if rng.random() < garage_prob:
        lg = _cells(rng, 3.2, 6.5)
        dg = min(depth, _cells(rng, 5.2, 6.8))
        g = plan.add("garage", (-lg, 0, 0, dg))
        if not _connect(plan, g, ids[order[0]], rng) and not _connect(plan, g, hall, rng):
            plan.rooms.pop()
    if rng.random() < outdoor_prob:
        lx0, ly0, lx1, _ = plan.rooms[living].rect
        lo_len = min(lx1 - lx0, _cells(rng, 3.0, 7.0))
        ox = lx0 + int(rng.integers(lx1 - lx0 - lo_len + 1))
        o = plan.add("outdoor", (ox, ly0 - _cells(rng, 2.5, 4.5), ox + lo_len, ly0))
        if not _connect(plan, living, o, rng, width=_cells(rng, 1.2, 2.0)):
            _connect(plan, living, o, rng)


def _finish(plan: Plan, rng: np.random.Generator) -> Plan:
    """Add one representative passage per open-plan pair and orient the plan."""
    for pair in sorted(tuple(sorted(p)) for p in plan.open_pairs):
        a, b = pair
        sb = shared_boundary(plan.rooms[a].rect, plan.rooms[b].rect)
        if sb is None:
            continue
        axis, coord, lo, hi = sb
        width = min(DOOR_CELLS, hi - lo - 4)
        start = (lo + hi) // 2 - width // 2
        if axis == "x":
            rect = (coord - 1, start, coord + 1, start + width)
        else:
            rect = (start, coord - 1, start + width, coord + 1)
        plan.links.append(PlanDoor(a, b, rect))
    return _orient(plan, int(rng.integers(8)))


def _carve(
    plan: Plan,
    bed: int,
    rng: np.random.Generator,
    label: str,
    width_m: tuple[float, float],
    depth_m: tuple[float, float],
    end: int,
) -> int:
    """Carve a ``label`` room (closet, ensuite bathroom) out of the exterior-side corner of a
    bedroom at its west (``end`` 0) or east (1) end, with a door into the bedroom. Returns
    the width taken (cells), 0 if nothing was carved."""
    x0, y0, x1, y1 = plan.rooms[bed].rect
    band = plan.rooms[bed].band
    cwid = _cells(rng, *width_m)
    cd = _cells(rng, *depth_m)
    cx0 = x0 if end == 0 else x1 - cwid
    if band == "south":
        rect = (cx0, y0, cx0 + cwid, y0 + cd)
        boundary = y0 + cd
    else:
        rect = (cx0, y1 - cd, cx0 + cwid, y1)
        boundary = y1 - cd
    d = door_rect("y", boundary, cx0, cx0 + cwid, DOOR_CELLS, rng, margin=2)
    if d is None:
        return 0
    c = plan.add(label, rect)
    plan.doors.append(PlanDoor(bed, c, d))
    return cwid


def _orient(plan: Plan, sym: int) -> Plan:
    """Apply one of the 8 symmetries of the square and shift the plan to start at (0, 0)."""
    xs = [v for r in plan.rooms for v in (r.rect[0], r.rect[2])]
    ys = [v for r in plan.rooms for v in (r.rect[1], r.rect[3])]
    mx, my, big_x, big_y = min(xs), min(ys), max(xs), max(ys)

    def tf(rect: Rect) -> Rect:
        x0, y0, x1, y1 = rect[0] - mx, rect[1] - my, rect[2] - mx, rect[3] - my
        w, h = big_x - mx, big_y - my
        if sym & 1:
            x0, x1 = w - x1, w - x0
        if sym & 2:
            y0, y1 = h - y1, h - y0
        if sym & 4:
            x0, y0, x1, y1 = y0, x0, y1, x1
        return (x0, y0, x1, y1)

    out = Plan(
        rooms=[PlanRoom(r.label, tf(r.rect), r.band) for r in plan.rooms],
        doors=[PlanDoor(d.a, d.b, tf(d.rect)) for d in plan.doors],
        open_pairs=set(plan.open_pairs),
        links=[PlanDoor(d.a, d.b, tf(d.rect)) for d in plan.links],
    )
    return out
