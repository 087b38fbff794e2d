"""Region classifier throughput on the CPU: predict_proba and features at 128², 1 and 2
threads, several batch sizes, against the issue's 100 images/s target; plus a training
step (finetune all, MSCL). Uses the shipped checkpoint when present, else a fresh model.

    .venv/bin/python benchmarks/classifier.py [--quick]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
import torch

from semreg.classify import RegionClassifier, mscl_loss, shipped_checkpoint_path
from semreg.classify.augment import to_float

TARGET_IPS = 100.0


def _rate(fn: Callable[[], object], n_images: int, min_s: float) -> float:
    fn()  # warm-up
    t0 = time.perf_counter()
    reps = 0
    while True:
        fn()
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_s:
            return reps * n_images / dt


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="short timings (smoke test)")
    ap.add_argument("--size", type=int, default=128)
    args = ap.parse_args(argv)
    min_s = 0.05 if args.quick else 1.5
    path = shipped_checkpoint_path()
    clf = (
        RegionClassifier.from_pretrained()
        if path.is_file()
        else RegionClassifier.build(text_source="table")
    )
    src = "shipped checkpoint" if path.is_file() else "fresh model (no shipped checkpoint)"
    rng = np.random.default_rng(0)
    s = args.size
    batches = (1, 16) if args.quick else (1, 16, 64)
    threads = (1,) if args.quick else (1, 2)
    old = torch.get_num_threads()
    print(f"region classifier throughput, {src}, input {clf.input_size}², images {s}² uint8")
    print(
        f"{'threads':>7} {'batch':>5} {'predict img/s':>14} {'features img/s':>15} {'/target':>8}"
    )
    try:
        for t in threads:
            torch.set_num_threads(t)
            for b in batches:
                x = rng.integers(0, 256, (b, s, s, 3), dtype=np.uint8)
                ips = _rate(partial(clf.predict_proba, x), b, min_s)
                fps = _rate(partial(clf.features, x, levels=("spatial", "embedding")), b, min_s)
                print(f"{t:>7} {b:>5} {ips:>14.1f} {fps:>15.1f} {ips / TARGET_IPS:>7.1f}x")
        # one training step of the full model (finetune all, MSCL), batch 64
        torch.set_num_threads(threads[-1])
        b = 16 if args.quick else 64
        imgs = torch.from_numpy(
            rng.integers(0, 256, (b, clf.input_size, clf.input_size, 3), dtype=np.uint8)
        )
        y = torch.from_numpy(rng.integers(0, 14, b))
        opt = torch.optim.AdamW(clf.parameters(), lr=1e-4)
        clf.train()

        def step() -> None:
            emb = clf.image_embedding(clf.normalise(to_float(imgs)))
            loss = mscl_loss(emb, y, clf.text_embeddings(), tau=clf.tau)
            opt.zero_grad()
            loss.backward()
            opt.step()

        tps = _rate(step, b, min_s)
        clf.eval()
        print(f"training (finetune all, MSCL, batch {b}, {threads[-1]} threads): {tps:.1f} img/s")
    finally:
        torch.set_num_threads(old)


if __name__ == "__main__":
    main()
