"""Building, resuming and refusing: splits, seeds, versions, interruptions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from data_fixtures import GridWorldSource

from semreg.data import FORMAT_VERSION, RegionDataset, build_split, load_manifest
from semreg.data.extract import ExtractConfig, make_extract_config
from semreg.data.shards import open_shard, shard_name
from semreg.errors import ConfigError, DataError, FormatError


def _cfg(**kw: object) -> ExtractConfig:
    args: dict[str, object] = {"image_size": 32, "steps_per_house": 30}
    args.update(kw)
    return make_extract_config(**args)


def _snapshot(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_build_counts_and_dataset(tmp_path: Path) -> None:
    rep = build_split(tmp_path, "train", 3, 0, _cfg(), source=GridWorldSource())
    man = load_manifest(tmp_path)
    info = man.splits["train"]
    assert rep.houses_built == 3 and info.houses == 3
    assert sum(info.per_label.values()) == info.items == rep.items_built > 0
    ds = RegionDataset(tmp_path, "train", image_size=16)
    assert len(ds) == info.items
    item = ds[0]
    assert item["rgb"].shape == (3, 16, 16) and item["depth"].shape == (1, 16, 16)
    assert item["ego_map"].shape == (16, 101, 101)
    counts = np.bincount(ds.labels, minlength=14)
    assert {n: int(c) for n, c in zip(info.per_label, counts, strict=True)} == info.per_label


def test_splits_are_disjoint_by_house_and_overlap_refused(tmp_path: Path) -> None:
    src = GridWorldSource()
    build_split(tmp_path, "train", 3, 0, _cfg(), source=src)
    build_split(tmp_path, "val", 2, 10, _cfg(), source=src)
    train = RegionDataset(tmp_path, "train", with_ego_map=False)
    val = RegionDataset(tmp_path, "val", with_ego_map=False)
    th = {int(train[i]["house"]) for i in range(len(train))}
    vh = {int(val[i]["house"]) for i in range(len(val))}
    assert th and vh and not th & vh
    with pytest.raises(DataError, match="unknown split"):
        RegionDataset(tmp_path, "test")
    before = _snapshot(tmp_path)
    with pytest.raises(DataError, match="overlap"):
        build_split(tmp_path, "val", 3, 2, _cfg(), source=src)
    with pytest.raises(DataError, match="overlap"):
        build_split(tmp_path, "train", 5, 8, _cfg(), source=src)
    assert _snapshot(tmp_path) == before  # nothing written


def test_train_val_is_a_stable_subset_of_train(tmp_path: Path) -> None:
    build_split(tmp_path, "train", 4, 0, _cfg(steps_per_house=60), source=GridWorldSource())
    train = RegionDataset(tmp_path, "train", with_ego_map=False)
    tv = RegionDataset(tmp_path, "train-val", with_ego_map=False)
    key = lambda d, i: (int(d[i]["house"]), int(d[i]["step"]))  # noqa: E731
    tkeys = {key(train, i) for i in range(len(train))}
    vkeys = {key(tv, i) for i in range(len(tv))}
    assert vkeys <= tkeys
    assert len(vkeys) < 0.2 * len(tkeys)
    # growing train keeps earlier members
    build_split(tmp_path, "train", 2, 4, _cfg(steps_per_house=60), source=GridWorldSource())
    tv2 = RegionDataset(tmp_path, "train-val", with_ego_map=False)
    assert vkeys <= {key(tv2, i) for i in range(len(tv2))}


def test_bad_requests_are_refused_before_writing(tmp_path: Path) -> None:
    src = GridWorldSource()
    with pytest.raises(DataError, match="unknown split"):
        build_split(tmp_path / "a", "test", 1, 0, _cfg(), source=src)
    with pytest.raises(DataError, match="derived"):
        build_split(tmp_path / "a", "train-val", 1, 0, _cfg(), source=src)
    with pytest.raises(DataError, match="exceeds"):
        _cfg(items_per_house=40)
    with pytest.raises(ConfigError):
        make_extract_config(image_size=3)
    assert not (tmp_path / "a").exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="not empty"):
        build_split(other, "train", 1, 0, _cfg(), source=src)
    assert [p.name for p in other.iterdir()] == ["notes.txt"]


def test_other_config_version_or_format_is_refused(tmp_path: Path) -> None:
    build_split(tmp_path, "train", 1, 0, _cfg(), source=GridWorldSource())
    before = _snapshot(tmp_path)
    with pytest.raises(DataError, match="another extraction config"):
        build_split(tmp_path, "train", 2, 0, _cfg(steps_per_house=31), source=GridWorldSource())
    with pytest.raises(DataError, match="generator versions"):
        build_split(tmp_path, "val", 1, 5, _cfg(), source=GridWorldSource(version="gw-2"))
    man = json.loads((tmp_path / "manifest.json").read_text())
    man["format_version"] = FORMAT_VERSION + 1
    (tmp_path / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(FormatError, match="format_version"):
        build_split(tmp_path, "train", 2, 0, _cfg(), source=GridWorldSource())
    with pytest.raises(FormatError):
        RegionDataset(tmp_path, "train")
    after = _snapshot(tmp_path)
    after.pop("manifest.json")
    before.pop("manifest.json")
    assert after == before


def test_resume_after_interruption_has_no_duplicates(tmp_path: Path) -> None:
    ref = tmp_path / "ref"
    build_split(ref, "train", 4, 0, _cfg(), source=GridWorldSource())
    part = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt):
        build_split(part, "train", 4, 0, _cfg(), source=GridWorldSource(fail_at=2))
    assert load_manifest(part).splits["train"].houses == 2
    src = GridWorldSource()
    rep = build_split(part, "train", 4, 0, _cfg(), source=src)
    assert src.made == [2, 3]  # only the missing houses were run
    assert rep.houses_skipped == 2
    a, b = load_manifest(ref).splits["train"], load_manifest(part).splits["train"]
    assert a.shards == b.shards and a.per_label == b.per_label
    for seed in range(4):
        x = open_shard(ref / "train" / shard_name(seed))
        y = open_shard(part / "train" / shard_name(seed))
        for k in x:
            assert np.array_equal(x[k], y[k]), k
    keys = [(int(h), int(s)) for h, s in _keys(RegionDataset(part, "train", with_ego_map=False))]
    assert len(keys) == len(set(keys))


def _keys(ds: RegionDataset) -> list[tuple[int, int]]:
    return [(int(ds[i]["house"]), int(ds[i]["step"])) for i in range(len(ds))]


def test_noise_is_seeded_per_item(tmp_path: Path) -> None:
    build_split(tmp_path, "train", 1, 0, _cfg(), source=GridWorldSource())
    clean = RegionDataset(tmp_path, "train", with_ego_map=False)
    noisy = RegionDataset(tmp_path, "train", noise="seed_noisy", seed=3, with_ego_map=False)
    again = RegionDataset(tmp_path, "train", noise="seed_noisy", seed=3, with_ego_map=False)
    a, b, c = clean[0], noisy[0], again[0]
    assert not np.array_equal(a["depth"].numpy(), b["depth"].numpy())
    assert np.array_equal(b["depth"].numpy(), c["depth"].numpy())
    assert np.array_equal(b["rgb"].numpy(), c["rgb"].numpy())
    again.set_epoch(1)
    assert not np.array_equal(b["depth"].numpy(), again[0]["depth"].numpy())


def test_dataset_pickles_for_loader_workers(tmp_path: Path) -> None:
    import pickle

    build_split(tmp_path, "train", 1, 0, _cfg(), source=GridWorldSource())
    ds = RegionDataset(tmp_path, "train", with_ego_map=False)
    first = ds[0]
    clone = pickle.loads(pickle.dumps(ds))
    again = clone[0]
    assert np.array_equal(first["rgb"].numpy(), again["rgb"].numpy())
    assert int(first["label"]) == int(again["label"])


def test_reader_notices_a_dataset_replaced_under_it(tmp_path: Path) -> None:
    root = tmp_path / "d"
    build_split(root, "train", 1, 0, _cfg(), source=GridWorldSource())
    ds = RegionDataset(root, "train", with_ego_map=False)
    root.rename(tmp_path / "old")
    build_split(root, "train", 1, 0, _cfg(), source=GridWorldSource(version="gw-2"))
    with pytest.raises(FormatError, match="changed under the reader"):
        ds[0]
