"""The pose-graph benchmark runs in quick mode (timings are not asserted)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


def test_pose_graph_benchmark_quick(capsys: pytest.CaptureFixture[str]) -> None:
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "pose_graph.py"
    spec = importlib.util.spec_from_file_location("bench_pose_graph", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert "100 / 300" in out and "ratio step 1000 / step 100" in out
