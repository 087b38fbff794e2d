"""Shard files: round trip, corruption and version checks, no overwrite."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semreg.data.shards import (
    FIELD_DTYPES,
    item_shapes,
    open_shard,
    read_shard_meta,
    remove_stale_temporaries,
    write_shard,
)
from semreg.errors import DataError, FormatError


def _items(n: int, s: int = 8, l_: int = 5, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    shapes = item_shapes(s, l_)
    out = {}
    for k, dt in FIELD_DTYPES.items():
        shape = (n, *shapes[k])
        if dt == "bool":
            out[k] = rng.random(shape) < 0.5
        elif dt.startswith("float"):
            out[k] = rng.random(shape).astype(dt)
        else:
            out[k] = rng.integers(0, 14, shape).astype(dt)
    return out


def test_round_trip_memory_mapped(tmp_path: Path) -> None:
    items = _items(6)
    write_shard(tmp_path, 7, items, {"note": "x"}, 8, 5)
    got = open_shard(tmp_path / "house_0000007", verify=True)
    for k, v in items.items():
        assert isinstance(got[k], np.memmap)
        assert np.array_equal(got[k], v)
    assert read_shard_meta(tmp_path / "house_0000007")["count"] == 6
    with pytest.raises(DataError, match="already exists"):
        write_shard(tmp_path, 7, items, {}, 8, 5)


def test_wrong_shapes_are_refused(tmp_path: Path) -> None:
    items = _items(3)
    items["depth"] = items["depth"][:, :4]
    with pytest.raises(DataError):
        write_shard(tmp_path, 1, items, {}, 8, 5)
    assert not any(tmp_path.iterdir())


def test_corrupt_and_foreign_shards_are_reported(tmp_path: Path) -> None:
    write_shard(tmp_path, 1, _items(4), {}, 8, 5)
    d = tmp_path / "house_0000001"
    raw = bytearray((d / "rgb.npy").read_bytes())
    raw[-1] ^= 0xFF  # flip payload bits: only the CRC notices
    (d / "rgb.npy").write_bytes(bytes(raw))
    open_shard(d)  # header intact: opens
    with pytest.raises(FormatError, match="CRC"):
        open_shard(d, verify=True)
    (d / "depth.npy").write_bytes(b"garbage")
    with pytest.raises(FormatError, match="corrupt"):
        open_shard(d)
    write_shard(tmp_path, 2, _items(4), {}, 8, 5)
    d2 = tmp_path / "house_0000002"
    meta = json.loads((d2 / "meta.json").read_text())
    meta["format_version"] = 99
    (d2 / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(FormatError, match="format_version"):
        open_shard(d2)


def test_stale_temporaries_are_cleaned(tmp_path: Path) -> None:
    import os
    import subprocess

    proc = subprocess.Popen(["sleep", "0"])
    proc.wait()  # a finished process: its pid is free
    (tmp_path / f".house_0000003.tmp-{proc.pid}").mkdir()
    live = tmp_path / f".house_0000004.tmp-{os.getppid()}"  # a live writer: kept
    live.mkdir()
    assert remove_stale_temporaries(tmp_path) == 1
    assert [p.name for p in tmp_path.iterdir()] == [live.name]


def test_verify_dataset_finds_a_corrupt_shard(tmp_path: Path) -> None:
    from data_fixtures import GridWorldSource

    from semreg.data import build_split, verify_dataset
    from semreg.data.extract import make_extract_config

    cfg = make_extract_config(image_size=32, steps_per_house=20)
    rep = build_split(tmp_path, "train", 2, 0, cfg, source=GridWorldSource())
    assert verify_dataset(tmp_path) == rep.items_built
    f = tmp_path / "train" / "house_0000001" / "label.npy"
    raw = bytearray(f.read_bytes())
    raw[-1] ^= 0x01
    f.write_bytes(bytes(raw))
    with pytest.raises(FormatError, match="house_0000001"):
        verify_dataset(tmp_path)
