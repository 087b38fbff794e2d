"""Experiments as library functions: evaluate checkpoints on a dataset, and the seed's
Table II comparison (zero-shot, InfoNCE (v.proj), MSCL (v.proj), InfoNCE, MSCL)."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from semreg._io import atomic_write_bytes, atomic_write_json
from semreg.classify.evaluate import evaluate, format_table, plot_confusion
from semreg.classify.model import RegionClassifier
from semreg.classify.train import (
    ModelSection,
    OptimSection,
    PretrainSection,
    ProgressFn,
    TrainConfig,
    pretrain_trunk,
    train_classifier,
)
from semreg.classify.views import ViewSet, load_split_views
from semreg.errors import ClassifierError
from semreg.labels import LABELS

__all__ = ["TABLE_ROWS", "compare_table", "evaluate_checkpoints", "reinit_projections"]

#: (row name, loss, finetune) of the seed's Table II rows that apply here.
TABLE_ROWS: tuple[tuple[str, str, str], ...] = (
    ("InfoNCE (v.proj)", "infonce", "vproj"),
    ("MSCL (v.proj)", "mscl", "vproj"),
    ("InfoNCE", "infonce", "both"),
    ("MSCL", "mscl", "both"),
)


def reinit_projections(clf: RegionClassifier, seed: int) -> RegionClassifier:
    """Re-draw the visual and text projections of ``clf`` in place from ``seed`` (the
    backbone's own initialisation scheme: default Linear init, orthogonal text projection)."""
    bb = clf.backbone
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed) + 104_729)
        for name in ("vproj", "tproj"):
            mod = getattr(bb, name, None)
            if not isinstance(mod, nn.Linear):
                raise ClassifierError(f"backbone {bb.name!r} has no linear {name} to re-initialise")
            mod.reset_parameters()
        tproj = getattr(bb, "tproj")  # noqa: B009
        nn.init.orthogonal_(tproj.weight)
        nn.init.zeros_(tproj.bias)
    return clf


def evaluate_checkpoints(
    data: str | os.PathLike[str],
    ckpts: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    names: Sequence[str] | None = None,
) -> str:
    """Evaluate checkpoints on DATA's train-val and val splits.

    Writes ``out/metrics.json`` (accuracy, per-class accuracy, confusion, NLL per checkpoint
    and split), ``out/confusion_<i>.png`` (val) and ``out/table.md``; returns the table.
    """
    if not ckpts:
        raise ClassifierError("no checkpoint given")
    if names is not None and len(names) != len(ckpts):
        raise ClassifierError("give one name per checkpoint")
    clfs = [RegionClassifier.load(p) for p in ckpts]
    sizes = {c.input_size for c in clfs}
    cache: dict[int, tuple[ViewSet, ViewSet]] = {}
    for s in sizes:
        cache[s] = (load_split_views(data, "train-val", s)[0], load_split_views(data, "val", s)[0])
    dest = Path(out)
    dest.mkdir(parents=True, exist_ok=True)
    rows = []
    metrics: dict[str, Any] = {"format_version": 1, "labels": list(LABELS), "checkpoints": []}
    for i, (path, clf) in enumerate(zip(ckpts, clfs, strict=True)):
        name = names[i] if names else str(clf.meta.get("variant", Path(path).stem))
        tv, va = cache[clf.input_size]
        r_tv, r_va = evaluate(clf, tv), evaluate(clf, va)
        plot_confusion(r_va.confusion, dest / f"confusion_{i}.png", title=f"{name} (val)")
        rows.append((name, [r_tv.accuracy], [r_va.accuracy]))
        metrics["checkpoints"].append(
            {"name": name, "path": str(path), "train-val": r_tv.to_dict(), "val": r_va.to_dict()}
        )
    atomic_write_json(dest / "metrics.json", metrics)
    table = format_table(rows)
    atomic_write_bytes(dest / "table.md", (table + "\n").encode())
    return table


