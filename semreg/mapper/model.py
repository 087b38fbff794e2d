"""RegionMapperNet: one RGB-D view (+ the region classifier's features) → egocentric logits.

Data flow (S = image side, P = ego grid padded to a multiple of 8, see :mod:`.lift`)::

    depth (B,1,S,S) ─► cells ─► top-down obstacle/explored (B,2,P,P) ─► depth UNet encoder
    rgb (B,3,S,S) ─► ResNet-18 trunk (S/4) ─► lift by depth into (P/2)² ─► RGB UNet encoder
    rgb ─► classifier tower ─► spatial: levels ─► transposed convs to S/4 ─► lift ─► encoder
                             └► repeated: embedding ─► tiled over the (P/8)² bottleneck
    occupancy merge (RGB + depth) ─► decoder ─► 2 logits (occupancy, explored)  (B,2,L,L)
    region merge (RGB + depth + classifier) ─► decoder ─► C logits               (B,C,L,L)

The seed's RGB branch learns the image → top-down transform implicitly; here the RGB-D
variants lift image features into the cells their depth points fall in (a fixed, exact
geometry the network need not learn from a CPU-sized dataset), and only the RGB-only
ablation learns the transform (bilinear resize of the image-plane features followed by
convolutions, as the seed does). Both decoders see the whole padded window, so they can
anticipate occluded occupancy and regions.
"""

from __future__ import annotations

from typing import Any, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semreg.errors import MapperError
from semreg.geometry import Intrinsics
from semreg.mapper.config import ClassifierMode, FeatureInjection, MapperConfig
from semreg.mapper.lift import PaddedGrid, depth_cells, lift_features, pixel_rays, topdown_depth
from semreg.mapper.nets import ConvBlock, ResNetTrunk, UNetDecoder, UNetEncoder

