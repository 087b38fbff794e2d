"""Region-map metrics against a ground-truth label grid: maskAcc, ovrAcc, IoU, ECE, NLL.

Notation (all grids on one :class:`~semreg.geometry.GridFrame`, ``(H, W)``):

* ``gt``: ground-truth label ids, ``-1`` where a cell carries no region (walls, outside the
  house). ``V = {gt >= 0}`` are the ground-truth cells.
* ``pred``: predicted label ids (the fused map's argmax), ``-1`` where unexplored.
  ``E = {pred >= 0}`` are the explored cells.
* ``probs``: ``(C, H, W)`` predicted distribution (linear probabilities), used on ``V ∩ E``.

Definitions (the seed's online metrics plus calibration):

* **maskAcc** ``= |V ∩ E ∩ {pred = gt}| / |V ∩ E|``: accuracy over ground-truth cells the agent
  explored (NaN if it explored none).
* ``nav``: the house's navigable cells ``N`` (floor the agent could stand on).
* **ovrAcc** ``= |N ∩ {pred = gt}| / |N|``: accuracy over the entire navigable area, unexplored
  cells (and navigable cells without a region) counted wrong: the seed's definition. Without a
  navigable mask, ``N = V``.
* **ovrAcc_labelled** ``= |V ∩ {pred = gt}| / |V|``: the same over every region-labelled cell
  (furniture footprints included); kept under this name for comparison with older tables.
* **IoU** for class k present in the ground truth (``|{gt = k}| > 0``):
  ``|{pred = k} ∩ {gt = k}| / |({pred = k} ∩ V) ∪ {gt = k}|``, over the whole ground-truth map
  (unexplored ground-truth cells are misses; predictions on cells without ground truth are
  ignored). **mIoU** is the mean over the classes present.
* **ECE** (expected calibration error) over ``V ∩ E``: confidence ``max_k p_k``, correctness
  ``argmax_k p_k = gt``; ``n_bins`` equal-width confidence bins ``(b/n, (b+1)/n]``;
  ``ECE = Σ_b (|B_b| / N) · |acc(B_b) - conf(B_b)|``.
* **NLL** over ``V ∩ E``: mean of ``-log max(p_gt, eps)`` (natural log, eps = 1e-12).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import SemregError
from semreg.geometry import GridFrame
from semreg.labels import LABELS, NO_LABEL

if TYPE_CHECKING:
    from semreg.maps import GlobalRegionMap

NLL_EPS = 1e-12


class MetricsError(SemregError):
    """Metric inputs of mismatched shapes, bad label ids or non-probabilities."""


@dataclass(frozen=True)
class MapMetrics:
    """Result of :func:`evaluate` (fractions in ``[0, 1]``, NaN where undefined)."""

    mask_acc: float
    #: ovrAcc over the navigable area (the seed's definition; module docstring).
    ovr_acc: float
    miou: float
    #: IoU per label name, for the classes present in the ground truth.
    per_class_iou: dict[str, float] = field(default_factory=dict)
    ece: float = float("nan")
    nll: float = float("nan")
    #: |V|, |V ∩ E| and their ratio.
    num_gt_cells: int = 0
    num_explored_gt_cells: int = 0
    coverage: float = float("nan")
    #: ovrAcc over every region-labelled cell (``V``), the older denominator.
    ovr_acc_labelled: float = float("nan")
    #: |N|: navigable cells of the ovrAcc denominator.
    num_navigable_cells: int = 0

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serialisable)."""
        return asdict(self)


def _label_grid(a: ArrayLike, name: str, num_classes: int | None = None) -> NDArray[np.int64]:
    g = np.asarray(a)
    if g.ndim != 2:
        raise MetricsError(f"{name} must be a 2-D (H, W) label grid, got shape {g.shape}")
    if not np.issubdtype(g.dtype, np.integer):
        raise MetricsError(f"{name} must hold integer label ids, got dtype {g.dtype}")
    g = g.astype(np.int64)
    if g.size and g.min() < NO_LABEL:
        raise MetricsError(f"{name} holds ids below {NO_LABEL}")
    if num_classes is not None and g.size and g.max() >= num_classes:
        raise MetricsError(f"{name} holds ids >= {num_classes}")
    return g


