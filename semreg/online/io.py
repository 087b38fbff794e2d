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
import math
import os
import tempfile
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


#: Largest step count a run file may declare (a bound against hostile numbers, far above
#: any run: ten million steps at 0.25 m is 2 500 km).
MAX_STEPS = 10_000_000

#: Event kinds a run file may hold (:class:`~semreg.online.mapper.LocalizationEvent`).
EVENT_KINDS = ("fallback", "correction")


def read_run_file(path: str | os.PathLike[str]) -> RunFile:
    """Read a run file, trusting nothing in it; :class:`FormatError` naming the file and the
    field for a missing, corrupt, foreign or other-version file, one of another label set,
    or contents that do not match the schema (:func:`check_run_meta`, trajectories (N, 3)
    finite float64 with N the step count)."""
    from semreg._io import load_npz_checked

    p = Path(path)
    if not p.is_file():
        raise FormatError(f"run file {p} does not exist")
    data = load_npz_checked(p)
    files = set(data)
    need = {"format_version", "kind", "labels", "config_json", "meta_json", "map_file"}
    if not need <= files:
        raise FormatError(f"{p} is not a semreg run file (missing {sorted(need - files)})")
    kind = _scalar_str(p, data, "kind")
    if kind != FILE_KIND:
        raise FormatError(f"{p} holds {kind!r}, not a semreg run file")
    fv = data["format_version"]
    if fv.shape != () or fv.dtype.kind not in "iu":
        raise FormatError(
            f"{p}: format_version must be an integer scalar, got {fv.dtype}{fv.shape}"
        )
    version = int(fv)
    if version != FORMAT_VERSION:
        raise FormatError(
            f"{p} has run-file format version {version}; this semreg reads version {FORMAT_VERSION}"
        )
    lab = data["labels"]
    if lab.ndim != 1 or lab.dtype.kind != "U":
        raise FormatError(f"{p}: labels must be a 1-D string array, got {lab.dtype}{lab.shape}")
    labels = tuple(str(s) for s in lab)
    if labels != LABELS:
        raise FormatError(f"{p} was written for labels {labels}, not {LABELS}")
    config_json = _scalar_str(p, data, "config_json")
    try:
        meta = json.loads(_scalar_str(p, data, "meta_json"))
    except json.JSONDecodeError as exc:
        raise FormatError(f"{p}: meta_json is not valid JSON: {exc}") from exc
    meta = check_run_meta(p, meta)
    mf = data["map_file"]
    if mf.ndim != 1 or mf.dtype != np.uint8:
        raise FormatError(f"{p}: map_file must be 1-D uint8, got {mf.dtype}{mf.shape}")
    trajectories: dict[str, NDArray[np.float64]] = {}
    n = meta["num_steps"]
    for name in sorted(files):
        if not name.startswith("traj_"):
            continue
        t = data[name]
        if t.ndim != 2 or t.shape[1] != 3 or t.dtype.kind != "f":
            raise FormatError(f"{p}: {name} must be (N, 3) float, got {t.dtype}{t.shape}")
        if not np.all(np.isfinite(t)):
            raise FormatError(f"{p}: {name} holds NaN or inf")
        rows_ok = t.shape[0] == n or (name == "traj_ground_truth" and t.shape[0] == 0)
        if not rows_ok:
            raise FormatError(f"{p}: {name} has {t.shape[0]} poses for {n} steps")
        trajectories[name[len("traj_") :]] = np.array(t, dtype=np.float64)
    for name in ("estimate", "dead_reckoning"):
        if n and name not in trajectories:
            raise FormatError(f"{p}: traj_{name} is missing for {n} steps")
    return RunFile(
        config_json=config_json,
        meta=meta,
        map_bytes=mf.tobytes(),
        trajectories=trajectories,
        labels=labels,
    )


def _scalar_str(p: Path, data: dict[str, NDArray[Any]], key: str) -> str:
    arr = data[key]
    if arr.shape != () or arr.dtype.kind != "U":
        raise FormatError(f"{p}: {key} must be a string scalar, got {arr.dtype}{arr.shape}")
    return str(arr)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    if not isinstance(v, int | float) or isinstance(v, bool):
        return False
    try:  # a huge JSON int overflows float: not a usable number either
        return math.isfinite(float(v))
    except OverflowError:
        return False


def check_run_meta(path: str | os.PathLike[str], meta: Any) -> dict[str, Any]:
    """Validate a run file's ``meta`` JSON and return it; :class:`FormatError` naming the
    field otherwise. ``num_steps`` int in [0, :data:`MAX_STEPS`]; ``events`` a list of
    ``{step: int in [0, num_steps), kind: one of EVENT_KINDS, detail: str, num_keyframes:
    int >= 0}``; ``timings`` ``{str: finite float >= 0}``; ``initial_pose`` 3 finite
    numbers."""
    p = Path(path)
    if not isinstance(meta, dict):
        raise FormatError(f"{p}: meta must be a JSON object, got {type(meta).__name__}")
    for key in ("num_steps", "events", "timings", "initial_pose"):
        if key not in meta:
            raise FormatError(f"{p}: meta.{key} is missing")
    n = meta["num_steps"]
    if not _is_int(n) or not 0 <= n <= MAX_STEPS:
        raise FormatError(f"{p}: meta.num_steps must be an int in [0, {MAX_STEPS}], got {n!r}")
    events = meta["events"]
    if not isinstance(events, list):
        raise FormatError(f"{p}: meta.events must be a list, got {type(events).__name__}")
    for i, e in enumerate(events):
        where = f"{p}: meta.events[{i}]"
        if not isinstance(e, dict) or set(e) != {"step", "kind", "detail", "num_keyframes"}:
            raise FormatError(f"{where} must hold step, kind, detail, num_keyframes: {e!r}")
        if not _is_int(e["step"]) or not 0 <= e["step"] < max(n, 1):
            raise FormatError(f"{where}.step must be an int in [0, {n}), got {e['step']!r}")
        if e["kind"] not in EVENT_KINDS:
            raise FormatError(f"{where}.kind must be one of {EVENT_KINDS}, got {e['kind']!r}")
        if not isinstance(e["detail"], str):
            raise FormatError(f"{where}.detail must be a string, got {e['detail']!r}")
        if not _is_int(e["num_keyframes"]) or not 0 <= e["num_keyframes"] <= n:
            raise FormatError(f"{where}.num_keyframes must be an int in [0, {n}]")
    timings = meta["timings"]
    if not isinstance(timings, dict) or not all(
        isinstance(k, str) and _is_num(v) and v >= 0 for k, v in timings.items()
    ):
        raise FormatError(f"{p}: meta.timings must map names to finite seconds >= 0")
    pose = meta["initial_pose"]
    if not isinstance(pose, list) or len(pose) != 3 or not all(_is_num(v) for v in pose):
        raise FormatError(f"{p}: meta.initial_pose must be 3 finite numbers, got {pose!r}")
    return meta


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
