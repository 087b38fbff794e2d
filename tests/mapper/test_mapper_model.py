"""Every ablation builds and runs; gradients reach every trainable part; the classifier
freezes or trains as configured."""

from __future__ import annotations

import pytest
import torch
from mapper_helpers import TINY

from semreg.classify.model import RegionClassifier
from semreg.errors import MapperError
from semreg.mapper.config import ABLATIONS, MapperConfig, ablation_config
from semreg.mapper.data import MapperLoss
from semreg.mapper.model import RegionMapperNet


@pytest.fixture(scope="module")
def classifier() -> RegionClassifier:
    return RegionClassifier.from_pretrained()


def _batch(b: int = 2, s: int = 64, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "rgb": torch.rand(b, 3, s, s, generator=g),
        "depth": 0.5 + 4.0 * torch.rand(b, 1, s, s, generator=g),
        "visible": (torch.rand(b, 101, 101, generator=g) > 0.5).float(),
        "occupancy": (torch.rand(b, 101, 101, generator=g) > 0.8).float(),
        "region": torch.randint(-1, 14, (b, 101, 101), generator=g),
    }


@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_every_ablation_builds_runs_and_trains_every_part(
    name: str, classifier: RegionClassifier
) -> None:
    cfg = ablation_config(name, **TINY)
    net = RegionMapperNet(cfg, classifier).train()
    batch = _batch()
    geo, reg = net(batch["rgb"], batch["depth"])
    assert geo.shape == (2, 2, 101, 101) and reg.shape == (2, 14, 101, 101)
    assert torch.isfinite(geo).all() and torch.isfinite(reg).all()
    loss, parts = MapperLoss()(geo, reg, batch)
    loss.backward()
    assert set(parts) == {"explored", "occupancy", "region"}
    trainable = {n: p for n, p in net.named_parameters() if p.requires_grad}
    missing = [n for n, p in trainable.items() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing, f"{name}: no gradient reaches {missing}"
    clf = {n: p for n, p in net.named_parameters() if n.startswith("classifier.")}
    trunk = [p for n, p in clf.items() if ".stage" in n or ".stem" in n]
    if cfg.injects and cfg.classifier.value == "finetune":
        assert trunk and all(p.requires_grad for p in trunk)
        assert not any(p.requires_grad for n, p in clf.items() if "tproj" in n)
    else:
        assert all(not p.requires_grad for p in clf.values())
    if not cfg.uses_rgb:
        assert net.trunk is None and net.classifier is None
    if not cfg.uses_depth:
        assert net.depth_enc is None


def test_frozen_classifier_stays_in_eval_mode(classifier: RegionClassifier) -> None:
    net = RegionMapperNet(ablation_config("spatial", **TINY), classifier).train()
    assert net.training and net.classifier is not None and not net.classifier.training
    assert net.trunk is not None and net.trunk.training


def test_depth_changes_the_region_output(classifier: RegionClassifier) -> None:
    # The RGB features are lifted through depth: moving the wall moves the evidence.
    net = RegionMapperNet(ablation_config("spatial", **TINY), classifier).eval()
    b = _batch(1)
    with torch.no_grad():
        _, near = net(b["rgb"], torch.full_like(b["depth"], 1.5))
        _, far = net(b["rgb"], torch.full_like(b["depth"], 4.0))
    assert not torch.allclose(near, far)


def test_injection_needs_a_classifier_and_configs_validate() -> None:
    with pytest.raises(MapperError, match="classifier"):
        RegionMapperNet(MapperConfig.build(**TINY))
    with pytest.raises(MapperError, match="map_size"):
        MapperConfig.build(map_size=100)
    with pytest.raises(MapperError, match="unknown"):
        MapperConfig.build(features="sideways")
    with pytest.raises(MapperError, match="unknown ablation"):
        ablation_config("rgb-d-x")
    # Depth-only needs no classifier at all.
    net = RegionMapperNet(ablation_config("depth_only", **TINY))
    assert net.classifier is None


def test_forward_rejects_wrong_shapes(classifier: RegionClassifier) -> None:
    net = RegionMapperNet(ablation_config("spatial", **TINY), classifier).eval()
    with pytest.raises(MapperError, match="rgb"):
        net(torch.rand(1, 3, 32, 32), torch.rand(1, 1, 32, 32))
    with pytest.raises(MapperError, match="depth"):
        net(torch.rand(1, 3, 64, 64), torch.rand(1, 1, 32, 32))
