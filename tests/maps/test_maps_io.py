"""Map files: npz round trip, version/label checks, ROS PGM + YAML, PNG with legend."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from maps_testutil import one_hot_ego, random_ego, state_digest
from PIL import Image

from semreg.errors import FormatError
from semreg.labels import LABEL_COLORS, LABELS
from semreg.maps import (
    FORMAT_VERSION,
    GlobalRegionMap,
    export_region_png,
    export_ros_map,
    load_map,
    read_ros_map,
)


def _filled(fusion: str, **kwargs) -> GlobalRegionMap:
    rng = np.random.default_rng(0)
    gmap = GlobalRegionMap(size=301, fusion=fusion, center=(0.5, -1.0), **kwargs)
    for k in range(3):
        gmap.integrate(random_ego(rng), np.array([0.5 + 0.2 * k, -1.0, 0.3 * k]))
    return gmap


@pytest.mark.parametrize(
    ("fusion", "kwargs"),
    [
        ("moving_average", {"fusion_params": {"mode": "count"}}),
        ("bayesian", {"fusion_params": {"temperature": 2.0, "max_log_ratio": 5.0}}),
        ("dirichlet", {"fusion_params": {"length_scale": 0.1}, "occupancy": "log_odds"}),
        ("dirichlet", {"keep_keyframes": True}),
    ],
)
def test_round_trip_is_bit_exact(tmp_path: Path, fusion: str, kwargs: dict) -> None:
    gmap = _filled(fusion, **kwargs)
    path = tmp_path / "map.npz"
    gmap.save(path)
    back = GlobalRegionMap.load(path)
    assert state_digest(back) == state_digest(gmap)
    assert back.fusion.params() == gmap.fusion.params()
    assert back.occupancy_layer.params() == gmap.occupancy_layer.params()
    assert back.frame == gmap.frame and back.labels == LABELS
    assert back.keyframes.ids == gmap.keyframes.ids
    np.testing.assert_array_equal(back.probabilities(), gmap.probabilities())
    if gmap.keep_keyframes:  # the loaded map can still be rebuilt
        back.rebuild({k: f.pose for k, f in zip(back.keyframes.ids, back.keyframes, strict=True)})
        assert state_digest(back) == state_digest(gmap)
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left nothing behind


def _rewrite(src: Path, dst: Path, **changes) -> None:
    with np.load(src, allow_pickle=False) as data:
        files = {k: data[k] for k in data.files}
    meta = json.loads(str(files["meta"]))
    for key, value in changes.items():
        if key == "format_version":
            files["format_version"] = np.array(value)
            meta["format_version"] = value
        elif key == "labels":
            files["labels"] = np.array(value)
            meta["labels"] = value
        else:
            meta[key] = value
    files["meta"] = np.array(json.dumps(meta))
    np.savez(dst, **files)


def test_foreign_files_are_refused(tmp_path: Path) -> None:
    gmap = _filled("dirichlet")
    path = tmp_path / "map.npz"
    gmap.save(path)
    _rewrite(path, tmp_path / "v2.npz", format_version=FORMAT_VERSION + 1)
    with pytest.raises(FormatError, match="version"):
        load_map(tmp_path / "v2.npz")
    other = list(LABELS)
    other[0] = "toilet"
    _rewrite(path, tmp_path / "labels.npz", labels=other)
    with pytest.raises(FormatError, match="labels"):
        load_map(tmp_path / "labels.npz")
    _rewrite(path, tmp_path / "size.npz", size=401)
    with pytest.raises(FormatError):
        load_map(tmp_path / "size.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(FormatError):
        load_map(tmp_path / "junk.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(FormatError, match="not a semreg map"):
        load_map(tmp_path / "plain.npz")
    with pytest.raises(FormatError):
        load_map(tmp_path / "missing.npz")


def test_ros_map_export_reads_back(tmp_path: Path) -> None:
    gmap = GlobalRegionMap(size=301)
    ego = one_hot_ego(1)
    ego[0, :10] = 1.0  # a wall across the far end
    gmap.integrate(ego, np.array([0.0, 0.0, math.pi / 2]))
    pgm, yaml = export_ros_map(gmap, tmp_path / "occ")
    assert pgm.name == "occ.pgm" and yaml.name == "occ.yaml"
    assert "image: occ.pgm" in yaml.read_text()
    grid, frame = read_ros_map(yaml)
    assert frame.resolution == gmap.resolution
    # Every cell of the exported grid sits on the global lattice and agrees with the map.
    centres = frame.cell_to_world(np.argwhere(np.ones(grid.shape, bool)))
    rc = gmap.frame.world_to_cell(centres)
    np.testing.assert_allclose(gmap.frame.cell_to_world(rc), centres, atol=1e-9)
    occ = gmap.occupancy()[rc[:, 0], rc[:, 1]]
    explored = gmap.explored()[rc[:, 0], rc[:, 1]] >= 0.5
    expect = np.where(~explored, -1, np.where(occ >= 0.65, 100, 0))
    np.testing.assert_array_equal(grid.ravel(), expect)
    assert (grid == 100).sum() == 10 * 101 and (grid == 0).sum() == 91 * 101


def test_region_png_has_legend(tmp_path: Path) -> None:
    gmap = GlobalRegionMap(size=301)
    gmap.integrate(one_hot_ego(3), np.zeros(3))
    out = export_region_png(gmap, tmp_path / "regions.png", scale=2)
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[1] > 2 * 101 + 100  # map plus legend panel
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    assert tuple(int(v) for v in LABEL_COLORS[3]) in colours
