"""The image–text backbone protocol and the explicit registry of backbones.

A backbone is an ``nn.Module`` split into three parameter groups, which the finetuning
variants select from:

* ``trunk`` — image features: ``image_levels(x)`` returns intermediate spatial maps and the
  pooled pre-projection vector ``"pooled"`` (B, F);
* ``vproj`` — the visual projection ``project_image``: (B, F) → (B, E);
* ``tproj`` — the text projection ``project_text``: (K, T) → (K, E).

Pre-projection text features (K, T) are computed once (``encode_prompts``) and cached by the
classifier, so inference needs no text model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from enum import Enum
from typing import Any, Protocol, runtime_checkable

from torch import Tensor, nn

from semreg.errors import ClassifierError

__all__ = [
    "BACKBONES",
    "BackboneName",
    "Finetune",
    "ImageTextBackbone",
    "build_backbone",
    "register_backbone",
]


@runtime_checkable
class ImageTextBackbone(Protocol):
    """What :class:`~semreg.classify.model.RegionClassifier` needs from a backbone."""

    name: str
    input_size: int  # square input side in pixels
    embed_dim: int  # E
    text_dim: int  # T, width of pre-projection text features
    pixel_mean: tuple[float, float, float]
    pixel_std: tuple[float, float, float]
    level_names: tuple[str, ...]  # keys image_levels returns besides "pooled"
    pooled_dim: int  # F

    def trunk_modules(self) -> list[nn.Module]:
        """The trunk's modules (put in eval mode when the trunk is frozen)."""
        ...

    def image_levels(self, x: Tensor) -> dict[str, Tensor]:
        """x (B, 3, S, S) normalised float → {level: (B, D, h, w)} plus "pooled" (B, F)."""
        ...

    def project_image(self, pooled: Tensor) -> Tensor:
        """(B, F) → (B, E), not normalised."""
        ...

    def project_text(self, text: Tensor) -> Tensor:
        """(K, T) → (K, E), not normalised."""
        ...

    def encode_prompts(self, prompts: Sequence[str]) -> Tensor | None:
        """Pre-projection text features (K, T) from the backbone's own text tower, or None
        when it has none (the classifier then uses a :class:`~semreg.classify.text.TextSource`)."""
        ...

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """{"trunk": [...], "vproj": [...], "tproj": [...]}."""
        ...

    def config(self) -> dict[str, Any]:
        """Plain-data arguments that rebuild this backbone with :func:`build_backbone`."""
        ...


class BackboneName(str, Enum):
    """Registered backbone names."""

    EMBEDDED = "embedded"
    OPENCLIP = "openclip"

    @classmethod
    def resolve(cls, value: BackboneName | str) -> BackboneName:
        """Map a name to the Enum; else ClassifierError."""
        if isinstance(value, BackboneName):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            raise ClassifierError(
                f"unknown backbone {value!r}; expected one of {[b.value for b in cls]}"
            ) from None


class Finetune(str, Enum):
    """Which parameter groups a finetuning run trains."""

    VPROJ = "vproj"  # visual projection only
    BOTH = "both"  # visual and text projections
    ALL = "all"  # projections and the image trunk

    @classmethod
    def resolve(cls, value: Finetune | str) -> Finetune:
        """Map a name to the Enum; else ClassifierError."""
        if isinstance(value, Finetune):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            raise ClassifierError(
                f"unknown finetune variant {value!r}; expected one of {[f.value for f in cls]}"
            ) from None

    def groups(self) -> tuple[str, ...]:
        """The parameter groups trained by this variant."""
        return {
            Finetune.VPROJ: ("vproj",),
            Finetune.BOTH: ("vproj", "tproj"),
            Finetune.ALL: ("trunk", "vproj", "tproj"),
        }[self]


BackboneFactory = Callable[..., nn.Module]
BACKBONES: dict[BackboneName, BackboneFactory] = {}


def register_backbone(name: BackboneName, factory: BackboneFactory) -> None:
    """Register ``factory(**config) -> backbone`` under ``name`` (explicit registry)."""
    BACKBONES[name] = factory


def _embedded_factory(**config: Any) -> nn.Module:
    from semreg.classify.embedded import EmbeddedBackbone

    return EmbeddedBackbone(**config)


def _openclip_factory(**config: Any) -> nn.Module:
    from semreg.classify.openclip_backend import OpenClipBackbone

    return OpenClipBackbone(**config)


register_backbone(BackboneName.EMBEDDED, _embedded_factory)
register_backbone(BackboneName.OPENCLIP, _openclip_factory)


def build_backbone(name: BackboneName | str, **config: Any) -> nn.Module:
    """Build a registered backbone from its plain-data config; ClassifierError on bad args."""
    key = BackboneName.resolve(name)
    try:
        model = BACKBONES[key](**config)
    except TypeError as exc:
        raise ClassifierError(f"bad config for backbone {key.value!r}: {exc}") from exc
    if not isinstance(model, ImageTextBackbone):
        raise ClassifierError(f"backbone {key.value!r} does not implement ImageTextBackbone")
    return model
