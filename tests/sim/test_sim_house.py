"""House generator invariants over many seeds (generation only, no rendering)."""

from __future__ import annotations

import collections
from functools import cache

import numpy as np
import pytest
from scipy import ndimage

from semreg.errors import SemregError, SimError
from semreg.labels import LABEL_TO_ID, LABELS
from semreg.sim import House, HouseConfig, generate_house
from semreg.sim.furniture import GENERIC_POOL, KINDS, ROOM_FURNITURE, sample_room_slots
from semreg.sim.layout import sample_plan
from semreg.sim.materials import SIGNATURE, sample_room_materials

SEEDS = list(range(24))


@cache
def house(seed: int) -> House:
    return generate_house(seed)


def _outside(h: House) -> np.ndarray:
    """Non-wall cells outside every room that connect to the grid border."""
    empty = (h.room_grid < 0) & ~h.wall_grid
    lab, _ = ndimage.label(empty)
    border = set(np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])).tolist())
    border.discard(0)
    return np.isin(lab, list(border))


@pytest.mark.parametrize("seed", SEEDS)
def test_grids_tile_the_house(seed: int) -> None:
    h = house(seed)
    rg, wall = h.room_grid, h.wall_grid
    assert rg.shape == h.frame.shape == h.region_grid.shape == h.navigable_grid.shape
    assert rg.dtype == np.int32 and h.region_grid.dtype == np.int16
    assert not (wall & (rg >= 0)).any()
    labels = h.room_labels
    expect = np.where(rg >= 0, labels[np.maximum(rg, 0)], -1)
    np.testing.assert_array_equal(h.region_grid, expect)
    # no holes: every cell that is neither room nor wall is outside the house
    empty = (rg < 0) & ~wall
    np.testing.assert_array_equal(empty, _outside(h))
    # every room id is used and matches its cell count
    counts = np.bincount(rg[rg >= 0], minlength=len(h.rooms))
    assert [r.cells for r in h.rooms] == counts.tolist()
    assert all(r.id == i for i, r in enumerate(h.rooms))


@pytest.mark.parametrize("seed", SEEDS[:12])
def test_walls_are_ten_centimetres(seed: int) -> None:
    h = house(seed)
    rg, wall = h.room_grid, h.wall_grid
    # at most 2 thick: every wall cell has a non-wall cell among its 8 neighbours
    interior = ndimage.binary_erosion(wall, structure=np.ones((3, 3)), border_value=1)
    assert not interior.any()
    # at least 2 thick: no room|wall|other-room pattern and no direct contact between rooms
    # other than open-plan pairs and door openings
    open_pairs = {tuple(p) for p in h.open_pairs}
    door_mask = np.zeros_like(wall)
    for d in h.doors:
        r0, c0 = h.frame.world_to_cell([[d.rect[0], d.rect[3]]])[0]
        r1, c1 = h.frame.world_to_cell([[d.rect[2], d.rect[1]]])[0]
        door_mask[r0 : r1 + 1, c0 : c1 + 1] = True
    for a, b, da, db in (
        (rg[:, :-1], rg[:, 1:], door_mask[:, :-1], door_mask[:, 1:]),
        (rg[:-1, :], rg[1:, :], door_mask[:-1, :], door_mask[1:, :]),
    ):
        touch = (a >= 0) & (b >= 0) & (a != b) & ~(da & db)
        pairs = {(int(min(x, y)), int(max(x, y))) for x, y in zip(a[touch], b[touch], strict=True)}
        assert pairs <= open_pairs
    for a, mid, b in (
        (rg[:, :-2], wall[:, 1:-1], rg[:, 2:]),
        (rg[:-2, :], wall[1:-1, :], rg[2:, :]),
    ):
        assert not ((a >= 0) & mid & (b >= 0) & (a != b)).any()


