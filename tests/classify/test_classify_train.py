"""Training on a tiny synthetic view set: loss falls, accuracy beats chance, runs are
seeded, resumable, and refuse to overwrite or to resume with another config."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from semreg.classify import RegionClassifier
from semreg.classify.evaluate import evaluate, format_table
from semreg.classify.train import (
    ModelSection,
    OptimSection,
    PretrainSection,
    TrainConfig,
    train_classifier,
)
from semreg.classify.views import synthetic_views
from semreg.errors import ClassifierError

K = 4  # classes in the toy data


def _cfg(**kw: object) -> TrainConfig:
    base = {
        "model": ModelSection(
            input_size=32, widths=(8, 8, 16, 16), embed_dim=16, text_source="table"
        ),
        "optim": OptimSection(epochs=4, batch_size=32, lr=3e-3),
        "calibrate": True,
    }
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def data() -> tuple:
    torch.set_num_threads(1)
    return synthetic_views(192, size=32, num_classes=K, seed=0), synthetic_views(96, 32, K, seed=1)


@pytest.mark.parametrize("loss", ["mscl", "infonce"])
def test_training_reduces_loss_and_beats_chance(data: tuple, loss: str) -> None:
    train, val = data
    res = train_classifier(train, _cfg(loss=loss), trainval=val)
    losses = [h["loss"] for h in res.history if h["stage"] == "finetune"]
    assert losses[-1] < losses[0]
    acc = evaluate(res.classifier, val).accuracy
    assert acc > 2.0 / K  # chance is 1/K
    assert 0 < res.classifier.predict_tau <= 2.0


def test_training_is_seeded(data: tuple) -> None:
    train, val = data
    cfg = _cfg(optim=OptimSection(epochs=1, batch_size=32))
    a = train_classifier(train, cfg).classifier
    b = train_classifier(train, cfg).classifier
    c = train_classifier(train, cfg.model_copy(update={"seed": 1})).classifier
    x = val.images[:8].numpy()
    np.testing.assert_array_equal(a.predict_proba(x), b.predict_proba(x))
    assert not np.allclose(a.predict_proba(x), c.predict_proba(x))


def test_frozen_trunk_variants_only_touch_their_groups(data: tuple) -> None:
    train, _ = data
    cfg = _cfg(optim=OptimSection(epochs=1, batch_size=32))
    m = cfg.model
    init = RegionClassifier.build(
        backbone_config={"input_size": 32, "widths": list(m.widths), "embed_dim": m.embed_dim},
        text_source="table",
        seed=cfg.seed,
    )
    ref_path_state = init.backbone.state_dict()
    for ft, moved in (("vproj", {"vproj"}), ("both", {"vproj", "tproj"})):
        res = train_classifier(train, cfg.model_copy(update={"finetune": ft}))
        state = res.classifier.backbone.state_dict()
        for k, v in state.items():
            group = k.split(".")[0]
            changed = not torch.equal(v, ref_path_state[k])
            if group in moved:
                assert changed or "bias" in k, k
            else:
                assert not changed, f"{ft} changed {k}"


def test_pretrain_then_finetune_and_resume(tmp_path: Path, data: tuple) -> None:
    train, val = data
    cfg = _cfg(
        pretrain=PretrainSection(epochs=1, batch_size=32),
        optim=OptimSection(epochs=2, batch_size=32),
    )
    out = tmp_path / "run"
    full = train_classifier(train, cfg, out, trainval=val)
    assert (out / "pretrain.pt").is_file() and (out / "classifier.pt").is_file()
    saved = json.loads((out / "config.json").read_text())
    assert saved["config"] == cfg.model_dump(mode="json")
    with pytest.raises(ClassifierError):
        train_classifier(train, cfg, out)  # would overwrite
    with pytest.raises(ClassifierError):
        train_classifier(train, cfg.model_copy(update={"loss": "infonce"}), out, resume=True)
    # a run interrupted during epoch 2 of 2, resumed, equals the uninterrupted one
    part = tmp_path / "part"

    class Stop(Exception):
        pass

    def interrupt(stage: str, epoch: int, epochs: int, step: int, steps: int, loss: float) -> None:
        if stage == "finetune" and epoch == 1:
            raise Stop

    with pytest.raises(Stop):
        train_classifier(train, cfg, part, trainval=val, progress=interrupt)
    resumed = train_classifier(train, cfg, part, trainval=val, resume=True)
    assert [h["epoch"] for h in resumed.history if h["stage"] == "finetune"] == [0, 1]
    x = val.images[:16].numpy()
    np.testing.assert_allclose(
        resumed.classifier.predict_proba(x), full.classifier.predict_proba(x), atol=1e-4
    )


def test_bad_configs_raise(data: tuple) -> None:
    train, _ = data
    with pytest.raises(ClassifierError):
        train_classifier(train, _cfg(loss="triplet"))
    with pytest.raises(ClassifierError):
        train_classifier(train, _cfg(finetune="head"))
    with pytest.raises(ClassifierError):
        train_classifier(train.subset([0]), _cfg())
    with pytest.raises(ClassifierError):
        train_classifier(synthetic_views(8, size=48, num_classes=K), _cfg())


def test_format_table_layout() -> None:
    t = format_table([("MSCL", [0.5, 0.6, 0.7], [0.4, 0.5, 0.6]), ("zero-shot", [0.1], [])])
    lines = t.splitlines()
    assert lines[0].startswith("| method | train-val") and len(lines) == 4
    assert "60.0 ± 10.0 (n=3)" in lines[2] and "50.0 ± 10.0 (n=3)" in lines[2]
