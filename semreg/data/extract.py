"""Extraction: run the explorer in many houses and store deduplicated observation–map items.

For each house seed the explorer (fed the simulator's ground-truth pose as its pose estimate:
extraction is noise-free) runs for ``steps_per_house`` steps. An observation becomes an item
only when the agent has not visited the same position (within ``dedupe_distance`` metres) and
orientation (within ``dedupe_angle`` radians) earlier in that house (the seed's rule), and only
when its majority region label exists (some visible cell carries one of the 14 labels; the
label set is already the seed's filtered 14, so no further label filtering is needed).

:func:`build_split` is the resumable driver: one shard per house, committed atomically; houses
whose shard exists are skipped, so an interrupted build continues where it stopped.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from semreg.data.egomap import EgoMapper, HouseGrids
from semreg.data.manifest import (
    BUILDABLE,
    Manifest,
    Split,
    SplitInfo,
    add_shard,
    config_hash,
    load_manifest,
    manifest_path,
    merge_ranges,
    ranges_overlap,
    save_manifest,
    scan_split,
)
from semreg.data.shards import (
    FIELD_DTYPES,
    item_shapes,
    open_shard,
    read_shard_meta,
    remove_stale_temporaries,
    shard_name,
    write_shard,
)
from semreg.errors import ConfigError, DataError, FormatError
from semreg.explore.explorer import EXPLORER_VERSION, Explorer, ExplorerConfig
from semreg.geometry import Intrinsics, as_pose, wrap_angle
from semreg.labels import LABELS, NO_LABEL

log = logging.getLogger(__name__)


class ExtractConfig(BaseModel):
    """What defines a dataset's items (saved in the manifest; a folder holds one config)."""

    model_config = ConfigDict(extra="forbid")
    image_size: int = Field(default=224, ge=16, le=1024, description="square image side, pixels")
    hfov_deg: float = Field(default=90.0, gt=0, lt=180)
    camera_height: float = Field(default=1.25, gt=0)
    steps_per_house: int = Field(default=200, ge=1, description="explorer steps per house")
    items_per_house: int | None = Field(default=None, ge=1, description="cap on items per house")
    dedupe_distance: float = Field(default=0.1, ge=0, description="metres")
    dedupe_angle: float = Field(default=0.1, ge=0, description="radians")
    map_size: int = Field(default=101, ge=3, description="ego map cells per side (odd)")
    map_resolution: float = Field(default=0.05, gt=0)
    explorer: ExplorerConfig = Field(default_factory=ExplorerConfig)
    house: dict[str, Any] = Field(default_factory=dict, description="HouseConfig overrides")


def make_extract_config(**kwargs: Any) -> ExtractConfig:
    """Build an :class:`ExtractConfig`, turning validation failures into ConfigError."""
    try:
        cfg = ExtractConfig(**kwargs)
    except ValidationError as exc:
        raise ConfigError(f"bad extraction config: {exc}") from None
    if cfg.map_size % 2 == 0:
        raise ConfigError(f"map_size must be odd, got {cfg.map_size}")
    if cfg.items_per_house is not None and cfg.items_per_house > cfg.steps_per_house + 1:
        raise DataError(
            f"items_per_house={cfg.items_per_house} exceeds what a house can give: "
            f"{cfg.steps_per_house} steps yield at most {cfg.steps_per_house + 1} observations"
        )
    return cfg


class Deduper:
    """The seed's revisit rule: a pose is new unless an earlier visited pose lies within
    ``distance`` metres and ``angle`` radians of it. Every queried pose counts as visited."""

    def __init__(self, distance: float = 0.1, angle: float = 0.1) -> None:
        if distance < 0 or angle < 0:
            raise DataError("dedupe distance and angle must be >= 0")
        self.distance = distance
        self.angle = angle
        self._poses = np.zeros((0, 3))

    def is_new(self, pose: ArrayLike) -> bool:
        """True when ``pose`` (x, y, θ) was not visited before; records it as visited."""
        p = as_pose(pose).reshape(3)
        new = True
        if len(self._poses):
            d = np.hypot(self._poses[:, 0] - p[0], self._poses[:, 1] - p[1])
            a = np.abs(wrap_angle(self._poses[:, 2] - p[2]))
            new = not bool(np.any((d <= self.distance) & (a <= self.angle)))
        self._poses = np.vstack([self._poses, p[None]])
        return new


class Environment(Protocol):
    """An environment the extraction can drive (``semreg.sim.Env`` satisfies it)."""

    def reset(self, start_pose: ArrayLike | None = None) -> dict[str, Any]: ...

    def step(self, action: Any) -> dict[str, Any]: ...


