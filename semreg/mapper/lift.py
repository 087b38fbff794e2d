"""Batched torch geometry of the mapper: depth → ego cells, top-down grids, feature lifting.

Frames follow docs/ARCHITECTURE.md: camera OpenCV (x right, y down, z forward) at
``camera_height`` metres, looking along base +x; base x forward, y left, z up from the floor;
ego map ``L x L`` cells of ``resolution`` metres, agent in cell ``(L - 1, L // 2)`` facing up.
The network works on the ego grid padded to a multiple of 8 (:class:`PaddedGrid`), so the
cell indices here are on that padded grid; :meth:`PaddedGrid.crop` returns to ``L x L``.

:func:`topdown_depth` equals :func:`semreg.geometry.project_depth_to_egocentric` cell for
cell on the unpadded window (tested), so training and the geometric baseline see one
projection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from semreg.errors import MapperError
from semreg.geometry import Intrinsics

__all__ = ["PaddedGrid", "depth_cells", "lift_features", "pixel_rays", "topdown_depth"]


@dataclass(frozen=True)
class PaddedGrid:
    """The ego grid ``L x L`` padded to ``P x P`` (P a multiple of 8) for the UNets.

    Extra rows go at the top (far from the agent), extra columns split left/right, so the
    agent's cell ``(L - 1, L // 2)`` becomes ``(P - 1, L // 2 + left)``.
    """

    map_size: int
    resolution: float

    @property
    def size(self) -> int:
        """P."""
        return int(math.ceil(self.map_size / 8) * 8)

    @property
    def top(self) -> int:
        """Rows added above the window."""
        return self.size - self.map_size

    @property
    def left(self) -> int:
        """Columns added left of the window."""
        return (self.size - self.map_size) // 2

    def crop(self, x: Tensor) -> Tensor:
        """(..., P, P) → (..., L, L)."""
        L = self.map_size
        return x[..., self.top : self.top + L, self.left : self.left + L]

    def pad(self, x: Tensor) -> Tensor:
        """(..., L, L) → (..., P, P) with zeros outside the window."""
        P, L = self.size, self.map_size
        out = x.new_zeros((*x.shape[:-2], P, P))
        out[..., self.top : self.top + L, self.left : self.left + L] = x
        return out


def pixel_rays(intrinsics: Intrinsics, stride: int = 1) -> Tensor:
    """(h, w, 2) float32 ``(x/z, y/z)`` of the pixel centres ``(v·s + 0.5, u·s + 0.5)`` for
    every ``stride``-th row and column (OpenCV camera frame)."""
    if stride < 1:
        raise MapperError(f"stride must be >= 1, got {stride}")
    k = intrinsics
    us = (torch.arange(0, k.width, stride, dtype=torch.float64) + 0.5 - k.cx) / k.fx
    vs = (torch.arange(0, k.height, stride, dtype=torch.float64) + 0.5 - k.cy) / k.fy
    vv, uu = torch.meshgrid(vs, us, indexing="ij")
    return torch.stack([uu, vv], dim=-1).float()


def depth_cells(
    depth: Tensor,
    rays: Tensor,
    grid: PaddedGrid,
    camera_height: float,
    max_depth: float,
    min_depth: float = 1e-3,
    pitch: float = 0.0,
) -> tuple[Tensor, Tensor, Tensor]:
    """Padded-grid cell of every depth pixel.

    The camera sits ``camera_height`` metres above the floor, its optical axis tilted down by
    ``pitch`` radians (0 = level), as in :func:`semreg.geometry.camera_to_base`.

    Args:
        depth: (B, h, w) z-depth metres (0 = no return), sampled at the ``rays`` pixels.
        rays: (h, w, 2) from :func:`pixel_rays`.

    Returns:
        ``flat`` (B, h, w) int64 index ``row · P + col`` (0 where invalid), ``height``
        (B, h, w) metres above the floor, ``valid`` (B, h, w) bool: a return within
        ``[min_depth, max_depth]`` whose cell lies inside the padded grid.
    """
    if depth.ndim != 3 or depth.shape[1:] != rays.shape[:2]:
        raise MapperError(f"depth {tuple(depth.shape)} does not fit rays {tuple(rays.shape)}")
    d = depth.float()
    x = rays[..., 0] * d  # camera right
    y = rays[..., 1] * d  # camera down
    fwd, left, up = d, -x, -y
    if pitch != 0.0:
        c, s = math.cos(pitch), math.sin(pitch)
        fwd, up = c * fwd + s * up, -s * fwd + c * up
    up = up + camera_height
    P, res = grid.size, grid.resolution
    row = (P - 1) - torch.floor(fwd / res + 0.5)
    col = (grid.map_size // 2 + grid.left) - torch.floor(left / res + 0.5)
    valid = (d >= min_depth) & (d <= max_depth) & (row >= 0) & (row < P) & (col >= 0) & (col < P)
    flat = torch.where(valid, row * P + col, torch.zeros_like(row)).long()
    return flat, up, valid


def topdown_depth(
    flat: Tensor, height: Tensor, valid: Tensor, grid: PaddedGrid, band: tuple[float, float]
) -> Tensor:
    """(B, 2, P, P) float32 0/1: channel 0 obstacle (a point with height in ``band``),
    channel 1 explored (a point at or below the band's top) — the geometric projection."""
    B, P = flat.shape[0], grid.size
    lo, hi = band
    obstacle = valid & (height >= lo) & (height <= hi)
    seen = valid & (height <= hi)
    out = torch.zeros(B, 2, P * P, dtype=torch.float32, device=flat.device)
    idx = flat.reshape(B, -1)
    out[:, 0].scatter_add_(1, idx, obstacle.reshape(B, -1).float())
    out[:, 1].scatter_add_(1, idx, seen.reshape(B, -1).float())
    return (out > 0).float().reshape(B, 2, P, P)


def lift_features(
    feats: Tensor, flat: Tensor, valid: Tensor, grid: PaddedGrid, scale: int
) -> Tensor:
    """Scatter-mean image-plane features into a top-down grid ``scale`` times coarser.

    Args:
        feats: (B, F, h, w) features at the depth samples' pixels.
        flat, valid: (B, h, w) from :func:`depth_cells` on the padded grid.
        scale: 1, 2, 4 … (cells of ``scale · resolution`` metres).

    Returns:
        (B, F + 1, P / scale, P / scale): the mean feature of the points in each cell (0 where
        none) and ``log(1 + count)`` as the last channel, so the network knows where the
        image said something. Differentiable in ``feats``.
    """
    B, F, _h, _w = feats.shape
    P = grid.size
    if P % scale:
        raise MapperError(f"scale {scale} does not divide the padded grid {P}")
    g = P // scale
    row, col = flat // P, flat % P
    cell = (row // scale) * g + (col // scale)
    base = (torch.arange(B, device=feats.device) * g * g).view(B, 1, 1)
    idx = (cell + base)[valid]
    vals = feats.permute(0, 2, 3, 1)[valid]  # (N, F)
    sums = feats.new_zeros(B * g * g, F).index_add_(0, idx, vals)
    counts = feats.new_zeros(B * g * g).index_add_(0, idx, torch.ones_like(idx, dtype=feats.dtype))
    mean = sums / counts.clamp(min=1.0)[:, None]
    out = torch.cat([mean, torch.log1p(counts)[:, None]], dim=1)
    return out.reshape(B, g, g, F + 1).permute(0, 3, 1, 2).contiguous()
