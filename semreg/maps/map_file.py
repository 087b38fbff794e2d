"""The map file format: a versioned single-file ``.npz``, written atomically through
:mod:`semreg._io` and read with ``allow_pickle=False``. This module reads and checks the file
and writes it; :class:`~semreg.maps.global_map.GlobalRegionMap` turns a map into the file's
contents and back (its ``save`` / ``load``), so neither module imports the other's user.

Layout (format ``semreg.global_map``, :data:`FORMAT_VERSION` = 2, the sparse form):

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_savez, load_npz_checked
from semreg.errors import FormatError
from semreg.labels import LABELS

FORMAT_NAME = "semreg.global_map"
FORMAT_VERSION = 2
#: The dense format this reader still converts.
DENSE_FORMAT_VERSION = 1


@dataclass(frozen=True)
class MapFile:
    """A checked map file: its ``path``, format ``version``, the ``meta`` object (every field
    type- and range-checked), the ``labels`` and every array of the file by name."""

    path: Path
    version: int
    meta: dict[str, Any]
    labels: tuple[str, ...]
    files: dict[str, NDArray[Any]]

    def state(self) -> dict[str, NDArray[Any]]:
        """The map's state arrays (``tiles/…``, ``fusion/…``, ``occupancy/…``)."""
        return {k.replace("__", "/", 1): v for k, v in self.files.items() if _is_state(k)}

    def keyframes(self) -> dict[str, NDArray[Any]]:
        """The keyframe arrays, without their prefix."""
        return _prefixed(self.files, "keyframes__")


def write_map_file(
    path: str | os.PathLike[str],
    meta: dict[str, Any],
    labels: Sequence[str],
    state: dict[str, NDArray[Any]],
    keyframes: dict[str, NDArray[Any]] | None,
    compress: bool = True,
) -> None:
    """Write one map file atomically: ``meta`` (without the format fields, added here),
    ``labels``, the ``state`` arrays (``tiles/…`` etc.) and the ``keyframes`` arrays (None:
    not kept)."""
    meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, **meta}
    arrays: dict[str, Any] = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "meta": np.array(json.dumps(meta, sort_keys=True)),
        "labels": np.array(list(labels)),
    }
    for key, arr in state.items():
        arrays[key.replace("/", "__")] = arr
    for key, arr in (keyframes or {}).items():
        arrays[f"keyframes__{key}"] = arr
    atomic_savez(path, compress=compress, **arrays)


def read_map_file(
    path: str | os.PathLike[str], expected_labels: Sequence[str] | None = LABELS
) -> MapFile:
    """Read and check a map file written by :func:`write_map_file` (or a dense file of format
    version 1); the map itself is built from it by :meth:`GlobalRegionMap.load
    <semreg.maps.global_map.GlobalRegionMap.load>`.

    Args:
        path: the ``.npz`` file.
        expected_labels: the label set the caller works with (default semreg's); a file with
            another set is refused. None accepts the file's labels.

    Raises:
        FormatError: unreadable/corrupt file, another format or version, another label set,
            or inconsistent contents.
    """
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
    return MapFile(p, version, meta, labels, files)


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


def _prefixed(files: dict[str, NDArray[Any]], prefix: str) -> dict[str, NDArray[Any]]:
    return {k[len(prefix) :]: v for k, v in files.items() if k.startswith(prefix)}
