"""Training items and losses of the mapper, from a built ``semreg.data`` dataset.

Items hold the compact ground truth (``occupancy``, ``visible`` (L, L) float32 0/1,
``region`` (L, L) int64 with -1 where no label) instead of the (2 + C, L, L) one-hot map:
the loss needs the label ids, and the one-hot stack is 14× the bytes per item.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor
from torch.utils.data import Dataset

from semreg.data.dataset import RegionDataset
from semreg.errors import MapperError
from semreg.labels import NUM_CLASSES

__all__ = ["MapperDataset", "MapperLoss", "class_weights", "visible_class_counts"]


class MapperDataset(Dataset[dict[str, Tensor]]):
    """Items of one split for the mapper (see module docstring).

    Args:
        root: dataset folder; split: ``train``, ``val`` or ``train-val``.
        image_size: square side the RGB-D is resized to (None = stored size).
        noise: sensor noise preset added on the fly (``semreg.sim.noise``), None = clean.
        seed: base seed of the noise draws.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        image_size: int | None = None,
        noise: Any = None,
        seed: int = 0,
    ) -> None:
        self.base = RegionDataset(
            root, split, image_size=image_size, noise=noise, seed=seed, with_ego_map=False
        )

    def __len__(self) -> int:
        return len(self.base)

    def set_epoch(self, epoch: int) -> None:
        """Redraw the sensor noise (items keep their content)."""
        self.base.set_epoch(epoch)

    def __getitem__(self, index: int) -> dict[str, Tensor]:
        raw = self.base.raw(index)
        item = self.base.item_from_raw(index, raw)
        return {
            "rgb": item["rgb"],
            "depth": item["depth"],
            "occupancy": torch.from_numpy(raw["ego_occupancy"].astype(np.float32)),
            "visible": torch.from_numpy(raw["ego_visible"].astype(np.float32)),
            "region": torch.from_numpy(raw["ego_region"].astype(np.int64)),
            "house": item["house"],
        }


def visible_class_counts(root: str | Path, split: str = "train") -> NDArray[np.int64]:
    """(C,) number of visible labelled ego cells per class over a split (memory-mapped
    shards, no images decoded)."""
    ds = RegionDataset(root, split, with_ego_map=False)
    counts = np.zeros(NUM_CLASSES, dtype=np.int64)
    for seed in ds._seeds:
        arrays = ds._shard(int(seed))
        reg = np.asarray(arrays["ego_region"])
        vis = np.asarray(arrays["ego_visible"])
        lab = reg[vis & (reg >= 0)]
        counts += np.bincount(lab.astype(np.int64), minlength=NUM_CLASSES)[:NUM_CLASSES]
    return counts


def class_weights(counts: NDArray[np.integer], power: float = 0.5) -> NDArray[np.float32]:
    """(C,) weights ``(median / count) ** power`` over the classes present, clipped to
    [0.1, 10] and normalised to a count-weighted mean of one; absent classes get 1."""
    c = np.asarray(counts, dtype=np.float64)
    if c.ndim != 1 or np.any(c < 0):
        raise MapperError(f"counts must be a non-negative (C,) vector, got shape {c.shape}")
    present = c > 0
    w = np.ones_like(c)
    if present.any():
        med = float(np.median(c[present]))
        w[present] = np.clip((med / c[present]) ** power, 0.1, 10.0)
        w[present] /= float((w[present] * c[present]).sum() / c[present].sum())
    return w.astype(np.float32)


class MapperLoss(torch.nn.Module):
    """BCE on occupancy/explored and class-weighted cross-entropy on the region cells.

    * explored: BCE against the visible cells, over the whole window;
    * occupancy: BCE, weight 1 on visible cells and ``anticipation_weight`` elsewhere;
    * regions: cross-entropy on labelled cells, weight 1 where visible and
      ``occluded_weight`` where not (anticipation), times the class weight.

    Each term is a weighted mean; the total is their sum. Returns (total, parts).
    """

    def __init__(
        self,
        class_weight: Tensor | None = None,
        occluded_weight: float = 0.25,
        anticipation_weight: float = 0.25,
    ) -> None:
        super().__init__()
        w = torch.ones(NUM_CLASSES) if class_weight is None else class_weight.float()
        self.class_weight: Tensor
        self.register_buffer("class_weight", w)
        self.occluded_weight = float(occluded_weight)
        self.anticipation_weight = float(anticipation_weight)

    def forward(
        self, geometry: Tensor, regions: Tensor, batch: dict[str, Tensor]
    ) -> tuple[Tensor, dict[str, float]]:
        """geometry (B, 2, L, L) and regions (B, C, L, L) logits; batch targets (B, L, L)."""
        vis = batch["visible"]
        occ_t = batch["occupancy"]
        reg_t = batch["region"]
        explored = F.binary_cross_entropy_with_logits(geometry[:, 1], vis)
        w_occ = vis + self.anticipation_weight * (1.0 - vis)
        occ = F.binary_cross_entropy_with_logits(geometry[:, 0], occ_t, reduction="none") * w_occ
        occupancy = occ.sum() / w_occ.sum().clamp(min=1.0)
        labelled = reg_t >= 0
        w_cell = torch.where(vis > 0.5, 1.0, self.occluded_weight) * labelled
        target = reg_t.clamp(min=0)
        ce = F.cross_entropy(regions, target, reduction="none")
        w_reg = w_cell * self.class_weight[target]
        region = (ce * w_reg).sum() / w_reg.sum().clamp(min=1e-6)
        total = explored + occupancy + region
        parts = {
            "explored": float(explored.detach()),
            "occupancy": float(occupancy.detach()),
            "region": float(region.detach()),
        }
        return total, parts
