"""Shared fixtures of the mapper tests: a tiny simulator dataset and a mapper trained on it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from mapper_helpers import TRAIN_HOUSES, tiny_config

from semreg.mapper.config import TrainConfig


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three simulator houses × 40 explorer steps at 64² (train) and one house (val)."""
    from semreg.data.extract import build_split, make_extract_config

    root = tmp_path_factory.mktemp("mapper_data") / "ds"
    cfg = make_extract_config(image_size=64, steps_per_house=40)
    build_split(root, "train", len(TRAIN_HOUSES), TRAIN_HOUSES[0], cfg)
    build_split(root, "val", 1, 1060, cfg)
    return root


@pytest.fixture(scope="session")
def tiny_run(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A tiny mapper trained for a few epochs on :func:`tiny_dataset` (TrainResult)."""
    import torch

    from semreg.mapper.train import train_mapper

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("mapper_run") / "run"
    return train_mapper(
        tiny_dataset,
        out,
        tiny_config(),
        TrainConfig(epochs=8, batch_size=8, lr=1e-2),
        progress=False,
    )
