"""Offline evaluation of ego maps against the dataset's egocentric ground truth.

Metrics (the seed's Tables III and IV), accumulated over every item of a split:

* ``pixel_acc``: fraction of visible, labelled ego cells whose region argmax is the
  ground-truth label;
* ``miou``: mean over the classes present in the ground truth of
  ``|pred = k ∧ gt = k| / |(pred = k ∨ gt = k)|`` on those cells;
* ``occ_iou``: IoU of the occupied cells (occupancy probability > 0.5) with the ground
  truth's, on the visible cells.

The ``projection`` reference paints the classifier's frame label over every visible cell
(the best any one-label-per-frame method can do on these cells) and takes occupancy from
the geometric depth projection.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.data import DataLoader

from semreg.labels import NUM_CLASSES
from semreg.mapper.data import MapperDataset
from semreg.mapper.lift import depth_cells, topdown_depth
from semreg.mapper.model import RegionMapperNet

__all__ = ["ConfusionAccumulator", "evaluate_network", "evaluate_projection"]


class ConfusionAccumulator:
    """Region confusion matrix and occupancy counts over visible cells."""

    def __init__(self, num_classes: int = NUM_CLASSES) -> None:
        self.num_classes = num_classes
        self.confusion = np.zeros((num_classes, num_classes), dtype=np.int64)
        self.occ = np.zeros(3, dtype=np.int64)  # intersection, union, (unused) total

    def add(
        self,
        pred_region: NDArray[np.integer],
        pred_occ: NDArray[np.bool_],
        gt_region: NDArray[np.integer],
        gt_occ: NDArray[np.bool_],
        visible: NDArray[np.bool_],
    ) -> None:
        """Add a batch: every argument (B, L, L) (or any common shape)."""
        m = visible & (gt_region >= 0)
        idx = gt_region[m].astype(np.int64) * self.num_classes + pred_region[m].astype(np.int64)
        self.confusion += np.bincount(idx, minlength=self.num_classes**2).reshape(
            self.num_classes, self.num_classes
        )
        po, go = pred_occ & visible, gt_occ & visible
        self.occ[0] += int((po & go).sum())
        self.occ[1] += int((po | go).sum())

    def result(self) -> dict[str, float]:
        """{"pixel_acc", "miou", "occ_iou", "cells"}."""
        cm = self.confusion
        total = cm.sum()
        tp = np.diag(cm).astype(np.float64)
        present = cm.sum(axis=1) > 0
        union = cm.sum(axis=1) + cm.sum(axis=0) - np.diag(cm)
        iou = np.where(union > 0, tp / np.maximum(union, 1), np.nan)
        return {
            "pixel_acc": float(tp.sum() / total) if total else float("nan"),
            "miou": float(np.nanmean(iou[present])) if present.any() else float("nan"),
            "occ_iou": float(self.occ[0] / self.occ[1]) if self.occ[1] else float("nan"),
            "cells": float(total),
        }


def _loader(ds: MapperDataset, batch_size: int, max_items: int | None) -> DataLoader[Any]:
    from torch.utils.data import Subset

    idx = evaluation_indices(len(ds), max_items)
    return DataLoader(Subset(ds, idx), batch_size=batch_size, shuffle=False)


def evaluation_indices(n: int, max_items: int | None) -> list[int]:
    """All ``n`` item indices, or ``max_items`` of them evenly spread over the split (so a
    capped evaluation still samples every house, not only the first ones)."""
    if max_items is None or max_items >= n:
        return list(range(n))
    return sorted({int(i) for i in np.linspace(0, n - 1, max_items).round()})


def _targets(batch: dict[str, torch.Tensor]) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
    return (
        batch["region"].numpy(),
        batch["occupancy"].numpy() > 0.5,
        batch["visible"].numpy() > 0.5,
    )


@torch.no_grad()
def evaluate_network(
    net: RegionMapperNet,
    ds: MapperDataset,
    batch_size: int = 32,
    max_items: int | None = None,
) -> dict[str, float]:
    """Metrics of ``net`` on ``ds`` (module docstring); restores the train/eval mode."""
    was = net.training
    net.eval()
    acc = ConfusionAccumulator(net.config.num_classes)
    device = next(net.parameters()).device
    try:
        for batch in _loader(ds, batch_size, max_items):
            geo, reg = net(batch["rgb"].to(device), batch["depth"].to(device))
            gt_reg, gt_occ, vis = _targets(batch)
            pred_occ = (torch.sigmoid(geo[:, 0]) > 0.5).cpu().numpy()
            acc.add(reg.argmax(1).cpu().numpy(), pred_occ, gt_reg, gt_occ, vis)
    finally:
        net.train(was)
    return acc.result()


@torch.no_grad()
def evaluate_projection(
    classifier: Any,
    ds: MapperDataset,
    config: Any,
    batch_size: int = 32,
    max_items: int | None = None,
) -> dict[str, float]:
    """The ``projection`` reference on ``ds``: the classifier's frame argmax on every
    visible cell, occupancy from the depth projection (``config``: a MapperConfig for the
    camera and grid)."""
    from semreg.geometry import Intrinsics
    from semreg.mapper.lift import PaddedGrid, pixel_rays

    grid = PaddedGrid(config.map_size, config.resolution)
    k = Intrinsics.from_hfov(config.image_size, config.image_size, config.hfov_deg)
    rays = pixel_rays(k, 1)
    acc = ConfusionAccumulator(config.num_classes)
    for batch in _loader(ds, batch_size, max_items):
        rgb8 = (batch["rgb"] * 255.0).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1)
        probs = classifier.predict_proba(rgb8.numpy())
        label = np.asarray(probs).argmax(axis=1)
        flat, height, valid = depth_cells(
            batch["depth"][:, 0], rays, grid, config.camera_height, config.max_depth
        )
        td = grid.crop(
            topdown_depth(flat, height, valid, grid, (config.obstacle_low, config.obstacle_high))
        )
        gt_reg, gt_occ, vis = _targets(batch)
        pred = np.broadcast_to(label[:, None, None], gt_reg.shape)
        acc.add(pred, td[:, 0].numpy() > 0.5, gt_reg, gt_occ, vis)
    return acc.result()
