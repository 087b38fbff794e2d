"""The shipped mapper: loads, matches the simulator, and is what the pipeline runs by default."""

from __future__ import annotations

import numpy as np

from semreg.classify import RegionClassifier
from semreg.mapper.checkpoint import load_mapper_checkpoint
from semreg.mapper.neural import NeuralMapper, SharedTowerClassifier, shipped_mapper_path
from semreg.online import OnlineRegionMapper
from semreg.online.config import DEFAULT_EGO_KIND, EgoMapperKind, OnlineConfig


def test_shipped_mapper_is_current_and_small() -> None:
    path = shipped_mapper_path()
    assert path.stat().st_size <= 12 * 1024 * 1024
    # Raises FormatError when the simulator's appearance moved on without a retrained mapper.
    net, meta = load_mapper_checkpoint(path)
    assert net.config.map_size == 101 and net.config.image_size == 128
    assert meta["history"] and meta["run"]["train"]["init"]


def test_the_neural_mapper_is_the_online_default() -> None:
    assert DEFAULT_EGO_KIND is EgoMapperKind.NEURAL
    assert OnlineConfig().ego.kind is EgoMapperKind.NEURAL
    m = OnlineRegionMapper.from_pretrained(localization="ground_truth", image_size=(96, 96))
    assert isinstance(m.ego_mapper, NeuralMapper)
    rng = np.random.default_rng(0)
    ego = m.ego_mapper(
        rng.integers(0, 256, (96, 96, 3), dtype=np.uint8),
        np.full((96, 96, 1), 2.0, np.float32),
        np.full(14, 1 / 14, np.float32),
    )
    assert ego.shape == (16, 101, 101) and (ego[1] > 0).any()


def test_the_pipeline_runs_the_shipped_tower_once_per_step() -> None:
    # The shipped mapper's tower is the shipped classifier, so it serves the classify stage;
    # a caller's own classifier is kept.
    m = OnlineRegionMapper.from_pretrained(localization="ground_truth", image_size=(96, 96))
    assert isinstance(m.classifier, SharedTowerClassifier) and m.classifier.mapper is m.ego_mapper
    own = RegionClassifier.from_pretrained()
    m2 = OnlineRegionMapper.from_pretrained(
        localization="ground_truth", image_size=(96, 96), classifier=own
    )
    assert m2.classifier is own
    rgb = np.random.default_rng(1).integers(0, 256, (96, 96, 3), dtype=np.uint8)
    shared, alone = m.classifier.predict_proba(rgb), own.predict_proba(rgb)
    assert int(shared.argmax()) == int(alone.argmax())
    np.testing.assert_allclose(shared, alone, atol=2e-3)
