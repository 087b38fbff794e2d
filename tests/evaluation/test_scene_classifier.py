"""The image-only scene classifier: trained without text, deterministic, cached."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from evaluation.scene_classifier import SceneClassifier, SceneTrainConfig, load_or_train

TINY = SceneTrainConfig(houses=3, per_house=4, image_size=48, iterations=30)


def test_head_is_deterministic_cached_and_ignores_text(tmp_path: Path) -> None:
    from semreg.classify.model import RegionClassifier

    tower = RegionClassifier.from_pretrained()
    cache = tmp_path / "scene.npz"
    a = load_or_train(tower, cache, TINY)
    b = load_or_train(tower, None, TINY)  # trained again in memory
    np.testing.assert_array_equal(a.weight, b.weight)
    c = load_or_train(tower, cache, TINY)  # read back from the cache
    np.testing.assert_array_equal(a.weight, c.weight)
    rgb = np.random.default_rng(0).integers(0, 255, (48, 48, 3), dtype=np.uint8)
    p = a.predict_proba(rgb)
    assert p.shape == (14,) and abs(float(p.sum()) - 1.0) < 1e-5
    # No text enters the prediction: scrambling the label prompts changes nothing.
    with torch.no_grad():
        tower.text_raw.copy_(torch.randn_like(tower.text_raw))
    np.testing.assert_array_equal(a.predict_proba(rgb), p)
    # A cache of other settings is retrained, not trusted.
    other = SceneTrainConfig(houses=3, per_house=4, image_size=48, iterations=31)
    assert not np.array_equal(load_or_train(tower, cache, other).weight, a.weight)
    assert isinstance(SceneClassifier.load(cache, tower)[0], SceneClassifier)
