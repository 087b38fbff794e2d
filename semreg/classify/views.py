"""In-memory view sets: the classifier's training/evaluation data, resized once.

A :class:`ViewSet` holds N RGB views already resized to the classifier's input size S, their
region labels and the house (and episode) each came from. It is built from any indexable
dataset whose items are mappings with ``rgb`` (H, W, 3) uint8 and a label (``label``,
``region_label`` or ``majority_label``), e.g. ``semreg.data``'s torch Dataset, or made
synthetically for tests (:func:`synthetic_views`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor

from semreg.errors import ClassifierError
from semreg.labels import NUM_CLASSES

__all__ = ["ViewSet", "resize_uint8", "synthetic_views", "views_from_items"]

_LABEL_KEYS = ("label", "majority_label", "region_label", "region")
_HOUSE_KEYS = ("house", "house_id", "house_seed", "scene")
_EPISODE_KEYS = ("episode", "episode_id")


@dataclass
class ViewSet:
    """N views at one square size.

    Attributes:
        images: (N, S, S, 3) uint8 tensor.
        labels: (N,) int64 region label ids in [0, C).
        houses: (N,) int64 house ids.
        episodes: (N,) int64 episode ids (−1 when unknown).
    """

    images: Tensor
    labels: Tensor
    houses: Tensor
    episodes: Tensor

    def __post_init__(self) -> None:
        n = self.images.shape[0]
        if self.images.dtype != torch.uint8 or self.images.ndim != 4 or self.images.shape[-1] != 3:
            raise ClassifierError(
                f"images must be (N, S, S, 3) uint8, got {tuple(self.images.shape)}"
            )
        for name in ("labels", "houses", "episodes"):
            t = getattr(self, name)
            if t.ndim != 1 or t.shape[0] != n:
                raise ClassifierError(f"{name} must be ({n},), got {tuple(t.shape)}")
        if n and (int(self.labels.min()) < 0 or int(self.labels.max()) >= NUM_CLASSES):
            raise ClassifierError(f"labels must lie in [0, {NUM_CLASSES})")

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def size(self) -> int:
        """S."""
        return int(self.images.shape[1])

    def subset(self, idx: Tensor | NDArray[np.int64] | Sequence[int]) -> ViewSet:
        """The views at indices ``idx``."""
        i = torch.as_tensor(np.asarray(idx, dtype=np.int64))
        return ViewSet(self.images[i], self.labels[i], self.houses[i], self.episodes[i])

    def class_counts(self) -> NDArray[np.int64]:
        """(C,) number of views per label."""
        return np.bincount(self.labels.numpy(), minlength=NUM_CLASSES).astype(np.int64)


def resize_uint8(rgb: NDArray[np.uint8] | Tensor, size: int) -> Tensor:
    """(B, H, W, 3) uint8 → (B, size, size, 3) uint8 (bilinear, antialiased)."""
    x = torch.as_tensor(np.asarray(rgb)) if not isinstance(rgb, Tensor) else rgb
    if x.dtype != torch.uint8 or x.ndim != 4 or x.shape[-1] != 3:
        raise ClassifierError(f"expected (B, H, W, 3) uint8, got {tuple(x.shape)} {x.dtype}")
    if x.shape[1:3] == (size, size):
        return x.contiguous()
    y = F.interpolate(
        x.permute(0, 3, 1, 2).float(), size=(size, size), mode="bilinear", antialias=True
    )
    return y.round_().clamp_(0, 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous()


def _pick(item: Mapping[str, Any], keys: Iterable[str], what: str, default: int | None) -> int:
    for k in keys:
        if k in item and item[k] is not None:
            v = item[k]
            if isinstance(v, Tensor | np.ndarray) and np.asarray(v).ndim > 0:
                continue
            return int(v)
    if default is None:
        raise ClassifierError(f"dataset item has no {what} (looked for {tuple(keys)})")
    return default


def views_from_items(
    items: Sequence[Mapping[str, Any]] | Any,
    size: int,
    progress: Callable[[int, int], None] | None = None,
    chunk: int = 256,
) -> ViewSet:
    """Collect an indexable dataset of item mappings into a :class:`ViewSet` at ``size``².

    Items need ``rgb`` (H, W, 3) uint8 and a scalar label; house/episode ids are optional.
    """
    n = len(items)
    if n == 0:
        raise ClassifierError("dataset is empty")
    images = torch.empty((n, size, size, 3), dtype=torch.uint8)
    labels = np.empty(n, np.int64)
    houses = np.empty(n, np.int64)
    episodes = np.empty(n, np.int64)
    buf: list[Tensor] = []
    start = 0
    for i in range(n):
        item = items[i]
        rgb = item["rgb"]
        rgb_t = rgb if isinstance(rgb, Tensor) else torch.from_numpy(np.ascontiguousarray(rgb))
        if rgb_t.dtype != torch.uint8 or rgb_t.ndim != 3 or rgb_t.shape[-1] != 3:
            raise ClassifierError(
                f"item {i}: rgb must be (H, W, 3) uint8, got {tuple(rgb_t.shape)}"
            )
        buf.append(rgb_t)
        labels[i] = _pick(item, _LABEL_KEYS, "label", None)
        houses[i] = _pick(item, _HOUSE_KEYS, "house", -1)
        episodes[i] = _pick(item, _EPISODE_KEYS, "episode", -1)
        if len(buf) == chunk or i == n - 1:
            same = all(b.shape == buf[0].shape for b in buf)
            if same:
                images[start : i + 1] = resize_uint8(torch.stack(buf), size)
            else:
                for j, b in enumerate(buf):
                    images[start + j] = resize_uint8(b[None], size)[0]
            start = i + 1
            buf = []
            if progress is not None:
                progress(i + 1, n)
    return ViewSet(
        images, torch.from_numpy(labels), torch.from_numpy(houses), torch.from_numpy(episodes)
    )


def synthetic_views(
    n: int, size: int = 32, num_classes: int = 4, noise: float = 20.0, seed: int = 0
) -> ViewSet:
    """A toy view set for tests: each class has its own mean colour and stripe frequency,
    plus Gaussian pixel noise (σ = ``noise`` grey levels). Labels cycle over ``num_classes``."""
    if n <= 0 or not 1 <= num_classes <= NUM_CLASSES:
        raise ClassifierError("synthetic_views needs n > 0 and 1 ≤ num_classes ≤ C")
    # The class appearance is fixed (independent of seed); the seed draws the views.
    palette = np.random.default_rng(20261214).uniform(40, 215, size=(NUM_CLASSES, 3))
    rng = np.random.default_rng(seed)
    labels = np.arange(n) % num_classes
    rng.shuffle(labels)
    xs = np.arange(size)[None, :]
    imgs = np.empty((n, size, size, 3), np.float64)
    for i, c in enumerate(labels):
        stripes = 30.0 * np.sin(2 * np.pi * (c + 1) * xs / size + rng.uniform(0, 2 * np.pi))
        base = palette[c][None, None, :] + stripes[..., None]
        imgs[i] = base + rng.normal(0, noise, size=(size, size, 3))
    out = np.clip(imgs, 0, 255).astype(np.uint8)
    houses = rng.integers(0, 4, size=n)
    return ViewSet(
        torch.from_numpy(out),
        torch.from_numpy(labels.astype(np.int64)),
        torch.from_numpy(houses.astype(np.int64)),
        torch.from_numpy(np.arange(n, dtype=np.int64) // 8),
    )


class _RawItems:
    """Index view over ``RegionDataset.raw``; records each item's explorer step."""

    def __init__(self, ds: Any) -> None:
        self.ds = ds
        self.steps = np.full(len(ds), -1, np.int64)

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> dict[str, Any]:
        r = self.ds.raw(int(i))
        self.steps[i] = int(r["step"])
        return {"rgb": r["rgb"], "label": r["label"], "house": r["house"], "episode": r["house"]}


