"""RegionClassifier: cosine similarity between image and label-prompt embeddings → P(r | rgb).

    logits_c = cos(φ_img(rgb), φ_txt(prompt_c)) / τ_pred,   P(r = c | rgb) = softmax(logits)_c

φ_img = normalise(vproj(trunk(rgb))), φ_txt = normalise(tproj(cached prompt features)).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor, nn

from semreg.classify.backbones import BackboneName, ImageTextBackbone, build_backbone
from semreg.classify.checkpoint import check_weights, load_checkpoint, save_checkpoint
from semreg.errors import ClassifierError, FormatError
from semreg.labels import LABELS

__all__ = ["DEFAULT_TAU", "LEVEL_ALIASES", "RegionClassifier", "shipped_checkpoint_path"]

#: Default temperature: SupCon's best value (Khosla et al. report τ = 0.1) and close to CLIP's
#: initial 0.07; with unit features the logits then span ±10, enough for confident outputs.
DEFAULT_TAU = 0.1
#: Names accepted by :meth:`RegionClassifier.features` besides the backbone's own levels.
LEVEL_ALIASES = {"spatial": "stage2", "spatial_coarse": "stage3"}
_SHIPPED = {"embedded": "classifier_embedded.pt"}
_MAX_CHUNK = 64


def shipped_checkpoint_path(name: str = "embedded") -> Path:
    """Path of a checkpoint shipped in ``semreg/assets`` (may not exist in a fresh tree)."""
    if name not in _SHIPPED:
        raise ClassifierError(f"no shipped checkpoint {name!r}; known: {sorted(_SHIPPED)}")
    return Path(str(resources.files("semreg.assets").joinpath(_SHIPPED[name])))


class RegionClassifier(nn.Module):
    """Image–text region classifier over ``labels`` (semreg.labels.LABELS order).

    Args:
        backbone: an :class:`~semreg.classify.backbones.ImageTextBackbone` module.
        text_features: (C, T) pre-projection prompt features, one row per label.
        prompts: the C prompts the features encode.
        text_source: where the features came from ("minilm", "table", "openclip").
        tau: training temperature (> 0).
        predict_tau: temperature used by :meth:`predict_proba` (defaults to ``tau``).
    """

    def __init__(
        self,
        backbone: nn.Module,
        text_features: Tensor,
        prompts: Sequence[str],
        text_source: str,
        tau: float = DEFAULT_TAU,
        predict_tau: float | None = None,
    ) -> None:
        super().__init__()
        if text_features.ndim != 2 or text_features.shape[0] != len(LABELS):
            raise ClassifierError(
                f"text_features must be ({len(LABELS)}, T), got {tuple(text_features.shape)}"
            )
        if text_features.shape[1] != getattr(backbone, "text_dim", -1):
            raise ClassifierError(
                f"text features have width {text_features.shape[1]}, the backbone expects "
                f"{getattr(backbone, 'text_dim', None)}"
            )
        if len(prompts) != len(LABELS):
            raise ClassifierError(f"need {len(LABELS)} prompts, got {len(prompts)}")
        for name, value in (("tau", tau), ("predict_tau", predict_tau)):
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ClassifierError(f"{name} must be finite and > 0, got {value!r}")
        self.backbone = backbone
        self.text_raw: Tensor
        self.register_buffer("text_raw", text_features.detach().float().clone())
        self.labels: tuple[str, ...] = LABELS
        self.prompts = list(prompts)
        self.text_source = str(text_source)
        self.tau = float(tau)
        self.predict_tau = float(predict_tau if predict_tau is not None else tau)
        self.meta: dict[str, Any] = {}
        self.appearance_version: int | str | None = None

    # ------------------------------------------------------------------ properties
    @property
    def bb(self) -> ImageTextBackbone:
        """The backbone, typed by its protocol."""
        return cast(ImageTextBackbone, self.backbone)

    @property
    def input_size(self) -> int:
        """Square image side S the backbone expects; inputs of other sizes are resized."""
        return int(self.bb.input_size)

    @property
    def num_classes(self) -> int:
        """C."""
        return len(self.labels)

    @property
    def embed_dim(self) -> int:
        """E, the joint embedding width."""
        return int(self.bb.embed_dim)

    # ------------------------------------------------------------------ tensors
    def preprocess(self, rgb: NDArray[np.uint8] | Tensor) -> Tensor:
        """(H, W, 3) or (B, H, W, 3) uint8 → (B, 3, S, S) float normalised (bilinear,
        antialiased resize when H, W ≠ S; non-square images are stretched)."""
        x = torch.from_numpy(np.ascontiguousarray(rgb)) if isinstance(rgb, np.ndarray) else rgb
        if not isinstance(x, Tensor):
            raise ClassifierError(f"rgb must be a numpy array or tensor, got {type(rgb).__name__}")
        if x.dtype != torch.uint8:
            raise ClassifierError(f"rgb must be uint8, got {x.dtype}")
        if x.ndim == 3:
            x = x[None]
        if x.ndim != 4 or x.shape[-1] != 3:
            raise ClassifierError(f"rgb must be (H, W, 3) or (B, H, W, 3), got {tuple(x.shape)}")
        if x.shape[0] == 0:
            raise ClassifierError("empty batch of images")
        if x.shape[1] < 8 or x.shape[2] < 8:
            raise ClassifierError(f"images must be at least 8×8, got {tuple(x.shape[1:3])}")
        return self.normalise(x.permute(0, 3, 1, 2).float().div_(255.0))

    def normalise(self, x: Tensor) -> Tensor:
        """(B, 3, H, W) float in [0, 1] → resized to S×S and channel-normalised."""
        s = self.input_size
        if x.shape[-2:] != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bilinear", antialias=True, align_corners=False)
        mean = torch.tensor(self.bb.pixel_mean, dtype=x.dtype).view(1, 3, 1, 1)
        std = torch.tensor(self.bb.pixel_std, dtype=x.dtype).view(1, 3, 1, 1)
        return (x - mean) / std

    def image_embedding(self, x: Tensor) -> Tensor:
        """(B, 3, S, S) normalised → (B, E) unit image embeddings."""
        pooled = self.bb.image_levels(x)["pooled"]
        return F.normalize(self.bb.project_image(pooled), dim=-1)

    def embed_pooled(self, pooled: Tensor) -> Tensor:
        """(B, F) pooled trunk features → (B, E) unit image embeddings."""
        return F.normalize(self.bb.project_image(pooled), dim=-1)

    def text_embeddings(self) -> Tensor:
        """(C, E) unit label-prompt embeddings."""
        return F.normalize(self.bb.project_text(self.text_raw), dim=-1)

    def logits(self, x: Tensor, tau: float | None = None) -> Tensor:
        """(B, 3, S, S) normalised → (B, C) cosine similarities / τ (``predict_tau`` default)."""
        t = self.predict_tau if tau is None else tau
        return self.image_embedding(x) @ self.text_embeddings().T / t

    # ------------------------------------------------------------------ public API
    @torch.no_grad()
    def predict_proba(self, rgb: NDArray[np.uint8] | Tensor) -> NDArray[np.float32]:
        """P(region | rgb): (H, W, 3) → (C,), (B, H, W, 3) → (B, C); float32, rows sum to 1."""
        single = getattr(rgb, "ndim", 0) == 3
        x = self.preprocess(rgb)
        was_training = self.training
        self.eval()
        try:
            text = self.text_embeddings()
            out = []
            for i in range(0, x.shape[0], _MAX_CHUNK):
                emb = self.image_embedding(x[i : i + _MAX_CHUNK])
                out.append(torch.softmax(emb @ text.T / self.predict_tau, dim=-1))
        finally:
            self.train(was_training)
        probs = torch.cat(out).numpy().astype(np.float32)
        return probs[0] if single else probs

    @torch.no_grad()
    def features(
        self,
        rgb: NDArray[np.uint8] | Tensor,
        levels: Sequence[str] = ("spatial", "embedding"),
    ) -> dict[str, Tensor]:
        """Multi-level image features for feature injection (always batched, B ≥ 1).

        Levels: the backbone's maps (embedded: "stem" (B,24,S/2,S/2), "stage1" (B,48,S/4,S/4),
        "stage2" (B,96,S/8,S/8), "stage3" (B,192,S/16,S/16)), the aliases "spatial" (=stage2)
        and "spatial_coarse" (=stage3), "pooled" (B,F), "embedding" (B,E) unit rows, and
        "probs" (B,C). Returns float32 CPU tensors without gradient.
        """
        if isinstance(levels, str) or not levels:
            raise ClassifierError("levels must be a non-empty sequence of level names")
        known = (
            set(self.bb.level_names)
            | set(LEVEL_ALIASES)
            | {
                "pooled",
                "embedding",
                "probs",
            }
        )
        bad = [lv for lv in levels if lv not in known]
        if bad:
            raise ClassifierError(f"unknown feature levels {bad}; known: {sorted(known)}")
        x = self.preprocess(rgb)
        was_training = self.training
        self.eval()
        try:
            maps = self.bb.image_levels(x)
            emb = self.embed_pooled(maps["pooled"])
            out: dict[str, Tensor] = {}
            for lv in levels:
                key = lv if lv in self.bb.level_names else LEVEL_ALIASES.get(lv, lv)
                if lv == "embedding":
                    out[lv] = emb
                elif lv == "probs":
                    out[lv] = torch.softmax(emb @ self.text_embeddings().T / self.predict_tau, -1)
                else:
                    out[lv] = maps[key]
        finally:
            self.train(was_training)
        return {k: v.float().contiguous() for k, v in out.items()}

    # ------------------------------------------------------------------ build / io
    @classmethod
    def build(
        cls,
        backbone: str = "embedded",
        backbone_config: dict[str, Any] | None = None,
        text_source: str = "minilm",
        tau: float = DEFAULT_TAU,
        seed: int = 0,
    ) -> RegionClassifier:
        """A fresh (untrained-projection) classifier with prompt features resolved once."""
        from semreg.classify.text import TextSource, label_prompts, resolve_text_features

        name = BackboneName.resolve(backbone)
        cfg = dict(backbone_config or {})
        prompts = label_prompts(LABELS)
        if name is BackboneName.EMBEDDED:
            src = TextSource.resolve(text_source)
            if src is TextSource.TABLE:
                cfg.setdefault("text_dim", int(cfg.get("embed_dim", 128)))
                feats, used = resolve_text_features(src, prompts, cfg["text_dim"], seed)
            else:
                feats, used = resolve_text_features(src, prompts, 128, seed)
                cfg["text_dim"] = int(feats.shape[1])
            cfg.setdefault("seed", seed)
            model = build_backbone(name, **cfg)
            return cls(model, torch.from_numpy(feats), prompts, used.value, tau=tau)
        model = build_backbone(name, **cfg)
        enc = cast(ImageTextBackbone, model).encode_prompts(prompts)
        if enc is None:
            raise ClassifierError(f"backbone {name.value!r} gave no prompt features")
        return cls(model, enc, prompts, "openclip", tau=tau)

    def payload(self, meta: dict[str, Any] | None = None) -> dict[str, Any]:
        """The checkpoint's plain-data content (see :mod:`semreg.classify.checkpoint`),
        weights copied; :meth:`from_payload` rebuilds the classifier from it."""
        from semreg.classify.checkpoint import current_appearance_version

        merged = {**self.meta, **(meta or {})}
        appearance = self.appearance_version
        if appearance is None:
            appearance = current_appearance_version()
        appearance = None if appearance is None else str(appearance)
        return {
            "labels": list(self.labels),
            "prompts": list(self.prompts),
            "text_source": self.text_source,
            "text_features": self.text_raw.clone(),
            "backbone": self.bb.name,
            "backbone_config": self.bb.config(),
            "state_dict": {k: v.detach().clone() for k, v in self.backbone.state_dict().items()},
            "tau": self.tau,
            "predict_tau": self.predict_tau,
            "appearance_version": appearance,
            "meta_json": json.dumps(merged, sort_keys=True, default=str),
        }

    def save(self, path: str | os.PathLike[str], meta: dict[str, Any] | None = None) -> Path:
        """Write a versioned checkpoint atomically (see :mod:`semreg.classify.checkpoint`)."""
        return save_checkpoint(path, self.payload(meta))

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], expect_backbone: str | None = None
    ) -> RegionClassifier:
        """Load a checkpoint written by :meth:`save` (CPU, eval mode)."""
        data = load_checkpoint(path, expect_backbone=expect_backbone)
        return cls.from_payload(data, source=str(path))

    @classmethod
    def from_payload(cls, data: dict[str, Any], source: str = "checkpoint") -> RegionClassifier:
        """Rebuild from a checked :meth:`payload` (``meta`` parsed, as
        :func:`~semreg.classify.checkpoint.load_checkpoint` returns it); CPU, eval mode."""
        try:
            backbone = build_backbone(data["backbone"], **data["backbone_config"])
        except Exception as exc:  # an unknown name, bad arguments: the payload's fault
            raise FormatError(
                f"{source}: backbone {data['backbone']!r} does not build: {exc}"
            ) from exc
        # every name, shape and dtype before a weight is copied (float16: halved shipping)
        check_weights(backbone.state_dict(), data["state_dict"], source, allow_half=True)
        try:
            backbone.load_state_dict(data["state_dict"])
            clf = cls(
                backbone,
                data["text_features"],
                data["prompts"],
                data["text_source"],
                tau=float(data["tau"]),
                predict_tau=float(data["predict_tau"]),
            )
        except (RuntimeError, ClassifierError) as exc:
            raise FormatError(f"{source}: {exc}") from exc
        clf.meta = dict(data["meta"])
        clf.appearance_version = data["appearance_version"]
        return clf.eval()

    @classmethod
    def from_pretrained(cls, name_or_path: str | os.PathLike[str] = "embedded") -> RegionClassifier:
        """Load the shipped checkpoint (``"embedded"``) or a checkpoint file; CPU, eval mode."""
        if isinstance(name_or_path, str) and name_or_path in _SHIPPED:
            path = shipped_checkpoint_path(name_or_path)
            if not path.is_file():
                raise ClassifierError(
                    f"the shipped {name_or_path!r} checkpoint is missing at {path}; "
                    "train one with `semreg classify train` (docs/classify.md)"
                )
            return cls.load(path, expect_backbone=name_or_path)
        return cls.load(name_or_path)
