"""The embedded image–text backbone: a small CPU-friendly CNN image tower plus projections.

Image tower (input S×S, default 128): a stride-2 stem and three stride-2 stages of two 3×3
conv–BN–ReLU layers (the second residual), widths ``widths`` = (24, 48, 96, 192) by default:

=========  ==================  ============
level      shape (S = 128)     stride
=========  ==================  ============
``stem``   (B, 24, 64, 64)     2
``stage1`` (B, 48, 32, 32)     4
``stage2`` (B, 96, 16, 16)     8
``stage3`` (B, 192, 8, 8)      16
``pooled`` (B, 192)            global mean
=========  ==================  ============

The text tower is not here: the classifier feeds cached prompt features (MiniLM or a table)
through the text projection ``tproj``; both projections are linear, as in CLIP.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from semreg.errors import ClassifierError

__all__ = ["EmbeddedBackbone"]

# Channel statistics of simulator views would be data-dependent; ImageNet's are a neutral,
# fixed choice, recorded in the checkpoint config.
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def _conv_bn(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class _Stage(nn.Module):
    """Downsampling conv followed by a residual conv."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.down = _conv_bn(cin, cout, 2)
        self.conv = nn.Sequential(
            nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout)
        )
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        y = self.down(x)
        return self.act(y + self.conv(y))


class EmbeddedBackbone(nn.Module):
    """Small CNN image tower with linear visual/text projections (see module docstring).

    Args:
        input_size: square input side S in pixels (multiple of 16, ≥ 32).
        widths: channels of stem and the three stages.
        embed_dim: E, width of the joint embedding space.
        text_dim: T, width of the cached pre-projection text features.
        seed: initialisation seed (weights are a deterministic function of it).
    """

    name = "embedded"
    level_names = ("stem", "stage1", "stage2", "stage3")

    def __init__(
        self,
        input_size: int = 64,
        widths: Sequence[int] = (24, 48, 96, 192),
        embed_dim: int = 128,
        text_dim: int = 384,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if input_size < 32 or input_size % 16:
            raise ClassifierError(f"input_size must be a multiple of 16 and ≥ 32, got {input_size}")
        widths = tuple(int(w) for w in widths)
        if len(widths) != 4 or min(widths) <= 0:
            raise ClassifierError(f"widths must be 4 positive ints, got {widths}")
        if embed_dim <= 0 or text_dim <= 0:
            raise ClassifierError("embed_dim and text_dim must be positive")
        self.input_size = int(input_size)
        self.widths = widths
        self.embed_dim = int(embed_dim)
        self.text_dim = int(text_dim)
        self.seed = int(seed)
        self.pixel_mean = _MEAN
        self.pixel_std = _STD
        # Seeded init without touching the caller's global RNG state.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.stem = _conv_bn(3, widths[0], 2)
            self.stage1 = _Stage(widths[0], widths[1])
            self.stage2 = _Stage(widths[1], widths[2])
            self.stage3 = _Stage(widths[2], widths[3])
            self.vproj = nn.Linear(widths[3], self.embed_dim)
            self.tproj = nn.Linear(self.text_dim, self.embed_dim)
            nn.init.orthogonal_(self.tproj.weight)
            nn.init.zeros_(self.tproj.bias)

    @property
    def pooled_dim(self) -> int:
        """F, width of the pooled trunk feature."""
        return self.widths[3]

    def image_levels(self, x: Tensor) -> dict[str, Tensor]:
        """x (B, 3, S, S) normalised → {"stem", "stage1", "stage2", "stage3", "pooled"}."""
        stem = self.stem(x)
        s1 = self.stage1(stem)
        s2 = self.stage2(s1)
        s3 = self.stage3(s2)
        return {"stem": stem, "stage1": s1, "stage2": s2, "stage3": s3, "pooled": s3.mean((2, 3))}

    def project_image(self, pooled: Tensor) -> Tensor:
        """(B, F) → (B, E), not normalised."""
        return self.vproj(pooled)

    def project_text(self, text: Tensor) -> Tensor:
        """(K, T) → (K, E), not normalised."""
        return self.tproj(text)

    def encode_prompts(self, prompts: Sequence[str]) -> Tensor | None:
        """The embedded backbone has no text tower of its own."""
        return None

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """{"trunk", "vproj", "tproj"} parameter lists."""
        trunk = [
            p for m in (self.stem, self.stage1, self.stage2, self.stage3) for p in m.parameters()
        ]
        return {
            "trunk": trunk,
            "vproj": list(self.vproj.parameters()),
            "tproj": list(self.tproj.parameters()),
        }

    def trunk_modules(self) -> list[nn.Module]:
        """Modules of the trunk (for switching BatchNorm to eval when the trunk is frozen)."""
        return [self.stem, self.stage1, self.stage2, self.stage3]

    def config(self) -> dict[str, Any]:
        """Arguments that rebuild this backbone."""
        return {
            "input_size": self.input_size,
            "widths": list(self.widths),
            "embed_dim": self.embed_dim,
            "text_dim": self.text_dim,
            "seed": self.seed,
        }
