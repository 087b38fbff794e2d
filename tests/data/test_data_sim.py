"""Extraction against the real simulator (tiny images, few steps)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from semreg.data import RegionDataset, SimHouseSource, build_split, load_manifest
from semreg.data.extract import make_extract_config


def test_sim_extraction_items_are_consistent(tmp_path: Path) -> None:
    cfg = make_extract_config(image_size=48, steps_per_house=25)
    src = SimHouseSource()
    build_split(tmp_path, "train", 1, 3, cfg, source=src)
    man = load_manifest(tmp_path)
    assert man.versions == src.versions
    ds = RegionDataset(tmp_path, "train")
    assert len(ds) == man.splits["train"].items > 0
    from semreg.sim import generate_house

    house = generate_house(3)
    for i in range(len(ds)):
        r = ds.raw(i)
        # stored pose is navigable (up to a cell), label is the majority of visible cells
        r0, c0 = house.frame.world_to_cell(r["pose"][:2])[0]
        assert house.navigable_grid[r0 - 1 : r0 + 2, c0 - 1 : c0 + 2].any()  # cell rounding
        vis = r["ego_visible"] & (r["ego_region"] >= 0)
        counts = np.bincount(r["ego_region"][vis].astype(int), minlength=14)
        assert counts[int(r["label"])] == counts.max() > 0
        # the agent's own cell (bottom centre) is free in the ground-truth ego map
        assert not r["ego_occupancy"][-1, 50]
