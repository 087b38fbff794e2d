"""Neural ego mapper speed: forward per 128² frame on one core, against the projection
mapper in the same run; the whole online step with the pose graph (steps/s) per ego mapper;
training throughput (samples/s, forward + backward + step).

Run: ``.venv/bin/python benchmarks/mapper.py [--quick]``. Targets: mapper forward ≤ 25 ms per
128² frame on one core; the online step with the pose graph ≥ 10 steps/s.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Sequence
from typing import Any

import numpy as np


def _median_ms(fn: Any, repeats: int, clock: Any = time.perf_counter) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = clock()
        fn()
        times.append(clock() - t)
    return 1000.0 * statistics.median(times)


def _cpu_ms(fn: Any, repeats: int) -> float:
    """Median CPU time of one thread (less sensitive than wall time to other processes
    sharing the core)."""
    return _median_ms(fn, repeats, time.process_time)


def _mapper(size: int) -> tuple[Any, str]:
    from semreg.errors import MapperError
    from semreg.geometry import Intrinsics
    from semreg.mapper import MapperConfig, NeuralMapper, RegionMapperNet
    from semreg.mapper.train import load_classifier_for

    k = Intrinsics.from_hfov(size, size, 90.0)
    try:
        return NeuralMapper.from_pretrained("embedded", intrinsics=k), "shipped checkpoint"
    except MapperError:
        cfg = MapperConfig()
        return NeuralMapper(RegionMapperNet(cfg, load_classifier_for(cfg)), k), "untrained"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the benchmark, print the tables, return the measured numbers."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer repeats and steps")
    args = ap.parse_args(argv)

    import torch

    from semreg.geometry import Intrinsics
    from semreg.labels import NUM_CLASSES
    from semreg.online.ego import ProjectionMapper

    torch.set_num_threads(1)
    repeats = 5 if args.quick else 30
    rng = np.random.default_rng(0)
    size = 128
    rgb = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 6.0, (size, size, 1)).astype(np.float32)
    proba = np.full(NUM_CLASSES, 1.0 / NUM_CLASSES, dtype=np.float32)
    neural, which = _mapper(size)
    proj = ProjectionMapper(Intrinsics.from_hfov(size, size, 90.0))
    t_neural = _median_ms(lambda: neural(rgb, depth, proba), repeats)
    t_proj = _median_ms(lambda: proj(rgb, depth, proba), repeats)
    c_neural = _cpu_ms(lambda: neural(rgb, depth, proba), repeats)
    c_proj = _cpu_ms(lambda: proj(rgb, depth, proba), repeats)
    # The inference layout, against the same network kept in NCHW, in the same run.
    nhwc = neural.net
    nchw = copy.deepcopy(nhwc)
    for param in nchw.parameters():
        param.data = param.data.contiguous()

    def with_net(net: Any) -> float:
        neural.net = net
        return _cpu_ms(lambda: neural(rgb, depth, proba), repeats)

    c_nchw, c_nhwc = with_net(nchw), with_net(nhwc)
    print(f"ego mapper forward, {size}² frame, one thread ({which}), median of {repeats}:")
    print("| mapper | wall ms / frame | CPU ms / frame | CPU ratio to projection_soft |")
    print("| --- | --- | --- | --- |")
    print(f"| neural | {t_neural:.1f} | {c_neural:.1f} | {c_neural / c_proj:.1f} |")
    print(f"| projection_soft | {t_proj:.1f} | {c_proj:.1f} | 1.0 |")
    print(
        f"inference layout: channels-last {c_nhwc:.1f} CPU ms vs NCHW {c_nchw:.1f} "
        f"(ratio {c_nchw / c_nhwc:.2f})"
    )

    # Training throughput: forward + backward + AdamW step on a batch of 32.
    from semreg.mapper import MapperConfig, RegionMapperNet
    from semreg.mapper.data import MapperLoss
    from semreg.mapper.train import load_classifier_for

    cfg = MapperConfig()
    net = RegionMapperNet(cfg, load_classifier_for(cfg)).train()
    opt = torch.optim.AdamW([p for p in net.parameters() if p.requires_grad], 1e-3)
    loss_fn = MapperLoss()
    b = 32
    batch = {
        "rgb": torch.rand(b, 3, size, size),
        "depth": 0.5 + 5.0 * torch.rand(b, 1, size, size),
        "visible": (torch.rand(b, 101, 101) > 0.5).float(),
        "occupancy": (torch.rand(b, 101, 101) > 0.8).float(),
        "region": torch.randint(-1, NUM_CLASSES, (b, 101, 101)),
    }

    def train_step() -> None:
        geo, reg = net(batch["rgb"], batch["depth"])
        loss, _ = loss_fn(geo, reg, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    t_train = _median_ms(train_step, 2 if args.quick else 5)
    rate = b / (t_train / 1000.0)
    print(f"\ntraining, batch {b}, one thread: {rate:.1f} samples/s ({t_train / b:.1f} ms/sample)")

    # The whole online step with the pose graph, per ego mapper, on the same episode.
    from evaluation.episodes import run_episode

    steps = 30 if args.quick else 150
    rows = []
    for ego in ("neural", "projection_soft"):
        res = run_episode(
            1_000_003, steps=steps, localization="pose_graph", image_size=size, ego=ego
        )
        rows.append((ego, res.steps_per_second, res.timing_shares()))
    print(f"\nonline step (pose graph, {size}², {steps} steps, one thread):")
    print("| ego mapper | steps/s | share classify | share map | share localise |")
    print("| --- | --- | --- | --- | --- |")
    for ego, sps, share in rows:
        print(
            f"| {ego} | {sps:.1f} | {share.get('classify', 0):.2f} | {share.get('map', 0):.2f} "
            f"| {share.get('localise', 0):.2f} |"
        )
    return {
        "neural_ms": t_neural,
        "projection_ms": t_proj,
        "neural_cpu_ms": c_neural,
        "layout_ratio": c_nchw / c_nhwc,
        "train_samples_per_s": rate,
        "online": {ego: sps for ego, sps, _ in rows},
    }


if __name__ == "__main__":
    main()
