"""The ``dataset`` sub-app (stats on a grid-world dataset; build argument errors)."""

from __future__ import annotations

from pathlib import Path

import pytest
from data_fixtures import GridWorldSource
from typer.testing import CliRunner

from semreg.data.cli import app
from semreg.data.extract import build_split, make_extract_config
from semreg.errors import DataError


def test_stats_prints_counts_and_writes_grid(tmp_path: Path) -> None:
    cfg = make_extract_config(image_size=32, steps_per_house=30)
    build_split(tmp_path, "train", 2, 0, cfg, source=GridWorldSource())
    grid = tmp_path / "g.png"
    res = CliRunner().invoke(app, ["stats", str(tmp_path), "--grid", str(grid)])
    assert res.exit_code == 0, res.output
    assert "train-val" in res.output and "total" in res.output
    assert grid.stat().st_size > 0


def test_build_refuses_unknown_split(tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app, ["build", "--houses", "1", "--split", "test", "--out", str(tmp_path / "d")]
    )
    assert isinstance(res.exception, DataError)
    assert not (tmp_path / "d").exists()


def test_stats_on_missing_dataset_raises(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["stats", str(tmp_path)])
    with pytest.raises(DataError):
        raise res.exception  # type: ignore[misc]


def test_build_with_the_simulator_then_resume(tmp_path: Path) -> None:
    out = tmp_path / "d"
    args = ["build", "--houses", "1", "--out", str(out), "--steps-per-house", "10"]
    args += ["--image-size", "32", "--seed-start", "4"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "built 1 houses" in res.output
    res = CliRunner().invoke(app, args)  # same command again: everything is skipped
    assert res.exit_code == 0 and "skipped 1 already built" in res.output
    res = CliRunner().invoke(app, ["verify", str(out)])
    assert res.exit_code == 0 and "verified" in res.output