def compare_table(
    data: str | os.PathLike[str],
    out: str | os.PathLike[str],
    seeds: Sequence[int] = (0, 1, 2),
    pretrain_epochs: int = 6,
    epochs: int = 30,
    lr: float = 1e-2,
    init: str | os.PathLike[str] | None = None,
    input_size: int = 64,
    max_items: int | None = None,
    progress: ProgressFn | None = None,
    extra_rows: Sequence[tuple[str, str, str]] = (),
) -> str:
    """The Table II comparison on held-out val houses.

    The trunk is pretrained once (self-supervised, seed 0; or taken from ``init``) and frozen;
    for every seed the projections are re-drawn (that model is the zero-shot row) and each of
    :data:`TABLE_ROWS` is trained from it with the seed's shuffling. Writes
    ``out/results.json``, ``out/table.md``, the runs' checkpoints and a val confusion PNG per
    row (seed 0); returns the markdown table.
    """
    if not seeds:
        raise ClassifierError("need at least one seed")
    dest = Path(out)
    dest.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    train, versions = load_split_views(data, "train", input_size, max_items=max_items, seed=0)
    trainval, _ = load_split_views(data, "train-val", input_size)
    val, _ = load_split_views(data, "val", input_size)
    appearance = versions.get("appearance_version")
    timings: dict[str, float] = {"load_s": time.perf_counter() - t0}

    t1 = time.perf_counter()
    pre_path = dest / "pretrain.pt"
    if init is not None:
        base = RegionClassifier.load(init)
    elif pre_path.exists():
        base = RegionClassifier.load(pre_path)
    else:
        cfg0 = TrainConfig(model=ModelSection(input_size=input_size))
        base = RegionClassifier.build(
            backbone_config={"input_size": input_size, "embed_dim": cfg0.model.embed_dim},
            text_source=cfg0.model.text_source,
            seed=0,
        )
        if pretrain_epochs > 0:
            pretrain_trunk(base, train, PretrainSection(epochs=pretrain_epochs), 0, progress)
        base.appearance_version = appearance
        base.save(pre_path, meta={"variant": "zero-shot", "pretrain_epochs": pretrain_epochs})
    timings["pretrain_s"] = time.perf_counter() - t1
    if base.input_size != input_size:
        raise ClassifierError(f"init checkpoint expects {base.input_size}², not {input_size}²")

    results: dict[str, dict[str, list[float]]] = {}
    cache: dict[str, Any] = {}
    rows_spec = [("zero-shot", "", ""), *TABLE_ROWS, *extra_rows]
    for name, _, _ in rows_spec:
        results[name] = {"train-val": [], "val": [], "val_mean_class": [], "seconds": []}
    for seed in seeds:
        init_path = dest / f"init_s{seed}.pt"
        zs = reinit_projections(
            RegionClassifier.load(pre_path) if init is None else RegionClassifier.load(init), seed
        )
        zs.appearance_version = appearance
        zs.save(init_path, meta={"variant": "zero-shot", "seed": seed})
        _record(results["zero-shot"], zs, trainval, val, 0.0)
        if seed == seeds[0]:
            plot_confusion(
                evaluate(zs, val).confusion, dest / "confusion_zero-shot.png", "zero-shot (val)"
            )
        for name, loss, ft in rows_spec[1:]:
            cfg = TrainConfig(
                loss=loss,
                finetune=ft,
                seed=seed,
                init=str(init_path),
                model=ModelSection(input_size=input_size),
                optim=OptimSection(epochs=epochs, lr=lr if ft != "all" else 2e-3),
            )
            t = time.perf_counter()
            run_dir = dest / "runs" / f"{loss}_{ft}_s{seed}"
            res = train_classifier(
                train,
                cfg,
                None,
                trainval=trainval,
                progress=progress,
                appearance_version=appearance,
                feature_cache=cache if ft != "all" else None,
            )
            res.classifier.save(run_dir / "classifier.pt", meta={"variant": name, "seed": seed})
            _record(results[name], res.classifier, trainval, val, time.perf_counter() - t)
            if seed == seeds[0]:
                slug = name.replace(" ", "_").replace("(", "").replace(")", "").replace(".", "")
                plot_confusion(
                    evaluate(res.classifier, val).confusion,
                    dest / f"confusion_{slug}.png",
                    f"{name} (val)",
                )
    timings["total_s"] = time.perf_counter() - t0
    table = format_table([(n, results[n]["train-val"], results[n]["val"]) for n, _, _ in rows_spec])
    payload = {
        "format_version": 1,
        "seeds": list(seeds),
        "epochs": epochs,
        "lr": lr,
        "pretrain_epochs": pretrain_epochs,
        "n_train": len(train),
        "n_trainval": len(trainval),
        "n_val": len(val),
        "val_houses": int(np.unique(val.houses.numpy()).size),
        "train_houses": int(np.unique(train.houses.numpy()).size),
        "val_class_counts": dict(zip(LABELS, val.class_counts().tolist(), strict=True)),
        "versions": versions,
        "results": results,
        "timings": timings,
    }
    atomic_write_json(dest / "results.json", payload)
    atomic_write_bytes(dest / "table.md", (table + "\n").encode())
    return table


def _record(
    slot: dict[str, list[float]],
    clf: RegionClassifier,
    trainval: ViewSet,
    val: ViewSet,
    secs: float,
) -> None:
    r_va = evaluate(clf, val)
    slot["train-val"].append(evaluate(clf, trainval).accuracy)
    slot["val"].append(r_va.accuracy)
    slot["val_mean_class"].append(r_va.mean_class_accuracy)
    slot["seconds"].append(secs)