@pytest.mark.parametrize("seed", SEEDS)
def test_every_room_reachable_and_doors_clear(seed: int) -> None:
    h = house(seed)
    nav = h.navigable_grid
    assert not (nav & h.occupancy_grid).any()
    assert not (nav & (h.room_grid < 0)).any()
    _, n = ndimage.label(nav)
    assert n == 1
    for room in h.rooms:
        assert (nav & (h.room_grid == room.id)).any(), f"room {room.id} {room.name} unreachable"
    for d in h.doors:
        centre = ((d.rect[0] + d.rect[2]) / 2, (d.rect[1] + d.rect[3]) / 2)
        pts = np.array([centre, *d.approach])
        r, c, inside = h.world_to_cell(pts)
        assert inside.all() and nav[r, c].all()
        assert h.is_free(pts).all()
        assert d.open_plan or d.width >= 0.9 - 1e-9
    # the disc test agrees with the navigable grid at cell centres
    rng = np.random.default_rng(seed)
    rr = rng.integers(0, h.frame.rows, 400)
    cc = rng.integers(0, h.frame.cols, 400)
    centres = h.frame.cell_to_world(np.stack([rr, cc], 1))
    free = h.is_free(centres)
    assert (free[nav[rr, cc]]).all()


@pytest.mark.parametrize("seed", SEEDS)
def test_room_type_priors(seed: int) -> None:
    h = house(seed)
    outside = ndimage.binary_dilation(_outside(h), iterations=3)
    by_label = collections.defaultdict(list)
    for r in h.rooms:
        by_label[r.name].append(r)
    for g in by_label["garage"]:
        assert (outside & (h.room_grid == g.id)).any(), "garage must lie on the perimeter"
    for c in by_label["closet"]:
        partners = {
            d.room_a if d.room_b == c.id else d.room_b
            for d in h.doors
            if c.id in (d.room_a, d.room_b)
        }
        assert partners and all(h.rooms[p].name in ("bedroom", "hallway") for p in partners)
    for hall in by_label["hallway"]:
        w, d = hall.rect[2] - hall.rect[0], hall.rect[3] - hall.rect[1]
        assert max(w, d) >= 2 * min(w, d)
    for s in by_label["stairs"]:
        steps = [o for o in h.objects if o.category == "stairs" and o.room_id == s.id]
        assert len(steps) == 1 and len(steps[0].parts) >= 3
        tops = [p[5] for p in steps[0].parts]
        assert tops == sorted(tops) and tops[0] > 0.1
    assert len(by_label["living room"]) == 1 and len(by_label["kitchen"]) == 1


@pytest.mark.parametrize("seed", SEEDS[:12])
def test_objects_inside_rooms_and_in_occupancy(seed: int) -> None:
    h = house(seed)
    for o in h.objects:
        assert o.category in KINDS or o.category == "stairs"
        x0, y0, x1, y1 = h.rooms[o.room_id].rect
        assert x0 - 1e-6 <= o.box[0] < o.box[3] <= x1 + 1e-6
        assert y0 - 1e-6 <= o.box[1] < o.box[4] <= y1 + 1e-6
        for p in o.parts:
            if p[5] > 0.10 and p[2] < 1.5 and (p[3] - p[0]) > 0.06 and (p[4] - p[1]) > 0.06:
                centre = [[(p[0] + p[3]) / 2, (p[1] + p[4]) / 2]]
                r, c, _ = h.world_to_cell(centre)
                assert h.occupancy_grid[r, c].all()


@pytest.mark.parametrize("seed", SEEDS[:12])
def test_furniture_keeps_doors_clear(seed: int) -> None:
    h = house(seed)
    for d in h.doors:
        x0, y0, x1, y1 = d.rect
        vertical = (x1 - x0) < (y1 - y0)  # the opening spans y: people pass along x
        zone = (x0 - 0.5, y0, x1 + 0.5, y1) if vertical else (x0, y0 - 0.5, x1, y1 + 0.5)
        for o in h.objects:
            if not o.obstacle or o.category in ("mirror", "painting", "window"):
                continue
            bx0, by0, _, bx1, by1, _ = o.box
            overlap = bx0 < zone[2] and zone[0] < bx1 and by0 < zone[3] and zone[1] < by1
            assert not overlap, f"{o.category} blocks door {d}"


