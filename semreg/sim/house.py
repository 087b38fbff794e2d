"""Procedural single-floor houses with ground truth on the 5 cm lattice.

:func:`generate_house` samples a floor plan (:mod:`semreg.sim.layout`), rasterises it (walls
10 cm thick on every boundary between different rooms or between a room and the outside,
except open-plan pairs; doors 0.9 m), furnishes the rooms (:mod:`semreg.sim.furniture`),
draws materials (:mod:`semreg.sim.materials`) and computes the ground-truth grids. Every
room is checked to be reachable by a disc agent of ``agent_radius`` (default 0.18 m); a plan
that fails is resampled from the same seed stream, so the result is still a function of the
seed.

Grids share one :class:`~semreg.geometry.GridFrame` (5 cm, cell centres on multiples of
0.05 m, image-oriented: row 0 at max y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from scipy import ndimage

from semreg.errors import SimError
from semreg.geometry import MAP_RESOLUTION, GridFrame
from semreg.labels import LABEL_TO_ID, LABELS, NO_LABEL
from semreg.sim import furniture as furn
from semreg.sim.layout import Plan, sample_plan
from semreg.sim.materials import (
    Material,
    SurfaceMaterials,
    make_material,
    sample_room_materials,
)

#: Bump when floor plans, furniture geometry or ground-truth definitions change.
SIM_VERSION = 2

#: The default of the ambiguity knob (0 = every cue tells the room, 1 = nearly uninformative).
#: The one place to tune it (changing it requires bumping APPEARANCE_VERSION). 0.25 puts the
#: region classifier's single-view accuracy in the seed's regime (~45 %; 30 % at the former
#: 0.45), see docs/sim.md and docs/results/classify.md.
DEFAULT_AMBIGUITY = 0.25

#: Height band (metres) in which a furniture part counts as an obstacle.
OBSTACLE_BAND = (0.10, 1.50)
WALL_CELLS_PER_SIDE = 1  # 5 cm on each side of a boundary: 10 cm walls
_MARGIN_CELLS = 20  # 1 m of empty ground around the house in the grids
_MAX_ATTEMPTS = 20

# Fixed material slots at the start of every house's material list.
MAT_VOID, MAT_SKY, MAT_TRIM, MAT_LIGHT = 0, 1, 2, 3

Box = tuple[float, float, float, float, float, float]  # x0, y0, z0, x1, y1, z1 (metres)


class HouseConfig(BaseModel):
    """Generator settings (all lengths in metres)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ambiguity: float = Field(DEFAULT_AMBIGUITY, ge=0.0, le=1.0)
    agent_radius: float = Field(0.18, gt=0.0, le=0.4)
    open_plan_prob: float = Field(0.45, ge=0.0, le=1.0)
    outdoor_prob: float = Field(0.55, ge=0.0, le=1.0)
    garage_prob: float = Field(0.45, ge=0.0, le=1.0)
    furnish: bool = True

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            errs = "; ".join(
                f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()
            )
            raise SimError(f"invalid HouseConfig: {errs}") from None


@dataclass(frozen=True)
class Room:
    """A region of the house.

    ``rect`` is the world bounding box ``(xmin, ymin, xmax, ymax)`` (metres) of the room's free
    cells; ``cells`` the number of 5 cm cells it covers in ``House.room_grid`` (rooms may be
    L-shaped when a closet is carved out of them).
    """

    id: int
    label: int
    name: str
    rect: tuple[float, float, float, float]
    cells: int
    materials: tuple[int, int, int]  # floor, wall, ceiling indices into House.materials

    @property
    def area_m2(self) -> float:
        return self.cells * MAP_RESOLUTION**2


@dataclass(frozen=True)
class SceneObject:
    """A furniture item: overall ``box`` and the boxes it is drawn with (metres, world frame)."""

    id: int
    category: str
    room_id: int
    box: Box
    parts: tuple[Box, ...]
    part_materials: tuple[int, ...]
    obstacle: bool


@dataclass(frozen=True)
class Door:
    """An opening between two rooms: world rectangle of the cleared wall cells."""

    room_a: int
    room_b: int
    rect: tuple[float, float, float, float]
    width: float
    approach: tuple[tuple[float, float], tuple[float, float]]  # a point 0.45 m in each room
    open_plan: bool = False  # a passage across an open-plan boundary (no wall, no door leaf)


