"""The ``.semreg`` run file: one versioned npz holding a whole online mapping run.

Layout (every entry a numpy array inside one ``numpy.savez_compressed`` archive):

* ``format_version`` () int64 — :data:`FORMAT_VERSION`; readers refuse any other;
* ``kind`` () str — ``"semreg.online.run"``;
* ``labels`` (C,) str — the label set of the map (checked against :data:`semreg.labels.LABELS`);
* ``config_json`` () str — the :class:`~semreg.online.config.OnlineConfig` used;
* ``meta_json`` () str — small JSON: step count, localisation events, timings;
* ``map_file`` (B,) uint8 — the bytes of the global map's own file (written by
  ``GlobalRegionMap.save``), embedded verbatim so reloading is bit-exact;
* ``traj_<name>`` (N, 3) float64 — trajectories (``estimate``, ``dead_reckoning``,
  ``ground_truth`` …), world frame, (x m, y m, θ rad).

The file is written atomically (:func:`semreg._io.atomic_savez`).
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_savez
from semreg.errors import FormatError
from semreg.labels import LABELS

FORMAT_VERSION = 1
FILE_KIND = "semreg.online.run"


@dataclass
class RunFile:
    """Contents of a run file (see the module docstring for the meaning of each field)."""

    config_json: str
    meta: dict[str, Any]
    map_bytes: bytes
    trajectories: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    labels: tuple[str, ...] = LABELS


def write_run_file(path: str | os.PathLike[str], run: RunFile) -> None:
    """Write ``run`` to ``path`` atomically (the file is replaced only when complete)."""
    arrays: dict[str, Any] = {
        "format_version": np.asarray(FORMAT_VERSION, dtype=np.int64),
        "kind": np.asarray(FILE_KIND),
        "labels": np.asarray(run.labels),
        "config_json": np.asarray(run.config_json),
        "meta_json": np.asarray(json.dumps(run.meta, sort_keys=True)),
        "map_file": np.frombuffer(run.map_bytes, dtype=np.uint8),
    }
    for name, traj in run.trajectories.items():
        t = np.asarray(traj, dtype=np.float64).reshape(-1, 3)
        arrays[f"traj_{name}"] = t
    atomic_savez(path, compress=True, **arrays)


def read_run_file(path: str | os.PathLike[str]) -> RunFile:
    """Read a run file; :class:`FormatError` for a missing, corrupt, foreign or other-version
    file, or one of another label set."""
    p = Path(path)
    if not p.is_file():
        raise FormatError(f"run file {p} does not exist")
    try:
        with np.load(p, allow_pickle=False) as data:
            files = set(data.files)
            need = {"format_version", "kind", "labels", "config_json", "meta_json", "map_file"}
            if not need <= files:
                raise FormatError(f"{p} is not a semreg run file (missing {sorted(need - files)})")
            if str(data["kind"]) != FILE_KIND:
                raise FormatError(f"{p} holds {str(data['kind'])!r}, not a semreg run file")
            version = int(data["format_version"])
            if version != FORMAT_VERSION:
                raise FormatError(
                    f"{p} has run-file format version {version}; this semreg reads "
                    f"version {FORMAT_VERSION}"
                )
            labels = tuple(str(s) for s in data["labels"])
            if labels != LABELS:
                raise FormatError(f"{p} was written for labels {labels}, not {LABELS}")
            trajectories = {
                name[len("traj_") :]: np.array(data[name], dtype=np.float64)
                for name in sorted(files)
                if name.startswith("traj_")
            }
            return RunFile(
                config_json=str(data["config_json"]),
                meta=json.loads(str(data["meta_json"])),
                map_bytes=data["map_file"].tobytes(),
                trajectories=trajectories,
                labels=labels,
            )
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, json.JSONDecodeError) as exc:
        if isinstance(exc, FormatError):
            raise
        raise FormatError(f"{p} is corrupt or not a semreg run file: {exc}") from exc


def bytes_via_file(save: Any, suffix: str = ".npz") -> bytes:
    """Call ``save(path)`` on a temporary path and return the written bytes."""
    with tempfile.TemporaryDirectory(prefix="semreg-") as tmp:
        target = Path(tmp) / f"map{suffix}"
        save(target)
        written = target if target.exists() else _only_file(Path(tmp))
        return written.read_bytes()


def call_with_file(load: Any, data: bytes, suffix: str = ".npz") -> Any:
    """Write ``data`` to a temporary file and return ``load(path)``."""
    with tempfile.TemporaryDirectory(prefix="semreg-") as tmp:
        target = Path(tmp) / f"map{suffix}"
        target.write_bytes(data)
        return load(target)


def _only_file(folder: Path) -> Path:
    files = [f for f in folder.iterdir() if f.is_file()]
    if len(files) != 1:
        raise FormatError(f"map writer produced {len(files)} files, expected one")
    return files[0]