class HouseSource(Protocol):
    """Makes the house and environment for a seed; ``versions`` go into the manifest."""

    @property
    def versions(self) -> dict[str, str]: ...

    def make(self, seed: int, config: ExtractConfig) -> tuple[HouseGrids, Environment, Intrinsics]:
        """(house grids, environment, camera intrinsics) for house ``seed``."""
        ...


class SimHouseSource:
    """The default source: ``semreg.sim`` procedural houses, noise-free environment."""

    @property
    def versions(self) -> dict[str, str]:
        from semreg import sim

        return {
            "sim_version": str(sim.SIM_VERSION),
            "appearance_version": str(sim.APPEARANCE_VERSION),
            "explorer_version": EXPLORER_VERSION,
        }

    def make(self, seed: int, config: ExtractConfig) -> tuple[HouseGrids, Environment, Intrinsics]:
        from semreg.sim import Env, EnvConfig, HouseConfig, generate_house

        house = generate_house(seed, HouseConfig(**config.house) if config.house else None)
        env = Env(
            house,
            EnvConfig(
                width=config.image_size,
                height=config.image_size,
                hfov_deg=config.hfov_deg,
                camera_height=config.camera_height,
                noise="none",
            ),
            seed=seed,
        )
        return house, env, env.intrinsics


@dataclass
class HouseItems:
    """Items of one house (field arrays, see :mod:`semreg.data.shards`) and counters."""

    arrays: dict[str, NDArray[Any]]
    steps: int
    duplicates: int
    unlabelled: int
    seconds: float

    @property
    def count(self) -> int:
        return len(self.arrays["label"])

    def per_label(self) -> dict[str, int]:
        counts = np.bincount(self.arrays["label"].astype(np.int64), minlength=len(LABELS))
        return {name: int(counts[i]) for i, name in enumerate(LABELS)}


def collect_items(
    house: HouseGrids,
    env: Environment,
    intrinsics: Intrinsics,
    config: ExtractConfig,
    seed: int,
) -> HouseItems:
    """Run the explorer in one house and return its deduplicated, labelled items."""
    t0 = time.perf_counter()
    s, lsz = config.image_size, config.map_size
    # Square images with square pixels: the vertical FOV equals the horizontal one.
    ego = EgoMapper(
        lsz, config.map_resolution, config.hfov_deg, config.hfov_deg, config.camera_height
    )
    ecfg = config.explorer.model_copy(update={"max_steps": config.steps_per_house})
    explorer = Explorer(ecfg, intrinsics, config.camera_height, seed=seed)
    dedupe = Deduper(config.dedupe_distance, config.dedupe_angle)
    rows: dict[str, list[NDArray[Any]]] = {k: [] for k in FIELD_DTYPES}
    dup = unl = 0
    obs = env.reset()
    explorer.reset(obs["pose"])
    steps = 0
    while True:
        pose = np.asarray(obs["pose"], dtype=np.float64)
        if dedupe.is_new(pose):
            gt = ego(house, pose)
            if gt.label == NO_LABEL:
                unl += 1
            else:
                rgb = np.asarray(obs["rgb"], dtype=np.uint8)
                depth = np.asarray(obs["depth"], dtype=np.float32).reshape(s, s)
                rows["rgb"].append(rgb)
                rows["depth"].append(depth)
                rows["pose"].append(pose)
                rows["step"].append(np.array(steps, dtype=np.int32))
                rows["label"].append(np.array(gt.label, dtype=np.int8))
                rows["ego_occupancy"].append(gt.occupancy)
                rows["ego_visible"].append(gt.visible)
                rows["ego_region"].append(gt.region)
        else:
            dup += 1
        if config.items_per_house is not None and len(rows["label"]) >= config.items_per_house:
            break
        if steps >= config.steps_per_house or explorer.done:
            break
        action = explorer.act(obs, pose)  # noise-free extraction: the GT pose is the estimate
        obs = env.step(action)
        steps += 1
    shapes = item_shapes(s, lsz)
    arrays = {
        k: (
            np.stack(v).astype(FIELD_DTYPES[k]) if v else np.zeros((0, *shapes[k]), FIELD_DTYPES[k])
        )
        for k, v in rows.items()
    }
    return HouseItems(arrays, steps, dup, unl, time.perf_counter() - t0)


@dataclass
class BuildReport:
    """Outcome of :func:`build_split`."""

    root: Path
    split: str
    houses_built: int
    houses_skipped: int
    items_built: int
    seconds: float
    info: SplitInfo = field(repr=False, default_factory=SplitInfo)

    @property
    def items_per_second(self) -> float:
        return self.items_built / self.seconds if self.seconds > 0 else 0.0


