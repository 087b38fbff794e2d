"""Tables and figures from episode results: Markdown/JSON metric tables, predicted vs
ground-truth region maps with a legend, uncertainty maps and trajectory plots.

Everything here reads result objects (:class:`~evaluation.episodes.EpisodeResult`,
:class:`~semreg.online.mapper.RegionMap`) and writes files; nothing is computed that the
results do not already hold, except resampling the ground truth onto the map's frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_path, atomic_write_bytes, atomic_write_json
from semreg.labels import LABEL_COLORS, LABELS, NO_LABEL_COLOR, colorize
from semreg.online.mapper import RegionMap

#: (key, header, format) of the demo / comparison tables.
DEFAULT_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("noise", "noise", "{}"),
    ("localization", "localisation", "{}"),
    ("fusion", "fusion", "{}"),
    ("steps", "steps", "{}"),
    ("maskAcc", "maskAcc %", "{:.1f}%"),
    ("ovrAcc", "ovrAcc %", "{:.1f}%"),
    ("IoU", "mIoU %", "{:.1f}%"),
    ("ECE", "ECE", "{:.3f}"),
    ("ate", "ATE m", "{:.3f}"),
    ("ate_dead_reckoning", "ATE dead-reck. m", "{:.3f}"),
    ("coverage", "coverage %", "{:.1f}%"),
    ("fallbacks", "fallbacks", "{}"),
    ("corrections", "re-fusions", "{}"),
    ("steps_per_s", "steps/s", "{:.1f}"),
)
_PERCENT = {"maskAcc", "ovrAcc", "IoU", "coverage"}


def _fmt(key: str, fmt: str, value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if key in _PERCENT:
        value = 100.0 * float(value)
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def markdown_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[tuple[str, str, str]] = DEFAULT_COLUMNS,
) -> str:
    """A Markdown table, one row per mapping; columns ``(key, header, format)`` whose key no
    row holds are dropped; fractions in ``maskAcc/ovrAcc/IoU/coverage`` shown as percent."""
    cols = [c for c in columns if any(c[0] in r for r in rows)]
    head = "| " + " | ".join(h for _, h, _ in cols) + " |"
    sep = "| " + " | ".join("---" for _ in cols) + " |"
    body = ["| " + " | ".join(_fmt(k, f, r.get(k)) for k, _, f in cols) + " |" for r in rows]
    return "\n".join([head, sep, *body]) + "\n"


def timing_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Markdown table of per-stage ms/step (and share) for summaries holding ``ms_per_step``."""
    stages: list[str] = []
    for r in rows:
        for k in r.get("ms_per_step", {}):
            if k not in stages:
                stages.append(k)
    head = "| run | " + " | ".join(f"{s} ms" for s in stages) + " | total ms | steps/s |"
    sep = "| " + " | ".join("---" for _ in range(len(stages) + 3)) + " |"
    body = []
    for r in rows:
        ms = r.get("ms_per_step", {})
        total = sum(ms.values())
        cells = [
            f"{ms.get(s, 0.0):.1f} ({100 * ms.get(s, 0.0) / total:.0f}%)" if total else "–"
            for s in stages
        ]
        name = f"{r.get('noise', '')}/{r.get('localization', '')}"
        rate = 1e3 / total if total else math.inf
        body.append(f"| {name} | " + " | ".join(cells) + f" | {total:.1f} | {rate:.1f} |")
    return "\n".join([head, sep, *body]) + "\n"


def write_tables(rows: Sequence[Mapping[str, Any]], out_dir: str | Path, stem: str) -> str:
    """Write ``<stem>.md`` (metrics + timing tables) and ``<stem>.json`` (the rows) into
    ``out_dir`` atomically; returns the Markdown text."""
    d = Path(out_dir)
    md = markdown_table(rows) + "\n" + timing_table(rows)
    atomic_write_bytes(d / f"{stem}.md", md.encode())
    atomic_write_json(d / f"{stem}.json", [dict(r) for r in rows])
    return md


# ------------------------------------------------------------------------------- figures
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def crop_box(mask: NDArray[np.bool_], margin: int = 10) -> tuple[slice, slice]:
    """Row/column slices of the bounding box of ``mask`` plus ``margin`` cells (all if empty)."""
    rr, cc = np.nonzero(mask)
    if rr.size == 0:
        return slice(None), slice(None)
    r0, r1 = max(int(rr.min()) - margin, 0), min(int(rr.max()) + margin + 1, mask.shape[0])
    c0, c1 = max(int(cc.min()) - margin, 0), min(int(cc.max()) + margin + 1, mask.shape[1])
    return slice(r0, r1), slice(c0, c1)


def _extent(frame: Any, box: tuple[slice, slice]) -> tuple[float, float, float, float]:
    r = range(frame.rows)[box[0]]
    c = range(frame.cols)[box[1]]
    res = frame.resolution
    x0 = frame.x0 + c.start * res - res / 2
    x1 = frame.x0 + (c.stop - 1) * res + res / 2
    y1 = frame.y0 - r.start * res + res / 2
    y0 = frame.y0 - (r.stop - 1) * res - res / 2
    return (x0, x1, y0, y1)


def _legend(ax: Any, present: Sequence[int]) -> None:
    from matplotlib.patches import Patch

    def rgb(c: NDArray[np.uint8]) -> tuple[float, float, float]:
        return (float(c[0]) / 255.0, float(c[1]) / 255.0, float(c[2]) / 255.0)

    handles = [Patch(color=rgb(LABEL_COLORS[i]), label=LABELS[i]) for i in present]
    handles.append(Patch(facecolor=rgb(NO_LABEL_COLOR), edgecolor="k", label="none"))
    ax.legend(handles=handles, loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=8)


