"""Contrastive losses for image–text region classification.

All losses take L2-normalised features (rows of unit length) and a temperature ``tau`` > 0;
similarities are cosine similarities divided by ``tau``.

* :func:`supcon_loss` — supervised contrastive loss (Khosla et al. 2020), the variant with the
  average over positives *inside* the log, exactly as written in issue 6::

      L = Σ_i −log( 1/|B(i)| Σ_{b∈B(i)} exp(φ_i·φ_b/τ) / Σ_{a∈A(i)} exp(φ_i·φ_a/τ) )

  with A(i) all anchors but i and B(i) ⊂ A(i) those sharing i's label. Anchors without a
  positive contribute nothing (they would be −log 0); a batch with no positive at all gives
  a loss of exactly 0 that still carries a (zero) gradient.
* :func:`mscl_loss` — multi-modal SupCon: the N image features and the K de-duplicated label
  text features of the labels present in the batch are concatenated into N+K anchors and fed
  to :func:`supcon_loss`.
* :func:`infonce_loss` — CLIP's symmetric image–text loss over the N (image, label text)
  pairs of the batch: images→texts and texts→images cross-entropy, averaged. Texts of
  repeated labels are repeated, so same-label pairs act as (false) negatives, as in CLIP.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from semreg.errors import ClassifierError

__all__ = ["clip_pair_loss", "infonce_loss", "mscl_loss", "supcon_loss"]


def _check_tau(tau: float) -> None:
    if not (isinstance(tau, int | float) and math.isfinite(tau) and tau > 0):
        raise ClassifierError(f"temperature tau must be a finite number > 0, got {tau!r}")


def _check_features(feats: Tensor, name: str) -> None:
    if not isinstance(feats, Tensor) or feats.ndim != 2:
        raise ClassifierError(
            f"{name} must be a 2-D tensor (N, E), got {getattr(feats, 'shape', feats)}"
        )
    if feats.shape[0] == 0:
        raise ClassifierError(f"{name} is an empty batch")
    if not feats.is_floating_point():
        raise ClassifierError(f"{name} must be floating point, got {feats.dtype}")


def _check_labels(labels: Tensor, n: int, name: str = "labels") -> None:
    if not isinstance(labels, Tensor) or labels.ndim != 1 or labels.shape[0] != n:
        raise ClassifierError(
            f"{name} must be a 1-D tensor of length {n}, got {getattr(labels, 'shape', labels)}"
        )
    if labels.dtype not in (torch.int64, torch.int32, torch.int16, torch.uint8):
        raise ClassifierError(f"{name} must be integer, got {labels.dtype}")


def supcon_loss(
    features: Tensor, labels: Tensor, tau: float = 0.1, reduction: str = "mean"
) -> Tensor:
    """Supervised contrastive loss over all anchors of one batch.

    Args:
        features: (M, E) float, L2-normalised rows.
        labels: (M,) integer labels; equal labels are positives of each other.
        tau: temperature (> 0).
        reduction: ``"sum"`` (Σ over anchors, the issue's formula) or ``"mean"`` (divided by
            the number of anchors that have at least one positive; 0 when none has).

    Returns:
        Scalar tensor. Finite for any batch: anchors with no positive are skipped.
    """
    _check_features(features, "features")
    _check_labels(labels, features.shape[0])
    _check_tau(tau)
    if reduction not in ("sum", "mean"):
        raise ClassifierError(f"reduction must be 'sum' or 'mean', got {reduction!r}")
    m = features.shape[0]
    logits = features @ features.T / tau  # (M, M)
    eye = torch.eye(m, dtype=torch.bool, device=features.device)
    same = labels[:, None] == labels[None, :]
    pos = same & ~eye  # B(i)
    neg_inf = torch.finfo(logits.dtype).min
    # log Σ_{a∈A(i)} exp(s_ia): mask out the diagonal.
    log_den = torch.logsumexp(logits.masked_fill(eye, neg_inf), dim=1)
    n_pos = pos.sum(dim=1)
    has_pos = n_pos > 0
    # log Σ_{b∈B(i)} exp(s_ib); rows without positives are filled with a dummy finite value.
    log_num = torch.logsumexp(logits.masked_fill(~pos, neg_inf), dim=1)
    per_anchor = -(log_num - torch.log(n_pos.clamp(min=1).to(logits.dtype)) - log_den)
    per_anchor = torch.where(has_pos, per_anchor, torch.zeros_like(per_anchor))
    total = per_anchor.sum()
    if reduction == "sum":
        return total
    return total / has_pos.sum().clamp(min=1).to(logits.dtype)


def mscl_loss(
    image_features: Tensor,
    labels: Tensor,
    text_features: Tensor,
    tau: float = 0.1,
    reduction: str = "mean",
) -> Tensor:
    """Multi-modal supervised contrastive loss (images and label texts in one SupCon batch).

    Args:
        image_features: (N, E) L2-normalised image embeddings.
        labels: (N,) integer class ids in ``[0, C)``.
        text_features: (C, E) L2-normalised text embeddings of every class prompt; only the
            K distinct classes present in ``labels`` are used (de-duplicated).
        tau: temperature (> 0).
        reduction: ``"sum"`` or ``"mean"`` over the N+K anchors (see :func:`supcon_loss`).

    Returns:
        Scalar tensor.
    """
    _check_features(image_features, "image_features")
    _check_features(text_features, "text_features")
    _check_labels(labels, image_features.shape[0])
    if text_features.shape[1] != image_features.shape[1]:
        raise ClassifierError(
            f"image and text features differ in width: {image_features.shape[1]} vs "
            f"{text_features.shape[1]}"
        )
    if int(labels.min()) < 0 or int(labels.max()) >= text_features.shape[0]:
        raise ClassifierError(f"labels must lie in [0, {text_features.shape[0]})")
    classes = torch.unique(labels.long())  # K sorted distinct labels
    feats = torch.cat([image_features, text_features[classes]], dim=0)
    all_labels = torch.cat([labels.long(), classes], dim=0)
    return supcon_loss(feats, all_labels, tau=tau, reduction=reduction)


def infonce_loss(
    image_features: Tensor, labels: Tensor, text_features: Tensor, tau: float = 0.1
) -> Tensor:
    """CLIP's symmetric InfoNCE over the N (image, label text) pairs of the batch.

    Args:
        image_features: (N, E) L2-normalised image embeddings.
        labels: (N,) integer class ids in ``[0, C)``.
        text_features: (C, E) L2-normalised class text embeddings; pair j uses row labels[j].
        tau: temperature (> 0).

    Returns:
        Scalar: ½ (CE(S, I) + CE(Sᵀ, I)) with S_ij = φ_img_i · φ_txt_{y_j} / τ.
    """
    _check_features(image_features, "image_features")
    _check_features(text_features, "text_features")
    _check_labels(labels, image_features.shape[0])
    _check_tau(tau)
    if text_features.shape[1] != image_features.shape[1]:
        raise ClassifierError("image and text features differ in width")
    if int(labels.min()) < 0 or int(labels.max()) >= text_features.shape[0]:
        raise ClassifierError(f"labels must lie in [0, {text_features.shape[0]})")
    return clip_pair_loss(image_features, text_features[labels.long()], tau=tau)


def clip_pair_loss(a: Tensor, b: Tensor, tau: float = 0.1) -> Tensor:
    """Symmetric InfoNCE between paired rows of ``a`` (N, E) and ``b`` (N, E): row i of each
    is the positive of row i of the other, every other row a negative. Symmetric in a, b."""
    _check_features(a, "a")
    _check_features(b, "b")
    _check_tau(tau)
    if a.shape != b.shape:
        raise ClassifierError(f"paired features must have equal shapes, got {a.shape} vs {b.shape}")
    logits = a @ b.T / tau
    target = torch.arange(logits.shape[0], device=logits.device)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target))
