"""Ground-truth export: the grids of a house as an ``.npz`` and as a coloured map with legend."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_path, atomic_savez
from semreg.errors import FormatError, SimError
from semreg.labels import LABEL_COLORS, LABELS, colorize
from semreg.sim.house import SIM_VERSION, House

#: Version of the ground-truth ``.npz`` layout written by :func:`save_ground_truth`.
GT_FORMAT_VERSION = 1


def save_ground_truth(house: House, path: str | os.PathLike[str]) -> Path:
    """Write the house's grids and frame to ``path`` (an ``.npz``, written atomically).

    Arrays: ``region_grid`` (H, W) int16 label ids (-1 none), ``room_grid`` (H, W) int32,
    ``occupancy_grid``/``navigable_grid``/``wall_grid`` (H, W) bool, ``frame`` float64
    ``[rows, cols, resolution, x0, y0]``, ``labels`` (the label tuple), ``meta`` (JSON).
    """
    f = house.frame
    meta = {
        "format_version": GT_FORMAT_VERSION,
        "sim_version": SIM_VERSION,
        "seed": house.seed,
        "config": house.config.model_dump(),
        "rooms": [{"id": r.id, "label": r.label, "name": r.name} for r in house.rooms],
    }
    dest = Path(path)
    atomic_savez(
        dest,
        region_grid=house.region_grid,
        room_grid=house.room_grid,
        occupancy_grid=house.occupancy_grid,
        navigable_grid=house.navigable_grid,
        wall_grid=house.wall_grid,
        frame=np.array([f.rows, f.cols, f.resolution, f.x0, f.y0], dtype=np.float64),
        labels=np.array(LABELS),
        meta=np.array(json.dumps(meta)),
    )
    return dest


def load_ground_truth(path: str | os.PathLike[str]) -> dict[str, NDArray[np.generic]]:
    """Read a file written by :func:`save_ground_truth`; FormatError for other versions."""
    with np.load(Path(path), allow_pickle=False) as z:
        if "meta" not in z:
            raise FormatError(f"{path} is not a semreg ground-truth file")
        meta = json.loads(str(z["meta"]))
        if meta.get("format_version") != GT_FORMAT_VERSION:
            raise FormatError(
                f"{path}: ground-truth format {meta.get('format_version')} != {GT_FORMAT_VERSION}"
            )
        if tuple(str(s) for s in z["labels"]) != LABELS:
            raise FormatError(f"{path}: label set differs from semreg's labels")
        return {k: z[k] for k in z.files}


def region_map_rgb(house: House, show_objects: bool = True) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 top-down map: region colours, walls black, obstacles darkened."""
    img = colorize(house.region_grid).astype(np.float32)
    if show_objects:
        obst = house.occupancy_grid & ~house.wall_grid
        img[obst] *= 0.55
    img[house.wall_grid] = 0.0
    return img.astype(np.uint8)


def save_region_map_png(
    house: House,
    path: str | os.PathLike[str],
    title: str | None = None,
    trajectory: NDArray[np.float64] | None = None,
) -> Path:
    """Write the top-down region map with a legend of the labels present as a PNG.

    ``trajectory`` (N, 3) world poses are drawn as a line if given.

    Raises:
        SimError: ``trajectory`` not a finite (N, 3) array (checked before anything is drawn).
    """
    if trajectory is not None:
        trajectory = _check_trajectory(trajectory)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    f = house.frame
    img = region_map_rgb(house)
    extent = (
        f.x0 - f.resolution / 2,
        f.x0 + (f.cols - 0.5) * f.resolution,
        f.y0 - (f.rows - 0.5) * f.resolution,
        f.y0 + f.resolution / 2,
    )
    present = sorted({r.label for r in house.rooms})
    fig, ax = plt.subplots(figsize=(8, 8 * f.rows / max(f.cols, 1) * 0.85 + 1))
    ax.imshow(img, extent=extent, interpolation="nearest")
    for r in house.rooms:
        cx, cy = (r.rect[0] + r.rect[2]) / 2, (r.rect[1] + r.rect[3]) / 2
        ax.text(cx, cy, str(r.id), ha="center", va="center", fontsize=7, color="black")
    if trajectory is not None and len(trajectory):
        t = np.asarray(trajectory)
        ax.plot(t[:, 0], t[:, 1], "-", color="black", lw=1.2)
        ax.plot(t[0, 0], t[0, 1], "o", color="black", ms=4)
    handles = [Patch(color=LABEL_COLORS[i] / 255.0, label=LABELS[i]) for i in present]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or f"house seed {house.seed}: ground-truth regions")
    fig.tight_layout()
    dest = Path(path)
    with atomic_path(dest) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return dest


def _check_trajectory(trajectory: object) -> NDArray[np.float64]:
    """``trajectory`` as a finite (N, 3) float array, else SimError naming the problem."""
    try:
        t = np.asarray(trajectory, dtype=np.float64)
    except (TypeError, ValueError):
        raise SimError(
            f"trajectory must be an (N, 3) array of world poses, got {type(trajectory).__name__}"
        ) from None
    if t.ndim != 2 or t.shape[1] != 3:
        raise SimError(f"trajectory must be an (N, 3) array of world poses, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise SimError("trajectory must be finite")
    return t
