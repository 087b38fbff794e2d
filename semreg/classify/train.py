"""Training: optional self-supervised trunk pretraining, then contrastive finetuning.

Stage 1 (``pretrain``, when ``pretrain.epochs > 0`` and no ``init`` checkpoint is given):
SimCLR-style instance discrimination on the training views — two augmentations of each view
are positives of each other (NT-Xent, i.e. :func:`supcon_loss` with instance ids as labels)
through a throw-away MLP head. It uses no region label and no text: the trunk learns generic
features of simulator images, as CLIP's tower learnt generic features of web images. The
projections stay at their initialisation, so this model is the **zero-shot** row.

Stage 2 (``finetune``): MSCL or InfoNCE between image embeddings and label-prompt
embeddings, training the parameter groups of the finetune variant (``vproj``, ``both`` =
vproj + tproj, ``all`` = also the trunk). With a frozen trunk its pooled features are
computed once (and once for the mirrored views when augmenting), which makes the head
variants cost seconds.

Every epoch writes ``classifier.pt`` (a full classifier checkpoint) and ``train_state.pt``
(optimiser state, epoch, history) atomically; ``config.json`` is written beside them at the
start. ``resume=True`` continues from them, refusing a different config.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from semreg._io import atomic_path, atomic_write_json
from semreg.classify.augment import Augment, to_float
from semreg.classify.backbones import Finetune
from semreg.classify.evaluate import calibrate_temperature, evaluate
from semreg.classify.losses import infonce_loss, mscl_loss, supcon_loss
from semreg.classify.model import DEFAULT_TAU, RegionClassifier
from semreg.classify.views import ViewSet
from semreg.errors import ClassifierError, FormatError

log = logging.getLogger(__name__)

__all__ = [
    "CONFIG_VERSION",
    "AugmentSection",
    "LossName",
    "ModelSection",
    "OptimSection",
    "PretrainSection",
    "TrainConfig",
    "TrainResult",
    "pretrain_trunk",
    "train_classifier",
]

CONFIG_VERSION = 1
STATE_VERSION = 1
#: progress(stage, epoch, total_epochs, step, steps_per_epoch, loss)
ProgressFn = Callable[[str, int, int, int, int, float], None]


class LossName(str, Enum):
    """Finetuning objective."""

    MSCL = "mscl"
    INFONCE = "infonce"

    @classmethod
    def resolve(cls, value: LossName | str) -> LossName:
        """Map a name to the Enum; else ClassifierError."""
        if isinstance(value, LossName):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            raise ClassifierError(
                f"unknown loss {value!r}; expected one of {[x.value for x in cls]}"
            ) from None


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ModelSection(_Section):
    """Model built when no ``init`` checkpoint is given."""

    backbone: str = "embedded"
    input_size: int = Field(default=64, ge=32)
    embed_dim: int = Field(default=128, ge=8)
    widths: tuple[int, int, int, int] = (24, 48, 96, 192)
    text_source: str = "minilm"
    tau: float = Field(default=DEFAULT_TAU, gt=0)


class OptimSection(_Section):
    """Finetuning optimisation (AdamW, cosine decay)."""

    epochs: int = Field(default=20, ge=1)
    batch_size: int = Field(default=32, ge=2)
    lr: float = Field(default=5e-3, gt=0)
    weight_decay: float = Field(default=1e-4, ge=0)


class AugmentSection(_Section):
    """Augmentation during finetuning (a frozen trunk uses only the mirror)."""

    enabled: bool = True
    min_scale: float = Field(default=0.8, ge=0.1, le=1.0)
    brightness: float = Field(default=0.1, ge=0, lt=1)
    contrast: float = Field(default=0.1, ge=0, lt=1)


class PretrainSection(_Section):
    """Self-supervised trunk pretraining (stage 1); 0 epochs skips it."""

    epochs: int = Field(default=0, ge=0)
    batch_size: int = Field(default=64, ge=4)
    lr: float = Field(default=2e-3, gt=0)
    tau: float = Field(default=0.2, gt=0)
    min_scale: float = Field(default=0.4, ge=0.1, le=1.0)
    brightness: float = Field(default=0.25, ge=0, lt=1)
    contrast: float = Field(default=0.25, ge=0, lt=1)


class TrainConfig(_Section):
    """Everything a training run uses; saved as ``config.json`` beside the checkpoints."""

    loss: str = "mscl"
    finetune: str = "all"
    seed: int = 0
    init: str | None = None
    calibrate: bool = True
    model: ModelSection = ModelSection()
    optim: OptimSection = OptimSection()
    augment: AugmentSection = AugmentSection()
    pretrain: PretrainSection = PretrainSection()

    def checked(self) -> TrainConfig:
        """Resolve the Enum-valued fields (ClassifierError on unknown names)."""
        LossName.resolve(self.loss)
        Finetune.resolve(self.finetune)
        return self


@dataclass
class TrainResult:
    """What a training run produced."""

    classifier: RegionClassifier
    history: list[dict[str, Any]]
    out_dir: Path | None
    metrics: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------- helpers


def _set_trainable(clf: RegionClassifier, groups: tuple[str, ...]) -> list[nn.Parameter]:
    params: list[nn.Parameter] = []
    for name, plist in clf.bb.parameter_groups().items():
        for p in plist:
            p.requires_grad_(name in groups)
            if name in groups:
                params.append(p)
    return params


def _trunk_train_mode(clf: RegionClassifier, train_trunk: bool) -> None:
    clf.train()
    if not train_trunk:
        for m in clf.bb.trunk_modules():
            m.eval()


@torch.no_grad()
def _pooled_features(clf: RegionClassifier, images: Tensor, flip: bool, bs: int = 256) -> Tensor:
    clf.eval()
    out = []
    for i in range(0, images.shape[0], bs):
        x = to_float(images[i : i + bs])
        if flip:
            x = x.flip(-1)
        out.append(clf.bb.image_levels(clf.normalise(x))["pooled"])
    return torch.cat(out)


def _trunk_fingerprint(clf: RegionClassifier) -> float:
    trunk = clf.bb.parameter_groups()["trunk"]
    with torch.no_grad():
        return float(sum((p.double() * (i + 1)).sum() for i, p in enumerate(trunk)))


def _loss(name: LossName, img: Tensor, y: Tensor, txt: Tensor, tau: float) -> Tensor:
    if name is LossName.MSCL:
        return mscl_loss(img, y, txt, tau=tau)
    return infonce_loss(img, y, txt, tau=tau)


def _lr_at(base: float, step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return base * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return base * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def _check_out(out_dir: Path, resume: bool, cfg_json: dict[str, Any]) -> bool:
    """Return True when a previous run in ``out_dir`` should be resumed."""
    cfg_path = out_dir / "config.json"
    if not cfg_path.exists():
        if (out_dir / "classifier.pt").exists():
            raise ClassifierError(f"{out_dir} holds a checkpoint but no config.json")
        return False
    if not resume:
        raise ClassifierError(
            f"{out_dir} already holds a training run; pass resume=True/--resume or another --out"
        )
    old = json.loads(cfg_path.read_text())
    if old.get("format_version") != CONFIG_VERSION:
        raise FormatError(f"{cfg_path} has config format_version {old.get('format_version')!r}")
    a = {k: v for k, v in old.get("config", {}).items() if k != "optim"}
    b = {k: v for k, v in cfg_json.items() if k != "optim"}
    if a != b:
        raise ClassifierError(f"{out_dir} was trained with another config; cannot resume")
    return (out_dir / "train_state.pt").exists()


# ---------------------------------------------------------------------------- stage 1


def pretrain_trunk(
    clf: RegionClassifier,
    views: ViewSet,
    section: PretrainSection,
    seed: int,
    progress: ProgressFn | None = None,
) -> list[dict[str, Any]]:
    """SimCLR-style pretraining of ``clf``'s trunk in place (projections untouched).

    Two augmentations of each view are the only positives of each other; loss NT-Xent with
    temperature ``section.tau`` through a temporary MLP head (F → F → 64). Returns the
    per-epoch history.
    """
    if len(views) < 4:
        raise ClassifierError("pretraining needs at least 4 views")
    if views.size != clf.input_size:
        raise ClassifierError(f"views are {views.size}², the model expects {clf.input_size}²")
    f = int(clf.bb.pooled_dim)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed + 7919)
        head = nn.Sequential(nn.Linear(f, f), nn.ReLU(inplace=True), nn.Linear(f, 64))
    params = _set_trainable(clf, ("trunk",))
    opt = torch.optim.AdamW([*params, *head.parameters()], lr=section.lr, weight_decay=1e-4)
    aug = Augment(section.min_scale, True, section.brightness, section.contrast)
    bs = min(section.batch_size, len(views))
    steps = len(views) // bs
    total = steps * section.epochs
    history: list[dict[str, Any]] = []
    step = 0
    for epoch in range(section.epochs):
        perm = np.random.default_rng([seed, 1, epoch]).permutation(len(views))
        gen = torch.Generator().manual_seed(int(seed) * 100_003 + epoch)
        clf.train()
        head.train()
        losses = []
        for s in range(steps):
            idx = torch.from_numpy(perm[s * bs : (s + 1) * bs])
            x = to_float(views.images[idx])
            both = torch.cat([aug(x, gen), aug(x, gen)])
            z = nn.functional.normalize(
                head(clf.bb.image_levels(clf.normalise(both))["pooled"]),
                dim=-1,
            )
            inst = torch.arange(x.shape[0]).repeat(2)
            loss = supcon_loss(z, inst, tau=section.tau)
            for g in opt.param_groups:
                g["lr"] = _lr_at(section.lr, step, total, max(1, total // 20))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            losses.append(loss.item())
            if progress is not None:
                progress("pretrain", epoch, section.epochs, s + 1, steps, losses[-1])
        history.append({"stage": "pretrain", "epoch": epoch, "loss": float(np.mean(losses))})
        log.info("pretrain epoch %d loss %.4f", epoch, history[-1]["loss"])
    clf.eval()
    for p in clf.parameters():
        p.requires_grad_(True)
    return history


# ---------------------------------------------------------------------------- stage 2


def _build(cfg: TrainConfig, views: ViewSet) -> RegionClassifier:
    if cfg.init is not None:
        clf = RegionClassifier.load(cfg.init)
    else:
        m = cfg.model
        clf = RegionClassifier.build(
            backbone=m.backbone,
            backbone_config={
                "input_size": m.input_size,
                "embed_dim": m.embed_dim,
                "widths": list(m.widths),
            }
            if m.backbone == "embedded"
            else {},
            text_source=m.text_source,
            tau=m.tau,
            seed=cfg.seed,
        )
    clf.tau = cfg.model.tau
    clf.predict_tau = cfg.model.tau
    if views.size != clf.input_size:
        raise ClassifierError(f"views are {views.size}², the model expects {clf.input_size}²")
    return clf


def train_classifier(
    train: ViewSet,
    cfg: TrainConfig,
    out_dir: str | os.PathLike[str] | None = None,
    trainval: ViewSet | None = None,
    resume: bool = False,
    progress: ProgressFn | None = None,
    appearance_version: int | str | None = None,
    feature_cache: dict[str, Any] | None = None,
) -> TrainResult:
    """Train a region classifier on ``train`` views (see module docstring).

    Args:
        train: training views, already at the model's input size.
        cfg: the run's configuration.
        out_dir: where checkpoints, ``config.json`` and ``history.json`` go (None: nowhere).
        trainval: held-out views of the training houses; used for per-epoch accuracy and to
            calibrate ``predict_tau`` (never the validation houses).
        resume: continue a run found in ``out_dir``.
        progress: optional callback, see :data:`ProgressFn`.
        appearance_version: the simulator appearance version of the data (recorded).
        feature_cache: a dict shared between runs on the same views and frozen trunk; the
            pooled trunk features are computed once and reused (keyed by a trunk fingerprint).

    Returns:
        TrainResult with the trained classifier (eval mode) and its history.
    """
    cfg = cfg.checked()
    loss_name = LossName.resolve(cfg.loss)
    finetune = Finetune.resolve(cfg.finetune)
    if len(train) < 2:
        raise ClassifierError("training needs at least 2 views")
    if len(np.unique(train.labels.numpy())) < 2:
        log.warning("training views hold a single label; the contrastive loss will be ~0")
    cfg_json = cfg.model_dump(mode="json")
    out = Path(out_dir) if out_dir is not None else None
    resuming = False
    if out is not None:
        resuming = _check_out(out, resume, cfg_json)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(
            out / "config.json", {"format_version": CONFIG_VERSION, "config": cfg_json}
        )

    history: list[dict[str, Any]] = []
    start_epoch = 0
    state: dict[str, Any] | None = None
    if resuming and out is not None:
        clf = RegionClassifier.load(out / "classifier.pt")
        state = torch.load(out / "train_state.pt", map_location="cpu", weights_only=True)
        if state.get("format_version") != STATE_VERSION:
            raise FormatError(f"{out / 'train_state.pt'} has another format_version")
        start_epoch = int(state["epoch"]) + 1
        history = json.loads(state["history_json"])
    else:
        clf = _build(cfg, train)
        if cfg.init is None and cfg.pretrain.epochs > 0:
            pre_path = out / "pretrain.pt" if out is not None else None
            if pre_path is not None and resume and pre_path.exists():
                clf = RegionClassifier.load(pre_path)
            else:
                history += pretrain_trunk(clf, train, cfg.pretrain, cfg.seed, progress)
                if pre_path is not None:
                    clf.appearance_version = appearance_version
                    clf.save(pre_path, meta={"variant": "zero-shot", "config": cfg_json})
    if appearance_version is not None:
        clf.appearance_version = appearance_version
    clf.tau = cfg.model.tau

    groups = finetune.groups()
    params = _set_trainable(clf, groups)
    train_trunk = "trunk" in groups
    o = cfg.optim
    opt = torch.optim.AdamW(params, lr=o.lr, weight_decay=o.weight_decay)
    if state is not None:
        opt.load_state_dict(state["optimizer"])
    bs = min(o.batch_size, len(train))
    steps = max(1, len(train) // bs)
    total = steps * o.epochs
    aug = (
        Augment(cfg.augment.min_scale, True, cfg.augment.brightness, cfg.augment.contrast)
        if cfg.augment.enabled
        else None
    )
    pooled: list[Tensor] = []
    if not train_trunk:
        key = f"{id(train.images)}:{len(train)}:{_trunk_fingerprint(clf):.10e}:{aug is not None}"
        if feature_cache is not None and key in feature_cache:
            pooled = feature_cache[key]
        else:
            pooled.append(_pooled_features(clf, train.images, flip=False))
            if aug is not None:
                pooled.append(_pooled_features(clf, train.images, flip=True))
            if feature_cache is not None:
                feature_cache[key] = pooled

    for epoch in range(start_epoch, o.epochs):
        perm = np.random.default_rng([cfg.seed, 2, epoch]).permutation(len(train))
        gen = torch.Generator().manual_seed(int(cfg.seed) * 1_000_003 + epoch)
        _trunk_train_mode(clf, train_trunk)
        losses = []
        for s in range(steps):
            idx = torch.from_numpy(perm[s * bs : (s + 1) * bs])
            y = train.labels[idx]
            if train_trunk:
                x = to_float(train.images[idx])
                if aug is not None:
                    x = aug(x, gen)
                img = clf.image_embedding(clf.normalise(x))
            else:
                if len(pooled) == 2:
                    flip = torch.rand(idx.shape[0], generator=gen) < 0.5
                    feat = torch.where(flip[:, None], pooled[1][idx], pooled[0][idx])
                else:
                    feat = pooled[0][idx]
                img = clf.embed_pooled(feat)
            loss = _loss(loss_name, img, y, clf.text_embeddings(), clf.tau)
            for g in opt.param_groups:
                g["lr"] = _lr_at(o.lr, epoch * steps + s, total, max(1, total // 20))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(loss.item())
            if progress is not None:
                progress("finetune", epoch, o.epochs, s + 1, steps, losses[-1])
        rec: dict[str, Any] = {"stage": "finetune", "epoch": epoch, "loss": float(np.mean(losses))}
        clf.eval()
        if trainval is not None and len(trainval):
            rec["trainval_acc"] = evaluate(clf, trainval).accuracy
        history.append(rec)
        log.info("finetune epoch %d %s", epoch, rec)
        if out is not None:
            clf.save(out / "classifier.pt", meta=_meta(cfg_json, loss_name, finetune, history))
            with atomic_path(out / "train_state.pt") as tmp:
                torch.save(
                    {
                        "format_version": STATE_VERSION,
                        "epoch": epoch,
                        "optimizer": opt.state_dict(),
                        "history_json": json.dumps(history),
                    },
                    tmp,
                )
            atomic_write_json(out / "history.json", {"format_version": 1, "history": history})

    clf.eval()
    for p in clf.parameters():
        p.requires_grad_(True)
    metrics: dict[str, Any] = {}
    if cfg.calibrate and trainval is not None and len(trainval):
        clf.predict_tau = calibrate_temperature(clf, trainval)
        metrics["predict_tau"] = clf.predict_tau
    clf.meta = _meta(cfg_json, loss_name, finetune, history)
    if out is not None:
        clf.save(out / "classifier.pt")
    return TrainResult(clf, history, out, metrics)


def _meta(
    cfg_json: dict[str, Any], loss: LossName, finetune: Finetune, history: list[dict[str, Any]]
) -> dict[str, Any]:
    return {
        "variant": f"{loss.value}/{finetune.value}",
        "loss": loss.value,
        "finetune": finetune.value,
        "config": cfg_json,
        "history": history,
    }
