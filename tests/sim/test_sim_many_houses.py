"""House invariants over a few hundred seeds (unfurnished: same room layout, 10x faster).

Furnished houses are checked on fewer seeds in test_sim_house.py; here the point is the
population: tiling, reachability and door widths in every house, and label coverage and
frequencies across all of them.
"""

from __future__ import annotations

import collections
from functools import cache

import numpy as np
from scipy import ndimage

from semreg.labels import LABELS
from semreg.sim import House, HouseConfig, generate_house

N_HOUSES = 300
FIRST_SEED = 5000


@cache
def population() -> tuple[House, ...]:
    cfg = HouseConfig(furnish=False)
    return tuple(generate_house(s, cfg) for s in range(FIRST_SEED, FIRST_SEED + N_HOUSES))


def test_every_house_tiles_and_is_reachable() -> None:
    for h in population():
        rg, nav, wall = h.room_grid, h.navigable_grid, h.wall_grid
        assert not (wall & (rg >= 0)).any(), h.seed
        expect = np.where(rg >= 0, h.room_labels[np.maximum(rg, 0)], -1)
        np.testing.assert_array_equal(h.region_grid, expect, err_msg=f"seed {h.seed}")
        assert not (nav & (h.occupancy_grid | (rg < 0))).any(), h.seed
        _, n = ndimage.label(nav)
        assert n == 1, f"seed {h.seed}: {n} navigable components"
        reached = np.bincount(rg[nav], minlength=len(h.rooms))
        assert (reached > 0).all(), f"seed {h.seed}: rooms {np.flatnonzero(reached == 0)}"
        for d in h.doors:
            assert d.open_plan or d.width >= 0.9 - 1e-9, (h.seed, d)
        # the agent-radius disc test agrees with the navigable grid
        idx = np.argwhere(nav)[:: max(1, int(nav.sum()) // 200)]
        assert h.is_free(h.frame.cell_to_world(idx)).all(), h.seed


def test_label_coverage_and_frequencies_over_generated_houses() -> None:
    counts: collections.Counter[str] = collections.Counter()
    houses_with: collections.Counter[str] = collections.Counter()
    for h in population():
        names = [r.name for r in h.rooms]
        counts.update(names)
        houses_with.update(set(names))
    missing = set(LABELS) - set(counts)
    assert not missing, f"labels never generated in {N_HOUSES} houses: {sorted(missing)}"
    # every house has one living room and one kitchen (the seed's home prior)
    assert houses_with["living room"] == houses_with["kitchen"] == N_HOUSES
    # common rooms are common, special rooms rare (roughly like real homes)
    assert counts["bedroom"] > 5 * counts["gym"]
    assert counts["bathroom"] > 5 * counts["library"]
    assert counts["bedroom"] >= N_HOUSES and counts["bathroom"] >= N_HOUSES
    assert 0 < houses_with["gym"] < 0.25 * N_HOUSES
    # the optional parts of a house are optional
    for opt in ("outdoor", "garage", "stairs"):
        assert 0.05 * N_HOUSES < houses_with[opt] < 0.95 * N_HOUSES, opt


def test_population_is_deterministic() -> None:
    cfg = HouseConfig(furnish=False)
    for h in population()[:: N_HOUSES // 5]:
        again = generate_house(h.seed, cfg)
        np.testing.assert_array_equal(again.room_grid, h.room_grid)
        assert [r.rect for r in again.rooms] == [r.rect for r in h.rooms]


def test_open_plan_joins_public_rooms_sometimes() -> None:
    public = {"living room", "dining room", "kitchen"}
    with_open_kitchen = 0
    for h in population():
        pairs = [{h.rooms[a].name, h.rooms[b].name} for a, b in h.open_pairs]
        for p in pairs:  # open plan only inside the public zone or onto its corridor
            assert p <= public | {"hallway"} and p & public, (h.seed, p)
        with_open_kitchen += any(p <= public and len(p) == 2 for p in pairs)
    # the paper's "open kitchen" case is common but not universal
    assert 0.3 * N_HOUSES < with_open_kitchen < 0.9 * N_HOUSES
