"""Command line of the online pipeline: ``semreg map`` (one episode) and ``semreg demo``.

Thin wrappers over :func:`semreg.online.demo.run_map` / :func:`~semreg.online.demo.run_demo`
with a progress bar; library errors (SemregError) propagate to the root CLI, which prints them
and exits with code 2.

Registration in ``semreg/cli.py`` (top-level commands):
``("semreg.online.cli", "map_command", "map")`` and ``("semreg.online.cli", "demo_command",
"demo")``; ``app`` bundles both for tests or as a sub-app.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from semreg.online.config import DEFAULT_EGO_KIND, FusionKind, LocalizationMode

app = typer.Typer(
    name="online",
    help="Online semantic region mapping: one episode (map) or the demo.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)

_FUSIONS = "|".join(m.value for m in FusionKind)
_MODES = "|".join(m.value for m in LocalizationMode)


def map_command(
    house_seed: Annotated[int, typer.Option("--house-seed", help="Seed of the simulated house.")],
    out: Annotated[
        Path, typer.Option("--out", help="Output folder (refused if it already holds a run).")
    ],
    fusion: Annotated[
        str, typer.Option("--fusion", help=f"Global-map fusion strategy: {_FUSIONS}.")
    ] = "dirichlet",
    noise: Annotated[
        str,
        typer.Option(
            "--noise",
            help="Simulator noise preset: none | actuation_only | seed_noisy (LoCoBot ILQR "
            "actuation + drifting pose sensor + Redwood depth noise).",
        ),
    ] = "none",
    localization: Annotated[
        str,
        typer.Option(
            "--localization",
            help=f"Pose used for mapping: {_MODES} (ground_truth = the simulator's true pose).",
        ),
    ] = "pose_graph",
    steps: Annotated[
        int, typer.Option("--steps", min=1, help="Episode length (observations).")
    ] = 500,
    image_size: Annotated[
        int, typer.Option("--image-size", min=16, help="Square RGB-D image side in pixels.")
    ] = 128,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Simulator and explorer seed.")] = 0,
    ego: Annotated[
        str,
        typer.Option(
            "--ego", help="Ego mapper: neural | projection_soft | projection_argmax | scene_label."
        ),
    ] = DEFAULT_EGO_KIND.value,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace the run already in --out.")
    ] = False,
) -> None:
    """Explore house HOUSE_SEED for STEPS steps while mapping its regions online; write the
    region map (.semreg file and PNG with legend), uncertainty map, trajectory plot, metrics
    (maskAcc, ovrAcc, IoU, ECE, ATE/RPE, coverage, per-stage timings) and the config used."""
    from tqdm import tqdm

    from semreg.online.demo import run_map

    with tqdm(total=steps, desc=f"map house {house_seed}", unit="step") as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        result = run_map(
            out,
            house_seed,
            steps=steps,
            fusion=fusion,
            noise=noise,
            localization=localization,
            image_size=image_size,
            seed=seed,
            ego=ego,
            overwrite=overwrite,
            progress=progress,
        )
    typer.echo(result.table)
    typer.echo(f"wrote {len(result.files)} files to {out} in {result.wall_time_s:.0f} s")


def demo_command(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("outputs/demo"),
    steps: Annotated[int, typer.Option("--steps", min=1, help="Steps per episode.")] = 500,
    image_size: Annotated[
        int, typer.Option("--image-size", min=16, help="Square image side in pixels.")
    ] = 128,
    house_seed: Annotated[
        int | None,
        typer.Option("--house-seed", help="House seed (default: a validation-range house)."),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace a previous demo run in --out.")
    ] = False,
) -> None:
    """Map an unseen house clean and with seed_noisy noise, each with odometry and pose-graph
    localisation; write region/uncertainty/trajectory figures, the metrics table (Markdown +
    JSON) and the config used, and print the table."""
    from tqdm import tqdm

    from semreg.online.demo import DEMO_HOUSE_SEED, DEMO_RUNS, run_demo

    total = steps * len(DEMO_RUNS)
    with tqdm(total=total, desc="demo", unit="step") as bar:
        offset: dict[str, int] = {}

        def progress(run: str, done: int, total_run: int) -> None:
            if run not in offset:
                offset[run] = bar.n
                bar.set_description(f"demo {run}")
            bar.update(offset[run] + done - bar.n)

        result = run_demo(
            out,
            steps=steps,
            image_size=image_size,
            house_seed=DEMO_HOUSE_SEED if house_seed is None else house_seed,
            overwrite=overwrite,
            progress=progress,
        )
    typer.echo(result.table)
    typer.echo(f"wrote {len(result.files)} files to {out} in {result.wall_time_s:.0f} s")


app.command(name="map")(map_command)
app.command(name="demo")(demo_command)


if __name__ == "__main__":  # python -m semreg.online.cli map|demo ...
    app()