def load_split_views(
    root: str | Any,
    split: str,
    size: int,
    max_items: int | None = None,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[ViewSet, dict[str, str]]:
    """Views of one split of a ``semreg.data`` dataset folder, resized to ``size``².

    ``train`` excludes the items of the derived ``train-val`` subset, so train-val measures
    new views of training houses and ``val`` new houses (one explorer episode per house, so
    ``episodes`` = house). ``max_items`` keeps a seeded random subset. Returns the views and
    the dataset's generator versions (``appearance_version``, ``sim_version``).
    """
    from semreg.data import RegionDataset, Split, train_val_mask

    if max_items is not None and max_items <= 0:
        raise ClassifierError(f"max_items must be positive, got {max_items}")
    sp = Split.resolve(split)
    ds = RegionDataset(root, sp, image_size=None, with_ego_map=False)
    if len(ds) == 0:
        raise ClassifierError(f"split {sp.value!r} of {root} holds no items")
    items = _RawItems(ds)
    views = views_from_items(items, size, progress=progress)
    idx = np.arange(len(views), dtype=np.int64)
    if sp is Split.TRAIN:
        idx = idx[~train_val_mask(views.houses.numpy(), items.steps)]
    if max_items is not None and max_items < len(idx):
        idx = np.sort(np.random.default_rng(seed).choice(idx, size=max_items, replace=False))
    if len(idx) == 0:
        raise ClassifierError(f"split {sp.value!r} of {root} holds no items to use")
    if len(idx) < len(views):
        views = views.subset(idx)
    return views, {str(k): str(v) for k, v in ds.manifest.versions.items()}
