"""Map files: a versioned single-file ``.npz``, ROS map_server PGM + YAML, PNG with legend.

``.npz`` layout (format ``semreg.global_map``, :data:`FORMAT_VERSION` = 2, the sparse form),
written atomically through :mod:`semreg._io`, read with ``allow_pickle=False``:

* ``format_version`` int64 scalar; ``meta`` a JSON string: size (None without a view frame),
  resolution, centre, lattice anchor ``(ax, ay)`` (world metres of the centre of lattice cell
  (0, 0)), tile size, labels, ego size, explored threshold, fusion name + parameters,
  occupancy parameters, keyframe flag, step count;
* ``labels`` the label names (unicode array);
* ``tiles__keys (N, 2)`` int64 tile coordinates, ``fusion__<name> (N, ..., T, T)`` /
  ``occupancy__<name> (N, T, T)`` the tiles' state (raw dtypes: bit-exact);
* ``keyframes__<name>`` the compact keyframes (:meth:`KeyframeStore.to_arrays`) when kept.

Version 1 files (dense ``(..., G, G)`` state and dense float16 keyframes) still load: the
dense arrays are cut into tiles (tiles holding only fresh state are not allocated).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_path, atomic_savez, atomic_write_bytes, load_npz_checked
from semreg.errors import FormatError, MapError, SemregError
from semreg.geometry import GridFrame
from semreg.labels import LABEL_COLORS, LABELS, NO_LABEL_COLOR
from semreg.maps.keyframes import KeyframeStore
from semreg.maps.registration import Window

if TYPE_CHECKING:
    from semreg.maps.global_map import GlobalRegionMap

FORMAT_NAME = "semreg.global_map"
FORMAT_VERSION = 2
#: The dense format this reader still converts.
DENSE_FORMAT_VERSION = 1

#: ROS map_server trinary values and thresholds (``negate: 0``; p = (255 - v) / 255).
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205
OCCUPIED_THRESH, FREE_THRESH = 0.65, 0.196


# ------------------------------------------------------------------------------------- npz
def save_map(gmap: GlobalRegionMap, path: str | os.PathLike[str], compress: bool = True) -> None:
    """Write ``gmap`` to ``path`` (one ``.npz`` file, atomically; the suffix is not changed)."""
    meta: dict[str, Any] = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "size": gmap.size,
        "resolution": gmap.resolution,
        "center": list(gmap.center),
        "anchor": [gmap.lattice.x0, gmap.lattice.y0],
        "tile_size": gmap.tile_size,
        "labels": list(gmap.labels),
        "num_classes": gmap.num_classes,
        "ego_size": gmap.ego_size,
        "explored_threshold": gmap.explored_threshold,
        "fusion": {"name": gmap.fusion.name, "params": gmap.fusion.params()},
        "occupancy": gmap.occupancy_layer.params(),
        "keep_keyframes": gmap.keep_keyframes,
        "num_integrated": gmap.num_integrated,
    }
    arrays: dict[str, Any] = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "meta": np.array(json.dumps(meta, sort_keys=True)),
        "labels": np.array(list(gmap.labels)),
    }
    for key, arr in gmap.state_arrays().items():
        arrays[key.replace("/", "__")] = arr
    if gmap.keep_keyframes:
        for key, arr in gmap.keyframes.to_arrays().items():
            arrays[f"keyframes__{key}"] = arr
    atomic_savez(path, compress=compress, **arrays)


def load_map(
    path: str | os.PathLike[str], expected_labels: Sequence[str] | None = LABELS
) -> GlobalRegionMap:
    """Read a map written by :func:`save_map`, or a dense file of format version 1.

    Args:
        path: the ``.npz`` file.
        expected_labels: the label set the caller works with (default semreg's); a file with
            another set is refused. None accepts the file's labels.

    Raises:
        FormatError: unreadable/corrupt file, another format or version, another label set,
            or inconsistent contents.
    """
    from semreg.maps.global_map import GlobalRegionMap

    p = Path(path)
    files = load_npz_checked(p)
    if "format_version" not in files or "meta" not in files:
        raise FormatError(f"{p} is not a semreg map file (no format_version/meta)")
    fv = files["format_version"]
    if fv.shape != () or fv.dtype.kind not in "iu":
        raise FormatError(
            f"{p}: format_version must be an integer scalar, got {fv.dtype}{fv.shape}"
        )
    version = int(fv)
    if version not in (FORMAT_VERSION, DENSE_FORMAT_VERSION):
        raise FormatError(
            f"{p} has map format version {version}; this reader reads version "
            f"{FORMAT_VERSION} (sparse tiles) and converts version {DENSE_FORMAT_VERSION} "
            "(dense)"
        )
    if files["meta"].shape != () or files["meta"].dtype.kind != "U":
        raise FormatError(f"{p}: meta must be a JSON string scalar")
    try:
        meta = json.loads(str(files["meta"]))
    except json.JSONDecodeError as exc:
        raise FormatError(f"{p}: corrupt metadata") from exc
    _check_meta(p, meta, version)
    label_arr = files.get("labels", np.array([], dtype="<U1"))
    if label_arr.ndim != 1 or label_arr.dtype.kind != "U":
        raise FormatError(f"{p}: labels must be a 1-D string array, got {label_arr.dtype}")
    labels = tuple(str(v) for v in label_arr)
    if labels != tuple(meta.get("labels", ())):
        raise FormatError(f"{p}: label arrays disagree with the metadata")
    if expected_labels is not None and labels != tuple(expected_labels):
        raise FormatError(
            f"{p} was written with labels {labels}, expected {tuple(expected_labels)}"
        )
    try:
        fusion_params = dict(meta["fusion"]["params"])
        occ_params = dict(meta["occupancy"])
        mode = occ_params.pop("mode")
        size = meta["size"]
        gmap = GlobalRegionMap(
            size=None if size is None else int(size),
            resolution=float(meta["resolution"]),
            num_classes=int(meta["num_classes"]),
            fusion=str(meta["fusion"]["name"]),
            center=(float(meta["center"][0]), float(meta["center"][1])),
            occupancy=mode,
            keep_keyframes=bool(meta["keep_keyframes"]),
            ego_size=int(meta["ego_size"]),
            explored_threshold=float(meta["explored_threshold"]),
            fusion_params=fusion_params,
            occupancy_params=occ_params,
            labels=labels,
            tile_size=int(meta["tile_size"]) if "tile_size" in meta else None,
        )
        anchor = meta["anchor"] if version == FORMAT_VERSION else meta["origin"]
        if [gmap.lattice.x0, gmap.lattice.y0] != list(anchor):
            raise FormatError(f"{p}: lattice anchor {anchor} disagrees with size/centre")
        if version == FORMAT_VERSION:
            state = {k.replace("__", "/", 1): v for k, v in files.items() if _is_state(k)}
            gmap.load_state_arrays(state)
        else:
            _load_dense(gmap, files)
        if gmap.keep_keyframes:
            kf = _prefixed(files, "keyframes__")
            if version == FORMAT_VERSION:
                gmap.keyframes = KeyframeStore.from_arrays(kf)
            else:
                gmap.keyframes = KeyframeStore.from_dense(kf["ids"], kf["ego_maps"], kf["poses"])
        gmap.num_integrated = int(meta["num_integrated"])
    except FormatError:
        raise
    except (KeyError, TypeError, ValueError, SemregError) as exc:
        raise FormatError(f"{p}: inconsistent map file: {exc}") from exc
    except Exception as exc:  # the schema was checked: anything left is a corrupt file too
        raise FormatError(f"{p}: inconsistent map file: {type(exc).__name__}: {exc}") from exc
    return gmap


#: Largest ``size`` (cells a side) a map file may declare: the 10 km sanity bound both ways
#: at 5 cm cells. A dense (version 1) file's arrays must match it before anything is built.
MAX_SIZE_CELLS = 400_001
#: Largest step count a map file may declare.
MAX_INTEGRATED = 10**9


def _check_meta(p: Path, meta: Any, version: int) -> None:
    """Validate the types and ranges of every ``meta`` field before anything is built;
    :class:`FormatError` naming the file and the field otherwise."""
    if not isinstance(meta, dict):
        raise FormatError(f"{p}: meta must be a JSON object, got {type(meta).__name__}")

    def bad(field: str, want: str) -> FormatError:
        return FormatError(f"{p}: meta.{field} must be {want}, got {meta.get(field)!r}")

    def is_int(v: Any, lo: int, hi: int) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi

    def is_num(v: Any) -> bool:
        if not isinstance(v, int | float) or isinstance(v, bool):
            return False
        try:  # a huge JSON int overflows float: not a usable number either
            return math.isfinite(float(v))
        except OverflowError:
            return False

    def is_xy(v: Any) -> bool:
        return isinstance(v, list) and len(v) == 2 and all(is_num(x) for x in v)

    if meta.get("format") != FORMAT_NAME or meta.get("format_version") != version:
        raise FormatError(f"{p} is not a {FORMAT_NAME} v{version} file")
    size = meta.get("size")
    if version == DENSE_FORMAT_VERSION and size is None:
        raise bad("size", "an int for a dense file")
    if size is not None and not is_int(size, 3, MAX_SIZE_CELLS):
        raise bad("size", f"None or an int in [3, {MAX_SIZE_CELLS}]")
    res: Any = meta.get("resolution")
    if not is_num(res) or not 1e-4 <= res <= 100.0:
        raise bad("resolution", "a number of metres in [1e-4, 100]")
    anchor_key = "anchor" if version == FORMAT_VERSION else "origin"
    for key in ("center", anchor_key):
        if not is_xy(meta.get(key)):
            raise bad(key, "two finite numbers")
    if "tile_size" in meta and not is_int(meta["tile_size"], 8, 4096):
        raise bad("tile_size", "an int in [8, 4096]")
    labels = meta.get("labels")
    if not isinstance(labels, list) or not all(isinstance(v, str) for v in labels):
        raise bad("labels", "a list of strings")
    if not is_int(meta.get("num_classes"), 2, 1024):
        raise bad("num_classes", "an int in [2, 1024]")
    if not is_int(meta.get("ego_size"), 1, 10_001):
        raise bad("ego_size", "an int in [1, 10001]")
    if not is_num(meta.get("explored_threshold")):
        raise bad("explored_threshold", "a finite number")
    fusion = meta.get("fusion")
    if (
        not isinstance(fusion, dict)
        or not isinstance(fusion.get("name"), str)
        or not isinstance(fusion.get("params"), dict)
    ):
        raise bad("fusion", "{name: str, params: {...}}")
    occ = meta.get("occupancy")
    if not isinstance(occ, dict) or not isinstance(occ.get("mode"), str):
        raise bad("occupancy", "{mode: str, ...}")
    if not isinstance(meta.get("keep_keyframes"), bool):
        raise bad("keep_keyframes", "true or false")
    if not is_int(meta.get("num_integrated"), 0, MAX_INTEGRATED):
        raise bad("num_integrated", f"an int in [0, {MAX_INTEGRATED}]")


def _is_state(key: str) -> bool:
    return key.startswith(("tiles__", "fusion__", "occupancy__"))


def _load_dense(gmap: GlobalRegionMap, files: dict[str, NDArray[Any]]) -> None:
    """Cut the dense ``(..., G, G)`` state of a version-1 file into tiles."""
    dense = {k.replace("__", "/", 1): v for k, v in files.items() if _is_state(k)}
    blank = gmap._tiles.blank
    if set(dense) != set(blank):
        raise FormatError(f"dense state holds {sorted(dense)}, expected {sorted(blank)}")
    g = gmap.size
    assert g is not None
    for key, arr in dense.items():
        if arr.shape != (*blank[key].shape[:-2], g, g) or arr.dtype != blank[key].dtype:
            raise FormatError(f"dense state {key} {arr.dtype}{arr.shape} does not match the map")
        if not np.all(np.isfinite(arr)):
            raise FormatError(f"dense state {key} holds NaN or inf")
    t = gmap.tile_size
    window = Window(0, g, 0, g)
    keys: list[tuple[int, int]] = []
    for tile_key in gmap._tiles.keys_over(window):
        i, j = tile_key
        rs = slice(i * t, min((i + 1) * t, g))
        cs = slice(j * t, min((j + 1) * t, g))
        h, w = rs.stop - rs.start, cs.stop - cs.start
        # A tile that holds only fresh state stays unallocated (reads give the same).
        if any(np.any(a[..., rs, cs] != blank[k][..., :h, :w]) for k, a in dense.items()):
            keys.append(tile_key)
    gmap._tiles.allocate(keys)
    gmap._tiles.scatter(window, dense, set(keys))


def _prefixed(files: dict[str, NDArray[Any]], prefix: str) -> dict[str, NDArray[Any]]:
    return {k[len(prefix) :]: v for k, v in files.items() if k.startswith(prefix)}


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
