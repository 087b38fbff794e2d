"""NeuralMapper: the trained network behind the :class:`~semreg.online.ego.EgoMapper` protocol.

Output (2 + C, L, L) float32, agent in cell ``(L - 1, L // 2)`` facing up, 5 cm cells:

* channel 0: occupancy probability (sigmoid of the occupancy logit);
* channel 1: explored probability where it reaches ``explored_threshold``, 0 elsewhere, so
  the fusion's visibility weight is the network's confidence and cells it does not claim
  carry no evidence; cells where a depth point falls (the geometric projection) are explored
  with weight 1 whatever the network says (``geometric_explored``), so the mapper never
  sees less than the projection mappers, e.g. under depth noise it was not trained on;
* channels 2..: the region distribution (softmax) on explored cells, summing to one there;
  zero outside them (no region mass where nothing was seen).

Inputs are the stream's RGB-D: RGB is resized to the network's square input (bilinear,
antialiased; the injected classifier tower resamples the stream's own image to its input
size, as the classifier does standalone, so one tower pass can serve the pipeline's classify
stage too: :meth:`NeuralMapper.classify`), depth by nearest neighbour (so a missing return
never blends into a valid one), and the depth is lifted with the stream's own camera (any
pinhole intrinsics, aspect ratio, mount height and pitch: the geometry is exact, while the
learned features were trained on the config's square 90° level camera, the only one
measured). Depth that is NaN, ±inf or negative is read as "no return" (0), as a depth camera
reports holes; other bad input raises :class:`~semreg.errors.MapperError` before anything
runs.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from semreg.errors import MapperError
from semreg.geometry import Intrinsics
from semreg.mapper.checkpoint import load_mapper_checkpoint
from semreg.mapper.model import RegionMapperNet

__all__ = ["NeuralMapper", "SharedTowerClassifier", "shipped_mapper_path"]

_SHIPPED = {"embedded": "mapper_embedded.pt"}


def shipped_mapper_path(name: str = "embedded") -> Path:
    """Path of a mapper checkpoint shipped in ``semreg/assets`` (may be absent)."""
    if name not in _SHIPPED:
        raise MapperError(f"no shipped mapper {name!r}; known: {sorted(_SHIPPED)}")
    return Path(str(resources.files("semreg.assets").joinpath(_SHIPPED[name])))


def sanitize_depth(depth: NDArray[Any]) -> NDArray[np.float32]:
    """(H, W) float32 metres with NaN, ±inf and negative values set to 0 (no return)."""
    d = np.asarray(depth, dtype=np.float32)
    bad = ~np.isfinite(d) | (d < 0)
    return np.where(bad, np.float32(0.0), d) if bad.any() else d


class NeuralMapper:
    """Ego mapper running a :class:`RegionMapperNet` on one RGB-D frame (module docstring).

    Args:
        net: the trained network (put in eval mode).
        intrinsics: the stream's camera; its field of view must match the network's.
        threads: torch intra-op threads for inference (None = leave torch's setting).
    """

    feature_levels: tuple[str, ...] = ()

    def __init__(
        self,
        net: RegionMapperNet,
        intrinsics: Intrinsics,
        threads: int | None = None,
        camera_height: float | None = None,
        pitch: float = 0.0,
        geometric_explored: bool = True,
    ) -> None:
        cfg = net.config
        self.geometric_explored = bool(geometric_explored)
        # Digest of the tower as trained (before BatchNorm folding), to recognise the same
        # classifier elsewhere in the pipeline.
        self._classifier_digest = (
            _classifier_digest(net.classifier) if net.classifier is not None else None
        )
        self._last_tower: tuple[NDArray[np.uint8], dict[str, torch.Tensor]] | None = None
        self.net = fused_for_inference(net)
        s = cfg.image_size
        # The stream is resampled to the S x S input; lifting uses the stream's own camera.
        self.net.set_camera(
            intrinsics.scaled(s, s),
            cfg.camera_height if camera_height is None else camera_height,
            pitch,
        )
        self.config = cfg
        self.intrinsics = intrinsics
        self.map_size = cfg.map_size
        self.resolution = cfg.resolution
        self.num_classes = cfg.num_classes
        self.threads = threads

    @classmethod
    def from_pretrained(
        cls,
        name_or_path: str | os.PathLike[str] = "embedded",
        intrinsics: Intrinsics | None = None,
        threads: int | None = None,
        camera_height: float | None = None,
        pitch: float = 0.0,
    ) -> NeuralMapper:
        """Load the shipped checkpoint (``"embedded"``) or a checkpoint file; ``intrinsics``
        (the stream's camera) default to the trained camera at its trained image size, the
        mount (``camera_height`` m, ``pitch`` rad) to the trained level camera."""
        if isinstance(name_or_path, str) and name_or_path in _SHIPPED:
            path = shipped_mapper_path(name_or_path)
            if not path.is_file():
                raise MapperError(
                    f"the shipped {name_or_path!r} mapper is missing at {path}; train one with "
                    "`semreg mapper train` (docs/mapper.md)"
                )
        else:
            path = Path(name_or_path)
        net, _ = load_mapper_checkpoint(path)
        c = net.config
        k = intrinsics or Intrinsics.from_hfov(c.image_size, c.image_size, c.hfov_deg)
        return cls(net, k, threads=threads, camera_height=camera_height, pitch=pitch)

    # ------------------------------------------------------------------ inputs
    def _rgb_tensor(self, rgb: NDArray[np.uint8]) -> torch.Tensor:
        k = self.intrinsics
        r = np.asarray(rgb)
        if r.dtype != np.uint8 or r.ndim != 3 or r.shape[2] != 3:
            raise MapperError(f"rgb must be (H, W, 3) uint8, got {r.shape} {r.dtype}")
        if r.shape[:2] != (k.height, k.width):
            raise MapperError(f"rgb {r.shape[:2]} must be the camera's {k.height}x{k.width}")
        # (H, W, 3) → (1, 3, H, W) as a view: channels-last already, the layout the
        # inference network runs in, so no reorder.
        return torch.from_numpy(np.ascontiguousarray(r)).permute(2, 0, 1)[None].float() / 255.0

    def _network_input(self, rgb_t: torch.Tensor) -> torch.Tensor:
        """The stream's (1, 3, H, W) image resampled to the network's S x S input."""
        s = self.config.image_size
        if rgb_t.shape[-2:] == (s, s):
            return rgb_t
        return F.interpolate(
            rgb_t, size=(s, s), mode="bilinear", align_corners=False, antialias=True
        ).clamp_(0.0, 1.0)

    def _tower(self, rgb_t: torch.Tensor) -> dict[str, torch.Tensor] | None:
        """The classifier levels of the stream's own image (the classifier resamples it to
        its input size, as it does standalone), None when nothing is injected."""
        if self.net.classifier is None:
            return None
        with self._threads(), torch.inference_mode():
            return self.net.classifier_tower(rgb_t)

    def _depth_tensor(self, depth: NDArray[np.floating]) -> torch.Tensor:
        k = self.intrinsics
        d = np.asarray(depth)
        if d.ndim == 3 and d.shape[2] == 1:
            d = d[..., 0]
        if not np.issubdtype(d.dtype, np.floating):
            raise MapperError(f"depth must be floating-point metres, got dtype {d.dtype}")
        if d.shape != (k.height, k.width):
            raise MapperError(f"depth {d.shape} must be the camera's {k.height}x{k.width}")
        s = self.config.image_size
        depth_t = torch.from_numpy(np.ascontiguousarray(sanitize_depth(d)))[None, None]
        if (k.height, k.width) != (s, s):
            depth_t = F.interpolate(depth_t, size=(s, s), mode="nearest")
        return depth_t

    # ------------------------------------------------------------------ the protocol
    def _projected(self, depth: torch.Tensor) -> torch.Tensor:
        """(B, L, L) bool: cells the geometric depth projection sees (floor or obstacle)."""
        from semreg.mapper.lift import depth_cells, topdown_depth

        net, cfg = self.net, self.config
        flat, height, valid = depth_cells(
            depth[:, 0], net.rays1, net.grid, net.camera_height, cfg.max_depth, pitch=net.pitch
        )
        td = topdown_depth(flat, height, valid, net.grid, (cfg.obstacle_low, cfg.obstacle_high))
        return net.grid.crop(td[:, 1]) > 0.5

    def predict_batch(
        self,
        rgb: torch.Tensor,
        depth: torch.Tensor,
        tower: dict[str, torch.Tensor] | None = None,
    ) -> NDArray[np.float32]:
        """rgb (B, 3, S, S) float [0, 1], depth (B, 1, S, S) metres → (B, 2 + C, L, L) ego
        maps (module docstring); ``tower``: the classifier levels of this rgb, if at hand."""
        with self._threads(), torch.inference_mode():
            geo, reg, td_explored = self.net.run(rgb, depth, tower)
            observed = None
            if self.geometric_explored:
                observed = td_explored > 0.5 if td_explored is not None else self._projected(depth)
            return ego_maps_from_logits(geo, reg, self.config.explored_threshold, observed)

    def __call__(
        self,
        rgb: NDArray[np.uint8],
        depth: NDArray[np.float32],
        region_proba: NDArray[np.float32],
        features: Mapping[str, NDArray[np.float32]] | None = None,
    ) -> NDArray[np.float32]:
        """See :meth:`semreg.online.ego.EgoMapper.__call__`. ``region_proba`` (the
        pipeline's frame distribution) is validated but not used: the network carries its
        own classifier tower, so the map never depends on which classifier the pipeline
        runs. When :meth:`classify` just ran on this same image, its tower pass is reused."""
        from semreg.online.ego import check_region_proba

        check_region_proba(region_proba, self.num_classes)
        depth_t = self._depth_tensor(depth)
        rgb_t = self._rgb_tensor(rgb)
        tower = None
        if self._last_tower is not None:
            seen, maps = self._last_tower
            self._last_tower = None
            if seen.shape == np.shape(rgb) and np.array_equal(seen, rgb):
                tower = maps
        if tower is None:
            tower = self._tower(rgb_t)
        return self.predict_batch(self._network_input(rgb_t), depth_t, tower)[0]

    # ------------------------------------------------------------------ the frame's label
    def classify(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """P(region | rgb) (C,) float32 from the network's own classifier tower (cosine to
        the label prompts at the classifier's prediction temperature), the distribution of
        the image the map is built from (see :meth:`shares_classifier_with` for how close it
        is to the standalone classifier's).
        The tower's levels are kept for the next :meth:`__call__` on the same image, so an
        online step runs the tower once instead of twice."""
        net = self.net
        if net.classifier is None:
            raise MapperError("this mapper injects no classifier: it cannot classify")
        maps = self._tower(self._rgb_tensor(rgb))
        assert maps is not None
        clf: Any = net.classifier
        with self._threads(), torch.inference_mode():
            logits = maps["embedding"] @ clf.text_embeddings().T / clf.predict_tau
            proba = torch.softmax(logits, dim=-1)[0].numpy().astype(np.float32)
        self._last_tower = (np.array(rgb, copy=True), maps)
        return proba

    def shares_classifier_with(self, classifier: Any) -> bool:
        """Whether ``classifier`` (e.g. the pipeline's ``RegionClassifier``) has this
        network's tower weights (to the float16 precision mapper checkpoints store them in),
        prediction temperature and input size, so :meth:`classify` can stand in for it.
        Both see the stream's own image resampled once to the classifier's input size,
        so the probabilities agree to the float16 rounding of the weights (~1e-3).
        """
        if self._classifier_digest is None:
            return False
        return _classifier_digest(classifier) == self._classifier_digest

    def _threads(self) -> Any:
        return _TorchThreads(self.threads)


class SharedTowerClassifier:
    """The pipeline's region classifier served by a :class:`NeuralMapper`'s own tower
    (:meth:`NeuralMapper.classify`): same distribution, one tower pass per step."""

    def __init__(self, mapper: NeuralMapper) -> None:
        self.mapper = mapper

    def predict_proba(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """(H, W, 3) uint8 → (C,) float32 summing to one."""
        return self.mapper.classify(rgb)


class _TorchThreads:
    """Context manager setting torch's intra-op threads (None: leave them)."""

    def __init__(self, threads: int | None) -> None:
        self.threads = threads
        self.old = 0

    def __enter__(self) -> None:
        if self.threads is not None:
            self.old = torch.get_num_threads()
            torch.set_num_threads(self.threads)

    def __exit__(self, *exc: object) -> None:
        if self.threads is not None:
            torch.set_num_threads(self.old)


def _classifier_digest(classifier: Any) -> str | None:
    """SHA-256 over a classifier's state tensors (floating ones rounded to float16),
    prediction temperature and input size; None for an object that is not a torch
    classifier of this kind."""
    import hashlib

    try:
        state = classifier.state_dict()
        extra = (float(classifier.predict_tau), int(classifier.input_size))
    except (AttributeError, TypeError, ValueError):
        return None
    h = hashlib.sha256(repr(extra).encode())
    for key in sorted(state):
        t = state[key]
        if not isinstance(t, torch.Tensor):
            return None
        # Mapper checkpoints store the tower in float16 (semreg.mapper.checkpoint), so the
        # same classifier is recognised at that precision.
        t = t.detach().cpu()
        if t.is_floating_point():
            t = t.to(torch.float16)
        h.update(key.encode())
        h.update(str(t.dtype).encode())
        h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()


def fused_for_inference(net: RegionMapperNet) -> RegionMapperNet:
    """An eval-mode copy of ``net`` with every BatchNorm folded into the convolution before
    it (same outputs to float rounding, fewer passes over the feature maps); ``net`` itself
    is left as it is, so a network in training can be wrapped."""
    import copy

    from torch import nn
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    out = copy.deepcopy(net).eval()
    for module in out.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            conv, bn = module[i], module[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                module[i] = fuse_conv_bn_eval(conv, bn)
                module[i + 1] = nn.Identity()
    # NHWC lets oneDNN run the many narrow (8-48 channel) convolutions without reordering
    # every activation to its blocked layout and back: 1.5-2x faster per frame on one core
    # (benchmarks/mapper.py), same outputs to float rounding.
    for param in out.parameters():
        if param.ndim == 4:
            param.data = param.data.contiguous(memory_format=torch.channels_last)
    return out


def ego_maps_from_logits(
    geometry: torch.Tensor,
    regions: torch.Tensor,
    explored_threshold: float,
    observed: torch.Tensor | None = None,
) -> NDArray[np.float32]:
    """(B, 2, L, L) and (B, C, L, L) logits → (B, 2 + C, L, L) float32 ego maps; cells of
    ``observed`` (B, L, L) bool (a depth point fell there) count as explored with weight 1."""
    occ = torch.sigmoid(geometry[:, 0])
    expl = torch.sigmoid(geometry[:, 1])
    seen = expl >= explored_threshold
    expl = torch.where(seen, expl, torch.zeros_like(expl))
    if observed is not None:
        seen = seen | observed
        expl = torch.where(observed, torch.ones_like(expl), expl)
    probs = torch.softmax(regions.float(), dim=1) * seen[:, None]
    out = torch.cat([occ[:, None], expl[:, None], probs], dim=1)
    return out.numpy().astype(np.float32, copy=False)
