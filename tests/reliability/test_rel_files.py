"""Loaders never trust a file: mutated map and run files give FormatError or a correct load,
never another exception or a large allocation; interrupted saves keep the previous file."""

from __future__ import annotations

import io
import json
import tracemalloc
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reliability_helpers import STREAM, TinyClassifier, build_mapper

import semreg._io
from semreg.errors import FormatError
from semreg.maps import GlobalRegionMap
from semreg.online import OnlineRegionMapper

#: Peak Python/numpy allocation a load of these small files may make (bytes).
MAX_LOAD_BYTES = 64 * 1024**2

_SETTINGS = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """The bytes of a small run file and of its map file (pose graph, keyframes kept)."""
    d = tmp_path_factory.mktemp("saved")
    m = build_mapper("pose_graph")
    for obs in STREAM[:3]:
        m.step(obs)
    m.save(d / "run.semreg")
    m.global_map.save(d / "map.npz")
    return {"run": (d / "run.semreg").read_bytes(), "map": (d / "map.npz").read_bytes()}


def _load(kind: str, path: Path) -> Any:
    if kind == "map":
        return GlobalRegionMap.load(path)
    return OnlineRegionMapper.load(path, classifier=TinyClassifier())


def _outcome(kind: str, path: Path) -> str:
    """Load under tracemalloc: 'ok' or 'format'; any other exception fails the test."""
    tracemalloc.start()
    try:
        _load(kind, path)
        result = "ok"
    except FormatError:
        result = "format"
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < MAX_LOAD_BYTES, f"load allocated {peak} bytes"
    return result


