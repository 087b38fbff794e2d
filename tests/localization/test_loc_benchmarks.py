"""The localisation benchmarks run in short modes (timings are not asserted; the checks
they make of their own results are)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path
from types import ModuleType

import pytest


def _benchmark(name: str) -> ModuleType:
    path = Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_pose_graph_benchmark_quick(capsys: pytest.CaptureFixture[str]) -> None:
    assert _benchmark("pose_graph").main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert "100 / 300" in out and "ratio step 1000 / step 100" in out


def test_long_episode_benchmark_short_run(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("semreg.sim")
    assert _benchmark("localization_long").main(["--steps", "150", "--size", "64"]) == 0
    out = capsys.readouterr().out
    for preset in ("seed_noisy", "actuation_only"):
        assert f"[{preset}] graph step median per tenth" in out
        # the condensed batch check keeps the same closures as the full one
        assert re.search(
            rf"\[{preset}\] condense_batch: same closures active; largest position difference +yes",
            out,
        )
