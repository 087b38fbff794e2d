"""Optional open_clip backbone (extra ``semreg[clip]``): ViT-B/32 or RN50 as in the seed.

Import-guarded: importing this module never needs open_clip; building the backbone does,
and raises ClassifierError when it is missing. Weights come from a local checkpoint path or
open_clip's own cache (``pretrained=`` a file or a tag already cached) — semreg never asks
for a download (``HF_HUB_OFFLINE=1`` is set before loading).

The CLIP projections are taken out of the towers so that they form the ``vproj``/``tproj``
groups of the finetuning variants:

* ViT: ``visual.proj`` (width × E) becomes ``vproj``; ``visual.proj`` is set to None and
  ``visual.output_tokens`` to True, so the tower returns the pre-projection class token and
  the patch tokens (level ``"spatial"``: (B, width, g, g)).
* RN50: ``visual.attnpool.c_proj`` becomes ``vproj`` (replaced by Identity in the tower);
  level ``"spatial"`` is layer4's (B, 2048, S/32, S/32) map.
* text: ``text_projection`` becomes ``tproj``; prompts are encoded once without it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from semreg.errors import ClassifierError

__all__ = ["OpenClipBackbone", "openclip_available"]

# CLIP's own normalisation constants.
_CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
_CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


def openclip_available() -> bool:
    """Whether ``import open_clip`` works here (it needs a torchvision matching torch)."""
    try:
        import open_clip  # noqa: F401
    except Exception:
        return False
    return True


def _import_open_clip() -> Any:
    try:
        import open_clip
    except Exception as exc:
        raise ClassifierError(
            "the openclip backbone needs open_clip (pip install 'semreg[clip]', with a "
            f"torchvision that imports beside this torch): {exc}"
        ) from exc
    return open_clip


class _MatProj(nn.Module):
    """x @ W (CLIP stores some projections as bare matrices)."""

    def __init__(self, weight: Tensor) -> None:
        super().__init__()
        self.weight = nn.Parameter(weight.detach().clone())

    def forward(self, x: Tensor) -> Tensor:
        return x @ self.weight


def _as_module(p: Any) -> nn.Module:
    if isinstance(p, nn.Module):
        return p
    if isinstance(p, Tensor):
        return _MatProj(p)
    raise ClassifierError(f"unsupported CLIP projection of type {type(p).__name__}")


class OpenClipBackbone(nn.Module):
    """open_clip CLIP model behind the ImageTextBackbone protocol.

    Args:
        model_name: open_clip model name ("ViT-B-32", "RN50", …).
        pretrained: local checkpoint path or a tag open_clip has cached; None = random init.
        model: an already built open_clip CLIP model (tests use a tiny random one); then
            ``model_name`` only selects the tokenizer.
        model_kwargs: forwarded to ``open_clip.create_model`` (e.g. tiny test configs).
    """

    name = "openclip"
    level_names = ("spatial",)

    def __init__(
        self,
        model_name: str = "ViT-B-32",
        pretrained: str | None = None,
        model: Any = None,
        model_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        oc = _import_open_clip()
        if model is None:
            if pretrained is not None and os.sep in pretrained and not os.path.isfile(pretrained):
                raise ClassifierError(f"open_clip checkpoint {pretrained} does not exist")
            os.environ.setdefault("HF_HUB_OFFLINE", "1")
            try:
                model = oc.create_model(model_name, pretrained=pretrained, **(model_kwargs or {}))
            except Exception as exc:
                raise ClassifierError(f"cannot build open_clip {model_name!r}: {exc}") from exc
        self.model_name = model_name
        self.pretrained = pretrained
        self.model_kwargs = dict(model_kwargs or {})
        self.clip = model
        self.tokenizer = oc.get_tokenizer(model_name)
        visual: Any = model.visual
        self.is_vit = hasattr(visual, "proj") and not hasattr(visual, "attnpool")
        if self.is_vit:
            if visual.proj is None:
                raise ClassifierError("this ViT has no visual projection to finetune")
            self.vproj = _as_module(visual.proj)
            visual.proj = None
            visual.output_tokens = True
            w_v: Any = self.vproj.weight
            self.pooled_dim = int(w_v.shape[0])
        else:
            if not hasattr(visual, "attnpool"):
                raise ClassifierError("unsupported open_clip visual tower (neither ViT nor RN)")
            self.pooled_dim = int(visual.attnpool.c_proj.in_features)
            self.vproj = visual.attnpool.c_proj
            visual.attnpool.c_proj = nn.Identity()
        tp = model.text_projection
        if tp is None:
            raise ClassifierError("this CLIP model has no text projection to finetune")
        self.tproj = _as_module(tp)
        model.text_projection = None
        w: Any = self.tproj.weight
        # Linear weights are (E, T); bare CLIP matrices are (T, E)
        self.text_dim = int(w.shape[1] if isinstance(self.tproj, nn.Linear) else w.shape[0])
        self.embed_dim = int(w.shape[0] if isinstance(self.tproj, nn.Linear) else w.shape[1])
        size = getattr(visual, "image_size", 224)
        self.input_size = int(size[0] if isinstance(size, tuple | list) else size)
        self.pixel_mean = _CLIP_MEAN
        self.pixel_std = _CLIP_STD

    def image_levels(self, x: Tensor) -> dict[str, Tensor]:
        """x (B, 3, S, S) → {"spatial": (B, D, h, w), "pooled": (B, F)} before projection."""
        visual: Any = self.clip.visual
        if self.is_vit:
            pooled, tokens = visual(x)
            b, n, d = tokens.shape
            g = round(n**0.5)
            if g * g != n:
                raise ClassifierError(f"cannot lay {n} patch tokens on a square grid")
            return {"spatial": tokens.transpose(1, 2).reshape(b, d, g, g), "pooled": pooled}
        y = visual.stem(x) if hasattr(visual, "stem") else x
        for name in ("layer1", "layer2", "layer3", "layer4"):
            y = getattr(visual, name)(y)
        return {"spatial": y, "pooled": visual.attnpool(y)}

    def project_image(self, pooled: Tensor) -> Tensor:
        """(B, F) → (B, E)."""
        return self.vproj(pooled)

    def project_text(self, text: Tensor) -> Tensor:
        """(K, T) → (K, E)."""
        return self.tproj(text)

    @torch.no_grad()
    def encode_prompts(self, prompts: Sequence[str]) -> Tensor:
        """(K, T) pre-projection CLIP text features of ``prompts``."""
        if not prompts:
            raise ClassifierError("no prompts to encode")
        tokens = self.tokenizer(list(prompts))
        clip: Any = self.clip
        out: Tensor = clip.encode_text(tokens).float()
        return out

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """trunk = the visual tower without its projection; the text tower is not in any group
        (it stays frozen: prompts are encoded once, without ``tproj``)."""
        proj = {id(p) for p in [*self.vproj.parameters(), *self.tproj.parameters()]}
        visual: Any = self.clip.visual
        trunk = [p for p in visual.parameters() if id(p) not in proj]
        return {
            "trunk": trunk,
            "vproj": list(self.vproj.parameters()),
            "tproj": list(self.tproj.parameters()),
        }

    def trunk_modules(self) -> list[nn.Module]:
        """The visual tower."""
        visual: Any = self.clip.visual
        return [visual]

    def config(self) -> dict[str, Any]:
        """Arguments that rebuild this backbone (weights come from the checkpoint)."""
        return {
            "model_name": self.model_name,
            "pretrained": None,
            "model_kwargs": self.model_kwargs,
        }
