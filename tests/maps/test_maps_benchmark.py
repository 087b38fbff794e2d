"""The fusion benchmark runs in quick mode (numbers are not asserted: speed is not tested)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def _load(name: str) -> Any:
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[f"bench_{name}"] = module  # dataclasses look their module up here
    try:
        spec.loader.exec_module(module)
    finally:
        sys.modules.pop(f"bench_{name}", None)
    return module


def test_fusion_benchmark_quick_runs(capsys) -> None:
    rows = _load("fusion").main(["--quick", "--steps", "6"])
    fusions = ["moving_average", "bayesian", "dirichlet"]
    assert sorted({r.fusion for r in rows}) == sorted(fusions)
    backends = {r.backend for r in rows}
    assert "numpy" in backends and backends <= {"numpy", "numba"}
    assert len(rows) == len(fusions) * len(backends)
    assert all(r.ms_per_step > 0 and r.speedup_vs_full_map > 0 for r in rows)
    assert "x memcpy" in capsys.readouterr().out


def test_memory_benchmark_quick_runs(capsys) -> None:
    out = _load("map_memory").main(["--quick"])
    ex, drive, ref = out["exploration"], out["drive"], out["refusion"]
    # the tiled map holds less than the dense one it replaces, and grows with the path
    assert 0 < ex["map_mib"] < ex["dense_map_mib"]
    assert 0 < ex["keyframes_mib"] < ex["dense_keyframes_mib"]
    assert drive["mib_per_100m"] > 0 and drive["tiles"] > 0
    assert ref["all_moved_s"] > 0 and ref["keyframes"] == 30
    # the tile counts of other sides come from the written cells; for the map's own side
    # that count is the map's real allocation
    own = str(ex["tile_size"])
    assert ex["by_tile_side"][own]["tiles"] == ex["tiles"]
    assert drive["by_tile_side"][own]["tiles"] == drive["tiles"]
    assert "MiB per 100 m" in capsys.readouterr().out
