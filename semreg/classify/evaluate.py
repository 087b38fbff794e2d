"""Evaluation of a region classifier on view sets: accuracy, per-class accuracy, confusion,
NLL, calibration of the prediction temperature, confusion-matrix figure, Table II rows."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from semreg._io import atomic_path
from semreg.classify.augment import to_float
from semreg.classify.model import RegionClassifier
from semreg.classify.views import ViewSet
from semreg.errors import ClassifierError
from semreg.labels import LABELS, NUM_CLASSES

__all__ = [
    "EvalResult",
    "calibrate_temperature",
    "cosine_scores",
    "evaluate",
    "format_table",
    "plot_confusion",
]


@dataclass
class EvalResult:
    """Metrics of one classifier on one view set.

    Attributes:
        accuracy: top-1 accuracy over views (fraction).
        mean_class_accuracy: mean over classes present of per-class accuracy.
        per_class: (C,) accuracy per true class (NaN where the class is absent).
        confusion: (C, C) counts, rows = true label, columns = prediction.
        nll: mean negative log-likelihood of the true label (nats) at predict_tau.
        n: number of views.
    """

    accuracy: float
    mean_class_accuracy: float
    per_class: NDArray[np.float64]
    confusion: NDArray[np.int64]
    nll: float
    n: int
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (per-class accuracies keyed by label name, NaN → None)."""
        return {
            "accuracy": self.accuracy,
            "mean_class_accuracy": self.mean_class_accuracy,
            "per_class": {
                LABELS[i]: (None if np.isnan(v) else float(v)) for i, v in enumerate(self.per_class)
            },
            "confusion": self.confusion.tolist(),
            "nll": self.nll,
            "n": self.n,
            **self.extra,
        }


@torch.no_grad()
def cosine_scores(clf: RegionClassifier, views: ViewSet, batch_size: int = 128) -> Tensor:
    """(N, C) cosine similarities between each view's embedding and each label prompt."""
    if len(views) == 0:
        raise ClassifierError("cannot evaluate on an empty view set")
    was = clf.training
    clf.eval()
    try:
        text = clf.text_embeddings()
        out = []
        for i in range(0, len(views), batch_size):
            x = clf.normalise(to_float(views.images[i : i + batch_size]))
            out.append(clf.image_embedding(x) @ text.T)
    finally:
        clf.train(was)
    return torch.cat(out)


def evaluate(clf: RegionClassifier, views: ViewSet, batch_size: int = 128) -> EvalResult:
    """Top-1 accuracy, per-class accuracy, confusion and NLL of ``clf`` on ``views``."""
    cos = cosine_scores(clf, views, batch_size)
    return _metrics(cos, views.labels, clf.predict_tau)


def _metrics(cos: Tensor, labels: Tensor, tau: float) -> EvalResult:
    logp = torch.log_softmax(cos / tau, dim=1)
    pred = logp.argmax(1).numpy()
    y = labels.numpy()
    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    np.add.at(conf, (y, pred), 1)
    totals = conf.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_class = np.where(totals > 0, np.diag(conf) / np.maximum(totals, 1), np.nan)
    nll = float(-logp[torch.arange(len(y)), labels].mean())
    return EvalResult(
        accuracy=float((pred == y).mean()),
        mean_class_accuracy=float(np.nanmean(per_class)),
        per_class=per_class.astype(np.float64),
        confusion=conf,
        nll=nll,
        n=len(y),
    )


def calibrate_temperature(
    clf: RegionClassifier, views: ViewSet, grid: Sequence[float] | None = None
) -> float:
    """The prediction temperature minimising NLL on ``views`` (grid search, log-spaced
    0.005–2); sets nothing — assign ``clf.predict_tau`` yourself."""
    cos = cosine_scores(clf, views)
    taus = np.geomspace(0.005, 2.0, 80) if grid is None else np.asarray(grid, dtype=np.float64)
    if taus.size == 0 or np.any(taus <= 0):
        raise ClassifierError("temperature grid must be non-empty and positive")
    nlls = [
        float(-torch.log_softmax(cos / float(t), 1)[torch.arange(len(views)), views.labels].mean())
        for t in taus
    ]
    return float(taus[int(np.argmin(nlls))])


def plot_confusion(
    confusion: NDArray[np.integer], path: str | os.PathLike[str], title: str = ""
) -> Path:
    """Row-normalised confusion matrix (true × predicted) as a PNG, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conf = np.asarray(confusion, dtype=np.float64)
    if conf.shape != (NUM_CLASSES, NUM_CLASSES):
        raise ClassifierError(f"confusion must be ({NUM_CLASSES}, {NUM_CLASSES})")
    norm = conf / np.maximum(conf.sum(1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    im = ax.imshow(norm, vmin=0, vmax=1, cmap="Blues")
    ax.set_xticks(range(NUM_CLASSES), LABELS, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(NUM_CLASSES), LABELS, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    for i in range(NUM_CLASSES):
        for j in range(NUM_CLASSES):
            if conf[i, j] > 0:
                color = "white" if norm[i, j] > 0.5 else "black"
                ax.text(
                    j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=6, color=color
                )
    fig.colorbar(im, ax=ax, fraction=0.046)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    dest = Path(path)
    with atomic_path(dest) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return dest


def format_table(rows: Sequence[tuple[str, Sequence[float], Sequence[float]]]) -> str:
    """Markdown table in the seed's Table II layout: method | train-val acc | val acc, each
    "mean ± std (n)" in percent over the runs given."""

    def cell(vals: Sequence[float]) -> str:
        a = np.asarray(vals, dtype=np.float64) * 100
        if a.size == 0:
            return "–"
        if a.size == 1:
            return f"{a[0]:.1f}"
        return f"{a.mean():.1f} ± {a.std(ddof=1):.1f} (n={a.size})"

    lines = ["| method | train-val acc. (%) | val acc. (%) |", "| --- | --- | --- |"]
    lines += [f"| {name} | {cell(tv)} | {cell(v)} |" for name, tv, v in rows]
    return "\n".join(lines)
