"""``semreg classify``: train, evaluate and compare region classifiers (thin typer shell).

The root CLI mounts :data:`app` as ``semreg classify``; library errors propagate as
SemregError (the root CLI prints them and exits 2).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(
    name="classify",
    help="Region classifier: train (MSCL / InfoNCE), evaluate, compare (Table II).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _threads(n: int) -> None:
    import torch

    if n > 0:
        torch.set_num_threads(n)


class _Progress:
    """tqdm bar over optimisation steps, one bar per stage."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.bar: Any = None
        self.key: tuple[str, int] | None = None

    def __call__(
        self, stage: str, epoch: int, epochs: int, step: int, steps: int, loss: float
    ) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        if self.key != (stage, epoch):
            if self.bar is not None:
                self.bar.close()
            self.bar = tqdm(total=steps, desc=f"{stage} {epoch + 1}/{epochs}", leave=False)
            self.key = (stage, epoch)
        self.bar.update(1)
        self.bar.set_postfix(loss=f"{loss:.3f}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


@app.command("train")
def train_cmd(
    data: Annotated[Path, typer.Option(help="dataset folder built by `semreg data build`")],
    out: Annotated[Path, typer.Option(help="run folder (checkpoints, config.json, history)")],
    loss: Annotated[str, typer.Option(help="mscl | infonce")] = "mscl",
    finetune: Annotated[str, typer.Option(help="vproj | both | all")] = "all",
    epochs: Annotated[int, typer.Option(help="finetuning epochs", min=1)] = 20,
    batch_size: Annotated[int, typer.Option(min=1)] = 32,
    lr: Annotated[float, typer.Option()] = 5e-3,
    tau: Annotated[float, typer.Option(help="temperature τ of the loss")] = 0.1,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    init: Annotated[Path | None, typer.Option(help="start from this classifier checkpoint")] = None,
    pretrain_epochs: Annotated[
        int, typer.Option(help="self-supervised trunk epochs first (when no --init)", min=0)
    ] = 0,
    text_source: Annotated[str, typer.Option(help="minilm | table")] = "minilm",
    input_size: Annotated[int, typer.Option(help="square image side of the model", min=16)] = 64,
    max_items: Annotated[
        int | None, typer.Option(help="use at most this many train views", min=1)
    ] = None,
    augment: Annotated[bool, typer.Option(help="crop/flip/colour augmentation")] = True,
    resume: Annotated[bool, typer.Option(help="continue a run in --out")] = False,
    threads: Annotated[int, typer.Option(help="torch threads (0 = torch default)", min=0)] = 1,
    progress: Annotated[bool, typer.Option(help="show progress bars")] = True,
    export: Annotated[
        Path | None, typer.Option(help="also write the final checkpoint here (e.g. the asset)")
    ] = None,
) -> None:
    """Train a classifier on DATA's train split (train-val for calibration/monitoring)."""
    from semreg.classify.train import (
        AugmentSection,
        ModelSection,
        OptimSection,
        PretrainSection,
        TrainConfig,
        train_classifier,
    )
    from semreg.classify.views import load_split_views

    _threads(threads)
    cfg = TrainConfig(
        loss=loss,
        finetune=finetune,
        seed=seed,
        init=str(init) if init is not None else None,
        model=ModelSection(input_size=input_size, text_source=text_source, tau=tau),
        optim=OptimSection(epochs=epochs, batch_size=batch_size, lr=lr),
        augment=AugmentSection(enabled=augment),
        pretrain=PretrainSection(epochs=pretrain_epochs),
    ).checked()
    size = input_size
    if init is not None:
        from semreg.classify.model import RegionClassifier

        size = RegionClassifier.load(init).input_size
    train, versions = load_split_views(data, "train", size, max_items=max_items, seed=seed)
    trainval, _ = load_split_views(data, "train-val", size)
    typer.echo(f"train: {len(train)} views, train-val: {len(trainval)} views")
    bar = _Progress(progress)
    try:
        result = train_classifier(
            train,
            cfg,
            out,
            trainval=trainval,
            resume=resume,
            progress=bar,
            appearance_version=versions.get("appearance_version"),
        )
    finally:
        bar.close()
    last = result.history[-1] if result.history else {}
    typer.echo(f"done: {out / 'classifier.pt'}  last epoch {json.dumps(last)}")
    if export is not None:
        result.classifier.save(export)
        typer.echo(f"exported: {export}")


@app.command("eval")
def eval_cmd(
    data: Annotated[Path, typer.Option(help="dataset folder")],
    ckpt: Annotated[list[Path], typer.Option(help="classifier checkpoint(s); repeat")],
    out: Annotated[Path, typer.Option(help="folder for metrics.json, table.md, PNGs")],
    name: Annotated[list[str] | None, typer.Option(help="row name per --ckpt")] = None,
    threads: Annotated[int, typer.Option(min=0)] = 1,
) -> None:
    """Accuracy on train-val and val (Table II layout), per-class accuracy, confusion PNGs."""
    from semreg.classify.experiments import evaluate_checkpoints

    _threads(threads)
    table = evaluate_checkpoints(data, list(ckpt), out, names=list(name) if name else None)
    typer.echo(table)


@app.command("compare")
def compare_cmd(
    data: Annotated[Path, typer.Option(help="dataset folder")],
    out: Annotated[Path, typer.Option(help="results folder")],
    seeds: Annotated[str, typer.Option(help="comma-separated seeds")] = "0,1,2",
    pretrain_epochs: Annotated[int, typer.Option(min=0)] = 6,
    epochs: Annotated[int, typer.Option(help="finetuning epochs per head run", min=1)] = 30,
    lr: Annotated[float, typer.Option(help="head learning rate")] = 1e-2,
    init: Annotated[Path | None, typer.Option(help="pretrained (zero-shot) checkpoint")] = None,
    input_size: Annotated[int, typer.Option(min=16)] = 64,
    max_items: Annotated[int | None, typer.Option(min=1)] = None,
    threads: Annotated[int, typer.Option(min=0)] = 1,
    progress: Annotated[bool, typer.Option()] = True,
) -> None:
    """The seed's Table II rows on held-out val houses: zero-shot, InfoNCE (v.proj),
    MSCL (v.proj), InfoNCE, MSCL — each over several seeds, trunk pretrained once."""
    from semreg.classify.experiments import compare_table

    _threads(threads)
    seed_list = [int(s) for s in seeds.split(",") if s.strip()]
    bar = _Progress(progress)
    try:
        table = compare_table(
            data,
            out,
            seeds=seed_list,
            pretrain_epochs=pretrain_epochs,
            epochs=epochs,
            lr=lr,
            init=init,
            input_size=input_size,
            max_items=max_items,
            progress=bar,
        )
    finally:
        bar.close()
    typer.echo(table)


@app.command("ambiguity")
def ambiguity_cmd(
    out: Annotated[Path, typer.Option(help="results folder")],
    ambiguities: Annotated[str, typer.Option(help="comma-separated; 'default' allowed")] = (
        "0,default,1"
    ),
    train_houses: Annotated[int, typer.Option(min=1)] = 150,
    val_houses: Annotated[int, typer.Option(min=1)] = 40,
    per_house: Annotated[int, typer.Option(min=1)] = 30,
    epochs: Annotated[int, typer.Option(min=1)] = 12,
    input_size: Annotated[int, typer.Option(min=16)] = 64,
    threads: Annotated[int, typer.Option(min=0)] = 1,
) -> None:
    """Single-view val accuracy vs the simulator's ambiguity (views rendered directly)."""
    from semreg.classify.simviews import ambiguity_sweep

    _threads(threads)
    values: list[float | None] = [
        None if a.strip() == "default" else float(a) for a in ambiguities.split(",") if a.strip()
    ]
    typer.echo(
        ambiguity_sweep(
            out,
            values,
            train_houses=train_houses,
            val_houses=val_houses,
            per_house=per_house,
            input_size=input_size,
            epochs=epochs,
        )
    )


@app.command("calibrate")
def calibrate_cmd(
    ckpt: Annotated[Path, typer.Option(help="classifier checkpoint, rewritten in place")],
    data: Annotated[Path, typer.Option(help="dataset folder with houses the model never saw")],
    split: Annotated[str, typer.Option(help="split of DATA to calibrate on")] = "train",
    max_items: Annotated[int | None, typer.Option(min=1)] = None,
    threads: Annotated[int, typer.Option(min=0)] = 1,
) -> None:
    """Refit the prediction temperature (NLL) on views of houses held out from training."""
    from semreg.classify.evaluate import calibrate_temperature, evaluate
    from semreg.classify.model import RegionClassifier
    from semreg.classify.views import load_split_views

    _threads(threads)
    clf = RegionClassifier.load(ckpt)
    views, _ = load_split_views(data, split, clf.input_size, max_items=max_items)
    before = clf.predict_tau
    nll_before = evaluate(clf, views).nll
    clf.predict_tau = calibrate_temperature(clf, views)
    nll_after = evaluate(clf, views).nll
    clf.meta["calibration"] = {
        "data": str(data),
        "split": split,
        "n": len(views),
        "predict_tau_before": before,
        "predict_tau": clf.predict_tau,
        "nll_before": nll_before,
        "nll_after": nll_after,
    }
    clf.save(ckpt)
    typer.echo(
        f"predict_tau {before:.4f} -> {clf.predict_tau:.4f}; NLL on {len(views)} views "
        f"{nll_before:.3f} -> {nll_after:.3f}"
    )