def _pair(pred: ArrayLike, gt: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    p, g = _label_grid(pred, "pred"), _label_grid(gt, "gt")
    if p.shape != g.shape:
        raise MetricsError(f"pred {p.shape} and gt {g.shape} differ in shape")
    return p, g


def mask_accuracy(pred: ArrayLike, gt: ArrayLike) -> float:
    """maskAcc ``|V ∩ E ∩ {pred = gt}| / |V ∩ E|`` (NaN if ``V ∩ E`` is empty)."""
    p, g = _pair(pred, gt)
    sel = (g >= 0) & (p >= 0)
    n = int(sel.sum())
    return float((p[sel] == g[sel]).sum() / n) if n else float("nan")


def overall_accuracy(pred: ArrayLike, gt: ArrayLike, navigable: ArrayLike | None = None) -> float:
    """ovrAcc ``|N ∩ {pred = gt}| / |N|`` over the navigable mask ``navigable`` (bool
    ``(H, W)``; unexplored cells and navigable cells without a region count wrong); with
    ``navigable=None``, ``N = V`` (:func:`overall_accuracy_labelled`). NaN if ``N`` is empty."""
    p, g = _pair(pred, gt)
    if navigable is None:
        sel = g >= 0
    else:
        sel = np.asarray(navigable)
        if sel.shape != g.shape or sel.dtype != np.bool_:
            raise MetricsError(
                f"navigable must be a bool {g.shape} mask, got {sel.dtype}{sel.shape}"
            )
    n = int(sel.sum())
    hit = (p[sel] == g[sel]) & (g[sel] >= 0)
    return float(hit.sum() / n) if n else float("nan")


def overall_accuracy_labelled(pred: ArrayLike, gt: ArrayLike) -> float:
    """ovrAcc over every region-labelled cell, ``|V ∩ {pred = gt}| / |V|`` (the older
    denominator; NaN if ``V`` is empty)."""
    return overall_accuracy(pred, gt, None)


def iou_per_class(pred: ArrayLike, gt: ArrayLike, num_classes: int) -> NDArray[np.float64]:
    """``(C,)`` IoU per class (definition in the module docstring); NaN for classes absent
    from the ground truth."""
    p, g = _pair(pred, gt)
    valid = g >= 0
    out = np.full(num_classes, np.nan)
    for k in range(num_classes):
        in_gt = g == k
        if not in_gt.any():
            continue
        in_pred = (p == k) & valid
        out[k] = (in_pred & in_gt).sum() / (in_pred | in_gt).sum()
    return out


def mean_iou(pred: ArrayLike, gt: ArrayLike, num_classes: int) -> float:
    """mIoU: mean IoU over the classes present in the ground truth (NaN if none)."""
    ious = iou_per_class(pred, gt, num_classes)
    return float(np.nanmean(ious)) if np.isfinite(ious).any() else float("nan")


def _probs_on(
    probs: ArrayLike, gt: NDArray[np.int64], explored: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    pr = np.asarray(probs, dtype=np.float64)
    ex = np.asarray(explored)
    if pr.ndim != 3 or pr.shape[1:] != gt.shape:
        raise MetricsError(f"probs must be (C, H, W) with (H, W) = {gt.shape}, got {pr.shape}")
    if ex.shape != gt.shape or ex.dtype != np.bool_:
        raise MetricsError(f"explored must be a bool {gt.shape} mask, got {ex.dtype}{ex.shape}")
    if gt.size and gt.max() >= pr.shape[0]:
        raise MetricsError(f"gt holds ids >= the {pr.shape[0]} probability channels")
    sel = ex & (gt >= 0)
    p = pr[:, sel].T  # (N, C)
    if p.size and (not np.all(np.isfinite(p)) or p.min() < 0.0):
        raise MetricsError("probs must be finite and non-negative on explored cells")
    if p.size and np.any(np.abs(p.sum(axis=1) - 1.0) > 1e-3):
        raise MetricsError("probs must sum to one (±1e-3) on explored ground-truth cells")
    return p, gt[sel]


def expected_calibration_error(
    probs: ArrayLike, gt: ArrayLike, explored: ArrayLike, n_bins: int = 15
) -> float:
    """ECE over ``V ∩ explored`` with ``n_bins`` equal-width bins (NaN if no cells)."""
    if n_bins < 1:
        raise MetricsError(f"n_bins must be >= 1, got {n_bins}")
    g = _label_grid(gt, "gt")
    p, y = _probs_on(probs, g, explored)
    if y.size == 0:
        return float("nan")
    conf = p.max(axis=1)
    correct = (p.argmax(axis=1) == y).astype(np.float64)
    bins = np.clip(np.ceil(conf * n_bins).astype(np.int64) - 1, 0, n_bins - 1)
    n = np.bincount(bins, minlength=n_bins).astype(np.float64)
    acc = np.bincount(bins, weights=correct, minlength=n_bins)
    cs = np.bincount(bins, weights=conf, minlength=n_bins)
    nz = n > 0
    return float(np.sum(np.abs(acc[nz] - cs[nz])) / y.size)


def negative_log_likelihood(
    probs: ArrayLike, gt: ArrayLike, explored: ArrayLike, eps: float = NLL_EPS
) -> float:
    """Mean ``-log max(p_gt, eps)`` over ``V ∩ explored`` (nats; NaN if no cells)."""
    g = _label_grid(gt, "gt")
    p, y = _probs_on(probs, g, explored)
    if y.size == 0:
        return float("nan")
    return float(np.mean(-np.log(np.maximum(p[np.arange(y.size), y], eps))))


def regrid_labels(
    labels: ArrayLike, src: GridFrame, dst: GridFrame, fill: int = NO_LABEL
) -> NDArray[np.int64]:
    """Bring a label grid given on ``src`` onto ``dst`` by nearest cell centre.

    Each ``dst`` cell takes the label of the ``src`` cell containing its centre; cells whose
    centre falls outside ``src`` get ``fill``. On a shared 5 cm lattice this is an exact copy
    of the overlapping cells. Returns ``(dst.rows, dst.cols)`` int64.
    """
    g = _label_grid(labels, "labels")
    if g.shape != src.shape:
        raise MetricsError(f"labels {g.shape} do not match the source frame {src.shape}")
    ys = dst.y0 - np.arange(dst.rows) * dst.resolution
    xs = dst.x0 + np.arange(dst.cols) * dst.resolution
    r = np.floor((src.y0 - ys) / src.resolution + 0.5).astype(np.int64)
    c = np.floor((xs - src.x0) / src.resolution + 0.5).astype(np.int64)
    rok = (r >= 0) & (r < src.rows)
    cok = (c >= 0) & (c < src.cols)
    out = g[np.clip(r, 0, src.rows - 1)[:, None], np.clip(c, 0, src.cols - 1)[None, :]]
    return np.where(rok[:, None] & cok[None, :], out, fill).astype(np.int64)


def evaluate(
    probs: ArrayLike,
    explored: ArrayLike,
    gt: ArrayLike,
    labels: tuple[str, ...] | None = None,
    n_bins: int = 15,
    navigable: ArrayLike | None = None,
) -> MapMetrics:
    """All metrics for a fused map on the ground truth's grid.

    Args:
        probs: ``(C, H, W)`` distribution (sums to one on explored cells).
        explored: ``(H, W)`` bool explored mask (``E``); the prediction is the argmax there.
        gt: ``(H, W)`` ground-truth label ids, ``-1`` without region.
        labels: names for ``per_class_iou`` (default semreg's labels when C = 14).
        n_bins: ECE bins.
        navigable: ``(H, W)`` bool navigable mask ``N`` of ovrAcc (None: ``N = V``).
    """
    pr = np.asarray(probs)
    g = _label_grid(gt, "gt")
    ex = np.asarray(explored)
    if pr.ndim != 3:
        raise MetricsError(f"probs must be (C, H, W), got {pr.shape}")
    num_classes = pr.shape[0]
    default = LABELS if num_classes == len(LABELS) else tuple(map(str, range(num_classes)))
    names = labels or default
    if len(names) != num_classes:
        raise MetricsError(f"{len(names)} label names for {num_classes} channels")
    _probs_on(pr, g, ex)  # validates shapes and values
    pred = np.where(ex, pr.argmax(axis=0), NO_LABEL)
    ious = iou_per_class(pred, g, num_classes)
    n_gt = int((g >= 0).sum())
    n_ex = int(((g >= 0) & ex).sum())
    return MapMetrics(
        mask_acc=mask_accuracy(pred, g),
        ovr_acc=overall_accuracy(pred, g, navigable),
        miou=mean_iou(pred, g, num_classes),
        per_class_iou={names[k]: float(v) for k, v in enumerate(ious) if np.isfinite(v)},
        ece=expected_calibration_error(pr, g, ex, n_bins),
        nll=negative_log_likelihood(pr, g, ex),
        num_gt_cells=n_gt,
        num_explored_gt_cells=n_ex,
        coverage=n_ex / n_gt if n_gt else float("nan"),
        ovr_acc_labelled=overall_accuracy_labelled(pred, g),
        num_navigable_cells=n_gt if navigable is None else int(np.asarray(navigable).sum()),
    )


def evaluate_map(
    gmap: GlobalRegionMap, gt: ArrayLike, gt_frame: GridFrame, n_bins: int = 15
) -> MapMetrics:
    """Metrics of a :class:`~semreg.maps.GlobalRegionMap` against a ground-truth grid given on
    its own frame (e.g. a house's 5 cm grid): the map is sampled on ``gt_frame`` (nearest
    cell; outside the map counts as unexplored)."""
    g = _label_grid(gt, "gt")
    if g.shape != gt_frame.shape:
        raise MetricsError(f"gt {g.shape} does not match its frame {gt_frame.shape}")
    probs, explored = gmap.on_frame(gt_frame)
    return evaluate(probs, explored, g, gmap.labels, n_bins)
