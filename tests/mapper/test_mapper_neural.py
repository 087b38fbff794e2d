"""NeuralMapper: the ego-map invariants, bad input and checkpoints."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from mapper_helpers import TINY

from semreg.classify.model import RegionClassifier
from semreg.errors import FormatError, MapperError
from semreg.geometry import Intrinsics
from semreg.labels import NUM_CLASSES
from semreg.mapper.checkpoint import load_mapper_checkpoint, save_mapper_checkpoint
from semreg.mapper.config import ablation_config
from semreg.mapper.lift import pixel_rays
from semreg.mapper.model import RegionMapperNet
from semreg.mapper.neural import NeuralMapper
from semreg.online.ego import EgoMapper

UNIFORM = np.full(NUM_CLASSES, 1.0 / NUM_CLASSES, dtype=np.float32)


@pytest.fixture(scope="module")
def net() -> RegionMapperNet:
    return RegionMapperNet(ablation_config("spatial", **TINY), RegionClassifier.from_pretrained())


def _frame(size: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 5.0, (size, size, 1)).astype(np.float32)
    return rgb, depth


def test_output_follows_the_ego_map_convention(tiny_run: Any) -> None:
    trained, _ = load_mapper_checkpoint(tiny_run.checkpoint)
    m = NeuralMapper(trained, Intrinsics.from_hfov(64, 64, 90.0))
    assert isinstance(m, EgoMapper)
    ego = m(*_frame(64), UNIFORM)
    assert ego.shape == (2 + NUM_CLASSES, 101, 101) and ego.dtype == np.float32
    occ, expl, reg = ego[0], ego[1], ego[2:]
    assert np.all((occ >= 0) & (occ <= 1))
    seen = expl > 0
    assert seen.sum() > 100, "a trained mapper claims the cells its depth sees"
    assert np.all(expl[seen] >= trained.config.explored_threshold) and np.all(expl <= 1)
    np.testing.assert_allclose(reg.sum(axis=0)[seen], 1.0, atol=1e-5)
    assert np.all(reg[:, ~seen] == 0.0), "region mass outside the explored cells"


def test_resizes_the_stream_and_sanitises_depth(net: RegionMapperNet) -> None:
    m = NeuralMapper(net, Intrinsics.from_hfov(128, 128, 90.0))
    rgb, depth = _frame(128, seed=1)
    holes = depth.copy()
    holes[:10] = np.nan
    holes[10:20] = -1.0
    holes[20:30] = np.inf
    zeros = depth.copy()
    zeros[:30] = 0.0
    np.testing.assert_array_equal(m(rgb, holes, UNIFORM), m(rgb, zeros, UNIFORM))


def test_bad_input_raises_typed_errors(net: RegionMapperNet) -> None:
    m = NeuralMapper(net, Intrinsics.from_hfov(64, 64, 90.0))
    rgb, depth = _frame(64)
    with pytest.raises(MapperError, match="must be the camera's"):
        m(rgb, depth[:32], UNIFORM)
    with pytest.raises(MapperError, match="uint8"):
        m(rgb.astype(np.float32), depth, UNIFORM)
    with pytest.raises(MapperError, match="floating"):
        m(rgb, depth.astype(np.int32), UNIFORM)
    with pytest.raises(MapperError, match="network input"):
        net.set_camera(Intrinsics.from_hfov(32, 32, 90.0), 1.25)


def test_any_pinhole_camera_lifts_with_its_own_geometry(net: RegionMapperNet) -> None:
    # A 96 x 72 camera, fx != fy, off-centre principal point, pitched down, mounted low.
    k = Intrinsics(96, 72, fx=70.0, fy=64.0, cx=45.0, cy=39.0)
    m = NeuralMapper(net, k, camera_height=0.6, pitch=0.2)
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (72, 96, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 4.0, (72, 96, 1)).astype(np.float32)
    ego = m(rgb, depth, UNIFORM)
    assert ego.shape == (2 + NUM_CLASSES, 101, 101)
    s = net.config.image_size
    want = pixel_rays(k.scaled(s, s))
    torch.testing.assert_close(m.net.rays1, want)
    assert m.net.camera_height == 0.6 and m.net.pitch == 0.2
    # the wrapped network keeps the trained camera
    assert net.camera_height == net.config.camera_height and net.pitch == 0.0


def test_checkpoint_round_trip(net: RegionMapperNet, tmp_path: Path) -> None:
    rgb, depth = _frame(64, seed=2)
    k = Intrinsics.from_hfov(64, 64, 90.0)
    ref = NeuralMapper(net, k)(rgb, depth, UNIFORM)
    full = save_mapper_checkpoint(tmp_path / "m.pt", net, meta={"note": "x"})
    loaded, meta = load_mapper_checkpoint(full)
    assert meta == {"note": "x"} and loaded.config == net.config
    np.testing.assert_array_equal(NeuralMapper(loaded, k)(rgb, depth, UNIFORM), ref)
    half = save_mapper_checkpoint(tmp_path / "h.pt", net, half=True)
    assert half.stat().st_size < 0.75 * full.stat().st_size
    x = (
        torch.from_numpy(rgb).permute(2, 0, 1)[None] / 255.0,
        torch.from_numpy(depth)[None, None, ..., 0],
    )
    with torch.no_grad():
        want = net.eval()(*x)
        got = load_mapper_checkpoint(half)[0](*x)
    for a, b in zip(got, want, strict=True):
        scale = float(b.abs().max())
        assert float((a - b).abs().max()) < 0.02 * scale + 1e-3


def _tampered(path: Path, out: Path, **changes: object) -> Path:
    data = torch.load(path, weights_only=True)
    data.update(changes)
    torch.save(data, out)
    return out


def test_mismatched_checkpoints_are_refused(net: RegionMapperNet, tmp_path: Path) -> None:
    good = save_mapper_checkpoint(tmp_path / "m.pt", net)
    cases: dict[str, dict[str, Any]] = {
        "labels": {"labels": ["a", "b"]},
        "appearance": {"appearance_version": "0"},
        "format_version": {"format_version": 99},
        "format": {"format": "semreg.classify"},
        "config": {"config_json": '{"map_size": 100}'},
    }
    for name, change in cases.items():
        bad = _tampered(good, tmp_path / f"{name}.pt", **change)
        with pytest.raises(FormatError):
            load_mapper_checkpoint(bad)
    # weights of another size than the config
    data = torch.load(good, weights_only=True)
    key = next(k for k, v in data["state_dict"].items() if v.ndim == 4)
    data["state_dict"][key] = torch.zeros(1, 1, 1, 1)
    torch.save(data, tmp_path / "weights.pt")
    with pytest.raises(FormatError, match="do not fit"):
        load_mapper_checkpoint(tmp_path / "weights.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(FormatError):
        load_mapper_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(FormatError, match="does not exist"):
        load_mapper_checkpoint(tmp_path / "absent.pt")


def test_folded_batchnorm_gives_the_network_outputs(tiny_run: Any) -> None:
    from semreg.mapper.neural import fused_for_inference

    trained, _ = load_mapper_checkpoint(tiny_run.checkpoint)
    rgb, depth = _frame(64, seed=4)
    x = (
        torch.from_numpy(rgb).permute(2, 0, 1)[None] / 255.0,
        torch.from_numpy(depth[..., 0])[None, None],
    )
    fused = fused_for_inference(trained)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in trained.modules())
    with torch.no_grad():
        for a, b in zip(fused(*x), trained.eval()(*x), strict=True):
            torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_cells_a_depth_point_falls_in_are_always_explored(net: RegionMapperNet) -> None:
    from semreg.geometry import project_depth_to_egocentric

    k = Intrinsics.from_hfov(64, 64, 90.0)
    rgb, depth = _frame(64, seed=6)
    projected = project_depth_to_egocentric(depth[..., 0], k)[1] > 0.5
    with_geo = NeuralMapper(net, k)(rgb, depth, UNIFORM)
    without = NeuralMapper(net, k, geometric_explored=False)(rgb, depth, UNIFORM)
    assert projected.sum() > 50
    assert np.all(with_geo[1][projected] == 1.0)
    assert np.all((with_geo[1] > 0) == ((without[1] > 0) | projected))
    seen = with_geo[1] > 0
    np.testing.assert_allclose(with_geo[2:, seen].sum(axis=0), 1.0, atol=1e-5)


def test_classify_reuses_its_tower_pass_for_the_map(net: RegionMapperNet) -> None:
    m = NeuralMapper(net, Intrinsics.from_hfov(64, 64, 90.0))
    rgb, depth = _frame(64, seed=3)
    other, _ = _frame(64, seed=4)
    direct = m(rgb, depth, UNIFORM)
    proba = m.classify(rgb)
    assert proba.shape == (NUM_CLASSES,) and abs(float(proba.sum()) - 1.0) < 1e-5
    np.testing.assert_array_equal(m(rgb, depth, UNIFORM), direct)
    # A tower pass kept for another image is never used for this one.
    m.classify(other)
    np.testing.assert_array_equal(m(rgb, depth, UNIFORM), direct)


def test_the_tower_stands_in_for_the_same_classifier_only() -> None:
    clf = RegionClassifier.from_pretrained()
    net = RegionMapperNet(ablation_config("spatial", **TINY), clf)
    m = NeuralMapper(net, Intrinsics.from_hfov(64, 64, 90.0))
    assert m.shares_classifier_with(clf)
    rgb, _ = _frame(64, seed=5)
    np.testing.assert_allclose(m.classify(rgb), clf.predict_proba(rgb), atol=2e-3)
    changed = RegionClassifier.from_pretrained()
    with torch.no_grad():
        next(changed.parameters()).add_(0.01)
    assert not m.shares_classifier_with(changed)
    assert not m.shares_classifier_with(object())