@dataclass(eq=False)
class House:
    """A generated house and its ground truth (see module docstring for the grids' frame)."""

    seed: int
    config: HouseConfig
    frame: GridFrame
    rooms: list[Room]
    objects: list[SceneObject]
    doors: list[Door]
    open_pairs: list[tuple[int, int]]
    region_grid: NDArray[np.int16]
    room_grid: NDArray[np.int32]
    wall_grid: NDArray[np.bool_]
    occupancy_grid: NDArray[np.bool_]
    navigable_grid: NDArray[np.bool_]
    ceiling_height: float
    materials: list[Material]
    static_boxes: list[tuple[Box, int]] = field(default_factory=list)  # lintels (box, material)
    rejections: tuple[str, ...] = ()  # why earlier plans of this seed were redrawn

    @property
    def attempts(self) -> int:
        """How many plans were sampled for this seed (1 = the first was accepted)."""
        return len(self.rejections) + 1

    # ------------------------------------------------------------------ queries
    @property
    def room_labels(self) -> NDArray[np.int16]:
        """(R,) label id of every room (index = room id)."""
        return np.array([r.label for r in self.rooms], dtype=np.int16)

    def world_to_cell(
        self, xy: ArrayLike
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """(N, 2) world points → rows, cols (clipped into the grid) and an inside mask.

        Raises:
            SimError: ``xy`` not numeric, not (N, 2)-shaped (a flat (2,) point is accepted) or
                not finite.
        """
        rc = self.frame.world_to_cell(_world_points(xy))
        inside = self.frame.contains(rc)
        r = np.clip(rc[:, 0], 0, self.frame.rows - 1)
        c = np.clip(rc[:, 1], 0, self.frame.cols - 1)
        return r, c, inside

    def label_at(self, xy: ArrayLike) -> NDArray[np.int64]:
        """Region label id at (N, 2) world points (metres); -1 outside the house or on walls."""
        r, c, inside = self.world_to_cell(xy)
        return np.where(inside, self.region_grid[r, c], NO_LABEL).astype(np.int64)

    def room_at(self, xy: ArrayLike) -> NDArray[np.int64]:
        """Room id at (N, 2) world points; -1 outside or on walls."""
        r, c, inside = self.world_to_cell(xy)
        return np.where(inside, self.room_grid[r, c], -1).astype(np.int64)

    def sample_navigable_pose(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """A uniformly random navigable cell centre with a uniform heading: (3,) (x, y, θ)."""
        if not isinstance(rng, np.random.Generator):
            raise SimError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        cells = np.flatnonzero(self.navigable_grid.ravel())
        k = int(cells[int(rng.integers(len(cells)))])
        r, c = divmod(k, self.frame.cols)
        xy = self.frame.cell_to_world([[r, c]])[0]
        theta = float(rng.uniform(-math.pi, math.pi))
        return np.array([xy[0], xy[1], theta if theta > -math.pi else math.pi])

    def is_free(self, xy: ArrayLike, radius: float | None = None) -> NDArray[np.bool_]:
        """Whether a disc of ``radius`` (default: the config's agent radius) centred at each of
        the (N, 2) points overlaps no occupied cell (walls, obstacles, outside the house)."""
        rad = self.config.agent_radius if radius is None else radius
        if isinstance(rad, bool) or not isinstance(rad, int | float | np.floating | np.integer):
            raise SimError(f"radius must be a positive number of metres, got {rad!r}")
        if not (math.isfinite(rad) and rad > 0):
            raise SimError(f"radius must be finite and > 0 m, got {rad}")
        return disc_free(self._blocked, self.frame, _world_points(xy), float(rad))

    @property
    def _blocked(self) -> NDArray[np.bool_]:
        cached = self.__dict__.get("_blocked_cache")
        if cached is None:
            cached = self.occupancy_grid | (self.room_grid < 0)
            self.__dict__["_blocked_cache"] = cached
        return cached

    def stats(self) -> dict[str, object]:
        """Summary numbers: size, rooms per label, objects, navigable area."""
        counts = {lab: 0 for lab in LABELS}
        for r in self.rooms:
            counts[r.name] += 1
        return {
            "seed": self.seed,
            "grid_shape": list(self.frame.shape),
            "rooms": len(self.rooms),
            "rooms_per_label": {k: v for k, v in counts.items() if v},
            "objects": len(self.objects),
            "doors": len(self.doors),
            "open_plan_pairs": len(self.open_pairs),
            "floor_area_m2": round(float((self.room_grid >= 0).sum()) * MAP_RESOLUTION**2, 2),
            "navigable_area_m2": round(float(self.navigable_grid.sum()) * MAP_RESOLUTION**2, 2),
            "ceiling_height_m": round(self.ceiling_height, 3),
            "ambiguity": self.config.ambiguity,
            "attempts": self.attempts,
        }


# ------------------------------------------------------------------------------------ helpers
def _world_points(xy: ArrayLike) -> NDArray[np.float64]:
    """Validate query points: (N, 2) finite world metres (a flat (2,) point is accepted)."""
    try:
        pts = np.asarray(xy, dtype=np.float64)
    except (TypeError, ValueError):
        raise SimError(f"points must be numeric (N, 2) world metres, got {xy!r}") from None
    if pts.size % 2 or (pts.ndim > 1 and pts.shape[-1] != 2) or pts.ndim > 2:
        raise SimError(f"points must have shape (N, 2) = (x, y), got {pts.shape}")
    pts = pts.reshape(-1, 2)
    if not np.isfinite(pts).all():
        raise SimError("points must be finite (x, y) world metres; got NaN or inf")
    return pts


def disc_kernel(radius: float, res: float = MAP_RESOLUTION) -> NDArray[np.bool_]:
    """Cells whose square intersects a disc of ``radius`` centred on the centre cell."""
    n = math.ceil(radius / res + 0.5)
    d = np.arange(-n, n + 1, dtype=np.float64)
    gap = np.maximum(np.abs(d) * res - res / 2, 0.0)
    return (gap[:, None] ** 2 + gap[None, :] ** 2) < radius**2


def disc_free(
    blocked: NDArray[np.bool_], frame: GridFrame, pts: NDArray[np.float64], radius: float
) -> NDArray[np.bool_]:
    """Exact test: does a disc at each (N, 2) point avoid every blocked cell square?"""
    res = frame.resolution
    n = math.ceil(radius / res) + 1
    col_f = (pts[:, 0] - frame.x0) / res
    row_f = (frame.y0 - pts[:, 1]) / res
    base_c = np.floor(col_f + 0.5).astype(np.int64)
    base_r = np.floor(row_f + 0.5).astype(np.int64)
    off = np.arange(-n, n + 1)
    rr = base_r[:, None, None] + off[None, :, None]
    cc = base_c[:, None, None] + off[None, None, :]
    inside = (rr >= 0) & (rr < frame.rows) & (cc >= 0) & (cc < frame.cols)
    occ = np.where(
        inside,
        blocked[np.clip(rr, 0, frame.rows - 1), np.clip(cc, 0, frame.cols - 1)],
        True,
    )
    # distance from the point to each cell square, in cells
    dx = np.maximum(np.abs(cc - col_f[:, None, None]) - 0.5, 0.0)
    dy = np.maximum(np.abs(rr - row_f[:, None, None]) - 0.5, 0.0)
    hit = occ & ((dx * dx + dy * dy) * res * res < radius * radius)
    return ~hit.any(axis=(1, 2))


def _rasterise(plan: Plan) -> tuple[NDArray[np.int32], NDArray[np.bool_], int, int]:
    """Paint rooms and walls into a lattice array ``A[y, x]`` (y up) with a margin."""
    m = _MARGIN_CELLS
    w = max(r.rect[2] for r in plan.rooms) + 2 * m
    h = max(r.rect[3] for r in plan.rooms) + 2 * m
    grid = np.full((h, w), -1, dtype=np.int32)
    for i, r in enumerate(plan.rooms):
        x0, y0, x1, y1 = r.rect
        grid[y0 + m : y1 + m, x0 + m : x1 + m] = i
    n = len(plan.rooms)
    open_m = np.zeros((n + 1, n + 1), dtype=bool)
    for pair in plan.open_pairs:
        a, b = tuple(pair)
        open_m[a + 1, b + 1] = open_m[b + 1, a + 1] = True
    pad = np.pad(grid, 1, constant_values=-1)
    wall = np.zeros_like(grid, dtype=bool)
    core = pad[1:-1, 1:-1]
    for sl in (
        (slice(0, -2), slice(1, -1)),
        (slice(2, None), slice(1, -1)),
        (slice(1, -1), slice(0, -2)),
        (slice(1, -1), slice(2, None)),
    ):
        nb = pad[sl]
        wall |= (nb != core) & ~open_m[core + 1, nb + 1]
    for d in plan.doors:
        x0, y0, x1, y1 = d.rect
        wall[y0 + m : y1 + m, x0 + m : x1 + m] = False
    return grid, wall, m, h


def _frame_for(shape: tuple[int, int]) -> GridFrame:
    rows, cols = shape
    res = MAP_RESOLUTION
    return GridFrame(rows, cols, res, round(-(cols // 2) * res, 10), round((rows // 2) * res, 10))


def _cell_range(
    frame: GridFrame, x0: float, y0: float, x1: float, y1: float
) -> tuple[int, int, int, int]:
    """Rows/cols [r0, r1) x [c0, c1) of the cells whose centres lie inside a world box."""
    res = frame.resolution
    c0 = math.ceil((x0 - frame.x0) / res - 1e-9)
    c1 = math.floor((x1 - frame.x0) / res + 1e-9) + 1
    r0 = math.ceil((frame.y0 - y1) / res - 1e-9)
    r1 = math.floor((frame.y0 - y0) / res + 1e-9) + 1
    return max(r0, 0), min(r1, frame.rows), max(c0, 0), min(c1, frame.cols)


def _cells_rect(
    frame: GridFrame, r0: int, r1: int, c0: int, c1: int
) -> tuple[float, float, float, float]:
    """World (xmin, ymin, xmax, ymax) of the cell block rows [r0, r1), cols [c0, c1)."""
    res = frame.resolution
    return (
        frame.x0 + (c0 - 0.5) * res,
        frame.y0 - (r1 - 0.5) * res,
        frame.x0 + (c1 - 0.5) * res,
        frame.y0 - (r0 - 0.5) * res,
    )


# ------------------------------------------------------------------------------------ build
@dataclass
class _Build:
    frame: GridFrame
    room_grid: NDArray[np.int32]
    wall: NDArray[np.bool_]
    keepout: NDArray[np.bool_]
    obstacle: NDArray[np.bool_]
    top: NDArray[np.float32]  # max height of non-flat objects per cell
    deco_low: NDArray[np.float32]  # lowest wall decoration per cell
    materials: list[Material]
    objects: list[SceneObject]
    kernel: NDArray[np.bool_]
    approach: dict[int, list[tuple[int, int]]]  # room id -> approach cells
    outdoor_ids: frozenset[int] = frozenset()


def generate_house(seed: int, config: HouseConfig | None = None) -> House:
    """Generate the house of ``seed`` (a non-negative int) under ``config``.

    Deterministic: the same seed and config give identical rooms, objects and grids.
    Raises :class:`SimError` for a seed that is not an int (bools rejected) or is negative.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise SimError(f"seed must be an int, got {type(seed).__name__} {seed!r}")
    if seed < 0:
        raise SimError(f"seed must be non-negative, got {seed}")
    cfg = config if config is not None else HouseConfig()
    if not isinstance(cfg, HouseConfig):
        raise SimError(f"config must be a HouseConfig, got {type(cfg).__name__}")
    ss = np.random.SeedSequence([int(seed), SIM_VERSION])
    rejected: list[str] = []
    for child in ss.spawn(_MAX_ATTEMPTS):
        rng = np.random.default_rng(child)
        try:
            house = _try_build(int(seed), cfg, rng)
        except _Rejected as exc:
            rejected.append(str(exc))
            continue
        house.rejections = tuple(rejected)
        return house
    raise SimError(
        f"could not generate a fully reachable house for seed {seed} ({sorted(set(rejected))})"
    )


class _Rejected(Exception):
    """A sampled plan failed a check (the reason names it); the generator draws again."""


def house_from_plan(plan: Plan, seed: int = 0, config: HouseConfig | None = None) -> House:
    """Build a house from an explicit :class:`~semreg.sim.layout.Plan` (tests, benchmarks).

    ``seed`` drives materials and furniture. Raises SimError if a room is unreachable.
    """
    cfg = config if config is not None else HouseConfig()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), SIM_VERSION, 1]))
    try:
        return _try_build(int(seed), cfg, rng, plan)
    except _Rejected as exc:
        raise SimError(f"the plan cannot be built: {exc}") from None


def _try_build(
    seed: int, cfg: HouseConfig, rng: np.random.Generator, plan: Plan | None = None
) -> House:
    """Build one house or raise :class:`_Rejected` naming the failed check."""
    if plan is None:
        plan = sample_plan(rng, cfg.open_plan_prob, cfg.outdoor_prob, cfg.garage_prob)
    lat, wall_lat, m, _ = _rasterise(plan)
    # lattice (y up) -> grid (row 0 at max y)
    room_grid = np.flipud(lat).copy()
    wall = np.flipud(wall_lat).copy()
    frame = _frame_for(room_grid.shape)
    free_rooms = np.where(wall, -1, room_grid).astype(np.int32)
    rows = frame.rows

    def lat_rect_to_cells(rect: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = rect
        return rows - (y1 + m), rows - (y0 + m), x0 + m, x1 + m

    materials: list[Material] = [
        make_material("concrete", rng, palette="grey"),
        make_material("sky", rng),
        make_material("trim", rng),
        make_material("light", rng),
    ]
    # rooms (ids = plan order); drop rooms fully covered by later paint (never happens by design)
    rooms: list[Room] = []
    for i, pr in enumerate(plan.rooms):
        mask = free_rooms == i
        if not mask.any():
            raise _Rejected("empty_room")
        rr, cc = np.nonzero(mask)
        sm: SurfaceMaterials = sample_room_materials(pr.label, cfg.ambiguity, rng)
        base = len(materials)
        materials.extend([sm.floor, sm.wall, sm.ceiling])
        rooms.append(
            Room(
                id=i,
                label=LABEL_TO_ID[pr.label],
                name=pr.label,
                rect=_cells_rect(
                    frame, int(rr.min()), int(rr.max()) + 1, int(cc.min()), int(cc.max()) + 1
                ),
                cells=int(mask.sum()),
                materials=(base, base + 1, base + 2),
            )
        )
    ceiling = float(rng.uniform(2.5, 2.8))
    keepout = np.zeros(frame.shape, dtype=bool)
    doors: list[Door] = []
    lintels: list[tuple[Box, int]] = []
    lights: list[tuple[Box, int]] = []
    approach: dict[int, list[tuple[int, int]]] = {r.id: [] for r in rooms}
    res = MAP_RESOLUTION
    for d, is_link in [(d, False) for d in plan.doors] + [(d, True) for d in plan.links]:
        r0, r1, c0, c1 = lat_rect_to_cells(d.rect)
        rect = _cells_rect(frame, r0, r1, c0, c1)
        vertical = (c1 - c0) == 2  # boundary runs along y: opening spans rows
        width = (r1 - r0 if vertical else c1 - c0) * res
        cx, cy = (rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2
        if vertical:
            pa, pb = (cx - 0.45, cy), (cx + 0.45, cy)
            ko = (r0 - 2, r1 + 2, c0 - 12, c1 + 12)
        else:
            pa, pb = (cx, cy - 0.45), (cx, cy + 0.45)
            ko = (r0 - 12, r1 + 12, c0 - 2, c1 + 2)
        keepout[max(ko[0], 0) : ko[1], max(ko[2], 0) : ko[3]] = True
        pts = np.array([pa, pb])
        rc = frame.world_to_cell(pts)
        ids = free_rooms[rc[:, 0], rc[:, 1]]
        if ids[0] < 0 or ids[1] < 0 or ids[0] == ids[1]:
            raise _Rejected("door_approach")
        for k in range(2):
            approach[int(ids[k])].append((int(rc[k, 0]), int(rc[k, 1])))
        doors.append(Door(d.a, d.b, rect, width, (pa, pb), open_plan=is_link))
        if not is_link:
            lintels.append(((rect[0], rect[1], 2.05, rect[2], rect[3], ceiling), MAT_TRIM))
    b = _Build(
        frame=frame,
        room_grid=free_rooms,
        wall=wall,
        keepout=keepout,
        obstacle=np.zeros(frame.shape, dtype=bool),
        top=np.zeros(frame.shape, dtype=np.float32),
        deco_low=np.full(frame.shape, np.inf, dtype=np.float32),
        materials=materials,
        objects=[],
        kernel=disc_kernel(cfg.agent_radius),
        approach=approach,
        outdoor_ids=frozenset(r.id for r in rooms if r.name == "outdoor"),
    )
    for room in rooms:
        if room.name == "stairs":
            if not _build_stairs(b, room, doors, rng):
                raise _Rejected("stairs")
    for room in rooms:
        if room.name != "outdoor":  # a ceiling light over the middle of the room
            x0, y0, x1, y1 = room.rect
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            half = float(rng.uniform(0.15, 0.3))
            lights.append(
                ((cx - half, cy - half, ceiling - 0.03, cx + half, cy + half, ceiling), MAT_LIGHT)
            )
    if cfg.furnish:
        for room in rooms:
            if room.name not in ("closet", "outdoor"):
                for _ in range(int(rng.integers(1, 3))):
                    _place(b, room, "window", rng, tries=12)
            for cat in furn.sample_room_slots(room.name, cfg.ambiguity, rng):
                _place(b, room, cat, rng)
    # ground truth
    labels = np.array([r.label for r in rooms], dtype=np.int16)
    region = np.where(free_rooms >= 0, labels[np.maximum(free_rooms, 0)], NO_LABEL).astype(np.int16)
    occupancy = wall | b.obstacle
    navigable = _navigable(free_rooms, b.obstacle, b.kernel)
    lab, n_comp = ndimage.label(navigable)
    app_cells = [c for cells in approach.values() for c in cells]
    comp_ids = [int(lab[r, c]) for r, c in app_cells]
    if app_cells:
        if min(comp_ids) == 0 or len(set(comp_ids)) != 1:
            raise _Rejected("approach_disconnected")
        main = lab == comp_ids[0]
    else:  # a single room: its largest navigable component
        if n_comp == 0:
            raise _Rejected("single_room")
        sizes = ndimage.sum_labels(navigable, lab, index=np.arange(1, n_comp + 1))
        main = lab == int(np.argmax(sizes)) + 1
    for room in rooms:
        if not (main & (free_rooms == room.id)).any():
            raise _Rejected("room_unreachable")
    return House(
        seed=seed,
        config=cfg,
        frame=frame,
        rooms=rooms,
        objects=b.objects,
        doors=doors,
        open_pairs=sorted((min(p), max(p)) for p in plan.open_pairs),
        region_grid=region,
        room_grid=free_rooms,
        wall_grid=wall,
        occupancy_grid=occupancy,
        navigable_grid=main,
        ceiling_height=ceiling,
        materials=materials,
        static_boxes=lintels + lights,
    )


def _navigable(
    free_rooms: NDArray[np.int32], obstacle: NDArray[np.bool_], kernel: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    free = (free_rooms >= 0) & ~obstacle
    return ~ndimage.binary_dilation(~free, structure=kernel, border_value=1)


# ------------------------------------------------------------------------------------ stairs
def _build_stairs(b: _Build, room: Room, doors: list[Door], rng: np.random.Generator) -> bool:
    """Steps rising away from the room's door (0.19 m rise, 0.28 m run), landing ≥ 1 m."""
    x0, y0, x1, y1 = room.rect
    door = next((d for d in doors if room.id in (d.room_a, d.room_b)), None)
    if door is None:
        return False
    dcx, dcy = (door.rect[0] + door.rect[2]) / 2, (door.rect[1] + door.rect[3]) / 2
    # which side is the door on: nearest bbox edge
    dists = {"s": abs(dcy - y0), "n": abs(dcy - y1), "w": abs(dcx - x0), "e": abs(dcx - x1)}
    side = min(dists, key=lambda k: dists[k])
    length = (y1 - y0) if side in "sn" else (x1 - x0)
    rise, run, landing = 0.19, 0.28, 1.05
    n = min(12, int((length - landing) / run))
    if n < 3:
        return False
    parts: list[Box] = []
    for i in range(n):
        a0 = landing + i * run
        z1 = (i + 1) * rise
        if side == "s":
            parts.append((x0, y0 + a0, 0.0, x1, y1, z1))
        elif side == "n":
            parts.append((x0, y0, 0.0, x1, y1 - a0, z1))
        elif side == "w":
            parts.append((x0 + a0, y0, 0.0, x1, y1, z1))
        else:
            parts.append((x0, y0, 0.0, x1 - a0, y1, z1))
    mat = len(b.materials)
    b.materials.append(make_material(rng.choice(["wood", "stone_top"]), rng))
    for box in parts:
        _mark(b, box, room.id, obstacle=True)
    bx = (
        min(p[0] for p in parts),
        min(p[1] for p in parts),
        0.0,
        max(p[3] for p in parts),
        max(p[4] for p in parts),
        n * rise,
    )
    b.objects.append(
        SceneObject(
            len(b.objects), "stairs", room.id, bx, tuple(parts), tuple([mat] * len(parts)), True
        )
    )
    return True


def _mark(b: _Build, box: Box, room_id: int, obstacle: bool) -> None:
    r0, r1, c0, c1 = _cell_range(b.frame, box[0], box[1], box[3], box[4])
    if obstacle and box[5] > OBSTACLE_BAND[0] and box[2] < OBSTACLE_BAND[1]:
        b.obstacle[r0:r1, c0:c1] = True
    if box[5] - box[2] > 0.05 and box[2] < 1.0:
        np.maximum(b.top[r0:r1, c0:c1], box[5], out=b.top[r0:r1, c0:c1])


# ------------------------------------------------------------------------------------ furniture
def _place(b: _Build, room: Room, category: str, rng: np.random.Generator, tries: int = 25) -> bool:
    kind = furn.KINDS[category]
    xmin, ymin, xmax, ymax = room.rect
    rw, rh = xmax - xmin, ymax - ymin
    flat = kind.height[1] <= 0.05
    deco = kind.name in furn.DECORATIONS
    for _ in range(tries):
        w = float(rng.uniform(*kind.width))
        d = float(rng.uniform(*kind.depth))
        h = float(rng.uniform(*kind.height))
        if kind.placement == "center":
            side = int(rng.integers(2)) * 2  # 0: u along x, 2: u along y
            uw, ud = (w, d) if side == 0 else (d, w)
            if uw > rw - 0.3 or ud > rh - 0.3:
                continue
            cx = (xmin + xmax) / 2 + rng.uniform(-0.15, 0.15) * (rw - uw)
            cy = (ymin + ymax) / 2 + rng.uniform(-0.15, 0.15) * (rh - ud)
            ox, oy = cx - uw / 2, cy - ud / 2
            parts = [
                _local_to_world(p, "c" + str(side), ox, oy, w, d) for p in kind.build(w, d, h, rng)
            ]
        else:
            lens = np.array([rw, rw, rh, rh])
            side = int(rng.choice(4, p=lens / lens.sum()))
            wall_len = lens[side]
            if w > wall_len - 0.1:
                continue
            off = float(rng.uniform(0.0, wall_len - w))
            parts = [_side_to_world(p, side, off, room.rect, w) for p in kind.build(w, d, h, rng)]
            if category == "window" and not _exterior_behind(b, parts[0], side, room.rect):
                continue
        box = (
            min(p[0] for p in parts),
            min(p[1] for p in parts),
            min(p[2] for p in parts),
            max(p[3] for p in parts),
            max(p[4] for p in parts),
            max(p[5] for p in parts),
        )
        if not _fits(b, room, box, flat, deco, kind.placement == "wall"):
            continue
        obstacle = any(p[5] > OBSTACLE_BAND[0] and p[2] < OBSTACLE_BAND[1] for p in parts)
        if obstacle and not deco:
            saved = (b.obstacle.copy(), b.top.copy())
            for p in parts:
                _mark(b, p[:6], room.id, obstacle=True)
            if not _room_ok(b, room):
                b.obstacle, b.top = saved
                continue
        else:
            for p in parts:
                _mark(b, p[:6], room.id, obstacle=obstacle)
        if deco:
            r0, r1, c0, c1 = _cell_range(b.frame, box[0], box[1], box[3], box[4])
            np.minimum(b.deco_low[r0:r1, c0:c1], box[2], out=b.deco_low[r0:r1, c0:c1])
        mats: list[int] = []
        for fam in kind.families:
            mats.append(len(b.materials))
            b.materials.append(make_material(fam, rng))
        b.objects.append(
            SceneObject(
                id=len(b.objects),
                category=category,
                room_id=room.id,
                box=box,
                parts=tuple(p[:6] for p in parts),
                part_materials=tuple(mats[min(p[6], len(mats) - 1)] for p in parts),
                obstacle=obstacle,
            )
        )
        return True
    return False


def _side_to_world(
    p: furn.Part, side: int, off: float, rect: tuple[float, float, float, float], w: float
) -> tuple[float, float, float, float, float, float, int]:
    """Local (u along the wall, v away from it) → world, for the room's side 0=S 1=N 2=W 3=E."""
    u0, v0, z0, u1, v1, z1, slot = p
    xmin, ymin, xmax, ymax = rect
    if side == 0:
        x0, x1, y0, y1 = xmin + off + u0, xmin + off + u1, ymin + v0, ymin + v1
    elif side == 1:
        x0, x1, y0, y1 = xmax - off - u1, xmax - off - u0, ymax - v1, ymax - v0
    elif side == 2:
        x0, x1, y0, y1 = xmin + v0, xmin + v1, ymax - off - u1, ymax - off - u0
    else:
        x0, x1, y0, y1 = xmax - v1, xmax - v0, ymin + off + u0, ymin + off + u1
    return (x0, y0, z0, x1, y1, z1, slot)


def _exterior_behind(
    b: _Build, part: tuple[float, ...], side: int, rect: tuple[float, float, float, float]
) -> bool:
    """Whether the wall behind a wall-mounted part faces the outside (or an outdoor area)."""
    xmin, ymin, xmax, ymax = rect
    beyond = 0.125  # past the 10 cm wall
    n = 6
    if side in (0, 1):
        xs = np.linspace(part[0], part[3], n)
        ys = np.full(n, ymin - beyond if side == 0 else ymax + beyond)
    else:
        ys = np.linspace(part[1], part[4], n)
        xs = np.full(n, xmin - beyond if side == 2 else xmax + beyond)
    rc = b.frame.world_to_cell(np.stack([xs, ys], 1))
    if not b.frame.contains(rc).all():
        return False
    ids = b.room_grid[rc[:, 0], rc[:, 1]]
    walls = b.wall[rc[:, 0], rc[:, 1]]
    return bool(
        all((i < 0 and not w) or int(i) in b.outdoor_ids for i, w in zip(ids, walls, strict=True))
    )


def _local_to_world(
    p: furn.Part, mode: str, ox: float, oy: float, w: float, d: float
) -> tuple[float, float, float, float, float, float, int]:
    u0, v0, z0, u1, v1, z1, slot = p
    if mode == "c0":
        return (ox + u0, oy + v0, z0, ox + u1, oy + v1, z1, slot)
    return (ox + v0, oy + u0, z0, ox + v1, oy + u1, z1, slot)


def _fits(b: _Build, room: Room, box: Box, flat: bool, deco: bool, against_wall: bool) -> bool:
    """Inside the room, clear of door keep-out zones and other objects, backed by a wall."""
    gap = 0.05
    r0, r1, c0, c1 = _cell_range(b.frame, box[0] - gap, box[1] - gap, box[3] + gap, box[4] + gap)
    if r1 <= r0 or c1 <= c0:
        return False
    ir0, ir1, ic0, ic1 = _cell_range(b.frame, box[0], box[1], box[3], box[4])
    inner = b.room_grid[ir0:ir1, ic0:ic1]
    if inner.size == 0 or not (inner == room.id).all():
        return False
    if flat:
        return True
    if b.keepout[r0:r1, c0:c1].any():
        return False
    if against_wall:
        # the strip just outside the footprint on at least one side must be all wall
        rows, cols = b.frame.shape
        strips = []
        if ir0 - 1 >= 0:
            strips.append(b.wall[ir0 - 1, ic0:ic1])
        if ir1 < rows:
            strips.append(b.wall[ir1, ic0:ic1])
        if ic0 - 1 >= 0:
            strips.append(b.wall[ir0:ir1, ic0 - 1])
        if ic1 < cols:
            strips.append(b.wall[ir0:ir1, ic1])
        if not any(s.size and s.all() for s in strips):
            return False
    if deco:
        return bool(
            (b.top[ir0:ir1, ic0:ic1] < box[2]).all() and np.isinf(b.deco_low[r0:r1, c0:c1]).all()
        )
    return not bool(
        (b.top[r0:r1, c0:c1] > 0).any() or (b.deco_low[ir0:ir1, ic0:ic1] < box[5]).any()
    )


def _room_ok(b: _Build, room: Room) -> bool:
    """The room's door approach cells stay mutually reachable for the agent."""
    cells = b.approach.get(room.id, [])
    if not cells:
        return True
    rows, cols = np.nonzero(b.room_grid == room.id)
    pad = 12
    r0, r1 = max(int(rows.min()) - pad, 0), min(int(rows.max()) + pad + 1, b.frame.rows)
    c0, c1 = max(int(cols.min()) - pad, 0), min(int(cols.max()) + pad + 1, b.frame.cols)
    nav = _navigable(b.room_grid[r0:r1, c0:c1], b.obstacle[r0:r1, c0:c1], b.kernel)
    lab, _ = ndimage.label(nav)
    ids = {int(lab[r - r0, c - c0]) for r, c in cells}
    if 0 in ids or len(ids) != 1:
        return False
    comp = lab == ids.pop()
    room_nav = nav & (b.room_grid[r0:r1, c0:c1] == room.id)
    return bool((comp & room_nav).sum() >= 0.9 * room_nav.sum())
