"""The open_clip adapter: import-guarded; its shapes and checkpoint logic are tested with
tiny randomly initialised open_clip models (ViT and RN) where open_clip imports, skipped
otherwise. open_clip needs a torchvision matching torch, which the project's CPU torch
2.13.0 has not here; these tests were run in a side venv with torch 2.14.1 + torchvision
0.29.1 + open_clip 4.3.0 (docs/results/classify.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semreg.classify import RegionClassifier
from semreg.classify.openclip_backend import openclip_available
from semreg.errors import ClassifierError

TINY = {
    "embed_dim": 16,
    "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "patch_size": 8, "head_width": 16},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
}


def test_missing_open_clip_is_a_typed_error() -> None:
    if openclip_available():
        pytest.skip("open_clip is installed here")
    with pytest.raises(ClassifierError):
        RegionClassifier.build(backbone="openclip")


@pytest.mark.skipif(not openclip_available(), reason="open_clip does not import here")
def test_tiny_open_clip_shapes_and_round_trip(tmp_path: Path) -> None:
    cfg = {"model_name": "ViT-B-32", "pretrained": None, "model_kwargs": TINY}
    clf = RegionClassifier.build(backbone="openclip", backbone_config=cfg)
    assert clf.input_size == 32 and clf.text_source == "openclip"
    x = np.random.default_rng(0).integers(0, 256, (2, 40, 40, 3), dtype=np.uint8)
    p = clf.predict_proba(x)
    np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-5)
    f = clf.features(x, levels=("spatial", "embedding"))
    assert f["spatial"].shape == (2, 32, 4, 4) and f["embedding"].shape == (2, 16)
    back = RegionClassifier.load(clf.save(tmp_path / "oc.pt"))
    np.testing.assert_allclose(back.predict_proba(x), p, atol=1e-6)
    with pytest.raises(ClassifierError):
        RegionClassifier.load(tmp_path / "oc.pt", expect_backbone="embedded")


TINY_RN = {
    "embed_dim": 16,
    "vision_cfg": {"image_size": 64, "layers": [1, 1, 1, 1], "width": 8, "head_width": 16},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
}


@pytest.mark.skipif(not openclip_available(), reason="open_clip does not import here")
def test_tiny_open_clip_resnet_takes_its_attention_pool_projection(tmp_path: Path) -> None:
    cfg = {"model_name": "RN50", "pretrained": None, "model_kwargs": TINY_RN}
    clf = RegionClassifier.build(backbone="openclip", backbone_config=cfg)
    assert clf.input_size == 64
    x = np.random.default_rng(1).integers(0, 256, (2, 70, 70, 3), dtype=np.uint8)
    p = clf.predict_proba(x)
    assert p.shape == (2, 14)
    np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-5)
    f = clf.features(x, levels=("spatial", "embedding"))
    # layer4 of a width-8 ModifiedResNet: 8 * 32 channels at S / 32
    assert f["spatial"].shape == (2, 256, 2, 2) and f["embedding"].shape == (2, 16)
    groups = clf.bb.parameter_groups()
    trunk = {id(q) for q in groups["trunk"]}
    assert groups["vproj"] and not trunk & {id(q) for q in groups["vproj"]}
    back = RegionClassifier.load(clf.save(tmp_path / "rn.pt"))
    np.testing.assert_allclose(back.predict_proba(x), p, atol=1e-6)