def _entries(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _pack(arrays: dict[str, Any]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


# ------------------------------------------------------------------------------ byte level
@_SETTINGS
@given(
    kind=st.sampled_from(["map", "run"]),
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=8),
)
def test_truncated_or_flipped_files_are_format_errors(
    saved: dict[str, bytes], tmp_path: Path, kind: str, cut: float, flips: list[Any]
) -> None:
    data = bytearray(saved[kind])
    for pos, mask in flips:
        data[int(pos * (len(data) - 1))] ^= mask
    data = data[: max(1, int(cut * len(data)))] if cut < 1.0 else data
    path = tmp_path / f"mutated.{kind}"
    path.write_bytes(bytes(data))
    # a flip inside compressed data fails the CRC; one in a zip's slack may load correctly
    assert _outcome(kind, path) in ("ok", "format")


# ------------------------------------------------------------------------------ structured
_JUNK = st.sampled_from(
    [None, "many", -1, 0, 10**7, 10**30, 1.0e308, -1.0e308, [], {}, True, [1, 2], {"a": 1}]
)


@_SETTINGS
@given(field=st.sampled_from([
    "size", "resolution", "center", "anchor", "tile_size", "labels", "num_classes",
    "ego_size", "explored_threshold", "fusion", "occupancy", "keep_keyframes",
    "num_integrated", "format",
]), value=_JUNK, drop=st.booleans())  # fmt: skip
def test_map_meta_retyped_or_dropped(
    saved: dict[str, bytes], tmp_path: Path, field: str, value: Any, drop: bool
) -> None:
    arrays = _entries(saved["map"])
    meta = json.loads(str(arrays["meta"]))
    if drop:
        meta.pop(field, None)
    else:
        meta[field] = value
    arrays["meta"] = np.array(json.dumps(meta))
    path = tmp_path / "meta.npz"
    path.write_bytes(_pack(arrays))
    assert _outcome("map", path) in ("ok", "format")


@_SETTINGS
@given(field=st.sampled_from(["num_steps", "events", "timings", "initial_pose"]),
       value=_JUNK, drop=st.booleans())  # fmt: skip
def test_run_meta_retyped_or_dropped(
    saved: dict[str, bytes], tmp_path: Path, field: str, value: Any, drop: bool
) -> None:
    arrays = _entries(saved["run"])
    meta = json.loads(str(arrays["meta_json"]))
    if drop:
        meta.pop(field, None)
    else:
        meta[field] = value
    arrays["meta_json"] = np.array(json.dumps(meta))
    path = tmp_path / "meta.semreg"
    path.write_bytes(_pack(arrays))
    assert _outcome("run", path) == "format" or (not drop and meta[field] == value)


_ARRAY_JUNK = st.sampled_from([
    np.zeros((6, 2)), np.full((3, 3), np.nan), np.zeros((0,)), np.array("text"),
    np.zeros((2, 3), np.int64), np.zeros((5, 3)), np.zeros((3, 3, 3)), np.array(7),
    np.zeros(10, np.uint8), np.zeros((2, 2), np.float32),
])  # fmt: skip


@_SETTINGS
@given(kind=st.sampled_from(["map", "run"]), which=st.integers(0, 100), value=_ARRAY_JUNK)
def test_arrays_reshaped_or_retyped(
    saved: dict[str, bytes], tmp_path: Path, kind: str, which: int, value: np.ndarray
) -> None:
    arrays = _entries(saved[kind])
    name = sorted(arrays)[which % len(arrays)]
    arrays[name] = value
    path = tmp_path / f"arrays.{kind}"
    path.write_bytes(_pack(arrays))
    assert _outcome(kind, path) in ("ok", "format")


def _with_header(data: bytes, name: str, shape: tuple[int, ...]) -> bytes:
    """``data`` with entry ``name``'s .npy header declaring ``shape`` (same dtype)."""
    src = zipfile.ZipFile(io.BytesIO(data))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            raw = src.read(info)
            if info.filename == f"{name}.npy":
                arr = np.load(io.BytesIO(raw))
                head = io.BytesIO()
                np.lib.format.write_array_header_1_0(
                    head, {"descr": arr.dtype.str, "fortran_order": False, "shape": shape}
                )
                raw = head.getvalue() + arr.tobytes()
            dst.writestr(info.filename, raw)
    return out.getvalue()


@pytest.mark.parametrize("kind, entry", [("map", "tiles__keys"), ("run", "traj_estimate")])
def test_header_declaring_petabytes_is_refused_before_allocation(
    saved: dict[str, bytes], tmp_path: Path, kind: str, entry: str
) -> None:
    path = tmp_path / f"huge.{kind}"
    path.write_bytes(_with_header(saved[kind], entry, (10**7, 10**7, 3)))
    assert _outcome(kind, path) == "format"


# ------------------------------------------------------------------------------ faults
class _FaultyFile(io.FileIO):
    """A file whose ``fail_at``-th write raises OSError (a full disk, a killed process)."""

    writes = 0
    fail_at = -1

    def write(self, b: Any) -> int:
        type(self).writes += 1
        if type(self).writes == type(self).fail_at:
            raise OSError("injected write fault")
        return super().write(b)


def _count_writes(save: Any, path: Path, monkeypatch: pytest.MonkeyPatch) -> int:
    _FaultyFile.writes, _FaultyFile.fail_at = 0, -1
    monkeypatch.setattr(
        semreg._io, "open", lambda p, mode="rb": _FaultyFile(p, mode), raising=False
    )
    save(path)
    return _FaultyFile.writes


@pytest.mark.parametrize("kind", ["map", "run"])
def test_save_interrupted_at_each_write_keeps_the_previous_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, kind: str
) -> None:
    m = build_mapper("odometry")
    m.step(STREAM[0])
    path = tmp_path / f"out.{kind}"
    save = m.global_map.save if kind == "map" else m.save
    save(path)
    previous = path.read_bytes()
    m.step(STREAM[1])
    total = _count_writes(save, tmp_path / "count.bin", monkeypatch)
    assert total > 1
    for k in range(1, total + 1):
        _FaultyFile.writes, _FaultyFile.fail_at = 0, k
        with pytest.raises(OSError, match="injected"):
            save(path)
        assert path.read_bytes() == previous, f"write {k} of {total} damaged the file"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["count.bin", path.name])
