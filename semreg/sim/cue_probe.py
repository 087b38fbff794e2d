"""How much a single view tells about its room type: a small CNN probe per ambiguity value.

This is a *calibration tool* for the ambiguity knob, not the project's region classifier:
it renders random views in training and held-out houses, labels each view with the region
covering most of its pixels, trains a tiny CNN on the training houses and reports held-out
accuracy next to the majority-class rate. Run ``python -m semreg.sim.cue_probe``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from semreg.errors import SimError
from semreg.geometry import Intrinsics
from semreg.labels import NUM_CLASSES
from semreg.sim.house import HouseConfig, generate_house
from semreg.sim.render import NumpyRenderer


@dataclass(frozen=True)
class ProbeResult:
    """Held-out single-view accuracy of the probe at one ambiguity value."""

    ambiguity: float
    accuracy: float
    majority_rate: float
    n_train: int
    n_test: int


def render_views(
    seeds: Sequence[int], ambiguity: float, views: int, size: int, rng: np.random.Generator
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """(N, size, size, 3) RGB views at random navigable poses and their majority labels."""
    imgs: list[NDArray[np.uint8]] = []
    labels: list[int] = []
    intr = Intrinsics.from_hfov(size)
    for s in seeds:
        house = generate_house(int(s), HouseConfig(ambiguity=ambiguity))
        r = NumpyRenderer(house, intr)
        lab_of = house.room_labels
        for _ in range(views):
            out = r.render(house.sample_navigable_pose(rng))
            ids = out.room_id[out.room_id >= 0]
            if ids.size < 0.5 * out.room_id.size:
                continue
            counts = np.bincount(lab_of[ids], minlength=NUM_CLASSES)
            imgs.append(out.rgb)
            labels.append(int(counts.argmax()))
    return np.stack(imgs), np.asarray(labels)


def probe(
    ambiguity: float,
    train_houses: int = 40,
    test_houses: int = 15,
    views: int = 24,
    size: int = 48,
    epochs: int = 25,
    seed: int = 0,
) -> ProbeResult:
    """Train the probe on ``train_houses`` houses and test on ``test_houses`` others."""
    if not 0.0 <= ambiguity <= 1.0:
        raise SimError(f"ambiguity must be in [0, 1], got {ambiguity}")
    import torch
    from torch import nn

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    base = 50_000 + 1000 * seed
    x_tr, y_tr = render_views(range(base, base + train_houses), ambiguity, views, size, rng)
    x_te, y_te = render_views(
        range(base + train_houses, base + train_houses + test_houses), ambiguity, views, size, rng
    )

    def to_t(x: NDArray[np.uint8]) -> torch.Tensor:
        return torch.from_numpy(x).permute(0, 3, 1, 2).float() / 255.0

    xt, yt = to_t(x_tr), torch.from_numpy(y_tr)
    net = nn.Sequential(
        nn.Conv2d(3, 16, 5, stride=2, padding=2),
        nn.ReLU(),
        nn.Conv2d(16, 32, 3, stride=2, padding=1),
        nn.ReLU(),
        nn.Conv2d(32, 48, 3, stride=2, padding=1),
        nn.ReLU(),
        nn.AdaptiveAvgPool2d(1),
        nn.Flatten(),
        nn.Linear(48, NUM_CLASSES),
    )
    opt = torch.optim.Adam(net.parameters(), lr=3e-3, weight_decay=1e-4)
    n = xt.shape[0]
    for _ in range(epochs):
        perm = torch.randperm(n)
        for i in range(0, n, 64):
            b = perm[i : i + 64]
            xb = xt[b]
            if torch.rand(()) < 0.5:
                xb = xb.flip(3)
            loss = nn.functional.cross_entropy(net(xb), yt[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        pred = net(to_t(x_te)).argmax(1).numpy()
    majority = float((y_te == np.bincount(y_tr, minlength=NUM_CLASSES).argmax()).mean())
    return ProbeResult(ambiguity, float((pred == y_te).mean()), majority, n, len(y_te))


def main(argv: Sequence[str] | None = None) -> list[ProbeResult]:
    """Print held-out probe accuracy for several ambiguity values."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ambiguity", type=float, nargs="+", default=[0.0, 0.3, 0.45, 0.6, 0.8, 1.0])
    ap.add_argument("--train-houses", type=int, default=40)
    ap.add_argument("--test-houses", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    results = []
    print("| ambiguity | probe accuracy | majority class | train views | test views |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for a in args.ambiguity:
        r = probe(a, args.train_houses, args.test_houses, seed=args.seed)
        results.append(r)
        print(f"| {a:.2f} | {r.accuracy:.3f} | {r.majority_rate:.3f} | {r.n_train} | {r.n_test} |")
    return results


if __name__ == "__main__":
    main()
