"""Batched, seeded image augmentation in plain torch (no torchvision here).

One affine warp per image (random zoom-in crop, translation inside the image, horizontal
flip) via ``affine_grid``/``grid_sample``, then brightness/contrast jitter.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from semreg.errors import ClassifierError

__all__ = ["Augment", "to_float"]


def to_float(images: Tensor) -> Tensor:
    """(B, S, S, 3) uint8 → (B, 3, S, S) float32 in [0, 1]."""
    return images.permute(0, 3, 1, 2).float().div_(255.0)


@dataclass(frozen=True)
class Augment:
    """Augmentation strengths.

    Attributes:
        min_scale: smallest crop side as a fraction of the image side (1 = no crop).
        flip: mirror left–right with probability ½.
        brightness: multiplicative brightness jitter ±brightness.
        contrast: contrast jitter ±contrast around the per-image mean.
    """

    min_scale: float = 0.8
    flip: bool = True
    brightness: float = 0.1
    contrast: float = 0.1

    def __post_init__(self) -> None:
        if not 0.1 <= self.min_scale <= 1.0:
            raise ClassifierError(f"min_scale must lie in [0.1, 1], got {self.min_scale}")
        if not (0 <= self.brightness < 1 and 0 <= self.contrast < 1):
            raise ClassifierError("brightness and contrast jitter must lie in [0, 1)")

    def __call__(self, x: Tensor, gen: torch.Generator) -> Tensor:
        """x (B, 3, S, S) float in [0, 1] → augmented copy, same shape, clamped to [0, 1]."""
        b = x.shape[0]
        scale = self.min_scale + (1 - self.min_scale) * torch.rand(b, generator=gen)
        tx = (1 - scale) * (2 * torch.rand(b, generator=gen) - 1)
        ty = (1 - scale) * (2 * torch.rand(b, generator=gen) - 1)
        sx = scale
        if self.flip:
            sx = torch.where(torch.rand(b, generator=gen) < 0.5, -scale, scale)
        theta = torch.zeros(b, 2, 3)
        theta[:, 0, 0] = sx
        theta[:, 1, 1] = scale
        theta[:, 0, 2] = tx
        theta[:, 1, 2] = ty
        grid = F.affine_grid(theta, list(x.shape), align_corners=False)
        y = F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)
        if self.brightness > 0:
            y = y * (1 + self.brightness * (2 * torch.rand(b, 1, 1, 1, generator=gen) - 1))
        if self.contrast > 0:
            mean = y.mean(dim=(1, 2, 3), keepdim=True)
            c = 1 + self.contrast * (2 * torch.rand(b, 1, 1, 1, generator=gen) - 1)
            y = (y - mean) * c + mean
        return y.clamp_(0.0, 1.0)
