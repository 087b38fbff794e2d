"""Exploration under actuation and sensor noise: where the explorer loses coverage, and the
online pipeline's table on identical episodes.

Two experiments, each a library function with a resumable output folder (one atomic JSON per
finished unit; a re-run skips the units already there):

* :func:`diagnose` — the explorer alone (no region mapper), given the **true** pose so only the
  explorer's behaviour differs between rows: coverage over time and the explorer's event
  counts (:class:`semreg.explore.explorer.ExplorerStats`: collisions, stuck detections, local
  goals set / reached, re-plans, forward vs turn steps) per house and noise preset. Coverage is
  scored from a noise-free render at the true pose, so Redwood depth noise cannot bias the
  score itself.
* :func:`measure` — :func:`evaluation.episodes.run_episode` with the default online pipeline
  for every (house, noise, localisation) cell: coverage, maskAcc, ovrAcc, ATE. The localiser's
  sensor profile follows the noise preset (``sensor="auto"``).

``python -m evaluation.experiments.explore_noise diagnose|measure|summarize|figure --help``
(``summarize`` tabulates a measure folder's finished episodes without running the rest).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from semreg._io import atomic_write_json
from semreg.errors import ConfigError

__all__ = [
    "DIAG_CHECKPOINTS",
    "MEASURE_SETTINGS",
    "diagnose",
    "diagnose_episode",
    "map_figure",
    "measure",
    "summarize_diagnosis",
    "summarize_measure",
]

_FORMAT_VERSION = 1
#: Steps at which :func:`diagnose` records coverage.
DIAG_CHECKPOINTS: tuple[int, ...] = (100, 200, 300, 400, 500)
#: (noise preset, localisation mode) rows of :func:`measure`: clean has one localisation row
#: per mode as well, since its odometry is exact either way.
MEASURE_SETTINGS: tuple[tuple[str, str], ...] = (
    ("none", "pose_graph"),
    ("seed_noisy", "odometry"),
    ("seed_noisy", "pose_graph"),
    ("actuation_only", "odometry"),
    ("actuation_only", "pose_graph"),
)
ProgressFn = Callable[[str], None]


# ------------------------------------------------------------------------------ diagnose
def diagnose_episode(
    house_seed: int,
    noise: str = "none",
    steps: int = 500,
    image_size: int = 128,
    seed: int = 0,
    pose_source: str = "pose",
    explorer: Mapping[str, Any] | None = None,
    checkpoints: Sequence[int] = DIAG_CHECKPOINTS,
) -> dict[str, Any]:
    """One explorer-only episode: coverage at ``checkpoints`` and the explorer's counts.

    Args:
        house_seed: the simulator's house.
        noise: simulator noise preset (``none``, ``seed_noisy``, ``actuation_only``).
        steps: episode length (actions).
        image_size: square image side, pixels.
        seed: the simulator's and explorer's seed.
        pose_source: the observation key the explorer is given as its pose estimate:
            ``pose`` (ground truth) or ``reported_pose`` (the preset's odometry).
        explorer: ``ExplorerConfig`` section overrides.

    Returns:
        A JSON-ready dict: ``coverage`` {step: fraction of the navigable cells}, ``stats``
        (explorer counts), ``bumps_any`` (steps whose action was blocked, any action),
        ``net_moves`` (forward steps that moved < 5 cm at the true pose), ``act_ms``.
    """
    from semreg.explore import Explorer, ExplorerConfig
    from semreg.explore.coverage import CoverageTracker
    from semreg.sim import Env, EnvConfig, generate_house

    if pose_source not in ("pose", "reported_pose"):
        raise ConfigError(f"pose_source must be 'pose' or 'reported_pose', got {pose_source!r}")
    house = generate_house(house_seed)
    env = Env(house, EnvConfig(width=image_size, height=image_size, noise=noise), seed=seed)
    obs = env.reset()
    cfg = ExplorerConfig.model_validate({**dict(explorer or {}), "max_steps": steps})
    ex = Explorer(cfg, env.intrinsics, seed=seed)
    ex.reset(obs[pose_source])
    cov = CoverageTracker(house.frame, house.navigable_grid, env.intrinsics, stride=2)
    cov.update(env.render().depth, obs["pose"])
    out: dict[int, float] = {}
    bumps = blocked_forwards = 0
    t_act = 0.0
    for step in range(1, steps + 1):
        if not ex.done:
            t0 = time.perf_counter()
            action = ex.act({"depth": obs["depth"], "collided": obs["collided"]}, obs[pose_source])
            t_act += time.perf_counter() - t0
            before = obs["pose"]
            obs = env.step(action)
            bumps += int(obs["collided"])
            if action.value == "forward":
                blocked_forwards += int(np.hypot(*(obs["pose"][:2] - before[:2])) < 0.05)
            cov.update(env.render().depth, obs["pose"])
        if step in checkpoints:
            out[step] = cov.fraction
    return {
        "house_seed": house_seed,
        "noise": noise,
        "pose_source": pose_source,
        "steps": steps,
        "seed": seed,
        "coverage": {str(k): v for k, v in out.items()},
        "stats": ex.stats.as_dict(),
        "steps_run": ex.steps,
        "finished": ex.finished,
        "bumps_any": bumps,
        "blocked_forwards": blocked_forwards,
        "act_ms": 1e3 * t_act / max(1, ex.steps),
    }


def diagnose(
    out_dir: str | Path,
    houses: Sequence[int],
    noises: Sequence[str] = ("none", "seed_noisy", "actuation_only"),
    steps: int = 500,
    image_size: int = 128,
    seed: int = 0,
    pose_source: str = "pose",
    explorer: Mapping[str, Any] | None = None,
    progress: ProgressFn | None = None,
    checkpoints: Sequence[int] = DIAG_CHECKPOINTS,
) -> list[dict[str, Any]]:
    """:func:`diagnose_episode` for every (house, noise); one JSON per episode in ``out_dir``
    (skipped when already there: resumable). Returns all the episodes' dicts."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    rows = []
    for h in houses:
        for noise in noises:
            path = d / f"{h}_{noise}_{pose_source}.json"
            if path.is_file():
                rows.append(json.loads(path.read_text())["result"])
                continue
            r = diagnose_episode(
                h, noise, steps, image_size, seed, pose_source, explorer, checkpoints
            )
            atomic_write_json(path, {"format_version": _FORMAT_VERSION, "result": r})
            rows.append(r)
            if progress is not None:
                final = r["coverage"].get(str(steps), float("nan"))
                progress(f"{h} {noise}: coverage {final:.3f}")
    return rows


def summarize_diagnosis(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per noise preset: mean coverage at each checkpoint and mean counts per episode."""
    out = []
    for noise in dict.fromkeys(r["noise"] for r in rows):
        sel = [r for r in rows if r["noise"] == noise]
        row: dict[str, Any] = {"noise": noise, "episodes": len(sel)}
        for k in sel[0]["coverage"]:
            row[f"cov@{k}"] = float(np.mean([r["coverage"][k] for r in sel]))
        for k in sel[0]["stats"]:
            row[k] = float(np.mean([r["stats"][k] for r in sel]))
        for k in ("bumps_any", "blocked_forwards", "act_ms"):
            row[k] = float(np.mean([r[k] for r in sel]))
        out.append(row)
    return out


# -------------------------------------------------------------------------------- figure
def map_figure(
    path: str | Path,
    house_seed: int = 1103,
    noise: str = "seed_noisy",
    steps: int = 300,
    image_size: int = 128,
    seed: int = 0,
) -> dict[str, int]:
    """Figure of the explorer's occupancy map under ``noise`` against the ground truth.

    One explorer episode at the true pose (so the maps differ from the truth by depth noise
    only); along its path two maps are fused from the same noisy frames, with and without the
    isolated-obstacle filter (neither holds the explorer's bump marks). Panels: ground-truth
    occupancy, the unfiltered map, the filtered map; occupied cells farther than 0.15 m from
    any true obstacle are drawn red (phantoms). Writes a PNG at ``path``; returns the phantom
    cell counts per map.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import ndimage

    from semreg.explore import Explorer, ExplorerConfig
    from semreg.explore.occupancy import OccupancyMap
    from semreg.sim import Env, EnvConfig, generate_house

    house = generate_house(house_seed)
    env = Env(house, EnvConfig(width=image_size, height=image_size, noise=noise), seed=seed)
    obs = env.reset()
    ex = Explorer(ExplorerConfig(max_steps=steps), env.intrinsics, seed=seed)
    ex.reset(obs["pose"])
    center = (float(obs["pose"][0]), float(obs["pose"][1]))
    raw, filtered = OccupancyMap(center=center), OccupancyMap(center=center)
    for _ in range(steps):
        raw.integrate_depth(obs["depth"], env.intrinsics, obs["pose"], reject_isolated=False)
        filtered.integrate_depth(obs["depth"], env.intrinsics, obs["pose"], reject_isolated=True)
        obs = env.step(ex.act(obs, obs["pose"]))
    dist = ndimage.distance_transform_edt(~house.occupancy_grid) * house.frame.resolution
    panels: list[tuple[str, Any]] = [("ground truth", None), ("unfiltered", raw)]
    panels.append(("filtered", filtered))
    fig, axes = plt.subplots(1, 3, figsize=(9.6, 3.6), dpi=80)
    counts: dict[str, int] = {}
    r0, r1, c0, c1 = ex.occupancy_map.observed_bbox(margin=10)
    for ax, (title, om) in zip(axes, panels, strict=True):
        img = np.full((r1 - r0, c1 - c0, 3), 0.6)
        if om is None:
            xy = ex.occupancy_map.frame.cell_to_world(
                np.argwhere(np.ones((r1 - r0, c1 - c0), bool)) + np.array([r0, c0])
            )
            rc = house.frame.world_to_cell(xy)
            ok = house.frame.contains(rc)
            occ = np.zeros(len(xy), bool)
            occ[ok] = house.occupancy_grid[rc[ok, 0], rc[ok, 1]]
            img[:] = 1.0
            img[occ.reshape(r1 - r0, c1 - c0)] = 0.0
        else:
            free = om.free[r0:r1, c0:c1]
            occ = om.occupied[r0:r1, c0:c1]
            img[free] = 1.0
            img[occ] = 0.0
            offset = np.array([r0, c0])
            cells = np.argwhere(occ) + offset
            rc = house.frame.world_to_cell(om.frame.cell_to_world(cells))
            ok = house.frame.contains(rc)
            far = np.ones(len(rc), bool)
            far[ok] = dist[rc[ok, 0], rc[ok, 1]] > 0.15
            ph = cells[far] - offset
            img[ph[:, 0], ph[:, 1]] = (0.9, 0.1, 0.1)
            counts[title] = int(far.sum())
            title = f"{title}: {int(far.sum())} phantom cells"
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"house {house_seed}, {noise}, {steps} steps (grey = unknown)", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return counts


# ------------------------------------------------------------------------------- measure
def measure(
    out_dir: str | Path,
    houses: Sequence[int],
    settings: Sequence[tuple[str, str]] = MEASURE_SETTINGS,
    steps: int = 500,
    image_size: int = 128,
    seed: int = 0,
    ego: str | None = None,
    progress: ProgressFn | None = None,
) -> list[dict[str, Any]]:
    """The online pipeline (:func:`evaluation.episodes.run_episode`, default config, the
    localiser's sensor profile matching the noise) on every (house, setting), house by house so
    a stopped run leaves whole houses; one JSON per episode (resumable). Returns the
    episodes' summaries (plus ``explorer`` counts)."""
    from evaluation.episodes import run_episode
    from semreg.online.config import DEFAULT_EGO_KIND
    from semreg.online.run_dir import torch_threads

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    rows = []
    with torch_threads(1):
        for h in houses:
            for noise, loc in settings:
                path = d / f"{h}_{noise}_{loc}.json"
                if path.is_file():
                    rows.append(json.loads(path.read_text())["result"])
                    continue
                res = run_episode(
                    h,
                    steps=steps,
                    noise=noise,
                    localization=loc,
                    image_size=image_size,
                    seed=seed,
                    ego=ego or DEFAULT_EGO_KIND.value,
                    sensor="auto",
                )
                s = res.summary()
                s.pop("ms_per_step", None)
                s["explorer"] = res.extra.get("explorer", {})
                s["wall_time_s"] = res.wall_time_s
                atomic_write_json(path, {"format_version": _FORMAT_VERSION, "result": s})
                rows.append(s)
                if progress is not None:
                    progress(
                        f"{h} {noise} {loc}: coverage {s['coverage']:.3f} "
                        f"maskAcc {s['maskAcc']:.3f} ovrAcc {s['ovrAcc']:.3f} "
                        f"({res.wall_time_s:.0f} s)"
                    )
    return rows


def summarize_measure(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per (noise, localisation): means over the houses that finished **every** setting (so
    each row averages the same houses), and each noisy row's ratio to clean."""
    by_house: dict[int, dict[tuple[str, str], Mapping[str, Any]]] = {}
    for r in rows:
        by_house.setdefault(int(r["house_seed"]), {})[(r["noise"], r["localization"])] = r
    keys = list(dict.fromkeys((r["noise"], r["localization"]) for r in rows))
    order = {k: i for i, k in enumerate(MEASURE_SETTINGS)}
    keys.sort(key=lambda k: order.get(k, len(order)))
    complete = sorted(h for h, v in by_house.items() if all(k in v for k in keys))
    out = []
    clean: dict[str, float] = {}
    for noise, loc in keys:
        sel = [by_house[h][(noise, loc)] for h in complete]
        if not sel:
            continue
        row: dict[str, Any] = {"noise": noise, "localization": loc, "houses": len(sel)}
        for m in ("coverage", "maskAcc", "ovrAcc", "ate"):
            row[m] = float(np.mean([s.get(m, np.nan) for s in sel]))
        if noise == "none" and not clean:
            clean = {m: row[m] for m in ("coverage", "maskAcc", "ovrAcc")}
        out.append(row)
    for row in out:
        for m, v in clean.items():
            row[f"{m}/clean"] = row[m] / v if v else float("nan")
    return out


def _table(rows: Sequence[Mapping[str, Any]]) -> str:
    if not rows:
        return "(no rows)"
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("what", choices=("diagnose", "measure", "summarize", "figure"))
    p.add_argument("--out", required=True, help="output folder (resumable)")
    p.add_argument("--houses", default="1100-1104", help="first-last house seeds")
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pose", default="pose", help="diagnose: pose | reported_pose")
    p.add_argument("--explorer", default="{}", help="diagnose: ExplorerConfig JSON overrides")
    p.add_argument("--ego", default=None, help="measure: ego mapper kind (default: the default)")
    p.add_argument("--summary", default=None, help="write the summary JSON here")
    p.add_argument(
        "--part",
        default="0/1",
        help="i/n: run every n-th house from the i-th (parallel processes sharing --out)",
    )
    a = p.parse_args(argv)
    lo, _, hi = a.houses.partition("-")
    houses = list(range(int(lo), int(hi or lo) + 1))
    i, _, n = a.part.partition("/")
    houses = houses[int(i) :: int(n or 1)]
    if a.what == "figure":
        counts = map_figure(a.out, houses[0], steps=a.steps)
        print(counts)
        return 0
    if a.what == "summarize":
        # the finished episodes of a measure folder, without running the rest
        rows = [json.loads(f.read_text())["result"] for f in sorted(Path(a.out).glob("*.json"))]
        summary = summarize_measure(rows)
    elif a.what == "diagnose":
        rows = diagnose(
            a.out,
            houses,
            steps=a.steps,
            image_size=a.image_size,
            seed=a.seed,
            pose_source=a.pose,
            explorer=json.loads(a.explorer),
            progress=lambda m: print(m, flush=True),
        )
        summary = summarize_diagnosis(rows)
    else:
        rows = measure(
            a.out,
            houses,
            steps=a.steps,
            image_size=a.image_size,
            seed=a.seed,
            ego=a.ego,
            progress=lambda m: print(m, flush=True),
        )
        summary = summarize_measure(rows)
    print(_table(summary))
    if a.summary:
        atomic_write_json(
            a.summary, {"format_version": _FORMAT_VERSION, "summary": summary, "runs": rows}
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