def save_region_comparison(
    rmap: RegionMap, gt: NDArray[np.integer], path: str | Path, title: str = ""
) -> Path:
    """PNG: predicted argmax (unexplored white) beside the ground truth ``gt`` (H, W) ids on
    the same frame as ``rmap``, cropped to the house, with a label legend."""
    plt = _plt()
    box = crop_box((gt >= 0) | rmap.explored)
    pred = colorize(rmap.argmax[box].astype(np.int64))
    truth = colorize(np.asarray(gt)[box].astype(np.int64))
    ext = _extent(rmap.frame, box)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
    for ax, img, name in ((axes[0], pred, "predicted"), (axes[1], truth, "ground truth")):
        ax.imshow(img, extent=ext, interpolation="nearest")
        ax.set_title(name)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    present = sorted(
        set(np.unique(gt[gt >= 0]).tolist())
        | set(np.unique(rmap.argmax[rmap.argmax >= 0]).tolist())
    )
    _legend(axes[1], [int(i) for i in present])
    if title:
        fig.suptitle(title, fontsize=10)
    return _savefig(fig, path)


def save_uncertainty(
    rmap: RegionMap, path: str | Path, gt: NDArray[np.integer] | None = None, title: str = ""
) -> Path:
    """PNG of the map's uncertainty (normalised entropy in [0, 1]; unexplored blank)."""
    plt = _plt()
    mask = rmap.explored if gt is None else (rmap.explored | (np.asarray(gt) >= 0))
    box = crop_box(mask)
    unc = np.ma.masked_where(~rmap.explored[box], rmap.uncertainty[box])
    fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
    im = ax.imshow(
        unc,
        extent=_extent(rmap.frame, box),
        cmap="magma",
        vmin=0.0,
        vmax=1.0,
        interpolation="nearest",
    )
    fig.colorbar(im, ax=ax, label="normalised entropy")
    ax.set_title(title or "region uncertainty", fontsize=9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return _savefig(fig, path)


def save_trajectories(
    trajectories: Mapping[str, NDArray[np.float64]],
    path: str | Path,
    rmap: RegionMap | None = None,
    gt: NDArray[np.integer] | None = None,
    title: str = "",
) -> Path:
    """PNG of the trajectories (ground truth, dead reckoning, the mapping estimate), over the
    faint ground-truth region map when ``rmap`` (for its frame) and ``gt`` are given."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 6), constrained_layout=True)
    if rmap is not None and gt is not None:
        box = crop_box(np.asarray(gt) >= 0)
        ax.imshow(
            colorize(np.asarray(gt)[box].astype(np.int64)),
            extent=_extent(rmap.frame, box),
            alpha=0.35,
            interpolation="nearest",
        )
    styles = {
        "ground_truth": ("k", "-", "ground truth"),
        "dead_reckoning": ("tab:red", "--", "dead reckoning"),
        "estimate": ("tab:blue", "-", "mapping pose (corrected)"),
    }
    for key, (color, ls, label) in styles.items():
        t = trajectories.get(key)
        if t is not None and len(t):
            ax.plot(t[:, 0], t[:, 1], color=color, ls=ls, lw=1.4, label=label)
    gt_traj = trajectories.get("ground_truth")
    if gt_traj is not None and len(gt_traj):
        ax.plot(gt_traj[0, 0], gt_traj[0, 1], "ko", ms=5)
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "trajectories", fontsize=9)
    return _savefig(fig, path)


def _savefig(fig: Any, path: str | Path) -> Path:
    plt = _plt()
    p = Path(path)
    with atomic_path(p) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return p


def reliability_figure(reliability: Mapping[str, Mapping[str, NDArray[np.float64]]]) -> Any:
    """Matplotlib figure of reliability diagrams (accuracy vs confidence per bin), one line
    per key of ``reliability`` (e.g. :attr:`FusionComparison.reliability`)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 5), constrained_layout=True)
    ax.plot([0, 1], [0, 1], "k:", lw=1, label="perfect calibration")
    for name, rel in reliability.items():
        ok = rel["count"] > 0
        ax.plot(rel["confidence"][ok], rel["accuracy"][ok], marker="o", ms=3, label=name)
    ax.set_xlabel("confidence (max probability)")
    ax.set_ylabel("accuracy")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    return fig


def metric_bars(
    rows: Sequence[Mapping[str, Any]],
    metric: str = "maskAcc",
    group: str = "noise",
    series: str = "localization",
) -> Any:
    """Grouped bar chart of ``metric`` per ``group`` value, one bar per ``series`` value
    (averaged over rows sharing both)."""
    plt = _plt()
    groups = list(dict.fromkeys(str(r[group]) for r in rows))
    names = list(dict.fromkeys(str(r[series]) for r in rows))
    width = 0.8 / max(len(names), 1)
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    for i, name in enumerate(names):
        vals = []
        for g in groups:
            v = [float(r[metric]) for r in rows if str(r[group]) == g and str(r[series]) == name]
            vals.append(float(np.mean(v)) if v else np.nan)
        ax.bar(np.arange(len(groups)) + i * width, vals, width, label=name)
    ax.set_xticks(np.arange(len(groups)) + width * (len(names) - 1) / 2, groups)
    ax.set_ylabel(metric)
    ax.legend(fontsize=8)
    return fig
