"""Building blocks of the mapper: a compact ResNet-18 trunk and UNet encoder/decoder stages.

The trunk is ResNet-18's layout (7×7 stride-2 stem, 3×3 max-pool, four stages of two basic
blocks, strides 1, 2, 2, 2) with configurable widths; torchvision's does not import beside
the CPU torch build this project pins, and the embedded default is small enough to train on
a CPU. The UNet parts are plain conv–BN–ReLU pairs with stride-2 downsampling and bilinear
upsampling (no transposed convolutions in the decoders: they checkerboard on 5 cm grids).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["BasicBlock", "ConvBlock", "ResNetTrunk", "UNetDecoder", "UNetEncoder"]


def conv_bn(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    """k×k conv (no bias) → BatchNorm → ReLU."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class ConvBlock(nn.Module):
    """Two 3×3 conv–BN–ReLU layers, the first with ``stride``."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.body = nn.Sequential(conv_bn(cin, cout, stride), conv_bn(cout, cout))

    def forward(self, x: Tensor) -> Tensor:
        return self.body(x)


class BasicBlock(nn.Module):
    """ResNet basic block: two 3×3 convs with an identity (or 1×1 strided) shortcut."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = conv_bn(cin, cout, stride)
        self.conv2 = nn.Sequential(
            nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout)
        )
        self.short: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.short = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.conv2(self.conv1(x)) + self.short(x), inplace=True)


class ResNetTrunk(nn.Module):
    """ResNet-18 layout with widths ``widths`` (4 stages); returns the stride-4 and stride-8
    maps ``(B, w0, S/4, S/4)`` and ``(B, w1, S/8, S/8)`` (the later stages' receptive field
    is folded back into the stride-8 map by upsampling and adding)."""

    def __init__(self, widths: Sequence[int] = (16, 32, 64, 96)) -> None:
        super().__init__()
        w = [int(v) for v in widths]
        self.stem = nn.Sequential(
            nn.Conv2d(3, w[0], 7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(w[0]),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, stride=2, padding=1),
        )
        self.layer1 = nn.Sequential(BasicBlock(w[0], w[0]), BasicBlock(w[0], w[0]))
        self.layer2 = nn.Sequential(BasicBlock(w[0], w[1], 2), BasicBlock(w[1], w[1]))
        self.layer3 = nn.Sequential(BasicBlock(w[1], w[2], 2), BasicBlock(w[2], w[2]))
        self.layer4 = nn.Sequential(BasicBlock(w[2], w[3], 2), BasicBlock(w[3], w[3]))
        self.lat3 = nn.Conv2d(w[2], w[1], 1)
        self.lat4 = nn.Conv2d(w[3], w[1], 1)
        self.widths = tuple(w)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        s4 = self.layer1(self.stem(x))
        s8 = self.layer2(s4)
        s16 = self.layer3(s8)
        s32 = self.layer4(s16)
        size = s8.shape[-2:]
        up3 = F.interpolate(self.lat3(s16), size=size, mode="bilinear", align_corners=False)
        up4 = F.interpolate(self.lat4(s32), size=size, mode="bilinear", align_corners=False)
        return s4, s8 + up3 + up4


class UNetEncoder(nn.Module):
    """Top-down encoder: an input block at the given resolution, then stride-2 blocks.

    ``widths`` (n levels) → features at 1, 1/2, … 1/2^(n-1) of the input size.
    """

    def __init__(self, cin: int, widths: Sequence[int]) -> None:
        super().__init__()
        w = [int(v) for v in widths]
        self.levels = nn.ModuleList([ConvBlock(cin, w[0])])
        for a, b in itertools.pairwise(w):
            self.levels.append(ConvBlock(a, b, stride=2))
        self.widths = tuple(w)

    def forward(self, x: Tensor) -> list[Tensor]:
        out = []
        for level in self.levels:
            x = level(x)
            out.append(x)
        return out


class UNetDecoder(nn.Module):
    """Decoder from the coarsest merged level up to the finest, with skip connections,
    ending in a 1×1 head of ``cout`` logits."""

    def __init__(self, widths: Sequence[int], cout: int) -> None:
        super().__init__()
        w = [int(v) for v in widths]  # finest → coarsest
        self.ups = nn.ModuleList()
        for i in range(len(w) - 1, 0, -1):
            self.ups.append(ConvBlock(w[i] + w[i - 1], w[i - 1]))
        self.head = nn.Conv2d(w[0], cout, 1)

    def forward(self, skips: Sequence[Tensor]) -> Tensor:
        x = skips[-1]
        for up, skip in zip(self.ups, reversed(skips[:-1]), strict=True):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = up(torch.cat([x, skip], dim=1))
        return self.head(x)