def _prepare(
    root: Path,
    split: Split,
    seeds: tuple[int, int],
    config: ExtractConfig,
    versions: dict[str, str],
) -> Manifest:
    """Validate the output folder against the request; returns the (new or loaded) manifest.

    Writes nothing."""
    cfg = config.model_dump(mode="json")
    if manifest_path(root).exists():
        man = load_manifest(root)  # FormatError on other format versions
        if man.config_hash != config_hash(cfg):
            raise DataError(
                f"{root} holds a dataset built with another extraction config "
                f"(hash {man.config_hash} != {config_hash(cfg)}); use another folder"
            )
        if man.versions != versions:
            raise DataError(
                f"{root} holds a dataset of generator versions {man.versions}; this build "
                f"would use {versions}; use another folder"
            )
    elif root.exists() and any(root.iterdir()):
        raise DataError(f"{root} is not empty and holds no dataset manifest; refusing to write")
    else:
        man = Manifest(config=cfg, versions=versions)
    for other, info in man.splits.items():
        if other != split.value and ranges_overlap(info.seed_ranges, [seeds]):
            raise DataError(
                f"house seeds [{seeds[0]}, {seeds[1]}) of split {split.value!r} overlap split "
                f"{other!r} (seeds {info.seed_ranges}); splits must use disjoint houses"
            )
    return man


def build_split(
    root: str | Path,
    split: Split | str,
    houses: int,
    seed_start: int,
    config: ExtractConfig,
    source: HouseSource | None = None,
    progress: Callable[[int, int, int], None] | None = None,
) -> BuildReport:
    """Build (or resume) ``houses`` houses of ``split`` from seed ``seed_start`` into ``root``.

    Args:
        root: dataset folder (created).
        split: ``train`` or ``val`` (``train-val`` is derived, not built).
        houses: number of house seeds, ``seed_start .. seed_start + houses - 1``.
        seed_start: first house seed (>= 0).
        config: extraction config; must equal the folder's if it already holds a dataset.
        source: where houses come from (default: :class:`SimHouseSource`).
        progress: called as ``progress(done_houses, total_houses, items_so_far)``.

    Raises:
        DataError: unknown/derived split, overlapping seed ranges, folder of another config or
            generator version, a non-dataset folder; all before anything is written.
        FormatError: the folder holds another dataset format version or a corrupt shard.
    """
    s = Split.resolve(split)
    if s not in BUILDABLE:
        raise DataError(f"split {s.value!r} is derived from train and cannot be built")
    if houses < 1 or seed_start < 0:
        raise DataError(f"need houses >= 1 and seed_start >= 0, got {houses}, {seed_start}")
    src = source if source is not None else SimHouseSource()
    root = Path(root)
    seeds = (seed_start, seed_start + houses)
    man = _prepare(root, s, seeds, config, src.versions)
    info = man.splits.get(s.value, SplitInfo())
    split_dir = root / s.value
    remove_stale_temporaries(split_dir)
    scan_split(root, s, info)
    info.seed_ranges = merge_ranges([*info.seed_ranges, seeds])
    man.splits[s.value] = info
    save_manifest(root, man)
    t0 = time.perf_counter()
    built = skipped = items = 0
    for i, seed in enumerate(range(*seeds)):
        if seed in info.shards:
            read_shard_meta(split_dir / shard_name(seed))  # refuse a corrupt/foreign shard
            skipped += 1
        else:
            house, env, intr = src.make(seed, config)
            got = collect_items(house, env, intr, config, seed)
            meta = {
                "split": s.value,
                "per_label": got.per_label(),
                "steps": got.steps,
                "duplicates": got.duplicates,
                "unlabelled": got.unlabelled,
                "seconds": round(got.seconds, 4),
                "config_hash": man.config_hash,
                "versions": src.versions,
            }
            full = write_shard(
                split_dir, seed, got.arrays, meta, config.image_size, config.map_size
            )
            add_shard(info, seed, full)
            save_manifest(root, man)
            built += 1
            items += got.count
        if progress is not None:
            progress(i + 1, houses, info.items)
    return BuildReport(root, s.value, built, skipped, items, time.perf_counter() - t0, info)


def verify_dataset(root: str | Path) -> int:
    """Check every shard of every split against the manifest: same config hash, same item
    count, dtypes/shapes and CRC-32 of every file. Returns the number of items checked.

    Raises:
        FormatError: a corrupt, foreign or mismatched shard (the message names it).
    """
    root = Path(root)
    man = load_manifest(root)
    n = 0
    for name, info in man.splits.items():
        for seed, count in sorted(info.shards.items()):
            d = root / name / shard_name(seed)
            meta = read_shard_meta(d)
            if meta.get("config_hash") != man.config_hash:
                raise FormatError(f"shard {name}/{d.name} belongs to another dataset config")
            if meta["count"] != count:
                raise FormatError(
                    f"shard {name}/{d.name} holds {meta['count']} items, manifest {count}"
                )
            open_shard(d, verify=True)
            n += count
    return n
