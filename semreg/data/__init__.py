"""Offline observation–map dataset: extraction with the explorer, shards, manifest, torch
``Dataset``."""

from __future__ import annotations

from semreg.data.dataset import RegionDataset, train_val_mask
from semreg.data.egomap import EgoGroundTruth, EgoMapper, ego_map_from_layers, majority_label
from semreg.data.extract import (
    BuildReport,
    Deduper,
    ExtractConfig,
    HouseItems,
    HouseSource,
    SimHouseSource,
    build_split,
    collect_items,
    make_extract_config,
    verify_dataset,
)
from semreg.data.manifest import FORMAT_VERSION, Manifest, Split, SplitInfo, load_manifest
from semreg.data.shards import open_shard, read_shard_meta

__all__ = [
    "FORMAT_VERSION",
    "BuildReport",
    "Deduper",
    "EgoGroundTruth",
    "EgoMapper",
    "ExtractConfig",
    "HouseItems",
    "HouseSource",
    "Manifest",
    "RegionDataset",
    "SimHouseSource",
    "Split",
    "SplitInfo",
    "build_split",
    "collect_items",
    "ego_map_from_layers",
    "load_manifest",
    "majority_label",
    "make_extract_config",
    "open_shard",
    "read_shard_meta",
    "train_val_mask",
    "verify_dataset",
]
