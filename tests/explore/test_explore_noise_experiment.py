"""The exploration-noise experiment: a tiny diagnosis runs and resumes, the table averages
only houses that finished every setting."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evaluation.experiments.explore_noise import diagnose, summarize_diagnosis, summarize_measure
from semreg.errors import ConfigError


def test_diagnosis_runs_resumes_and_summarises(tmp_path: Path) -> None:
    kw = {"noises": ("none", "actuation_only"), "steps": 6, "image_size": 32, "checkpoints": (3, 6)}
    rows = diagnose(tmp_path, [3], **kw)  # type: ignore[arg-type]
    assert len(rows) == 2 and len(list(tmp_path.glob("*.json"))) == 2
    for r in rows:
        assert 0.0 < r["coverage"]["3"] <= r["coverage"]["6"] <= 1.0  # seen cells only grow
        assert r["stats"]["forward"] + r["stats"]["turns"] == r["steps_run"] == 6
    saved = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.json")}
    again = diagnose(tmp_path, [3], **kw)  # type: ignore[arg-type]
    assert again == rows  # read back, not re-run
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.json")} == saved
    summary = summarize_diagnosis(rows)
    assert [s["noise"] for s in summary] == ["none", "actuation_only"]
    with pytest.raises(ConfigError):
        diagnose(tmp_path, [3], steps=2, pose_source="truth")


def _row(house: int, noise: str, loc: str, cov: float) -> dict[str, object]:
    return {
        "house_seed": house,
        "noise": noise,
        "localization": loc,
        "coverage": cov,
        "maskAcc": 0.5,
        "ovrAcc": cov / 2,
        "ate": 0.1,
    }


def test_measure_summary_uses_only_complete_houses_and_ratios_to_clean() -> None:
    rows = [
        _row(1, "none", "pose_graph", 0.8),
        _row(1, "seed_noisy", "pose_graph", 0.6),
        _row(2, "none", "pose_graph", 0.4),
        _row(2, "seed_noisy", "pose_graph", 0.4),
        _row(3, "none", "pose_graph", 0.1),  # house 3 never finished its noisy row
    ]
    out = summarize_measure(rows)
    assert [(r["noise"], r["houses"]) for r in out] == [("none", 2), ("seed_noisy", 2)]
    assert out[0]["coverage"] == pytest.approx(0.6)
    assert out[1]["coverage/clean"] == pytest.approx(0.5 / 0.6)
    assert out[1]["ovrAcc/clean"] == pytest.approx(0.5 / 0.6)
    assert json.dumps(out)  # JSON-ready
