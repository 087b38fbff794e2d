"""The seed's Tables III and IV: network variants trained and scored on held-out houses.

:func:`run_ablations` trains every (variant, seed) of :data:`~semreg.mapper.config.ABLATIONS`
with one training budget, evaluates each on a split of houses no choice was made on, adds the
``projection`` reference, and reports mean ± std over seeds. Each finished run leaves its run
folder and a ``result.json``; a re-run skips finished runs and resumes unfinished ones.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from semreg._io import atomic_write_json
from semreg.errors import MapperError
from semreg.mapper.config import ABLATIONS, TrainConfig, ablation_config

__all__ = ["ablation_table", "run_ablations"]

_METRICS = ("pixel_acc", "miou", "occ_iou")


def run_ablations(
    data: str | Path,
    out: str | Path,
    names: Sequence[str] = tuple(ABLATIONS),
    seeds: Sequence[int] = (0, 1, 2),
    train: TrainConfig | None = None,
    split: str = "val",
    max_eval_items: int | None = 800,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Train and evaluate each (variant, seed); returns one row per variant (and one for
    ``projection``) with per-metric ``mean``/``std`` over seeds and the per-seed values."""
    from semreg.mapper.checkpoint import load_mapper_checkpoint
    from semreg.mapper.data import MapperDataset
    from semreg.mapper.evaluate import evaluate_network, evaluate_projection
    from semreg.mapper.train import load_classifier_for, train_mapper

    bad = [n for n in names if n not in ABLATIONS]
    if bad:
        raise MapperError(f"unknown ablations {bad}; known: {sorted(ABLATIONS)}")
    data, out = Path(data), Path(out)
    base = train or TrainConfig(epochs=1, items_per_epoch=2000)
    results: dict[str, list[dict[str, float]]] = {}
    cfg0 = None
    for name in names:
        for seed in seeds:
            run = out / f"{name}_seed{seed}"
            res_path = run / "result.json"
            if res_path.exists():
                results.setdefault(name, []).append(json.loads(res_path.read_text())["metrics"])
                continue
            cfg = ablation_config(name, seed=seed)
            cfg0 = cfg0 or cfg
            tcfg = base.model_copy(update={"seed": seed})
            res = train_mapper(data, run, cfg, tcfg, resume=True, progress=progress)
            net, _ = load_mapper_checkpoint(res.checkpoint)
            ds = MapperDataset(data, split, image_size=cfg.image_size)
            metrics = evaluate_network(net, ds, max_items=max_eval_items)
            metrics["samples_per_second"] = res.samples_per_second
            atomic_write_json(
                res_path, {"name": name, "seed": seed, "split": split, "metrics": metrics}
            )
            results.setdefault(name, []).append(metrics)
    rows = [_row(name, results[name]) for name in names]
    cfg0 = cfg0 or ablation_config(names[0] if names else "spatial")
    proj_path = out / "projection.json"
    if proj_path.exists():
        proj = json.loads(proj_path.read_text())["metrics"]
    else:
        clf = load_classifier_for(ablation_config("spatial"))
        ds = MapperDataset(data, split, image_size=cfg0.image_size)
        proj = evaluate_projection(clf, ds, cfg0, max_items=max_eval_items)
        atomic_write_json(proj_path, {"name": "projection", "split": split, "metrics": proj})
    rows.insert(0, _row("projection", [proj]))
    atomic_write_json(out / "table.json", {"split": split, "rows": rows})
    return rows


def _row(name: str, runs: list[dict[str, float]]) -> dict[str, Any]:
    row: dict[str, Any] = {"name": name, "seeds": len(runs)}
    for m in _METRICS:
        vals = np.array([r[m] for r in runs], dtype=np.float64)
        row[m] = {
            "mean": float(vals.mean()),
            "std": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0,
            "values": vals.tolist(),
        }
    return row


def ablation_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown: each metric as mean ± std (percent) over seeds."""
    head = "| variant | seeds | pixel acc % | mIoU % | occupancy IoU % |"
    lines = [head, "| --- | --- | --- | --- | --- |"]
    for r in rows:
        cells = [f"{100 * r[m]['mean']:.1f} ± {100 * r[m]['std']:.1f}" for m in _METRICS]
        lines.append(f"| {r['name']} | {r['seeds']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