__all__ = ["RegionMapperNet"]

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def _upsampler(cin: int, cout: int, factor: int) -> nn.Sequential:
    """Transposed convolutions (×2 each) from ``cin`` to ``cout`` channels, ×``factor``."""
    layers: list[nn.Module] = []
    c = cin
    while factor > 1:
        layers += [nn.ConvTranspose2d(c, cout, 4, stride=2, padding=1), nn.ReLU(inplace=True)]
        c, factor = cout, factor // 2
    if c != cout:
        layers += [nn.Conv2d(c, cout, 1), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class RegionMapperNet(nn.Module):
    """The network of :class:`semreg.mapper.NeuralMapper` (see module docstring).

    Args:
        config: the network config.
        classifier: a ``semreg.classify.RegionClassifier`` whose image tower is injected
            (required when ``config.injects``); kept frozen unless ``config.classifier`` is
            ``finetune``.
    """

    def __init__(self, config: MapperConfig, classifier: nn.Module | None = None) -> None:
        super().__init__()
        self.config = config
        cfg = config
        if cfg.injects and classifier is None:
            raise MapperError("this mapper config injects classifier features: pass a classifier")
        self.grid = PaddedGrid(cfg.map_size, cfg.resolution)
        k = Intrinsics.from_hfov(cfg.image_size, cfg.image_size, cfg.hfov_deg)
        self.rays1: Tensor
        self.rays2: Tensor
        self.mean: Tensor
        self.std: Tensor
        self.register_buffer("rays1", pixel_rays(k, 1), persistent=False)
        self.register_buffer("rays2", pixel_rays(k, 2), persistent=False)
        self.camera_height = cfg.camera_height
        self.pitch = 0.0
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)
        w = cfg.topdown_widths
        lift = cfg.lift_channels
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.depth_enc = UNetEncoder(2, w) if cfg.uses_depth else None
            self.trunk = ResNetTrunk(cfg.trunk_widths) if cfg.uses_rgb else None
            tw = cfg.trunk_widths
            self.img_proj = nn.Conv2d(tw[0] + tw[1], lift, 1) if cfg.uses_rgb else None
            self.rgb_enc = UNetEncoder(lift + 1, w[1:]) if cfg.uses_rgb else None
            self.rgb_full = ConvBlock(w[1], w[0]) if cfg.uses_rgb and not cfg.uses_depth else None
            self.cls_up = nn.ModuleDict()
            self.cls_enc: UNetEncoder | None = None
            self.cls_rep: nn.Module | None = None
            if cfg.injects:
                assert classifier is not None
                dims, strides = self._classifier_shapes(classifier)
                if cfg.features is FeatureInjection.SPATIAL:
                    for lv in cfg.spatial_levels:
                        factor = strides[lv] // 4
                        self.cls_up[lv] = _upsampler(dims[lv], lift, max(factor, 1))
                    self.cls_fuse = nn.Conv2d(lift * len(cfg.spatial_levels), lift, 1)
                    self.cls_enc = UNetEncoder(lift + 1, w[1:])
                else:
                    self.cls_rep = nn.Sequential(nn.Linear(dims["embedding"], w[3]), nn.ReLU())
            cls_w = [0, 0, 0, 0]
            if self.cls_enc is not None:
                cls_w = [0, w[1], w[2], w[3]]
            elif self.cls_rep is not None:
                cls_w = [0, 0, 0, w[3]]
            occ_in, reg_in = [], []
            for lvl in range(4):
                d = w[lvl] if cfg.uses_depth else 0
                r = w[lvl] if cfg.uses_rgb and (lvl > 0 or not cfg.uses_depth) else 0
                occ_in.append(d + r)
                reg_in.append(d + r + cls_w[lvl])
            self.occ_merge = nn.ModuleList([ConvBlock(c, w[i]) for i, c in enumerate(occ_in)])
            self.reg_merge = nn.ModuleList([ConvBlock(c, w[i]) for i, c in enumerate(reg_in)])
            self.occ_dec = UNetDecoder(w, 2)
            self.reg_dec = UNetDecoder(w, cfg.num_classes)
        self.classifier = classifier if cfg.injects else None
        if self.classifier is not None:
            # Finetuning trains what the injection reads: the image trunk, and the visual
            # projection only when the embedding is injected; the text side never.
            used: set[int] = set()
            if cfg.classifier is ClassifierMode.FINETUNE:
                groups = cast(Any, self.classifier).bb.parameter_groups()
                names = ["trunk"] + (["vproj"] if cfg.features is FeatureInjection.REPEATED else [])
                used = {id(p) for g in names for p in groups[g]}
            for p in self.classifier.parameters():
                p.requires_grad_(id(p) in used)

    def set_camera(self, intrinsics: Intrinsics, camera_height: float, pitch: float = 0.0) -> None:
        """Lift with another camera: ``intrinsics`` of the S x S network input (a stream's
        camera resampled to it, :meth:`Intrinsics.scaled`), its mount ``camera_height``
        (m) and ``pitch`` (rad, positive down). The geometry is then exact for that camera;
        the learned features were trained on the config's camera only."""
        S = self.config.image_size
        if (intrinsics.width, intrinsics.height) != (S, S):
            raise MapperError(f"intrinsics must be of the {S}x{S} network input")
        device = self.rays1.device
        self.rays1 = pixel_rays(intrinsics, 1).to(device)
        self.rays2 = pixel_rays(intrinsics, 2).to(device)
        self.camera_height = float(camera_height)
        self.pitch = float(pitch)

    # ------------------------------------------------------------------ helpers
    def _classifier_shapes(self, clf: nn.Module) -> tuple[dict[str, int], dict[str, int]]:
        """Channels and strides (w.r.t. the mapper's image) of the injected levels."""
        s = self.config.image_size
        with torch.no_grad():
            maps = self._classifier_levels(clf, torch.zeros(1, 3, s, s), grad=False)
        dims = {k: int(v.shape[1]) for k, v in maps.items()}
        strides = {k: s // int(v.shape[-1]) for k, v in maps.items() if v.ndim == 4}
        return dims, strides

    def _classifier_levels(self, clf: Any, rgb01: Tensor, grad: bool) -> dict[str, Tensor]:
        from semreg.classify.model import LEVEL_ALIASES

        with torch.set_grad_enabled(grad):
            x = clf.normalise(rgb01)
            maps = clf.bb.image_levels(x)
            out = {lv: maps[LEVEL_ALIASES.get(lv, lv)] for lv in self.config.spatial_levels}
            out["embedding"] = clf.embed_pooled(maps["pooled"])
        return out

    def train(self, mode: bool = True) -> RegionMapperNet:
        """Train mode, except a frozen classifier stays in eval (its BatchNorm statistics
        are those it was trained with)."""
        super().train(mode)
        if self.classifier is not None and self.config.classifier is ClassifierMode.FROZEN:
            self.classifier.eval()
        return self

    # ------------------------------------------------------------------ forward
    def forward(self, rgb: Tensor, depth: Tensor) -> tuple[Tensor, Tensor]:
        """rgb (B, 3, S, S) float in [0, 1], depth (B, 1, S, S) metres (0 = no return) →
        ``(geometry, regions)`` logits (B, 2, L, L) (occupancy, explored) and (B, C, L, L)."""
        geometry, regions, _ = self.run(rgb, depth)
        return geometry, regions

    def classifier_tower(self, rgb: Tensor) -> dict[str, Tensor]:
        """The injected classifier's levels for rgb (B, 3, S, S) in [0, 1] (the spatial
        levels and ``"embedding"`` (B, E) unit rows), to hand back to :meth:`run` so one
        tower pass serves both the frame's distribution and the map."""
        if self.classifier is None:
            raise MapperError("this mapper injects no classifier features")
        return self._classifier_levels(self.classifier, rgb, grad=self._finetuning())

    def run(
        self, rgb: Tensor, depth: Tensor, tower: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """:meth:`forward` plus the depth top-down explored channel (B, L, L) the depth
        branch lifted (None without depth), so callers need not lift the depth twice;
        ``tower`` is :meth:`classifier_tower` of the same ``rgb``, reused when given."""
        cfg, grid = self.config, self.grid
        S = cfg.image_size
        if rgb.ndim != 4 or rgb.shape[1:] != (3, S, S):
            raise MapperError(f"rgb must be (B, 3, {S}, {S}), got {tuple(rgb.shape)}")
        if depth.shape != (rgb.shape[0], 1, S, S):
            raise MapperError(f"depth must be (B, 1, {S}, {S}), got {tuple(depth.shape)}")
        band = (cfg.obstacle_low, cfg.obstacle_high)
        d_lv: list[Tensor] | None = None
        r_lv: list[Tensor] | None = None
        c_lv: list[Tensor | None] = [None, None, None, None]
        td_explored: Tensor | None = None
        if self.depth_enc is not None:
            flat, height, valid = depth_cells(
                depth[:, 0], self.rays1, grid, self.camera_height, cfg.max_depth, pitch=self.pitch
            )
            td = topdown_depth(flat, height, valid, grid, band)
            td_explored = grid.crop(td[:, 1])
            d_lv = self.depth_enc(td)
        if self.trunk is not None:
            assert self.img_proj is not None and self.rgb_enc is not None
            s4, s8 = self.trunk((rgb - self.mean) / self.std)
            s8u = F.interpolate(s8, size=s4.shape[-2:], mode="bilinear", align_corners=False)
            img = self.img_proj(torch.cat([s4, s8u], dim=1))
            cls_img = self._spatial_features(rgb, s4.shape[-2:], tower)
            if cfg.uses_depth:
                flat2, _, valid2 = depth_cells(
                    depth[:, 0, ::2, ::2],
                    self.rays2,
                    grid,
                    self.camera_height,
                    cfg.max_depth,
                    pitch=self.pitch,
                )
                both = img if cls_img is None else torch.cat([img, cls_img], dim=1)
                size2 = (S // 2, S // 2)
                both = F.interpolate(both, size=size2, mode="bilinear", align_corners=False)
                lifted = lift_features(both, flat2, valid2, grid, scale=2)
                n = img.shape[1]
                count = lifted[:, -1:]
                rgb_td = torch.cat([lifted[:, :n], count], dim=1)
                cls_td = None if cls_img is None else torch.cat([lifted[:, n:-1], count], dim=1)
            else:
                half = (grid.size // 2, grid.size // 2)
                ones = img.new_ones(img.shape[0], 1, *img.shape[-2:])
                rgb_td = F.interpolate(
                    torch.cat([img, ones], 1), size=half, mode="bilinear", align_corners=False
                )
                cls_td = None
                if cls_img is not None:
                    cls_td = F.interpolate(
                        torch.cat([cls_img, ones], 1),
                        size=half,
                        mode="bilinear",
                        align_corners=False,
                    )
            enc = self.rgb_enc(rgb_td)
            if self.rgb_full is not None:
                full = F.interpolate(
                    enc[0], size=(grid.size, grid.size), mode="bilinear", align_corners=False
                )
                r_lv = [self.rgb_full(full), *enc]
            else:
                r_lv = [enc[0].new_zeros(0), *enc]
            if cls_td is not None and self.cls_enc is not None:
                c_lv = [None, *self.cls_enc(cls_td)]
            elif self.cls_rep is not None:
                emb = self._classifier_embedding(rgb, tower)
                bott = enc[-1]
                c_lv[3] = self.cls_rep(emb)[:, :, None, None].expand(-1, -1, *bott.shape[-2:])
        occ_levels, reg_levels = [], []
        for lvl in range(4):
            parts: list[Tensor] = []
            if d_lv is not None:
                parts.append(d_lv[lvl])
            if r_lv is not None and (lvl > 0 or self.rgb_full is not None):
                parts.append(r_lv[lvl])
            occ_levels.append(self.occ_merge[lvl](torch.cat(parts, dim=1)))
            extra = c_lv[lvl]
            reg_parts = parts if extra is None else [*parts, extra]
            reg_levels.append(self.reg_merge[lvl](torch.cat(reg_parts, dim=1)))
        geometry = grid.crop(self.occ_dec(occ_levels))
        regions = grid.crop(self.reg_dec(reg_levels))
        return geometry, regions, td_explored

    def _finetuning(self) -> bool:
        return self.config.classifier is ClassifierMode.FINETUNE and self.training

    def _spatial_features(
        self, rgb: Tensor, size: Any, tower: dict[str, Tensor] | None = None
    ) -> Tensor | None:
        if self.config.features is not FeatureInjection.SPATIAL or self.classifier is None:
            return None
        maps = tower if tower is not None else self.classifier_tower(rgb)
        ups = []
        for lv in self.config.spatial_levels:
            u = self.cls_up[lv](maps[lv])
            if u.shape[-2:] != size:
                u = F.interpolate(u, size=size, mode="bilinear", align_corners=False)
            ups.append(u)
        return torch.relu(self.cls_fuse(torch.cat(ups, dim=1)))

    def _classifier_embedding(self, rgb: Tensor, tower: dict[str, Tensor] | None = None) -> Tensor:
        return (tower if tower is not None else self.classifier_tower(rgb))["embedding"]
