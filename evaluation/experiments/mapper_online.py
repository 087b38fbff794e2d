"""Ego mappers compared online on identical episodes: the learned mapper against the baselines.

One exploration per house (clean sensors, the explorer acting on the ground-truth pose, so
the path depends on depth alone and is the same for every row) feeds every row's ego mapper
at every step; each row fuses into its own global map per fusion strategy and is scored
against the house's ground truth (maskAcc, ovrAcc, IoU, ECE, coverage). Rows:

* ``neural``: the learned mapper (:class:`semreg.mapper.NeuralMapper`);
* ``projection_soft``: the classifier's distribution over the depth-visible cells;
* ``scene_classifier``: the classifier's argmax over the visible frustum;
* ``object_oracle``: perfect object ids, nearest characteristic object, on the cells
  ``projection_soft`` explored (:func:`evaluation.baselines.object_oracle_map`);
* ``room_label_oracle``: the true label of the room the agent stands in, one-hot over the
  visible frustum: the ceiling of every one-label-per-frame method.

Each finished house is one atomic JSON in the output folder; a re-run with ``resume=True``
skips them, so a killed comparison continues where it stopped.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.baselines import ObjectSightings, object_oracle_map, room_label_evidence
from evaluation.episodes import coverage_of, evaluate_region_map, evaluation_frame, make_house
from semreg._io import atomic_write_json
from semreg.errors import ConfigError
from semreg.online.components import build_global_map
from semreg.online.config import OnlineConfig
from semreg.online.mapper import region_map_of

__all__ = ["ROWS", "MapperComparison", "compare_mappers", "summarize"]

ROWS: tuple[str, ...] = (
    "neural",
    "projection_soft",
    "scene_classifier",
    "object_oracle",
    "room_label_oracle",
)
_METRICS = ("maskAcc", "ovrAcc", "IoU", "ECE", "coverage")
_FORMAT_VERSION = 1


@dataclass
class MapperComparison:
    """Per-house rows (``runs``: dicts with house, row, fusion and the metrics) and the
    aggregate (``summary``: per (row, fusion) mean and 95 % interval of each metric, and the
    paired maskAcc difference to ``projection_soft``)."""

    runs: list[dict[str, Any]]
    summary: list[dict[str, Any]]

    def table(self, metrics: Sequence[str] = ("maskAcc", "ovrAcc", "IoU", "coverage")) -> str:
        """Markdown table: mean ± half-width of the 95 % interval, in percent."""
        head = ["row", "fusion", "houses", *metrics, "Δ maskAcc vs projection_soft"]
        lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for s in self.summary:
            cells = [s["row"], s["fusion"], str(s["houses"])]
            for m in metrics:
                cells.append(f"{100 * s[m]['mean']:.1f} ± {100 * s[m]['ci95']:.1f}")
            d = s.get("paired_maskAcc")
            cells.append("—" if d is None else f"{100 * d['mean']:+.1f} ± {100 * d['ci95']:.1f}")
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)


def _mean_ci(values: Sequence[float]) -> dict[str, float]:
    """Mean and half-width of the two-sided 95 % Student-t interval (NaN-free values)."""
    from scipy import stats

    v = np.asarray([x for x in values if math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "ci95": float("nan"), "n": 0}
    if v.size == 1:
        return {"mean": float(v[0]), "ci95": float("nan"), "n": 1}
    half = float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return {"mean": float(v.mean()), "ci95": half, "n": int(v.size)}


def summarize(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Aggregate per (row, fusion): each metric's mean/interval over houses, and the paired
    per-house maskAcc difference to ``projection_soft`` of the same fusion."""
    keys = sorted(
        {(r["row"], r["fusion"]) for r in runs},
        key=lambda k: (ROWS.index(k[0]) if k[0] in ROWS else 99, k[1]),
    )
    by = {(r["row"], r["fusion"], r["house"]): r for r in runs}
    out = []
    for row, fusion in keys:
        mine = [r for r in runs if r["row"] == row and r["fusion"] == fusion]
        s: dict[str, Any] = {"row": row, "fusion": fusion, "houses": len(mine)}
        for m in _METRICS:
            s[m] = _mean_ci([float(r[m]) for r in mine])
        if row != "projection_soft":
            diffs = [
                float(r["maskAcc"]) - float(by[("projection_soft", fusion, r["house"])]["maskAcc"])
                for r in mine
                if ("projection_soft", fusion, r["house"]) in by
            ]
            s["paired_maskAcc"] = _mean_ci(diffs) if diffs else None
        out.append(s)
    return out


