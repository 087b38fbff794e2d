"""RegionClassifier: outputs are distributions, features have the documented shapes, bad
input raises typed errors, checkpoints round-trip and refuse foreign files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from semreg.classify import RegionClassifier
from semreg.classify.checkpoint import CHECKPOINT_VERSION, load_checkpoint, save_checkpoint
from semreg.classify.text import TextSource, cached_minilm_features, label_prompts
from semreg.errors import ClassifierError, FormatError
from semreg.labels import LABELS, NUM_CLASSES

SMALL = {"input_size": 32, "widths": [8, 8, 16, 16], "embed_dim": 16}


def _clf(seed: int = 0, text_source: str = "table") -> RegionClassifier:
    return RegionClassifier.build(backbone_config=dict(SMALL), text_source=text_source, seed=seed)


def _rgb(shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


@pytest.mark.parametrize("shape", [(32, 32, 3), (3, 32, 32, 3), (2, 50, 40, 3), (1, 9, 9, 3)])
def test_predict_proba_is_a_distribution(shape: tuple[int, ...]) -> None:
    clf = _clf()
    p = clf.predict_proba(_rgb(shape))
    want = (NUM_CLASSES,) if len(shape) == 3 else (shape[0], NUM_CLASSES)
    assert p.shape == want and p.dtype == np.float32
    assert np.all(p >= 0)
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-5)


def test_predict_proba_batch_equals_single_and_torch_input() -> None:
    clf = _clf(1)
    x = _rgb((5, 32, 32, 3), 3)
    batch = clf.predict_proba(x)
    singles = np.stack([clf.predict_proba(x[i]) for i in range(5)])
    np.testing.assert_allclose(batch, singles, atol=1e-5)
    np.testing.assert_allclose(clf.predict_proba(torch.from_numpy(x)), batch, atol=1e-6)


def test_features_levels_and_norms() -> None:
    clf = _clf()
    f = clf.features(
        _rgb((2, 32, 32, 3)), levels=("spatial", "spatial_coarse", "embedding", "probs")
    )
    s = clf.input_size
    assert f["spatial"].shape == (2, 16, s // 8, s // 8)
    assert f["spatial_coarse"].shape == (2, 16, s // 16, s // 16)
    assert f["embedding"].shape == (2, clf.embed_dim)
    np.testing.assert_allclose(f["embedding"].norm(dim=1).numpy(), 1.0, atol=1e-5)
    np.testing.assert_allclose(
        f["probs"].numpy(), clf.predict_proba(_rgb((2, 32, 32, 3))), atol=1e-5
    )
    assert all(v.dtype == torch.float32 for v in f.values())
    with pytest.raises(ClassifierError):
        clf.features(_rgb((32, 32, 3)), levels=("nope",))
    with pytest.raises(ClassifierError):
        clf.features(_rgb((32, 32, 3)), levels="spatial")


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((32, 32, 3), np.float32),
        np.zeros((32, 32), np.uint8),
        np.zeros((32, 32, 4), np.uint8),
        np.zeros((0, 32, 32, 3), np.uint8),
        np.zeros((1, 4, 32, 3), np.uint8),
        [[1, 2, 3]],
    ],
)
def test_bad_images_raise(bad: object) -> None:
    with pytest.raises(ClassifierError):
        _clf().predict_proba(bad)  # type: ignore[arg-type]


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    clf = _clf(2)
    clf.predict_tau = 0.05
    path = clf.save(tmp_path / "c.pt", meta={"variant": "test"})
    back = RegionClassifier.load(path)
    x = _rgb((3, 32, 32, 3), 5)
    np.testing.assert_array_equal(back.predict_proba(x), clf.predict_proba(x))
    assert back.predict_tau == 0.05 and back.meta["variant"] == "test"
    assert back.labels == LABELS and not back.training
    data = load_checkpoint(path)
    assert data["format_version"] == CHECKPOINT_VERSION and data["backbone"] == "embedded"


def test_checkpoint_refuses_foreign_files(tmp_path: Path) -> None:
    clf = _clf()
    path = clf.save(tmp_path / "c.pt")
    data = torch.load(path, weights_only=True)
    for key, value, err in [
        ("format_version", CHECKPOINT_VERSION + 1, FormatError),
        ("labels", list(reversed(LABELS)), FormatError),
        ("format", "other", FormatError),
    ]:
        bad = dict(data)
        bad[key] = value
        torch.save(bad, tmp_path / "bad.pt")
        with pytest.raises(err):
            RegionClassifier.load(tmp_path / "bad.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(FormatError):
        RegionClassifier.load(tmp_path / "junk.pt")
    with pytest.raises(FormatError):
        RegionClassifier.load(tmp_path / "missing.pt")
    with pytest.raises(ClassifierError):
        load_checkpoint(path, expect_backbone="openclip")
    # weights that do not fit the recorded backbone config: the file's fault
    bad = dict(data)
    bad["backbone_config"] = {**data["backbone_config"], "embed_dim": 8}
    torch.save(bad, tmp_path / "bad.pt")
    with pytest.raises(FormatError, match=r"state_dict\.vproj\.weight"):
        RegionClassifier.load(tmp_path / "bad.pt")
    with pytest.raises(ClassifierError):
        save_checkpoint(tmp_path / "x.pt", {"labels": list(LABELS)})


def test_build_is_seeded_and_leaves_global_rng_alone() -> None:
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    a, b, c = _clf(4), _clf(4), _clf(5)
    assert torch.equal(torch.random.get_rng_state(), before)
    sa, sb, sc = (m.backbone.state_dict() for m in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_text_sources() -> None:
    prompts = label_prompts(LABELS)
    cached = cached_minilm_features(prompts)
    assert cached is not None and cached.shape == (NUM_CLASSES, 384)
    np.testing.assert_allclose(np.linalg.norm(cached, axis=1), 1.0, atol=1e-5)
    assert cached_minilm_features(prompts[::-1]) is None
    clf = _clf(text_source="minilm")
    assert clf.text_source == TextSource.MINILM.value and clf.text_raw.shape == (NUM_CLASSES, 384)
    with pytest.raises(ClassifierError):
        TextSource.resolve("bert")
    with pytest.raises(ClassifierError):
        RegionClassifier.build(backbone="resnet")


def test_benchmark_quick_runs(capsys: pytest.CaptureFixture[str]) -> None:
    import importlib.util
    import sys

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "classifier.py"
    spec = importlib.util.spec_from_file_location("bench_classifier", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_classifier"] = mod
    spec.loader.exec_module(mod)
    mod.main(["--quick"])
    out = capsys.readouterr().out
    assert "predict img/s" in out and "training" in out
