"""The fusion benchmark runs in quick mode (numbers are not asserted: speed is not tested)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "fusion.py"


def test_fusion_benchmark_quick_runs(capsys) -> None:
    spec = importlib.util.spec_from_file_location("bench_fusion", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_fusion"] = module  # dataclasses look their module up here
    try:
        spec.loader.exec_module(module)
    finally:
        sys.modules.pop("bench_fusion", None)
    rows = module.main(["--quick", "--steps", "6"])
    fusions = ["moving_average", "bayesian", "dirichlet"]
    assert sorted({r.fusion for r in rows}) == sorted(fusions)
    backends = {r.backend for r in rows}
    assert "numpy" in backends and backends <= {"numpy", "numba"}
    assert len(rows) == len(fusions) * len(backends)
    assert all(r.ms_per_step > 0 and r.speedup_vs_full_map > 0 for r in rows)
    assert "x memcpy" in capsys.readouterr().out
