"""One shard per house: a folder of ``.npy`` files (memory-mappable) plus ``meta.json``.

A shard is written into a hidden temporary folder beside its final place (each file through
:mod:`semreg._io`) and committed by one ``os.rename`` of the folder, so a shard is either
complete or absent; an interrupted build leaves at most a temporary folder, which the next build
removes. Readers check the format version, every field's dtype and shape against the meta, and
(on request) a CRC-32 of every file; any mismatch raises :class:`~semreg.errors.FormatError`.

Fields (N items, S image size, L ego map size):

===================  ===============  ==============================================
``rgb``              (N, S, S, 3) u8  colour image
``depth``            (N, S, S) f32    z-depth metres, 0 = no return, max 10 m
``pose``             (N, 3) f64       ground-truth pose (x, y, θ) world
``step``             (N,) i32         explorer step of the observation
``label``            (N,) i8          majority region label id (visible cells)
``ego_occupancy``    (N, L, L) bool   ground-truth occupancy, ego frame
``ego_visible``      (N, L, L) bool   cells the camera sees, ego frame
``ego_region``       (N, L, L) i8     region label id per cell, -1 none, ego frame
===================  ===============  ==============================================
"""

from __future__ import annotations

import json
import os
import shutil
import zlib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_path, atomic_write_json
from semreg.errors import DataError, FormatError

SHARD_FORMAT_VERSION = 1
META_NAME = "meta.json"

#: field name -> (dtype, per-item shape as a function of (image size S, ego size L))
FIELD_DTYPES: dict[str, str] = {
    "rgb": "uint8",
    "depth": "float32",
    "pose": "float64",
    "step": "int32",
    "label": "int8",
    "ego_occupancy": "bool",
    "ego_visible": "bool",
    "ego_region": "int8",
}


def item_shapes(image_size: int, map_size: int) -> dict[str, tuple[int, ...]]:
    """Per-item shape of every field for images ``image_size``² and ego maps ``map_size``²."""
    s, l_ = image_size, map_size
    return {
        "rgb": (s, s, 3),
        "depth": (s, s),
        "pose": (3,),
        "step": (),
        "label": (),
        "ego_occupancy": (l_, l_),
        "ego_visible": (l_, l_),
        "ego_region": (l_, l_),
    }


def shard_name(house_seed: int) -> str:
    """Folder name of the shard of house ``house_seed``."""
    return f"house_{house_seed:07d}"


def _crc(path: Path) -> int:
    crc = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            crc = zlib.crc32(chunk, crc)
    return crc


def check_items(arrays: dict[str, NDArray[Any]], image_size: int, map_size: int) -> int:
    """Validate a dict of field arrays (all fields, same N, right dtypes/shapes); returns N."""
    shapes = item_shapes(image_size, map_size)
    if set(arrays) != set(FIELD_DTYPES):
        raise DataError(f"shard fields {sorted(arrays)} != expected {sorted(FIELD_DTYPES)}")
    n = len(arrays["label"])
    for name, dt in FIELD_DTYPES.items():
        a = arrays[name]
        if a.dtype != np.dtype(dt) or a.shape != (n, *shapes[name]):
            raise DataError(
                f"field {name!r} must be {dt} {(n, *shapes[name])}, got {a.dtype} {a.shape}"
            )
    return n


