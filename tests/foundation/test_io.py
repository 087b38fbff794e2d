"""Atomic writes leave either the old file or the new one, never a partial file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semreg._io import atomic_path, atomic_savez, atomic_write_json


def test_atomic_write_replaces(tmp_path: Path) -> None:
    p = tmp_path / "sub" / "a.json"
    atomic_write_json(p, {"format_version": 1})
    atomic_write_json(p, {"format_version": 2})
    assert '"format_version": 2' in p.read_text()
    assert [x.name for x in p.parent.iterdir()] == ["a.json"]


def test_atomic_failure_keeps_old(tmp_path: Path) -> None:
    p = tmp_path / "m.npz"
    atomic_savez(p, x=np.arange(3))
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_bytes(b"partial")
        raise RuntimeError("crash mid-write")
    np.testing.assert_array_equal(np.load(p)["x"], np.arange(3))
    assert [x.name for x in tmp_path.iterdir()] == ["m.npz"]
