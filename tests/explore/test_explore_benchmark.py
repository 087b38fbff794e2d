"""The coverage benchmark runs (tiny configuration) and reports both agents."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


def test_benchmark_quick_runs(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("semreg.sim")
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "explore.py"
    spec = importlib.util.spec_from_file_location("bench_explore", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    means = mod.main(["--quick", "--houses", "1", "--image-size", "48"])
    out = capsys.readouterr().out
    assert "explorer" in out and "random" in out
    for agent in ("explorer", "random"):
        assert all(0.0 <= v <= 1.0 for v in means[agent].values())
