"""Image-only scene classifier: the seed's scene-classifier baseline, trained without text.

A softmax head ``p = softmax(W f + b)`` over the pooled trunk features ``f`` (F,) of the
region classifier's image tower (frozen), fitted by cross-entropy on views rendered in
training-range houses. No label prompt, text embedding or image–text similarity enters the
head's training or its prediction, which is what separates it from the region classifier
itself (whose tower was finetuned against text prompts; the head reuses that tower as the
seed's baseline reuses its image encoder).

The head is small (``C x F`` floats) and trained in seconds from a fixed seed, so it is not
shipped: :func:`load_or_train` trains it once and caches it in an ``.npz`` (format version and
training settings inside; a cache of other settings is retrained).
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_write_bytes
from semreg.errors import ConfigError
from semreg.labels import NUM_CLASSES

log = logging.getLogger(__name__)

__all__ = ["SceneClassifier", "SceneTrainConfig", "load_or_train", "train_scene_classifier"]

_FORMAT_VERSION = 1


@dataclass(frozen=True)
class SceneTrainConfig:
    """Training settings of the head: views from ``houses`` consecutive training-range house
    seeds from ``house_start`` (``per_house`` each, ``image_size``² renders), ``iterations``
    full-batch Adam steps at ``lr`` with L2 ``weight_decay``; ``seed`` picks the view poses."""

    house_start: int = 3000
    houses: int = 40
    per_house: int = 25
    image_size: int = 128
    iterations: int = 400
    lr: float = 0.05
    weight_decay: float = 1e-4
    seed: int = 0

    def key(self) -> str:
        """Short hash of the settings (names the cache entry)."""
        blob = json.dumps(asdict(self), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:12]


class SceneClassifier:
    """``predict_proba(rgb) -> (C,)`` from a linear softmax head on the tower's pooled
    features. ``tower`` is a :class:`semreg.classify.RegionClassifier` (only its image trunk
    is used); ``weight`` (C, F) and ``bias`` (C,) float32."""

    def __init__(self, tower: Any, weight: NDArray[np.float32], bias: NDArray[np.float32]):
        w = np.asarray(weight, dtype=np.float32)
        b = np.asarray(bias, dtype=np.float32)
        f = int(tower.bb.pooled_dim)
        if w.shape != (NUM_CLASSES, f) or b.shape != (NUM_CLASSES,):
            raise ConfigError(
                f"scene head must be ({NUM_CLASSES}, {f}) + ({NUM_CLASSES},), got {w.shape}, "
                f"{b.shape}"
            )
        self.tower = tower
        self.weight, self.bias = w, b

    def pooled(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """(H, W, 3) → (F,) or (B, H, W, 3) → (B, F) pooled trunk features."""
        import torch

        single = rgb.ndim == 3
        with torch.no_grad():
            self.tower.eval()
            x = self.tower.preprocess(rgb)
            f = self.tower.bb.image_levels(x)["pooled"].numpy().astype(np.float32)
        return f[0] if single else f

    def proba_from_pooled(self, pooled: NDArray[np.float32]) -> NDArray[np.float32]:
        """(..., F) pooled features → (..., C) probabilities (rows sum to one)."""
        z = pooled @ self.weight.T + self.bias
        z = z - z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return (e / e.sum(axis=-1, keepdims=True)).astype(np.float32)

    def predict_proba(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """P(region | rgb) from the image alone: (H, W, 3) → (C,), float32."""
        return self.proba_from_pooled(self.pooled(rgb))

    def save(self, path: str | Path, meta: dict[str, Any] | None = None) -> Path:
        """Write the head atomically as ``.npz`` (format version, ``meta`` as JSON)."""
        import io

        buf = io.BytesIO()
        np.savez(
            buf,
            format_version=np.int64(_FORMAT_VERSION),
            weight=self.weight,
            bias=self.bias,
            meta=np.frombuffer(json.dumps(meta or {}).encode(), dtype=np.uint8),
        )
        p = Path(path)
        atomic_write_bytes(p, buf.getvalue())
        return p

    @classmethod
    def load(cls, path: str | Path, tower: Any) -> tuple[SceneClassifier, dict[str, Any]]:
        """Read a head written by :meth:`save`; returns it and its ``meta``."""
        with np.load(Path(path)) as d:
            if int(d["format_version"]) != _FORMAT_VERSION:
                raise ConfigError(f"{path}: scene head format {int(d['format_version'])}")
            meta = json.loads(bytes(d["meta"]).decode())
            return cls(tower, d["weight"], d["bias"]), meta


def train_scene_classifier(
    tower: Any, config: SceneTrainConfig | None = None
) -> tuple[SceneClassifier, dict[str, Any]]:
    """Fit the head (module docstring) on rendered views; returns it and a record of the
    training (views, train accuracy, final loss). Deterministic for a fixed config."""
    import torch

    from semreg.classify.simviews import sample_sim_views

    cfg = config or SceneTrainConfig()
    seeds = range(cfg.house_start, cfg.house_start + cfg.houses)
    views = sample_sim_views(seeds, cfg.per_house, image_size=cfg.image_size, seed=cfg.seed)
    feats = []
    head = SceneClassifier(
        tower,
        np.zeros((NUM_CLASSES, int(tower.bb.pooled_dim)), np.float32),
        np.zeros(NUM_CLASSES, np.float32),
    )
    imgs = views.images.numpy()
    for i in range(0, len(imgs), 64):
        feats.append(head.pooled(imgs[i : i + 64]))
    x = torch.from_numpy(np.concatenate(feats))
    y = views.labels
    # Standardised features make one learning rate fit every tower; the scaling is folded
    # back into W and b so prediction needs no extra step.
    mu, sd = x.mean(0), x.std(0).clamp_min(1e-6)
    xs = (x - mu) / sd
    # Zero initial weights and full-batch steps: no randomness in the fit itself.
    w = torch.zeros(NUM_CLASSES, x.shape[1], requires_grad=True)
    b = torch.zeros(NUM_CLASSES, requires_grad=True)
    opt = torch.optim.Adam([w, b], lr=cfg.lr, weight_decay=cfg.weight_decay)
    loss = torch.tensor(0.0)
    for _ in range(cfg.iterations):
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(xs @ w.T + b, y)
        loss.backward()
        opt.step()
    with torch.no_grad():
        wf = w / sd
        bf = b - (wf * mu).sum(1)
        acc = float(((x @ wf.T + bf).argmax(1) == y).float().mean())
    head = SceneClassifier(tower, wf.numpy(), bf.numpy())
    record = {
        "config": asdict(cfg),
        "views": len(views),
        "train_accuracy": acc,
        "final_loss": float(loss.detach()),
    }
    return head, record


def load_or_train(
    tower: Any, cache: str | Path | None, config: SceneTrainConfig | None = None
) -> SceneClassifier:
    """The head from ``cache`` (an ``.npz`` path) when it holds these settings, else trained
    (:func:`train_scene_classifier`) and written there; ``cache=None`` trains in memory."""
    cfg = config or SceneTrainConfig()
    if cache is not None and Path(cache).is_file():
        try:
            head, meta = SceneClassifier.load(cache, tower)
            if meta.get("key") == cfg.key():
                return head
        except (OSError, ValueError, KeyError, ConfigError) as exc:
            log.warning("scene head cache %s unreadable (%s); retraining", cache, exc)
    head, record = train_scene_classifier(tower, cfg)
    log.info("scene head trained: %s", record)
    if cache is not None:
        head.save(cache, {"key": cfg.key(), **record})
    return head
