"""``semreg mapper``: train, evaluate, export and compare the neural ego mapper (typer shell).

Library errors propagate as SemregError; the root CLI prints them on one line and exits 2.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(
    name="mapper",
    help="Neural ego mapper: train, eval (Tables III/IV), export, compare online.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _threads(n: int) -> None:
    import torch

    if n > 0:
        torch.set_num_threads(n)


def _ints(text: str, flag: str) -> tuple[int, ...]:
    from semreg.errors import MapperError

    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError as exc:
        raise MapperError(f"{flag} must be comma-separated integers, got {text!r}") from exc


@app.command()
def train(
    data: Annotated[Path, typer.Option("--data", help="dataset folder (semreg dataset build)")],
    out: Annotated[Path, typer.Option("--out", help="run folder (created, or resumed)")],
    ablation: Annotated[
        str,
        typer.Option(
            "--ablation",
            help="network variant: spatial (default), repeated, "
            "no_features, rgb_only, depth_only, finetuned",
        ),
    ] = "spatial",
    epochs: Annotated[int, typer.Option("--epochs", min=1)] = 4,
    batch_size: Annotated[int, typer.Option("--batch-size", min=1)] = 32,
    lr: Annotated[float, typer.Option("--lr")] = 2e-3,
    items_per_epoch: Annotated[
        int | None, typer.Option("--items-per-epoch", help="seeded subset per epoch", min=1)
    ] = None,
    image_size: Annotated[
        int, typer.Option("--image-size", help="square RGB-D input", min=16)
    ] = 128,
    trunk_widths: Annotated[
        str | None, typer.Option("--trunk-widths", help="RGB trunk channels, e.g. 16,32,64,96")
    ] = None,
    topdown_widths: Annotated[
        str | None, typer.Option("--topdown-widths", help="top-down UNet channels, e.g. 8,16,32,48")
    ] = None,
    lift_channels: Annotated[
        int | None, typer.Option("--lift-channels", help="lifted image-feature channels", min=1)
    ] = None,
    noise: Annotated[str | None, typer.Option("--noise", help="sensor noise preset")] = None,
    seed: Annotated[int, typer.Option("--seed", min=0)] = 0,
    init: Annotated[
        Path | None, typer.Option("--init", help="start from this checkpoint's weights")
    ] = None,
    resume: Annotated[bool, typer.Option("--resume/--no-resume")] = False,
    export: Annotated[
        Path | None, typer.Option("--export", help="also write the final checkpoint here")
    ] = None,
    threads: Annotated[
        int, typer.Option("--threads", help="torch threads (0 = default)", min=0)
    ] = 0,
    progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
) -> None:
    """Train a mapper (seeded, resumable; run it under `torchrun` for data parallelism)."""
    from semreg.mapper.config import TrainConfig, ablation_config
    from semreg.mapper.train import train_mapper

    _threads(threads)
    sizes: dict[str, Any] = {}
    if trunk_widths is not None:
        sizes["trunk_widths"] = _ints(trunk_widths, "--trunk-widths")
    if topdown_widths is not None:
        sizes["topdown_widths"] = _ints(topdown_widths, "--topdown-widths")
    if lift_channels is not None:
        sizes["lift_channels"] = lift_channels
    cfg = ablation_config(ablation, image_size=image_size, seed=seed, **sizes)
    tcfg = TrainConfig.build(
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        items_per_epoch=items_per_epoch,
        noise=noise,
        seed=seed,
        init=None if init is None else str(init),
    )
    res = train_mapper(data, out, cfg, tcfg, resume=resume, progress=progress, export=export)
    last = res.history[-1] if res.history else {}
    typer.echo(
        json.dumps(
            {
                "checkpoint": str(res.checkpoint),
                "samples_per_second": res.samples_per_second,
                "world_size": res.world_size,
                "last_epoch": last,
            },
            default=str,
        )
    )


@app.command("eval")
def evaluate(
    data: Annotated[Path, typer.Option("--data", help="dataset folder")],
    ckpt: Annotated[list[Path], typer.Option("--ckpt", help="mapper checkpoint (repeatable)")],
    name: Annotated[
        list[str] | None, typer.Option("--name", help="row name per --ckpt (repeatable)")
    ] = None,
    split: Annotated[str, typer.Option("--split")] = "val",
    projection: Annotated[
        bool, typer.Option("--projection/--no-projection", help="add the projection row")
    ] = True,
    max_items: Annotated[int | None, typer.Option("--max-items", min=1)] = None,
    out: Annotated[Path | None, typer.Option("--out", help="write results.json here")] = None,
    threads: Annotated[int, typer.Option("--threads", min=0)] = 0,
) -> None:
    """Offline metrics (pixel accuracy, mIoU, occupancy IoU on visible cells)."""
    from semreg.errors import MapperError
    from semreg.mapper.checkpoint import load_mapper_checkpoint
    from semreg.mapper.data import MapperDataset
    from semreg.mapper.evaluate import evaluate_network, evaluate_projection

    _threads(threads)
    names = list(name or [])
    if names and len(names) != len(ckpt):
        raise MapperError(f"--name given {len(names)} times for {len(ckpt)} --ckpt")
    rows: list[dict[str, Any]] = []
    cfg = None
    for i, path in enumerate(ckpt):
        net, _ = load_mapper_checkpoint(path)
        cfg = net.config
        ds = MapperDataset(data, split, image_size=cfg.image_size)
        row = {
            "name": names[i] if names else str(path),
            **evaluate_network(net, ds, max_items=max_items),
        }
        rows.append(row)
        typer.echo(json.dumps(row))
    if projection and cfg is not None:
        from semreg.classify.model import RegionClassifier

        clf = RegionClassifier.from_pretrained(cfg.classifier_checkpoint)
        ds = MapperDataset(data, split, image_size=cfg.image_size)
        row = {"name": "projection", **evaluate_projection(clf, ds, cfg, max_items=max_items)}
        rows.append(row)
        typer.echo(json.dumps(row))
    if out is not None:
        from semreg._io import atomic_write_json

        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "results.json", {"split": split, "rows": rows})


@app.command()
def export(
    ckpt: Annotated[Path, typer.Option("--ckpt", help="a run's mapper.pt")],
    to: Annotated[Path, typer.Option("--to", help="destination checkpoint")],
    half: Annotated[bool, typer.Option("--half/--full", help="float16 weights")] = True,
) -> None:
    """Re-write a checkpoint (float16 weights by default: the shipped form)."""
    from semreg.mapper.checkpoint import load_mapper_checkpoint, save_mapper_checkpoint

    net, meta = load_mapper_checkpoint(ckpt)
    save_mapper_checkpoint(to, net, meta=meta, half=half)
    typer.echo(f"wrote {to} ({to.stat().st_size / 1e6:.2f} MB)")


@app.command()
def compare(
    out: Annotated[Path, typer.Option("--out", help="output folder (one JSON per house)")],
    houses: Annotated[int, typer.Option("--houses", help="number of house seeds", min=1)] = 20,
    seed_start: Annotated[int, typer.Option("--seed-start", help="first house seed", min=0)] = 1100,
    steps: Annotated[int, typer.Option("--steps", min=1)] = 500,
    mapper: Annotated[
        str, typer.Option("--mapper", help="'embedded' or a checkpoint")
    ] = "embedded",
    fusion: Annotated[
        list[str] | None, typer.Option("--fusion", help="fusion strategy (repeatable)")
    ] = None,
    resume: Annotated[bool, typer.Option("--resume/--no-resume")] = False,
    threads: Annotated[int, typer.Option("--threads", min=0)] = 1,
) -> None:
    """Online comparison on identical episodes: mapper vs projection, scene classifier,
    object oracle and room-label oracle (clean sensors, ground-truth pose)."""
    from evaluation.experiments.mapper_online import compare_mappers

    _threads(threads)
    res = compare_mappers(
        list(range(seed_start, seed_start + houses)),
        steps=steps,
        fusions=tuple(fusion or ("moving_average", "dirichlet")),
        mapper=mapper,
        out=out,
        resume=resume,
    )
    typer.echo(res.table())


@app.command()
def ablate(
    data: Annotated[Path, typer.Option("--data", help="dataset folder")],
    out: Annotated[Path, typer.Option("--out", help="folder of the runs (resumable)")],
    names: Annotated[
        str, typer.Option("--variants", help="comma-separated ablation names (default all)")
    ] = "",
    seeds: Annotated[str, typer.Option("--seeds", help="comma-separated seeds")] = "0,1,2",
    epochs: Annotated[int, typer.Option("--epochs", min=1)] = 1,
    items_per_epoch: Annotated[int, typer.Option("--items-per-epoch", min=1)] = 2000,
    split: Annotated[str, typer.Option("--split")] = "val",
    max_items: Annotated[int, typer.Option("--max-items", help="evaluated items", min=1)] = 800,
    threads: Annotated[int, typer.Option("--threads", min=0)] = 1,
) -> None:
    """Tables III/IV: every variant × seed trained with one budget, scored on held-out houses."""
    from semreg.mapper.config import ABLATIONS, TrainConfig
    from semreg.mapper.experiments import ablation_table, run_ablations

    _threads(threads)
    chosen = [n for n in names.split(",") if n] or list(ABLATIONS)
    rows = run_ablations(
        data,
        out,
        chosen,
        seeds=_ints(seeds, "--seeds"),
        train=TrainConfig.build(epochs=epochs, items_per_epoch=items_per_epoch),
        split=split,
        max_eval_items=max_items,
    )
    typer.echo(ablation_table(rows))