def write_shard(
    split_dir: Path,
    house_seed: int,
    arrays: dict[str, NDArray[Any]],
    meta: dict[str, Any],
    image_size: int,
    map_size: int,
) -> dict[str, Any]:
    """Write and commit the shard of ``house_seed`` under ``split_dir``; returns its meta.

    ``meta`` gets ``format_version``, ``house``, ``count`` and per-field dtype/shape/crc32
    added. Raises DataError if the shard already exists (nothing is overwritten)."""
    n = check_items(arrays, image_size, map_size)
    final = split_dir / shard_name(house_seed)
    if final.exists():
        raise DataError(f"shard {final} already exists; refusing to overwrite it")
    split_dir.mkdir(parents=True, exist_ok=True)
    tmp = split_dir / f".{final.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        fields: dict[str, Any] = {}
        for name in FIELD_DTYPES:
            path = tmp / f"{name}.npy"
            with atomic_path(path) as t:
                with open(t, "wb") as fh:
                    np.save(fh, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            fields[name] = {
                "dtype": FIELD_DTYPES[name],
                "shape": list(arrays[name].shape),
                "crc32": _crc(path),
            }
        full = dict(meta)
        full.update(
            format_version=SHARD_FORMAT_VERSION, house=int(house_seed), count=n, fields=fields
        )
        atomic_write_json(tmp / META_NAME, full)
        os.rename(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return full


def remove_stale_temporaries(split_dir: Path) -> int:
    """Delete leftover temporary shard folders of interrupted builds (whose writer process is
    gone; a concurrent build's folder is left alone); returns how many."""
    if not split_dir.is_dir():
        return 0
    n = 0
    for p in split_dir.glob(".house_*.tmp-*"):
        try:
            pid = int(p.name.rsplit("-", 1)[1])
        except ValueError:
            pid = -1
        if pid > 0 and pid != os.getpid() and _alive(pid):
            continue  # another build process is writing this shard right now
        if p.is_dir():
            shutil.rmtree(p)
            n += 1
    return n


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def read_shard_meta(shard_dir: Path) -> dict[str, Any]:
    """The shard's meta dict; FormatError if missing, unreadable or of another version."""
    path = Path(shard_dir) / META_NAME
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise FormatError(f"shard {shard_dir} has no {META_NAME}") from None
    except (OSError, ValueError) as exc:
        raise FormatError(f"shard meta {path} is unreadable: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format_version") != SHARD_FORMAT_VERSION:
        got = meta.get("format_version") if isinstance(meta, dict) else None
        raise FormatError(
            f"shard {shard_dir} has format_version {got!r}; this reader needs "
            f"{SHARD_FORMAT_VERSION}"
        )
    if not isinstance(meta.get("fields"), dict) or set(meta["fields"]) != set(FIELD_DTYPES):
        raise FormatError(f"shard {shard_dir} lists fields other than {sorted(FIELD_DTYPES)}")
    count = meta.get("count")
    if not isinstance(count, int) or isinstance(count, bool) or count < 0:
        raise FormatError(f"shard meta {path}: count must be an int >= 0, got {count!r}")
    for name, spec in meta["fields"].items():
        ok = (
            isinstance(spec, dict)
            and isinstance(spec.get("dtype"), str)
            and isinstance(spec.get("shape"), list)
            and all(
                isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in spec["shape"]
            )
            and isinstance(spec.get("crc32"), int)
        )
        if not ok:
            raise FormatError(
                f"shard meta {path}: fields.{name} must be {{dtype: str, shape: [int >= 0], "
                f"crc32: int}}, got {spec!r}"
            )
    return meta


def open_shard(shard_dir: Path, verify: bool = False, mmap: bool = True) -> dict[str, NDArray[Any]]:
    """Open every field of a shard (memory-mapped by default), checked against its meta.

    Args:
        shard_dir: the shard folder.
        verify: also compare each file's CRC-32 with the meta (reads every byte).
        mmap: memory-map the arrays (else load them).

    Raises:
        FormatError: missing/corrupt files, dtype/shape/CRC mismatch, other format version.
    """
    shard_dir = Path(shard_dir)
    meta = read_shard_meta(shard_dir)
    out: dict[str, NDArray[Any]] = {}
    for name, spec in meta["fields"].items():
        path = shard_dir / f"{name}.npy"
        try:
            declared = (
                int(np.prod(spec["shape"], dtype=np.float64)) * np.dtype(spec["dtype"]).itemsize
            )
        except TypeError as exc:
            raise FormatError(f"shard meta of {path}: unknown dtype {spec['dtype']!r}") from exc
        # never allocate from the meta's numbers: the file must hold what they declare
        if path.is_file() and declared > path.stat().st_size:
            raise FormatError(
                f"shard file {path} holds {path.stat().st_size} bytes; meta declares {declared}"
            )
        try:
            arr = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise FormatError(f"shard file {path} is missing or corrupt: {exc}") from None
        if str(arr.dtype) != spec["dtype"] or list(arr.shape) != list(spec["shape"]):
            raise FormatError(
                f"shard file {path} holds {arr.dtype} {arr.shape}; meta says "
                f"{spec['dtype']} {tuple(spec['shape'])}"
            )
        if arr.shape[0] != meta["count"]:
            raise FormatError(f"shard file {path} holds {arr.shape[0]} items, meta {meta['count']}")
        if verify and _crc(path) != spec["crc32"]:
            raise FormatError(f"shard file {path} fails its CRC-32 check (corrupt)")
        out[name] = arr
    return out
