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


@app.command("record")
def record(
    house_seed: int = typer.Option(..., "--house-seed", min=0, help="Seed of the house."),
    out: Annotated[Path, typer.Option("--out", help="The bag to write (must not exist).")] = Path(
        "episode_bag"
    ),
    steps: int = typer.Option(500, "--steps", min=1, help="Observations to record."),
    image_size: int = typer.Option(128, "--image-size", min=16, help="Square image side."),
    noise: str = typer.Option(
        "none", "--noise", callback=_check_noise, help="none | actuation_only | seed_noisy."
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="Simulator and explorer seed."),
    rate_hz: float = typer.Option(10.0, "--rate", min=0.001, help="Frames per second."),
    storage: str = typer.Option("mcap", "--storage", help="mcap | sqlite3 | ros1 (.bag)."),
    depth_format: str = typer.Option(
        "32FC1", "--depth-format", help="32FC1 (exact metres) | 16UC1 (millimetres)."
    ),
) -> None:
    """Explore house HOUSE_SEED (as `semreg map --house-seed`) and write the episode as a ROS
    bag: colour, aligned depth, camera info, odometry (/odom) and the true pose
    (/ground_truth/pose), readable by Foxglove, RViz and `semreg map --bag`."""
    from tqdm import tqdm

    from evaluation.ros_record import record_episode

    with tqdm(total=steps, desc=f"record house {house_seed}", unit="step") as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        res = record_episode(
            out,
            house_seed,
            steps,
            noise=noise,
            image_size=image_size,
            seed=seed,
            rate_hz=rate_hz,
            storage=storage,
            depth_format=depth_format,
            progress=progress,
        )
    Console().print(f"wrote {res.frames} frames to {res.path}")
