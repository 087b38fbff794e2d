"""The online benchmark script runs (tiny), prints its table and returns consistent rows."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


def test_benchmark_quick_runs(capsys: pytest.CaptureFixture[str]) -> None:
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "online.py"
    spec = importlib.util.spec_from_file_location("bench_online", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--quick", "--steps", "4"])
    printed = capsys.readouterr().out
    assert "steps/s" in printed and "pose_graph" in printed
    for row in out["rows"]:
        assert row["steps"] == 4
        assert sum(row["share"].values()) == pytest.approx(1.0)
