"""``semreg dataset``: build and inspect offline observation–map datasets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table
from tqdm import tqdm

from semreg._io import atomic_path
from semreg.data.dataset import RegionDataset
from semreg.data.extract import build_split, make_extract_config, verify_dataset
from semreg.data.manifest import Split, load_manifest
from semreg.labels import LABELS, NO_LABEL, colorize

app = typer.Typer(
    name="dataset",
    help="Offline observation–map dataset: build splits, print statistics.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


@app.command()
def build(
    out: Annotated[Path, typer.Option("--out", help="dataset folder (created or resumed)")],
    houses: Annotated[int, typer.Option("--houses", help="number of house seeds", min=1)],
    split: Annotated[str, typer.Option("--split", help="train or val")] = "train",
    seed_start: Annotated[int, typer.Option("--seed-start", help="first house seed", min=0)] = 0,
    steps_per_house: Annotated[
        int, typer.Option("--steps-per-house", help="explorer steps per house", min=1)
    ] = 200,
    image_size: Annotated[
        int, typer.Option("--image-size", help="square image side", min=16)
    ] = 224,
    items_per_house: Annotated[
        int | None, typer.Option("--items-per-house", help="cap on items stored per house", min=1)
    ] = None,
) -> None:
    """Build (or resume) a split: run the explorer in each house and store new views."""
    s = Split.resolve(split)
    cfg = make_extract_config(
        image_size=image_size, steps_per_house=steps_per_house, items_per_house=items_per_house
    )
    bar = tqdm(total=houses, unit="house", desc=f"{s.value} {out}")

    def progress(done: int, total: int, items: int) -> None:
        bar.n = done
        bar.set_postfix(items=items)
        bar.refresh()

    try:
        rep = build_split(out, s, houses, seed_start, cfg, progress=progress)
    finally:
        bar.close()
    typer.echo(
        f"{rep.split}: built {rep.houses_built} houses ({rep.items_built} items, "
        f"{rep.items_per_second:.1f} items/s), skipped {rep.houses_skipped} already built; "
        f"split now {rep.info.houses} houses, {rep.info.items} items"
    )


def _grid_image(ds: RegionDataset, n: int, tile: int = 128) -> NDArray[np.uint8]:
    """RGB tiles with the visible ego region map (label colours) under each."""
    import torch
    from torch.nn import functional as F

    idx = np.linspace(0, len(ds) - 1, num=min(n, len(ds))).astype(int)
    cols = min(8, len(idx))
    rows = (len(idx) + cols - 1) // cols
    img = np.full((rows * 2 * tile, cols * tile, 3), 255, dtype=np.uint8)
    for k, i in enumerate(idx):
        r = ds.raw(int(i))
        rgb = torch.from_numpy(r["rgb"]).permute(2, 0, 1).float()[None]
        rgb = F.interpolate(rgb, size=(tile, tile), mode="bilinear", antialias=True)[0]
        region = np.where(r["ego_visible"], r["ego_region"], NO_LABEL).astype(np.int64)
        reg = torch.from_numpy(colorize(region)).permute(2, 0, 1).float()[None]
        reg = F.interpolate(reg, size=(tile, tile), mode="nearest")[0]
        y, x = (k // cols) * 2 * tile, (k % cols) * tile
        img[y : y + tile, x : x + tile] = rgb.permute(1, 2, 0).clamp(0, 255).byte().numpy()
        img[y + tile : y + 2 * tile, x : x + tile] = reg.permute(1, 2, 0).byte().numpy()
    return img


@app.command()
def stats(
    root: Annotated[Path, typer.Argument(help="dataset folder")],
    grid: Annotated[
        Path | None, typer.Option("--grid", help="sample grid PNG (default ROOT/sample_grid.png)")
    ] = None,
    samples: Annotated[
        int, typer.Option("--samples", help="images in the sample grid", min=1)
    ] = 16,
) -> None:
    """Print counts per split and label, the build rate, and write a sample grid image."""
    from PIL import Image, ImageDraw

    man = load_manifest(root)
    con = Console()
    table = Table(title=f"{root} (config {man.config_hash}, {man.versions})")
    names = sorted(man.splits)
    sets = {n: RegionDataset(root, n, with_ego_map=False) for n in names}
    if Split.TRAIN.value in man.splits:
        sets[Split.TRAIN_VAL.value] = RegionDataset(root, Split.TRAIN_VAL, with_ego_map=False)
    table.add_column("label")
    for n in sets:
        table.add_column(n, justify="right")
    counts = {n: np.bincount(d.labels, minlength=len(LABELS)) for n, d in sets.items()}
    for i, lab in enumerate(LABELS):
        table.add_row(lab, *[str(int(counts[n][i])) for n in sets])
    table.add_row("total", *[str(len(d)) for d in sets.values()])
    con.print(table)
    for n in names:
        info = man.splits[n]
        rate = info.items / info.seconds if info.seconds > 0 else 0.0
        con.print(
            f"{n}: houses {info.houses}, seeds {info.seed_ranges}, {info.steps} steps, "
            f"{rate:.1f} items/s (single process)"
        )
    first = next((d for d in sets.values() if len(d)), None)
    if first is None:
        con.print("no items; no sample grid written")
        return
    img = Image.fromarray(_grid_image(first, samples))
    draw = ImageDraw.Draw(img)
    idx = np.linspace(0, len(first) - 1, num=min(samples, len(first))).astype(int)
    cols = min(8, len(idx))
    for k, i in enumerate(idx):
        lab = LABELS[int(first.raw(int(i))["label"])]
        draw.text(((k % cols) * 128 + 3, (k // cols) * 256 + 3), lab, fill=(255, 255, 0))
    dest = grid if grid is not None else Path(root) / "sample_grid.png"
    with atomic_path(dest) as tmp:
        img.save(tmp, format="PNG")
    con.print(f"sample grid: {dest}")


@app.command()
def verify(root: Annotated[Path, typer.Argument(help="dataset folder")]) -> None:
    """Check every shard (versions, shapes, CRC-32) against the manifest."""
    n = verify_dataset(root)
    typer.echo(f"{root}: {n} items verified")
