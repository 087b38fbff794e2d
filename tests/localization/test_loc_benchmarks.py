"""The pose-graph benchmark runs in quick mode (timings are not asserted)."""

from __future__ import annotations

import importlib.util
import re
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


def test_long_episode_benchmark_short_run(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("semreg.sim")
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "localization_long.py"
    spec = importlib.util.spec_from_file_location("bench_localization_long", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--steps", "150", "--size", "64"]) == 0
    out = capsys.readouterr().out
    for preset in ("seed_noisy", "actuation_only"):
        assert f"[{preset}] graph step median per tenth" in out
        # the condensed batch check keeps the same closures as the full one
        assert re.search(
            rf"\[{preset}\] condense_batch: same closures active; largest position difference +yes",
            out,
        )