def test_deterministic() -> None:
    a, b = generate_house(5), generate_house(5)
    for name in ("region_grid", "room_grid", "occupancy_grid", "navigable_grid", "wall_grid"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.objects == b.objects and a.rooms == b.rooms and a.materials == b.materials
    c = generate_house(6)
    assert c.region_grid.shape != a.region_grid.shape or (c.region_grid != a.region_grid).any()


def test_label_coverage_and_frequencies() -> None:
    counts: collections.Counter[str] = collections.Counter()
    n = 400
    for s in range(n):
        plan = sample_plan(np.random.default_rng(s))
        counts.update(r.label for r in plan.rooms)
    assert set(counts) == set(LABELS)
    assert counts["bedroom"] > 5 * counts["gym"] and counts["bathroom"] > 5 * counts["library"]
    assert counts["living room"] == counts["kitchen"] == n


def _tv(a: list[str], b: list[str]) -> float:
    keys = set(a) | set(b)
    return 0.5 * sum(abs(a.count(k) / len(a) - b.count(k) / len(b)) for k in keys)


def test_ambiguity_knob_mixes_cues() -> None:
    rng = np.random.default_rng(0)
    assert len(set(SIGNATURE.values())) == len(SIGNATURE)  # a = 0: one look per type

    def walls(label: str, a: float) -> list[str]:
        return [sample_room_materials(label, a, rng).wall.family for _ in range(600)]

    assert set(walls("bathroom", 0.0)) == {SIGNATURE["bathroom"][2]}
    # distance between two types' wall distributions shrinks as ambiguity grows
    d = [_tv(walls("bathroom", a), walls("bedroom", a)) for a in (0.0, 0.5, 1.0)]
    assert d[0] == 1.0 and d[0] > d[1] > d[2] and d[2] < 0.12
    own = {k for k, *_ in ROOM_FURNITURE["bathroom"]}
    sharp_f = {c for _ in range(200) for c in sample_room_slots("bathroom", 0.0, rng)}
    mixed_f = [c for _ in range(200) for c in sample_room_slots("bathroom", 1.0, rng)]
    assert sharp_f <= own and "toilet" in sharp_f
    assert set(mixed_f) <= set(GENERIC_POOL) and "toilet" not in mixed_f


def test_label_at_and_sampling() -> None:
    h = house(0)
    rng = np.random.default_rng(1)
    rr = rng.integers(0, h.frame.rows, 500)
    cc = rng.integers(0, h.frame.cols, 500)
    xy = h.frame.cell_to_world(np.stack([rr, cc], 1))
    np.testing.assert_array_equal(h.label_at(xy), h.region_grid[rr, cc])
    assert (h.label_at([[1e4, 1e4], [-1e4, 0.0]]) == -1).all()
    poses = np.array([h.sample_navigable_pose(rng) for _ in range(50)])
    assert h.is_free(poses[:, :2]).all()
    assert (np.abs(poses[:, 2]) <= np.pi).all()
    assert (h.label_at(poses[:, :2]) >= 0).all()
    s = h.stats()
    assert s["rooms"] == len(h.rooms) and s["objects"] == len(h.objects)


@pytest.mark.parametrize("bad", ["3", 1.5, True, None, -1])
def test_bad_seeds(bad: object) -> None:
    with pytest.raises(SimError, match="seed"):
        generate_house(bad)  # type: ignore[arg-type]


def test_bad_config() -> None:
    with pytest.raises(SimError, match="ambiguity"):
        HouseConfig(ambiguity=1.5)
    with pytest.raises(SemregError):
        generate_house(0, config="x")  # type: ignore[arg-type]
    with pytest.raises(SimError):
        house(0).sample_navigable_pose(0)  # type: ignore[arg-type]


def test_label_ids_are_semreg_labels() -> None:
    h = house(1)
    for r in h.rooms:
        assert LABEL_TO_ID[r.name] == r.label


def test_queries_refuse_bad_points_and_radius() -> None:
    h = house(0)
    inside = h.frame.cell_to_world(np.argwhere(h.navigable_grid)[:1])
    assert h.is_free(inside[0]).shape == (1,)  # a flat (2,) point is one point
    for bad in ([[np.nan, 0.0]], [[0.0, np.inf]], [[1.0]], [[1.0, 2.0, 3.0]], "ab", [[[0.0, 0.0]]]):
        for query in (h.is_free, h.label_at, h.room_at):
            with pytest.raises(SimError, match="points"):
                query(bad)
    for rad in (0.0, -0.1, np.nan, np.inf, True, "0.2"):
        with pytest.raises(SimError, match="radius"):
            h.is_free(inside, radius=rad)  # type: ignore[arg-type]
    # a bigger disc is never freer than a smaller one
    rng = np.random.default_rng(0)
    pts = h.frame.cell_to_world(np.argwhere(h.room_grid >= 0)[rng.integers(0, 1000, 300)])
    small, big = h.is_free(pts, radius=0.1), h.is_free(pts, radius=0.3)
    assert not (big & ~small).any() and small.sum() > big.sum()
