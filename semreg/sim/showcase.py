"""The simulator showcase: a house's ground-truth map, views along a random tour, stats.

``run_showcase`` is a library function returning a :class:`ShowcaseResult`; the CLI
(``semreg sim show``) and ``make demo`` call it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_path, atomic_write_json
from semreg.errors import SimError
from semreg.geometry import se2_compose
from semreg.labels import LABEL_COLORS, LABELS, NO_LABEL_COLOR
from semreg.sim.env import Env, EnvConfig, Observation
from semreg.sim.ground_truth import save_ground_truth, save_region_map_png
from semreg.sim.house import SIM_VERSION, HouseConfig, generate_house
from semreg.sim.render import APPEARANCE_VERSION

SHOWCASE_FORMAT_VERSION = 1


@dataclass(frozen=True)
class ShowcaseResult:
    """Paths written by :func:`run_showcase` and the numbers behind them."""

    out_dir: Path
    region_map_png: Path
    views_png: Path
    ground_truth_npz: Path
    stats_json: Path
    stats: dict[str, Any]
    trajectory: NDArray[np.float64] = field(repr=False)


def _bfs_path(
    nav: NDArray[np.bool_], start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]]:
    """4-connected shortest path of cells on ``nav`` from ``start`` to ``goal`` (both ends
    included); empty if unreachable."""
    import collections

    rows, cols = nav.shape
    prev = {start: start}
    queue = collections.deque([start])
    while queue:
        cur = queue.popleft()
        if cur == goal:
            break
        r, c = cur
        for nxt in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nxt[0] < rows and 0 <= nxt[1] < cols and nav[nxt] and nxt not in prev:
                prev[nxt] = cur
                queue.append(nxt)
    if goal not in prev:
        return []
    path = [goal]
    while path[-1] != start:
        path.append(prev[path[-1]])
    return path[::-1]


def tour(env: Env, steps: int, rng: np.random.Generator) -> list[Observation]:
    """Reset and visit random rooms: a shortest path on the navigable grid to a random cell
    of another room, followed by heading for the farthest path point (up to 1.5 m ahead) in
    free line of sight, turning first when off by more than 10°. Returns ``steps + 1``
    observations (reset included)."""
    obs = [env.reset()]
    house = env.house
    frame = house.frame
    nav = house.navigable_grid
    path_xy = np.zeros((0, 2))
    for _ in range(steps):
        pose = obs[-1]["pose"]
        if len(path_xy) == 0 or np.hypot(*(path_xy[-1] - pose[:2])) < 0.3:
            here = frame.world_to_cell(pose[None, :2])[0]
            start = (int(here[0]), int(here[1]))
            cand = np.argwhere(nav & (house.room_grid != house.room_grid[start]))
            if len(cand) == 0:
                cand = np.argwhere(nav)
            g = cand[int(rng.integers(len(cand)))]
            grid = nav.copy()
            grid[start] = True
            path = _bfs_path(grid, start, (int(g[0]), int(g[1])))
            path_xy = frame.cell_to_world(np.array(path)) if path else pose[None, :2].copy()
        i = int(np.argmin(np.hypot(*(path_xy - pose[:2]).T)))
        target = path_xy[min(i + 1, len(path_xy) - 1)]
        for j in range(min(i + 30, len(path_xy) - 1), i, -1):
            n = max(2, int(np.hypot(*(path_xy[j] - pose[:2])) / 0.05))
            seg = pose[None, :2] + np.linspace(0, 1, n)[:, None] * (path_xy[j] - pose[:2])
            if house.is_free(seg).all():
                target = path_xy[j]
                break
        d = target - pose[:2]
        err = float(np.arctan2(d[1], d[0]) - pose[2])
        err = (err + np.pi) % (2 * np.pi) - np.pi
        ahead = se2_compose(
            pose, np.stack([np.linspace(0.05, 0.3, 6), np.zeros(6), np.zeros(6)], 1)
        )
        if abs(err) <= np.radians(10) and house.is_free(ahead[:, :2]).all():
            obs.append(env.step("forward"))
        else:
            obs.append(env.step("left" if err > 0 else "right"))
        if obs[-1]["collided"]:
            path_xy = np.zeros((0, 2))
    return obs


def _colour_ids(ids: NDArray[np.integer], label_of: NDArray[np.int16]) -> NDArray[np.uint8]:
    palette = np.vstack([NO_LABEL_COLOR[None], LABEL_COLORS])
    lab = np.where(ids >= 0, label_of[np.maximum(ids, 0)], -1)
    return palette[lab + 1]


def _depth_rgb(depth: NDArray[np.float32], max_depth: float) -> NDArray[np.uint8]:
    import matplotlib

    d = depth[..., 0] if depth.ndim == 3 else depth
    rgba = matplotlib.colormaps["viridis"](np.clip(d / max_depth, 0, 1))
    img = (rgba[..., :3] * 255).astype(np.uint8)
    img[d <= 0] = 0
    return img


def save_view_strip(
    frames: list[Observation],
    label_of: NDArray[np.int16],
    path: str | os.PathLike[str],
    max_depth: float = 10.0,
    title: str = "",
) -> Path:
    """A PNG with one column per frame and rows RGB / depth / room id (region colours).

    A frame may carry ``agent_label`` (label id of the agent's cell) for its title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(frames)
    fig, axes = plt.subplots(3, n, figsize=(2.0 * n, 6.4), squeeze=False)
    for j, o in enumerate(frames):
        sem = o["semantic"]
        here = int(o.get("agent_label", -1))
        name = LABELS[here] if here >= 0 else "-"
        rows = (o["rgb"], _depth_rgb(o["depth"], max_depth), _colour_ids(sem, label_of))
        for i, img in enumerate(rows):
            ax = axes[i, j]
            ax.imshow(img, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
        axes[0, j].set_title(f"step {o['step']}\nagent in: {name}", fontsize=8)
    for i, lab in enumerate(("RGB", "depth (0-10 m)", "room / region")):
        axes[i, 0].set_ylabel(lab, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    dest = Path(path)
    with atomic_path(dest) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return dest


def run_showcase(
    seed: int,
    out_dir: str | os.PathLike[str],
    steps: int = 40,
    n_views: int = 8,
    width: int = 224,
    height: int = 224,
    noise: str = "none",
    ambiguity: float | None = None,
) -> ShowcaseResult:
    """Generate house ``seed``, tour it for ``steps`` steps (:func:`tour`) and write into
    ``out_dir``:
    ``house_<seed>_regions.png`` (top-down ground truth with legend and the walk),
    ``house_<seed>_views.png`` (``n_views`` frames: RGB, depth, room id),
    ``house_<seed>_gt.npz`` (ground-truth grids) and ``house_<seed>_stats.json``.

    Raises SimError for a bad seed, ``steps < 1``, ``n_views`` outside ``[1, steps + 1]``.
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise SimError(f"steps must be an int >= 1, got {steps!r}")
    if isinstance(n_views, bool) or not isinstance(n_views, int) or not 1 <= n_views <= steps + 1:
        raise SimError(f"n_views must be an int in [1, steps + 1], got {n_views!r}")
    cfg = HouseConfig() if ambiguity is None else HouseConfig(ambiguity=ambiguity)
    house = generate_house(seed, cfg)
    env = Env(house, EnvConfig(width=width, height=height, noise=noise), seed=seed)
    frames = tour(env, steps, np.random.default_rng(seed))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    traj = np.array([o["pose"] for o in frames])
    region_png = save_region_map_png(house, out / f"house_{seed}_regions.png", trajectory=traj)
    pick = np.linspace(0, len(frames) - 1, n_views).round().astype(int)
    here = house.label_at(traj[:, :2])
    views_png = save_view_strip(
        [{**frames[i], "agent_label": int(here[i])} for i in pick],
        house.room_labels,
        out / f"house_{seed}_views.png",
        max_depth=env.config.max_depth,
        title=f"house {seed}: tour of {steps} steps (noise={noise})",
    )
    gt = save_ground_truth(house, out / f"house_{seed}_gt.npz")
    seen = np.concatenate([o["region"].ravel() for o in frames])
    seen = seen[seen >= 0]
    stats: dict[str, Any] = {
        "format_version": SHOWCASE_FORMAT_VERSION,
        "sim_version": SIM_VERSION,
        "appearance_version": APPEARANCE_VERSION,
        "house": house.stats(),
        "walk": {
            "steps": steps,
            "collisions": int(sum(o["collided"] for o in frames)),
            "path_length_m": float(np.linalg.norm(np.diff(traj[:, :2], axis=0), axis=1).sum()),
            "final_pose_error_m": float(
                np.linalg.norm(frames[-1]["pose"][:2] - frames[-1]["reported_pose"][:2])
            ),
            "labels_seen_pixel_share": {
                LABELS[i]: round(float(c) / max(len(seen), 1), 4)
                for i, c in enumerate(np.bincount(seen, minlength=len(LABELS)))
                if c
            },
        },
    }
    stats_path = out / f"house_{seed}_stats.json"
    atomic_write_json(stats_path, stats)
    return ShowcaseResult(out, region_png, views_png, gt, stats_path, stats, traj)
