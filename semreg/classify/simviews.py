"""Views rendered directly from the simulator (no explorer, no dataset folder).

Used for the accuracy-vs-ambiguity sweep, where one dataset per ambiguity value would be
needed otherwise: random navigable poses in each house, label = the majority region label of
the image's labelled pixels (views with < 5 % labelled pixels are skipped). Note that
``semreg.data`` labels a view by the majority over the visible *ego-map* cells instead.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from semreg._io import atomic_write_bytes, atomic_write_json
from semreg.classify.views import ViewSet, resize_uint8
from semreg.errors import ClassifierError
from semreg.labels import NUM_CLASSES

__all__ = ["ambiguity_sweep", "sample_sim_views"]


def sample_sim_views(
    house_seeds: Iterable[int],
    per_house: int,
    image_size: int = 128,
    ambiguity: float | None = None,
    seed: int = 0,
) -> ViewSet:
    """Render ``per_house`` views in each house (rendered at ``image_size``²).

    Args:
        house_seeds: ``generate_house`` seeds.
        per_house: views per house (fewer if a house offers too few labelled views).
        image_size: render size.
        ambiguity: ``HouseConfig.ambiguity`` (None = the simulator's default).
        seed: pose sampling seed (per house ``default_rng([seed, house_seed])``).
    """
    from semreg.sim import Env, EnvConfig, HouseConfig, generate_house

    if per_house <= 0:
        raise ClassifierError(f"per_house must be positive, got {per_house}")
    imgs, labels, houses = [], [], []
    for s in house_seeds:
        cfg = HouseConfig() if ambiguity is None else HouseConfig(ambiguity=ambiguity)
        house = generate_house(int(s), cfg)
        env = Env(house, EnvConfig(width=image_size, height=image_size), seed=0)
        rng = np.random.default_rng([seed, int(s)])
        room_labels = np.asarray(house.room_labels)
        got = tries = 0
        while got < per_house and tries < per_house * 5:
            tries += 1
            out = env.render(house.sample_navigable_pose(rng))
            rid = out.room_id
            lab = np.where(rid >= 0, room_labels[np.clip(rid, 0, None)], -1)
            lab = lab[lab >= 0]
            if lab.size < 0.05 * rid.size:
                continue
            imgs.append(out.rgb)
            labels.append(int(np.bincount(lab, minlength=NUM_CLASSES).argmax()))
            houses.append(int(s))
            got += 1
    if not imgs:
        raise ClassifierError("no labelled view could be rendered")
    h = torch.tensor(houses, dtype=torch.int64)
    return ViewSet(torch.from_numpy(np.stack(imgs)), torch.tensor(labels, dtype=torch.int64), h, h)


def ambiguity_sweep(
    out: str | os.PathLike[str],
    ambiguities: Sequence[float | None] = (0.0, None, 1.0),
    train_houses: int = 150,
    val_houses: int = 40,
    per_house: int = 30,
    input_size: int = 64,
    epochs: int = 12,
    seed: int = 0,
) -> str:
    """Single-view val accuracy of an MSCL (all) classifier trained per ambiguity value.

    Train houses are seeds [0, train_houses), val houses [100000, 100000 + val_houses); every
    20th train view is held out as train-val. Writes ``out/ambiguity.json`` and
    ``out/ambiguity.md``; returns the markdown table.
    """
    from semreg.classify.evaluate import evaluate
    from semreg.classify.train import ModelSection, OptimSection, TrainConfig, train_classifier

    dest = Path(out)
    dest.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for a in ambiguities:
        t0 = time.perf_counter()
        tr = sample_sim_views(range(train_houses), per_house, 128, a, seed)
        va = sample_sim_views(range(100_000, 100_000 + val_houses), per_house, 128, a, seed + 1)
        tr = ViewSet(resize_uint8(tr.images, input_size), tr.labels, tr.houses, tr.episodes)
        va = ViewSet(resize_uint8(va.images, input_size), va.labels, va.houses, va.episodes)
        hold = np.arange(len(tr)) % 20 == 0
        tv, tr = tr.subset(np.where(hold)[0]), tr.subset(np.where(~hold)[0])
        cfg = TrainConfig(
            seed=seed,
            model=ModelSection(input_size=input_size),
            optim=OptimSection(epochs=epochs),
        )
        res = train_classifier(tr, cfg, None, trainval=tv)
        ev = evaluate(res.classifier, va)
        majority = float(va.class_counts().max() / len(va))
        rows.append(
            {
                "ambiguity": a,
                "val_acc": ev.accuracy,
                "val_mean_class_acc": ev.mean_class_accuracy,
                "trainval_acc": evaluate(res.classifier, tv).accuracy,
                "majority_rate": majority,
                "n_train": len(tr),
                "n_val": len(va),
                "seconds": time.perf_counter() - t0,
            }
        )
    atomic_write_json(dest / "ambiguity.json", {"format_version": 1, "rows": rows})
    lines = [
        "| ambiguity | train-val acc. (%) | val acc. (%) | val mean-class acc. (%) "
        "| majority (%) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        name = "default" if r["ambiguity"] is None else f"{r['ambiguity']:g}"
        lines.append(
            f"| {name} | {100 * r['trainval_acc']:.1f} | {100 * r['val_acc']:.1f} | "
            f"{100 * r['val_mean_class_acc']:.1f} | {100 * r['majority_rate']:.1f} |"
        )
    table = "\n".join(lines)
    atomic_write_bytes(dest / "ambiguity.md", (table + "\n").encode())
    return table + "\n" + json.dumps([round(r["seconds"]) for r in rows])
