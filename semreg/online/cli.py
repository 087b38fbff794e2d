"""Command line of the online pipeline: ``semreg map`` (one episode) and ``semreg demo``.

Thin wrappers over :func:`evaluation.demo.run_map` / :func:`~evaluation.demo.run_demo`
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

from semreg.errors import ConfigError
from semreg.online.config import DEFAULT_EGO_KIND, EgoMapperKind, FusionKind, LocalizationMode

app = typer.Typer(
    name="online",
    help="Online semantic region mapping: one episode (map) or the demo.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)

_FUSIONS = "|".join(m.value for m in FusionKind)
_MODES = "|".join(m.value for m in LocalizationMode)


def check_choice(flag: str, value: str, allowed: list[str]) -> None:
    """Refuse ``value`` for ``flag`` unless it names one of ``allowed`` (case-insensitive,
    ``-`` and ``_`` alike): :class:`ConfigError` whose one-line message names the flag, the
    value and the allowed values (the root CLI prints it and exits with 2)."""
    key = value.strip().lower().replace("-", "_")
    if key not in allowed:
        raise ConfigError(f"{flag} {value!r} is not allowed; expected one of {', '.join(allowed)}")


def map_command(
    out: Annotated[
        Path, typer.Option("--out", help="Output folder (refused if it already holds a run).")
    ],
    house_seed: Annotated[
        int | None, typer.Option("--house-seed", help="Seed of the simulated house.", min=0)
    ] = None,
    bag: Annotated[
        Path | None,
        typer.Option("--bag", help="Map a ROS 1 / ROS 2 (sqlite3, MCAP) bag instead."),
    ] = None,
    rgb_topic: Annotated[str, typer.Option("--rgb-topic", help="Bag: colour images.")] = (
        "/camera/color/image_raw"
    ),
    depth_topic: Annotated[
        str, typer.Option("--depth-topic", help="Bag: depth registered to the colour camera.")
    ] = "/camera/aligned_depth_to_color/image_raw",
    info_topic: Annotated[str, typer.Option("--info-topic", help="Bag: CameraInfo.")] = (
        "/camera/color/camera_info"
    ),
    odom_topic: Annotated[
        str, typer.Option("--odom-topic", help="Bag: nav_msgs/Odometry, or /tf.")
    ] = "/odom",
    strict_odometry: Annotated[
        bool,
        typer.Option(
            "--strict-odometry", help="Bag: refuse frames without odometry instead of skipping."
        ),
    ] = False,
    camera_height: Annotated[
        float, typer.Option("--camera-height", help="Bag: camera height above the floor (m).")
    ] = 1.25,
    camera_pitch: Annotated[
        float, typer.Option("--camera-pitch", help="Bag: camera tilt, degrees (+ = down).")
    ] = 0.0,
    map_size: Annotated[
        int | None,
        typer.Option(
            "--map-size",
            min=3,
            help="Bag: a fixed global map side (5 cm cells); default: the map grows.",
        ),
    ] = None,
    rerun: Annotated[
        str | None,
        typer.Option("--rerun", help="Log every step to rerun: a PATH.rrd, or 'spawn'."),
    ] = None,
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
    """Explore house HOUSE_SEED for STEPS steps while mapping its regions online, or map the
    recorded ROS bag BAG; write the region map (.semreg file and PNG with legend),
    uncertainty map, trajectory plot, metrics (maskAcc, ovrAcc, IoU, ECE, ATE/RPE, coverage,
    per-stage timings; a bag run has no ground-truth metrics but TUM trajectories and a
    map_server export) and the config used."""
    from tqdm import tqdm

    if (house_seed is None) == (bag is None):
        raise typer.BadParameter("give exactly one of --house-seed and --bag")
    # every named choice is checked before anything is written (the output folder included)
    check_choice("--fusion", fusion, [m.value for m in FusionKind])
    check_choice("--localization", localization, [m.value for m in LocalizationMode])
    check_choice("--ego", ego, [m.value for m in EgoMapperKind])
    if bag is None:
        from semreg.sim.noise import PRESETS

        check_choice("--noise", noise, sorted(PRESETS))
    if bag is not None:
        from semreg.ros.mapping import map_bag

        with tqdm(desc=f"map {bag.name}", unit="frame") as bar:

            def progress_bag(done: int, total: int) -> None:
                bar.total = total
                bar.update(done - bar.n)

            res = map_bag(
                bag,
                out,
                rgb_topic=rgb_topic,
                depth_topic=depth_topic,
                info_topic=info_topic,
                odom_topic=odom_topic,
                missing_odometry="raise" if strict_odometry else "skip",
                fusion=fusion,
                localization=localization,
                ego=ego,
                camera_height=camera_height,
                camera_pitch_deg=camera_pitch,
                map_size=map_size,
                overwrite=overwrite,
                progress=progress_bag,
                rerun=rerun,
            )
        s = res.summary
        typer.echo(f"mapped {s['frames']} frames (skipped {s['skipped']})")
        typer.echo(f"wrote {len(res.files)} files to {out} in {res.wall_time_s:.0f} s")
        return
    from evaluation.demo import run_map

    assert house_seed is not None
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
            rerun=rerun,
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
        typer.Option("--house-seed", help="House seed (default: a validation-range house).", min=0),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace a previous demo run in --out.")
    ] = False,
    rerun: Annotated[
        bool | None,
        typer.Option(
            "--rerun/--no-rerun",
            help="Save a rerun recording (<run>.rrd) per run; default: when rerun-sdk is "
            "installed.",
        ),
    ] = None,
) -> None:
    """Map an unseen house clean and with seed_noisy noise, each with odometry and pose-graph
    localisation; write region/uncertainty/trajectory figures, the metrics table (Markdown +
    JSON) and the config used, and print the table."""
    from tqdm import tqdm

    from evaluation.demo import DEMO_HOUSE_SEED, DEMO_RUNS, run_demo
    from semreg.viz.rerun_log import rerun_available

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
            rerun=rerun_available() if rerun is None else rerun,
        )
    typer.echo(result.table)
    typer.echo(f"wrote {len(result.files)} files to {out} in {result.wall_time_s:.0f} s")


app.command(name="map")(map_command)
app.command(name="demo")(demo_command)


if __name__ == "__main__":  # python -m semreg.online.cli map|demo ...
    app()
