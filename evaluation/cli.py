"""``semreg eval``: the evaluation suite's experiments (typer shell over
:func:`evaluation.runner.run_experiment`).

Library errors propagate as SemregError; the root CLI prints them on one line and exits 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from semreg.errors import ConfigError

app = typer.Typer(
    name="eval",
    help="Evaluation suite: Table V, noise sweep, fusion study (resumable run folders).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)

Houses = Annotated[int, typer.Option("--houses", help="number of held-out house seeds")]
SeedStart = Annotated[int, typer.Option("--seed-start", help="first house seed")]
Seeds = Annotated[str, typer.Option("--seeds", help="comma-separated run seeds")]
Steps = Annotated[int, typer.Option("--steps", help="steps per episode")]
ImageSize = Annotated[int, typer.Option("--image-size", help="square image side (pixels)")]
Out = Annotated[Path, typer.Option("--out", help="run folder (created, or resumed)")]
Resume = Annotated[bool, typer.Option("--resume", help="continue a folder of this config")]
Workers = Annotated[int, typer.Option("--workers", help="parallel runs")]
Executor = Annotated[str, typer.Option("--executor", help="local (process pool) or ray")]
Address = Annotated[str | None, typer.Option("--address", help="Ray cluster address")]
Settings = Annotated[str | None, typer.Option("--settings", help="only these settings (comma)")]
Rows = Annotated[str | None, typer.Option("--rows", help="comma-separated rows")]
Fusions = Annotated[str | None, typer.Option("--fusions", help="comma-separated fusions")]


def _list(text: str | None) -> list[str] | None:
    return None if text is None else [x.strip() for x in text.split(",") if x.strip()]


def _ints(text: str, flag: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",")]
    except ValueError as exc:
        raise ConfigError(f"{flag} must be comma-separated integers, got {text!r}") from exc


def _floats(text: str | None, flag: str) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",")]
    except ValueError as exc:
        raise ConfigError(f"{flag} must be comma-separated numbers, got {text!r}") from exc


def _run(
    name: str,
    config: dict[str, Any],
    houses: int,
    seed_start: int,
    seeds: str,
    out: Path,
    resume: bool,
    workers: int,
    executor: str,
    address: str | None,
    settings: str | None,
) -> None:
    import torch

    from evaluation.experiments.suite import make_experiment
    from evaluation.runner import run_experiment

    torch.set_num_threads(1)
    if houses < 1:
        raise ConfigError(f"--houses must be >= 1, got {houses}")
    exp = make_experiment(name, **config)
    rep = run_experiment(
        exp,
        list(range(seed_start, seed_start + houses)),
        _ints(seeds, "--seeds"),
        out=out,
        resume=resume,
        workers=workers,
        executor=executor,
        address=address,
        settings=_list(settings),
    )
    for msg in rep.corrupt:
        typer.secho(f"recomputed: {msg}", err=True, fg=typer.colors.YELLOW)
    typer.echo(rep.summary.get("markdown", ""))
    typer.echo(
        f"{len(rep.computed)} runs computed, {len(rep.reused)} reused; summary in {out}",
        err=True,
    )


@app.command()
def table5(
    out: Out,
    houses: Houses = 20,
    seed_start: SeedStart = 1100,
    seeds: Seeds = "0",
    steps: Steps = 500,
    image_size: ImageSize = 128,
    resume: Resume = False,
    workers: Workers = 1,
    executor: Executor = "local",
    address: Address = None,
    settings: Settings = None,
    rows: Rows = None,
    fusions: Fusions = None,
    noise: Annotated[str, typer.Option("--noise", help="noisy block's simulator preset")] = (
        "seed_noisy"
    ),
    localization: Annotated[
        str, typer.Option("--localization", help="noisy block's localisation mode")
    ] = "pose_graph",
) -> None:
    """Table V: rows × fusions, clean and noisy (free and paired) blocks."""
    cfg = {
        "steps": steps,
        "image_size": image_size,
        "rows": _list(rows),
        "fusions": _list(fusions),
        "noise": noise,
        "localization": localization,
    }
    _run(
        "table5", cfg, houses, seed_start, seeds, out, resume, workers, executor, address, settings
    )


@app.command(name="noise")
def noise_sweep(
    out: Out,
    houses: Houses = 20,
    seed_start: SeedStart = 1100,
    seeds: Seeds = "0",
    steps: Steps = 500,
    image_size: ImageSize = 128,
    resume: Resume = False,
    workers: Workers = 1,
    executor: Executor = "local",
    address: Address = None,
    settings: Settings = None,
    rows: Rows = None,
    fusions: Fusions = None,
    components: Annotated[str | None, typer.Option("--components")] = None,
    multipliers: Annotated[str | None, typer.Option("--multipliers")] = None,
    controllers: Annotated[str | None, typer.Option("--controllers")] = None,
    localizations: Annotated[str | None, typer.Option("--localizations")] = None,
    drives: Annotated[str | None, typer.Option("--drives", help="free,paired")] = None,
) -> None:
    """Noise sweep: component × multiplier × controller × localisation × drive."""
    cfg = {
        "steps": steps,
        "image_size": image_size,
        "rows": _list(rows),
        "fusions": _list(fusions),
        "components": _list(components),
        "multipliers": _floats(multipliers, "--multipliers"),
        "controllers": _list(controllers),
        "localizations": _list(localizations),
        "drives": _list(drives),
    }
    _run("noise", cfg, houses, seed_start, seeds, out, resume, workers, executor, address, settings)


@app.command()
def fusion(
    out: Out,
    houses: Houses = 20,
    seed_start: SeedStart = 1100,
    seeds: Seeds = "0",
    steps: Steps = 500,
    image_size: ImageSize = 128,
    resume: Resume = False,
    workers: Workers = 1,
    executor: Executor = "local",
    address: Address = None,
    settings: Settings = None,
    rows: Rows = None,
    fusions: Fusions = None,
    confidence: Annotated[float, typer.Option("--confidence")] = 0.9,
    flip: Annotated[float, typer.Option("--flip", help="label flip probability")] = 0.3,
) -> None:
    """Fusion study: every fusion on the same ego maps, with and without a flipping,
    over-confident classifier."""
    cfg = {
        "steps": steps,
        "image_size": image_size,
        "rows": _list(rows),
        "fusions": _list(fusions),
        "confidence": confidence,
        "flip": flip,
    }
    _run(
        "fusion", cfg, houses, seed_start, seeds, out, resume, workers, executor, address, settings
    )


@app.command()
def summary(out: Out) -> None:
    """Rebuild a run folder's summary (CSV, Markdown, figures) from its run files."""
    from evaluation.runner import resummarize

    typer.echo(resummarize(out).get("markdown", ""))
