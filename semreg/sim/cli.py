"""``semreg sim …``: the simulator's commands (a thin shell over library functions)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from semreg.errors import NoiseError
from semreg.sim.noise import NoiseConfig
from semreg.sim.showcase import run_showcase

DEFAULT_OUT = Path("showcase")

app = typer.Typer(
    name="sim",
    help="The embedded house simulator: showcase houses and views.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _check_noise(value: str) -> str:
    """Refuse an unknown noise preset at parse time, naming the choices."""
    try:
        NoiseConfig.resolve(value)
    except NoiseError as exc:
        raise typer.BadParameter(str(exc)) from None
    return value


@app.callback()
def _group() -> None:
    """The embedded house simulator: showcase houses and views."""


@app.command("show")
def show(
    seed: int = typer.Option(0, "--seed", min=0, help="House seed (non-negative integer)."),
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = DEFAULT_OUT,
    steps: int = typer.Option(40, "--steps", min=1, max=10000, help="Steps of the random tour."),
    views: int = typer.Option(8, "--views", min=1, max=64, help="Frames in the view strip."),
    size: int = typer.Option(224, "--size", min=16, max=1024, help="Image width = height."),
    noise: str = typer.Option(
        "none", "--noise", callback=_check_noise, help="none | actuation_only | seed_noisy."
    ),
    ambiguity: float | None = typer.Option(
        None, "--ambiguity", min=0.0, max=1.0, help="Cue ambiguity (default: the library's)."
    ),
) -> None:
    """Write a house's ground-truth map, a strip of views along a random tour and stats."""
    if out.exists() and not out.is_dir():
        raise typer.BadParameter(f"{out} exists and is not a folder", param_hint="--out")
    if views > steps + 1:
        raise typer.BadParameter(f"--views must be at most steps + 1 = {steps + 1}")
    res = run_showcase(
        seed,
        out,
        steps=steps,
        n_views=views,
        width=size,
        height=size,
        noise=noise,
        ambiguity=ambiguity,
    )
    console = Console()
    h = res.stats["house"]
    table = Table(title=f"house {seed}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key in (
        "rooms",
        "objects",
        "doors",
        "open_plan_pairs",
        "floor_area_m2",
        "navigable_area_m2",
        "ceiling_height_m",
        "ambiguity",
    ):
        table.add_row(key, str(h[key]))
    table.add_row("rooms per label", ", ".join(f"{k} {v}" for k, v in h["rooms_per_label"].items()))
    w = res.stats["walk"]
    table.add_row("walk: steps / collisions", f"{w['steps']} / {w['collisions']}")
    table.add_row("walk: path length [m]", f"{w['path_length_m']:.2f}")
    console.print(table)
    for p in (res.region_map_png, res.views_png, res.ground_truth_npz, res.stats_json):
        console.print(f"wrote {p}")
