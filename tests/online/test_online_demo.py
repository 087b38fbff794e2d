"""The demo and the CLI: outputs written, folder refusal/overwrite, --help."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from online_helpers import TinyClassifier
from typer.testing import CliRunner

from evaluation.demo import DEMO_RUNS, run_demo
from semreg.errors import PipelineError
from semreg.online.cli import app
from semreg.online.run_dir import prepare_out_dir


def test_demo_writes_every_output_and_refuses_to_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    seen: list[tuple[str, int]] = []
    res = run_demo(
        out,
        steps=3,
        image_size=32,
        classifier=TinyClassifier(),
        progress=lambda run, d, t: seen.append((run, d)),
    )
    assert len(res.rows) == len(DEMO_RUNS)
    assert {r["run"] for r in res.rows} == {f"{n}_{loc}" for n, loc in DEMO_RUNS}
    for noise, loc in DEMO_RUNS:
        tag = f"{noise}_{loc}"
        for name in (
            f"region_{tag}.png",
            f"uncertainty_{tag}.png",
            f"trajectory_{tag}.png",
            f"{tag}.semreg",
            f"{tag}.json",
        ):
            assert (out / name).stat().st_size > 0, name
    for name in ("metrics.md", "metrics.json", "config.json", "run.json"):
        assert (out / name).is_file()
    assert "maskAcc" in (out / "metrics.md").read_text()
    rows = json.loads((out / "metrics.json").read_text())
    assert [r["run"] for r in rows] == [r["run"] for r in res.rows]
    cfg = json.loads((out / "config.json").read_text())
    assert len(cfg["runs"]) == len(DEMO_RUNS)
    assert ("seed_noisy_pose_graph", 3) in seen
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(PipelineError, match="overwrite"):
        run_demo(out, steps=2, image_size=32, classifier=TinyClassifier())
    assert sorted(p.name for p in out.iterdir()) == before  # nothing lost
    (out / "mine.txt").write_text("keep me")
    run_demo(
        out,
        steps=2,
        image_size=32,
        classifier=TinyClassifier(),
        overwrite=True,
        runs=(("none", "odometry"),),
    )
    assert (out / "mine.txt").read_text() == "keep me"  # only the run's own files replaced
    assert not (out / "seed_noisy_pose_graph.semreg").exists()


def test_prepare_out_dir_refuses_foreign_content(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("hi")
    with pytest.raises(PipelineError, match="other entries"):
        prepare_out_dir(tmp_path / "x")
    (tmp_path / "f").write_text("file")
    with pytest.raises(PipelineError, match="not a folder"):
        prepare_out_dir(tmp_path / "f", overwrite=True)
    assert prepare_out_dir(tmp_path / "new").is_dir()


def test_cli_help_documents_every_option() -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["map", "--help"])
    assert res.exit_code == 0
    for opt in (
        "--house-seed",
        "--fusion",
        "--noise",
        "--localization",
        "--steps",
        "--out",
        "--overwrite",
        "--image-size",
        "dirichlet",
        "pose_graph",
        "seed_noisy",
    ):
        assert opt in res.output, opt
    assert runner.invoke(app, ["demo", "--help"]).exit_code == 0


def test_cli_map_refuses_a_used_folder(tmp_path: Path) -> None:
    (tmp_path / "run.json").write_text("{}")
    res = CliRunner().invoke(
        app, ["map", "--house-seed", "3", "--steps", "2", "--out", str(tmp_path)]
    )
    assert res.exit_code != 0
    assert isinstance(res.exception, PipelineError)


def test_cli_map_runs_with_the_shipped_classifier(tmp_path: Path) -> None:
    from semreg.classify.model import shipped_checkpoint_path

    if not shipped_checkpoint_path("embedded").is_file():
        pytest.skip("the shipped embedded classifier checkpoint is not built yet")
    out = tmp_path / "m"
    res = CliRunner().invoke(
        app,
        [
            "map",
            "--house-seed",
            "1000003",
            "--steps",
            "3",
            "--image-size",
            "48",
            "--localization",
            "odometry",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    assert (out / "map.semreg").is_file() and "maskAcc" in res.output
