"""Image–text region classifier: cosine similarity between image and label-prompt embeddings
→ P(region | rgb), finetuned with the multi-modal supervised contrastive loss (MSCL) or
CLIP's InfoNCE.

    >>> from semreg.classify import RegionClassifier
    >>> clf = RegionClassifier.from_pretrained("embedded")   # doctest: +SKIP
    >>> probs = clf.predict_proba(rgb)                         # doctest: +SKIP

Submodules: ``losses`` (MSCL, SupCon, InfoNCE), ``backbones`` (protocol + registry),
``embedded`` (the small CNN backbone), ``openclip_backend`` (optional), ``text`` (prompt
features), ``model`` (RegionClassifier), ``checkpoint``, ``views`` (in-memory view sets),
``train``, ``evaluate``, ``experiments``, ``cli``.
"""

from __future__ import annotations

from semreg.classify.backbones import (
    BackboneName,
    Finetune,
    ImageTextBackbone,
    build_backbone,
    register_backbone,
)
from semreg.classify.losses import clip_pair_loss, infonce_loss, mscl_loss, supcon_loss
from semreg.classify.model import DEFAULT_TAU, RegionClassifier, shipped_checkpoint_path
from semreg.classify.text import TextSource

__all__ = [
    "DEFAULT_TAU",
    "BackboneName",
    "Finetune",
    "ImageTextBackbone",
    "RegionClassifier",
    "TextSource",
    "build_backbone",
    "clip_pair_loss",
    "infonce_loss",
    "mscl_loss",
    "register_backbone",
    "shipped_checkpoint_path",
    "supcon_loss",
]
