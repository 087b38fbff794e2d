"""A ``torch.utils.data.Dataset`` over a built dataset split.

Items come memory-mapped from the shards; optional on-the-fly sensor noise (the simulator's
depth/RGB models, :func:`semreg.sim.noise.resolve_noise`) is applied at the stored resolution,
then images are resized (RGB bilinear with antialiasing, depth nearest so that invalid zeros
never mix with valid depths). Noise is seeded per (seed, epoch, index): the same item gives the
same noise for the same epoch, another draw after :meth:`RegionDataset.set_epoch`.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch.nn import functional as F
from torch.utils.data import Dataset

from semreg.data.egomap import ego_map_from_layers
from semreg.data.manifest import TRAIN_VAL_FRACTION, Manifest, Split, load_manifest
from semreg.data.shards import open_shard, read_shard_meta, shard_name
from semreg.errors import DataError, FormatError
from semreg.labels import NUM_CLASSES


def train_val_mask(houses: NDArray[np.integer], steps: NDArray[np.integer]) -> NDArray[np.bool_]:
    """Membership of (house, step) train items in the train-val split: a fixed hash of the
    pair below :data:`TRAIN_VAL_FRACTION` (≈5 %, stable when the train split grows)."""
    x = (houses.astype(np.uint64) << np.uint64(32)) ^ steps.astype(np.uint64)
    # splitmix64 finaliser
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    x = x ^ (x >> np.uint64(31))
    u = (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)
    return np.asarray(u < TRAIN_VAL_FRACTION)


class RegionDataset(Dataset[dict[str, Any]]):
    """Items of one split of a dataset folder.

    Args:
        root: dataset folder (holds ``manifest.json``).
        split: ``train``, ``val`` or ``train-val``.
        image_size: resize RGB and depth to this square size (None = stored size).
        noise: noise preset name / config for :func:`semreg.sim.noise.resolve_noise`
            (None = clean).
        seed: base seed of the noise.
        with_ego_map: build the (2 + C, L, L) ego map per item (skip it to save time when only
            images and labels are needed).
        verify: CRC-check every shard when first opened.
        max_open_shards: memory-mapped shards kept open.

    Each item is a dict of tensors: ``rgb`` (3, S, S) float32 in [0, 1], ``depth`` (1, S, S)
    float32 metres (0 = no return), ``label`` () int64 majority region id, ``pose`` (3,)
    float64 world (x, y, θ), ``house`` () int64, ``step`` () int64 and, if requested,
    ``ego_map`` (2 + C, L, L) float32 (occupancy, visible, region one-hot; agent at the
    bottom-centre cell facing up).
    """

    def __init__(
        self,
        root: str | Path,
        split: Split | str = Split.TRAIN,
        image_size: int | None = None,
        noise: Any = None,
        seed: int = 0,
        with_ego_map: bool = True,
        verify: bool = False,
        max_open_shards: int = 32,
    ) -> None:
        self.root = Path(root)
        self.split = Split.resolve(split)
        if image_size is not None and not 8 <= image_size <= 2048:
            raise DataError(f"image_size must be in [8, 2048], got {image_size}")
        self.manifest: Manifest = load_manifest(self.root)
        info = self.manifest.split(self.split)
        self.image_size = image_size
        self.seed = int(seed)
        self.epoch = 0
        self.with_ego_map = with_ego_map
        self.verify = verify
        self.max_open_shards = max(1, max_open_shards)
        self._noise = None
        if noise is not None:
            from semreg.sim.noise import resolve_noise

            self._noise = resolve_noise(noise)
        self._dir = self.root / self.split.stored.value
        self._open: OrderedDict[int, dict[str, NDArray[Any]]] = OrderedDict()
        seeds = np.array(sorted(info.shards), dtype=np.int64)
        counts = np.array([info.shards[int(s)] for s in seeds], dtype=np.int64)
        shard_of = np.repeat(np.arange(len(seeds)), counts)
        offset = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        if self.split is Split.TRAIN_VAL:
            steps = (
                np.concatenate([np.asarray(self._shard(int(s))["step"]) for s in seeds])
                if len(seeds)
                else np.zeros(0, np.int64)
            )
            keep = train_val_mask(seeds[shard_of], steps)
            shard_of, offset = shard_of[keep], offset[keep]
        self._seeds = seeds
        self._shard_of = shard_of
        self._offset = offset

    def __getstate__(self) -> dict[str, Any]:
        # memory maps are reopened in each DataLoader worker, never pickled
        state = self.__dict__.copy()
        state["_open"] = OrderedDict()
        return state

    def __len__(self) -> int:
        return len(self._shard_of)

    def set_epoch(self, epoch: int) -> None:
        """Change the noise draw (items keep their content)."""
        self.epoch = int(epoch)

    @property
    def labels(self) -> NDArray[np.int64]:
        """(N,) majority label id of every item, in item order."""
        out = np.empty(len(self), dtype=np.int64)
        for si in np.unique(self._shard_of):
            m = self._shard_of == si
            out[m] = np.asarray(self._shard(int(self._seeds[si]))["label"])[self._offset[m]]
        return out

    def _shard(self, seed: int) -> dict[str, NDArray[Any]]:
        if seed in self._open:
            self._open.move_to_end(seed)
            return self._open[seed]
        d = self._dir / shard_name(seed)
        meta = read_shard_meta(d)
        want = self.manifest.split(self.split).shards[seed]
        if meta.get("versions") != self.manifest.versions or meta["count"] != want:
            raise FormatError(
                f"shard {d} ({meta['count']} items, versions {meta.get('versions')}) does not "
                f"match the manifest read at start ({want} items, {self.manifest.versions}); "
                "the dataset changed under the reader"
            )
        arrays = open_shard(d, verify=self.verify)
        self._open[seed] = arrays
        if len(self._open) > self.max_open_shards:
            self._open.popitem(last=False)
        return arrays

    def raw(self, index: int) -> dict[str, NDArray[Any]]:
        """The stored arrays of item ``index`` (numpy, no noise or resizing)."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} items")
        index %= len(self)
        si = int(self._shard_of[index])
        arrays = self._shard(int(self._seeds[si]))
        j = int(self._offset[index])
        out = {k: np.array(v[j]) for k, v in arrays.items()}
        out["house"] = np.array(self._seeds[si], dtype=np.int64)
        return out

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.item_from_raw(index, self.raw(index))

    def item_from_raw(self, index: int, r: dict[str, NDArray[Any]]) -> dict[str, Any]:
        """The item of ``index`` built from its :meth:`raw` arrays ``r`` (noise, resizing,
        tensors; see the class docstring)."""
        rgb = r["rgb"]
        depth = r["depth"]
        if self._noise is not None:
            rng = np.random.default_rng([self.seed, self.epoch, index % len(self)])
            depth = np.asarray(self._noise.apply_depth(depth[..., None], rng)).reshape(depth.shape)
            rgb = np.asarray(self._noise.apply_rgb(rgb, rng))
        rgb_t = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0
        depth_t = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None]
        s = self.image_size
        if s is not None and s != rgb_t.shape[-1]:
            rgb_t = F.interpolate(
                rgb_t[None], size=(s, s), mode="bilinear", align_corners=False, antialias=True
            )[0].clamp_(0.0, 1.0)
            depth_t = F.interpolate(depth_t[None], size=(s, s), mode="nearest")[0]
        item: dict[str, Any] = {
            "rgb": rgb_t,
            "depth": depth_t,
            "label": torch.tensor(int(r["label"]), dtype=torch.int64),
            "pose": torch.from_numpy(r["pose"].astype(np.float64)),
            "house": torch.tensor(int(r["house"]), dtype=torch.int64),
            "step": torch.tensor(int(r["step"]), dtype=torch.int64),
        }
        if self.with_ego_map:
            item["ego_map"] = torch.from_numpy(
                ego_map_from_layers(
                    r["ego_occupancy"], r["ego_visible"], r["ego_region"], NUM_CLASSES
                )
            )
        return item
