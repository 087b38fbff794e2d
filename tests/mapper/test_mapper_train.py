"""Training: the loss falls, the mapper beats the projection on its own houses, runs resume,
refuse foreign folders, and two torchrun processes follow one process's loss curve."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mapper_helpers import tiny_config

from semreg.classify.model import RegionClassifier
from semreg.errors import MapperError
from semreg.mapper.checkpoint import load_mapper_checkpoint
from semreg.mapper.config import TrainConfig
from semreg.mapper.data import MapperDataset, class_weights
from semreg.mapper.evaluate import evaluate_network, evaluate_projection
from semreg.mapper.train import train_mapper


def test_training_lowers_the_loss_and_beats_projection(tiny_run: Any, tiny_dataset: Path) -> None:
    losses = [h["loss"] for h in tiny_run.history]
    assert len(losses) == 8 and losses[-1] < 0.8 * losses[0]
    net, meta = load_mapper_checkpoint(tiny_run.checkpoint)
    assert meta["history"] == tiny_run.history
    ds = MapperDataset(tiny_dataset, "train", image_size=64)
    ours = evaluate_network(net, ds)
    proj = evaluate_projection(RegionClassifier.from_pretrained(), ds, net.config)
    assert ours["pixel_acc"] > proj["pixel_acc"], (ours, proj)
    assert ours["occ_iou"] > proj["occ_iou"], (ours, proj)


def test_run_folder_rules_and_resume(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = tiny_config()
    tcfg = TrainConfig(epochs=2, batch_size=16, items_per_epoch=32)
    out = tmp_path / "run"
    full = train_mapper(tiny_dataset, out, cfg, tcfg, progress=False)
    with pytest.raises(MapperError, match="resume"):
        train_mapper(tiny_dataset, out, cfg, tcfg, progress=False)
    with pytest.raises(MapperError, match="another config"):
        train_mapper(tiny_dataset, out, cfg, TrainConfig(epochs=3), resume=True, progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("x")
    with pytest.raises(MapperError, match="not empty"):
        train_mapper(tiny_dataset, tmp_path / "other", cfg, tcfg, progress=False)
    # Killed during the second epoch's evaluation (after epoch 0 was saved), then resumed:
    # the result equals the uninterrupted run's, weights and history.
    import semreg.mapper.evaluate as ev

    calls = {"n": 0}
    real = ev.evaluate_network

    def dies_on_second(*args: Any, **kwargs: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("killed")
        return real(*args, **kwargs)

    part = tmp_path / "part"
    monkeypatch.setattr(ev, "evaluate_network", dies_on_second)
    with pytest.raises(KeyboardInterrupt):
        train_mapper(tiny_dataset, part, cfg, tcfg, progress=False)
    monkeypatch.setattr(ev, "evaluate_network", real)
    resumed = train_mapper(tiny_dataset, part, cfg, tcfg, resume=True, progress=False)
    assert resumed.history == full.history
    na, _ = load_mapper_checkpoint(full.checkpoint)
    nb, _ = load_mapper_checkpoint(resumed.checkpoint)
    for (k, va), (_, vb) in zip(na.state_dict().items(), nb.state_dict().items(), strict=True):
        assert torch_equal(va, vb), k


def test_same_seed_same_weights(tiny_dataset: Path, tmp_path: Path) -> None:
    cfg = tiny_config()
    tcfg = TrainConfig(epochs=1, batch_size=16, items_per_epoch=32, seed=3)
    a = train_mapper(tiny_dataset, tmp_path / "a", cfg, tcfg, progress=False)
    b = train_mapper(tiny_dataset, tmp_path / "b", cfg, tcfg, progress=False)
    assert a.history[0]["loss"] == b.history[0]["loss"]
    na, _ = load_mapper_checkpoint(a.checkpoint)
    nb, _ = load_mapper_checkpoint(b.checkpoint)
    for (ka, va), (_, vb) in zip(na.state_dict().items(), nb.state_dict().items(), strict=True):
        assert torch_equal(va, vb), ka


def torch_equal(a: Any, b: Any) -> bool:
    import torch

    return bool(torch.equal(a, b))


def test_class_weights_favour_rare_classes() -> None:
    w = class_weights(np.array([1000, 10, 0, 100]), power=0.5)
    assert w[1] > w[3] > w[0] and w[2] == 1.0
    counts = np.array([1000, 10, 100])
    ww = class_weights(counts, power=0.5)
    assert float((ww * counts).sum() / counts.sum()) == pytest.approx(1.0)
    with pytest.raises(MapperError):
        class_weights(np.array([[1, 2]]))


@pytest.mark.slow
def test_torchrun_two_processes_follow_one_process(tiny_dataset: Path, tmp_path: Path) -> None:
    args = [
        "mapper",
        "train",
        "--data",
        str(tiny_dataset),
        "--epochs",
        "3",
        "--batch-size",
        "16",
        "--items-per-epoch",
        "64",
        "--image-size",
        "64",
        "--no-progress",
        "--threads",
        "1",
    ]
    tiny = ["--trunk-widths", "8,8,16,16", "--topdown-widths", "4,8,8,16", "--lift-channels", "8"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    one = subprocess.run(
        [sys.executable, "-m", "semreg.cli", *args, *tiny, "--out", str(tmp_path / "one")],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert one.returncode == 0, one.stderr[-2000:]
    two = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            "-m",
            "semreg.cli",
            *args,
            *tiny,
            "--out",
            str(tmp_path / "two"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert two.returncode == 0, two.stderr[-2000:]
    h1 = json.loads((tmp_path / "one" / "history.json").read_text())
    h2 = json.loads((tmp_path / "two" / "history.json").read_text())
    l1 = np.array([h["loss"] for h in h1])
    l2 = np.array([h["loss"] for h in h2])
    assert len(l1) == len(l2) == 3
    assert l1[-1] < l1[0] and l2[-1] < l2[0]
    np.testing.assert_allclose(l2, l1, rtol=0.15)


def test_second_stage_starts_from_a_checkpoint(
    tiny_run: Any, tiny_dataset: Path, tmp_path: Path
) -> None:
    cfg = tiny_config()
    tcfg = TrainConfig(
        epochs=1, batch_size=8, items_per_epoch=8, lr=1e-9, init=str(tiny_run.checkpoint)
    )
    res = train_mapper(tiny_dataset, tmp_path / "stage2", cfg, tcfg, progress=False)
    start, _ = load_mapper_checkpoint(tiny_run.checkpoint)
    after, _ = load_mapper_checkpoint(res.checkpoint)
    # A vanishing learning rate: the second stage ends where the first did (BatchNorm
    # statistics move with the batches, weights do not).
    for (k, a), (_, b) in zip(start.named_parameters(), after.named_parameters(), strict=True):
        assert float((a - b).detach().abs().max()) < 1e-5, k
    with pytest.raises(MapperError, match="another config"):
        train_mapper(
            tiny_dataset,
            tmp_path / "other",
            tiny_config(lift_channels=4),
            tcfg,
            progress=False,
        )


def test_cli_errors_are_one_line(tmp_path: Path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "semreg.cli",
            "mapper",
            "train",
            "--data",
            str(tmp_path),
            "--out",
            str(tmp_path / "o"),
            "--ablation",
            "sideways",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "unknown ablation" in res.stderr
    assert not (tmp_path / "o").exists()
