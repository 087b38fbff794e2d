"""``semreg classify`` sub-app on a tiny dataset folder in semreg.data's format: train
(with resume), eval (Table II layout, confusion PNG), compare."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from semreg.classify import RegionClassifier
from semreg.classify.cli import app
from semreg.classify.views import load_split_views, synthetic_views
from semreg.data import Manifest, SplitInfo
from semreg.data.manifest import add_shard, save_manifest
from semreg.data.shards import write_shard

S, L = 32, 3
VERSIONS = {"appearance_version": "test-7", "sim_version": "1"}


def _write_split(root: Path, split: str, seeds: list[int], per_house: int) -> SplitInfo:
    info = SplitInfo(seed_ranges=[(min(seeds), max(seeds) + 1)])
    for seed in seeds:
        v = synthetic_views(per_house, size=S, num_classes=4, seed=seed)
        n = len(v)
        arrays = {
            "rgb": v.images.numpy(),
            "depth": np.ones((n, S, S), np.float32),
            "pose": np.zeros((n, 3), np.float64),
            "step": np.arange(n, dtype=np.int32),
            "label": v.labels.numpy().astype(np.int8),
            "ego_occupancy": np.zeros((n, L, L), bool),
            "ego_visible": np.ones((n, L, L), bool),
            "ego_region": np.zeros((n, L, L), np.int8),
        }
        meta = write_shard(root / split, seed, arrays, {"versions": dict(VERSIONS)}, S, L)
        add_shard(info, seed, meta)
    return info


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ds")
    splits = {
        "train": _write_split(root, "train", [0, 1, 2, 3], 60),
        "val": _write_split(root, "val", [1000, 1001], 40),
    }
    man = Manifest(
        config={"image_size": S, "map_size": L},
        versions=dict(VERSIONS),
        splits=splits,
    )
    save_manifest(root, man)
    return root


def test_load_split_views_excludes_train_val(dataset: Path) -> None:
    train, versions = load_split_views(dataset, "train", S)
    tv, _ = load_split_views(dataset, "train-val", S)
    val, _ = load_split_views(dataset, "val", S)
    assert len(train) + len(tv) == 240 and len(tv) > 0 and len(val) == 80
    assert versions["appearance_version"] == "test-7"
    assert set(val.houses.tolist()) == {1000, 1001}
    sub, _ = load_split_views(dataset, "train", S, max_items=50, seed=3)
    assert len(sub) == 50


def test_train_eval_compare(dataset: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "run"
    args = [
        "train",
        "--data",
        str(dataset),
        "--out",
        str(out),
        "--epochs",
        "2",
        "--input-size",
        "32",
        "--batch-size",
        "32",
        "--text-source",
        "table",
        "--no-progress",
        "--pretrain-epochs",
        "1",
    ]
    res = runner.invoke(app, [*args, "--export", str(tmp_path / "exported.pt")])
    assert res.exit_code == 0, res.output
    assert (out / "classifier.pt").is_file() and (out / "config.json").is_file()
    exported = RegionClassifier.load(tmp_path / "exported.pt")
    assert exported.appearance_version == "test-7" and exported.meta["variant"] == "mscl/all"
    res = runner.invoke(
        app,
        [
            "calibrate",
            "--ckpt",
            str(tmp_path / "exported.pt"),
            "--data",
            str(dataset),
            "--split",
            "val",
        ],
    )
    assert res.exit_code == 0, res.output
    cal = RegionClassifier.load(tmp_path / "exported.pt").meta["calibration"]
    assert cal["nll_after"] <= cal["nll_before"] + 1e-9 and cal["n"] == 80
    hist = json.loads((out / "history.json").read_text())["history"]
    assert [h["stage"] for h in hist] == ["pretrain", "finetune", "finetune"]
    # the same command again must not overwrite; with --resume it is a no-op continuation
    again = runner.invoke(app, args)
    assert again.exit_code != 0
    assert runner.invoke(app, [*args, "--resume"]).exit_code == 0

    ev = tmp_path / "eval"
    res = runner.invoke(
        app,
        [
            "eval",
            "--data",
            str(dataset),
            "--ckpt",
            str(out / "pretrain.pt"),
            "--ckpt",
            str(out / "classifier.pt"),
            "--name",
            "zero-shot",
            "--name",
            "MSCL (all)",
            "--out",
            str(ev),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "| zero-shot |" in res.output and "| MSCL (all) |" in res.output
    metrics = json.loads((ev / "metrics.json").read_text())
    assert len(metrics["checkpoints"]) == 2 and (ev / "confusion_1.png").stat().st_size > 1000
    row = metrics["checkpoints"][1]["val"]
    assert 0.0 <= row["accuracy"] <= 1.0 and np.asarray(row["confusion"]).sum() == 80

    cmp = tmp_path / "cmp"
    res = runner.invoke(
        app,
        [
            "compare",
            "--data",
            str(dataset),
            "--out",
            str(cmp),
            "--seeds",
            "0,1",
            "--pretrain-epochs",
            "1",
            "--epochs",
            "2",
            "--input-size",
            "32",
            "--no-progress",
        ],
    )
    # the default embedded widths at 32² are fine; the table has the five rows
    assert res.exit_code == 0, res.output
    for row_name in ("zero-shot", "InfoNCE (v.proj)", "MSCL (v.proj)", "| InfoNCE |", "| MSCL |"):
        assert row_name in res.output
    results = json.loads((cmp / "results.json").read_text())
    assert all(len(r["val"]) == 2 for r in results["results"].values())
