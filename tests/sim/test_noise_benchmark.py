"""The noise benchmark's quick mode runs and reports every model with a ratio."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_noise_benchmark_quick(capsys: pytest.CaptureFixture[str]) -> None:
    spec = importlib.util.spec_from_file_location("bench_noise", ROOT / "benchmarks/noise.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_noise"] = mod
    spec.loader.exec_module(mod)
    rows = mod.main(["--quick"])
    names = [r[0] for r in rows]
    for needle in ("ILQR", "proportional", "movebase", "pose sensor", "Redwood", "Gaussian RGB"):
        assert any(needle in n for n in names), needle
    for size in ("128x128", "224x224"):
        assert sum(size in n for n in names) == 5  # the render reference + four image models
    assert all(r[1] > 0 and r[2].endswith(("x", "render", "sample")) for r in rows)
    assert "us/call" in capsys.readouterr().out
