"""Map files: the versioned single-file ``.npz`` (:func:`save_map` / :func:`load_map`, the
format in :mod:`semreg.maps.map_file`), ROS map_server PGM + YAML, PNG with legend.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_path, atomic_write_bytes
from semreg.errors import FormatError, MapError
from semreg.geometry import GridFrame
from semreg.labels import LABEL_COLORS, LABELS, NO_LABEL_COLOR
from semreg.maps.global_map import GlobalRegionMap

# the format's names, where callers of save_map / load_map look for them
from semreg.maps.map_file import DENSE_FORMAT_VERSION as DENSE_FORMAT_VERSION
from semreg.maps.map_file import FORMAT_NAME as FORMAT_NAME
from semreg.maps.map_file import FORMAT_VERSION as FORMAT_VERSION
from semreg.maps.registration import Window

#: ROS map_server trinary values and thresholds (``negate: 0``; p = (255 - v) / 255).
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205
OCCUPIED_THRESH, FREE_THRESH = 0.65, 0.196


# ------------------------------------------------------------------------------------- npz
def save_map(gmap: GlobalRegionMap, path: str | os.PathLike[str], compress: bool = True) -> None:
    """Write ``gmap`` to ``path`` (one ``.npz`` file, atomically; the suffix is not changed;
    the format is :mod:`semreg.maps.map_file`'s)."""
    gmap.save(path, compress=compress)


def load_map(
    path: str | os.PathLike[str], expected_labels: Sequence[str] | None = LABELS
) -> GlobalRegionMap:
    """Read a map written by :func:`save_map`, or a dense file of format version 1
    (:meth:`GlobalRegionMap.load`, which takes the same arguments)."""
    return GlobalRegionMap.load(path, expected_labels)


# ------------------------------------------------------------------------------ ROS PGM/YAML
def explored_window(gmap: GlobalRegionMap, margin: int = 5) -> Window:
    """Bounding box (lattice cells) of the explored cells grown by ``margin``, within the
    map's allocated tiles (all of them if nothing is explored)."""
    ext = gmap.content_extent()
    mask = gmap.explored(ext) > 0.0
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return ext
    h, w = ext.shape
    return Window(
        ext.r0 + max(int(rows[0]) - margin, 0),
        ext.r0 + min(int(rows[-1]) + 1 + margin, h),
        ext.c0 + max(int(cols[0]) - margin, 0),
        ext.c0 + min(int(cols[-1]) + 1 + margin, w),
    )


def occupancy_to_pgm_values(
    occupancy: NDArray[np.float32], explored: NDArray[np.bool_]
) -> NDArray[np.uint8]:
    """Trinary map_server values: occupied (p ≥ 0.65) 0, free (p ≤ 0.196) 254, else 205."""
    out = np.full(occupancy.shape, PGM_UNKNOWN, dtype=np.uint8)
    out[explored & (occupancy <= FREE_THRESH)] = PGM_FREE
    out[explored & (occupancy >= OCCUPIED_THRESH)] = PGM_OCCUPIED
    return out


def export_ros_map(
    gmap: GlobalRegionMap, path: str | os.PathLike[str], window: Window | None = None
) -> tuple[Path, Path]:
    """Write the occupancy grid as a ROS map_server pair ``<stem>.pgm`` + ``<stem>.yaml``.

    ``path`` is the stem or either file's name. Unexplored cells (explored probability below
    the map's threshold) are unknown (205), ``window`` defaults to the explored bounding box.
    The YAML ``origin`` is the world pose of the lower-left corner of the lower-left pixel.
    Returns ``(pgm_path, yaml_path)``.
    """
    stem = Path(path)
    if stem.suffix in (".pgm", ".yaml"):
        stem = stem.with_suffix("")
    pgm_path, yaml_path = stem.with_suffix(".pgm"), stem.with_suffix(".yaml")
    win = explored_window(gmap) if window is None else window
    explored = gmap.explored(win) >= gmap.explored_threshold
    values = occupancy_to_pgm_values(gmap.occupancy(win), explored)
    h, w = values.shape
    res = gmap.resolution
    x0 = gmap.lattice.x0 + win.c0 * res - res / 2.0
    y0 = gmap.lattice.y0 - (win.r1 - 1) * res - res / 2.0
    header = f"P5\n{w} {h}\n255\n".encode("ascii")
    atomic_write_bytes(pgm_path, header + values.tobytes())
    yaml = (
        f"image: {pgm_path.name}\n"
        "mode: trinary\n"
        f"resolution: {res!r}\n"
        f"origin: [{x0!r}, {y0!r}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {OCCUPIED_THRESH}\n"
        f"free_thresh: {FREE_THRESH}\n"
    )
    atomic_write_bytes(yaml_path, yaml.encode("ascii"))
    return pgm_path, yaml_path


def read_ros_map(yaml_path: str | os.PathLike[str]) -> tuple[NDArray[np.int8], GridFrame]:
    """Read a map_server pair: ``(H, W)`` int8 (100 occupied, 0 free, -1 unknown) and the
    :class:`GridFrame` of its cell centres. Only what :func:`export_ros_map` writes."""
    yp = Path(yaml_path)
    try:
        fields: dict[str, str] = {}
        for line in yp.read_text().splitlines():
            if ":" in line:
                key, value = line.split(":", 1)
                fields[key.strip()] = value.strip()
        res = float(fields["resolution"])
        origin = [float(v) for v in fields["origin"].strip("[]").split(",")]
        raw = (yp.parent / fields["image"]).read_bytes()
        parts = raw.split(b"\n", 3)
        if parts[0] != b"P5" or parts[2] != b"255":
            raise FormatError(f"{yp}: only binary 8-bit PGM is supported")
        w, h = (int(v) for v in parts[1].split())
        values = np.frombuffer(parts[3], dtype=np.uint8, count=w * h).reshape(h, w)
        negate = int(fields.get("negate", "0"))
        occ_t, free_t = float(fields["occupied_thresh"]), float(fields["free_thresh"])
    except (OSError, KeyError, ValueError, IndexError) as exc:
        raise FormatError(f"cannot read ROS map {yp}: {exc}") from exc
    p = values.astype(np.float64) / 255.0 if negate else (255.0 - values) / 255.0
    out = np.full((h, w), -1, dtype=np.int8)
    out[p > occ_t] = 100
    out[p < free_t] = 0
    frame = GridFrame(h, w, res, origin[0] + res / 2.0, origin[1] + (h - 1) * res + res / 2.0)
    return out, frame


# ------------------------------------------------------------------------------------- PNG
def region_image(
    gmap: GlobalRegionMap, window: Window | None = None, show_occupancy: bool = True
) -> NDArray[np.uint8]:
    """``(H, W, 3)`` uint8 label colours of the argmax (white unexplored), occupied cells
    (occupancy ≥ 0.65, explored) drawn dark grey when ``show_occupancy``."""
    win = explored_window(gmap) if window is None else window
    rgb = gmap.to_rgb(win)
    if show_occupancy:
        explored = gmap.explored(win) >= gmap.explored_threshold
        rgb[explored & (gmap.occupancy(win) >= OCCUPIED_THRESH)] = (40, 40, 40)
    return rgb


def export_region_png(
    gmap: GlobalRegionMap,
    path: str | os.PathLike[str],
    window: Window | None = None,
    scale: int = 2,
    legend: bool = True,
    show_occupancy: bool = True,
) -> Path:
    """Write the region map as a PNG (label colours, a legend of the labels on the right).

    ``window`` defaults to the explored bounding box; ``scale`` repeats each cell (int ≥ 1).
    """
    from PIL import Image, ImageDraw, ImageFont

    if isinstance(scale, bool) or not isinstance(scale, int) or scale < 1:
        raise MapError(f"scale must be an int >= 1, got {scale!r}")
    rgb = region_image(gmap, window, show_occupancy)
    rgb = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)
    img = Image.fromarray(rgb, mode="RGB")
    if legend:
        font = ImageFont.load_default()
        row_h = 14
        names = [*gmap.labels, "unexplored"]
        colors = [tuple(int(v) for v in c) for c in LABEL_COLORS] + [
            tuple(int(v) for v in NO_LABEL_COLOR)
        ]
        panel_w = 130
        height = max(img.height, row_h * len(names) + 8)
        canvas = Image.new("RGB", (img.width + panel_w, height), (255, 255, 255))
        canvas.paste(img, (0, 0))
        draw = ImageDraw.Draw(canvas)
        for k, (name, color) in enumerate(zip(names, colors, strict=True)):
            y = 4 + k * row_h
            x = img.width + 6
            draw.rectangle([x, y, x + 10, y + 10], fill=color, outline=(0, 0, 0))
            draw.text((x + 16, y - 1), name, fill=(0, 0, 0), font=font)
        img = canvas
    out = Path(path)
    with atomic_path(out) as tmp:
        img.save(tmp, format="PNG")
    return out