def _run_house(
    house_seed: int,
    steps: int,
    image_size: int,
    fusions: Sequence[str],
    rows: Sequence[str],
    seed: int,
    classifier: Any,
    neural: Any,
    progress: Callable[[int, int], None] | None,
) -> list[dict[str, Any]]:
    from semreg.explore import Explorer, ExplorerConfig
    from semreg.online.ego import ProjectionMapper, SceneLabelMapper
    from semreg.sim.env import Env, EnvConfig

    house = make_house(house_seed)
    env = Env(house, EnvConfig(width=image_size, height=image_size, noise="none"), seed=seed)
    obs = env.reset()
    k = env.intrinsics
    mappers: dict[str, Any] = {
        "projection_soft": ProjectionMapper(k, soft=True),
        "scene_classifier": SceneLabelMapper(k),
        "room_label_oracle": SceneLabelMapper(k),
    }
    if "neural" in rows:
        mappers["neural"] = neural
    mapped = [r for r in rows if r != "object_oracle"]
    if "object_oracle" in rows and "projection_soft" not in mapped:
        mapped.append("projection_soft")
    base = OnlineConfig()
    maps = {
        (r, f): build_global_map(
            base.updated(map={"fusion": f, "keep_keyframes": False}), initial_pose=obs["pose"]
        )
        for r in mapped
        for f in fusions
    }
    frame = evaluation_frame(house.frame, base.map.resolution)
    sightings = ObjectSightings()
    explorer = Explorer(
        ExplorerConfig(max_steps=max(steps + 1, 2)), k, env.config.camera_height, seed=seed
    )
    explorer.reset(obs["pose"])
    for t in range(steps):
        pose = np.asarray(obs["pose"], dtype=np.float64)
        depth = np.asarray(obs["depth"])[..., 0]
        proba = np.asarray(classifier.predict_proba(obs["rgb"]), dtype=np.float32)
        room = int(house.label_at(pose[None, :2])[0])
        for r in mapped:
            p = room_label_evidence(room) if r == "room_label_oracle" else proba
            ego = mappers[r](obs["rgb"], depth, p)
            for f in fusions:
                maps[(r, f)].integrate(ego, pose)
        sightings(obs, None)
        if progress is not None:
            progress(t + 1, steps)
        if t == steps - 1:
            break
        action = explorer.act(obs, pose)
        if explorer.done:
            break
        obs = env.step(action)
    out = []
    for f in fusions:
        for r in rows:
            if r == "object_oracle":
                ref = region_map_of(maps[("projection_soft", f)], frame=frame)
                rmap = object_oracle_map(ref.explored, ref.frame, house.objects, sightings.seen)
            else:
                rmap = region_map_of(maps[(r, f)], frame=frame)
            m = evaluate_region_map(rmap, house)
            out.append(
                {
                    "house": house_seed,
                    "row": r,
                    "fusion": f,
                    "steps": t + 1,
                    "maskAcc": m["maskAcc"],
                    "ovrAcc": m["ovrAcc"],
                    "IoU": m["IoU"],
                    "ECE": m["ECE"],
                    "coverage": coverage_of(rmap, house),
                }
            )
    return out


def compare_mappers(
    house_seeds: Sequence[int],
    steps: int = 500,
    image_size: int = 128,
    fusions: Sequence[str] = ("moving_average", "dirichlet"),
    rows: Sequence[str] = ROWS,
    seed: int = 0,
    *,
    mapper: str = "embedded",
    classifier: Any = None,
    out: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
) -> MapperComparison:
    """Run the comparison (module docstring) on ``house_seeds``; ``mapper`` names the learned
    mapper's checkpoint (``"embedded"`` or a path), ``classifier`` replaces the shipped one;
    ``out`` keeps one JSON per house (resumable with ``resume=True``) and ``summary.json``."""
    bad = [r for r in rows if r not in ROWS]
    if bad:
        raise ConfigError(f"unknown rows {bad}; known: {list(ROWS)}")
    if steps < 1 or image_size < 32:
        raise ConfigError(f"steps must be >= 1 and image_size >= 32, got {steps}, {image_size}")
    from semreg.classify.model import RegionClassifier
    from semreg.geometry import Intrinsics
    from semreg.mapper.neural import NeuralMapper

    clf = classifier if classifier is not None else RegionClassifier.from_pretrained()
    neural = None
    if "neural" in rows:
        neural = NeuralMapper.from_pretrained(
            mapper, intrinsics=Intrinsics.from_hfov(image_size, image_size, 90.0)
        )
    settings = {
        "format_version": _FORMAT_VERSION,
        "steps": steps,
        "image_size": image_size,
        "fusions": list(fusions),
        "rows": list(rows),
        "seed": seed,
        "mapper": str(mapper),
    }
    folder = Path(out) if out is not None else None
    if folder is not None:
        cfg = folder / "settings.json"
        if cfg.exists():
            if not resume:
                raise ConfigError(f"{folder} already holds a comparison; pass resume=True")
            if json.loads(cfg.read_text()) != settings:
                raise ConfigError(f"{folder} holds a comparison of other settings")
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_json(cfg, settings)
    runs: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(house_seeds), desc="houses", dynamic_ncols=True)
    for h in house_seeds:
        path = None if folder is None else folder / f"house_{int(h):07d}.json"
        if path is not None and path.exists():
            try:
                runs.extend(json.loads(path.read_text())["runs"])
                if bar is not None:
                    bar.update(1)
                continue
            except (json.JSONDecodeError, KeyError, TypeError):
                pass  # a broken run file is recomputed
        house_runs = _run_house(int(h), steps, image_size, fusions, rows, seed, clf, neural, None)
        if path is not None:
            atomic_write_json(path, {"format_version": _FORMAT_VERSION, "runs": house_runs})
        runs.extend(house_runs)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    result = MapperComparison(runs=runs, summary=summarize(runs))
    if folder is not None:
        atomic_write_json(folder / "summary.json", {"summary": result.summary})
        (folder / "table.md").write_text(result.table() + "\n")
    return result
