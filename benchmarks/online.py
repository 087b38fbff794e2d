"""End-to-end online mapping speed: steps/s and per-stage share (render, classify, map,
localise, fuse, plan) with the embedded classifier, per localisation mode and image size.

Run: ``.venv/bin/python benchmarks/online.py [--quick] [--threads N]``. Target (issue 7):
≥ 10 steps/s at 128² on 2 CPU cores. Ratios are taken within this run.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any


def _classifier() -> tuple[Any, str]:
    from semreg.classify import RegionClassifier
    from semreg.errors import ClassifierError

    try:
        return RegionClassifier.from_pretrained("embedded"), "shipped embedded checkpoint"
    except ClassifierError:
        # Same architecture and cost, untrained weights: fine for timing only.
        return RegionClassifier.build("embedded", text_source="table"), "untrained embedded"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the benchmark, print the tables, return the measured rows."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="few steps, 128² only")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--steps", type=int, default=None, help="steps per episode")
    ap.add_argument("--house-seed", type=int, default=1_000_003)
    args = ap.parse_args(argv)

    import torch

    from evaluation.episodes import run_episode

    torch.set_num_threads(max(1, args.threads))
    steps = args.steps or (30 if args.quick else 200)
    sizes = (128,) if args.quick else (128, 224)
    modes = ("odometry", "pose_graph") if args.quick else ("odometry", "icp", "pose_graph")
    clf, which = _classifier()
    rows: list[dict[str, Any]] = []
    t_all = time.perf_counter()
    for size in sizes:
        for mode in modes:
            res = run_episode(
                args.house_seed,
                steps=steps,
                fusion="dirichlet",
                noise="seed_noisy",
                localization=mode,
                image_size=size,
                classifier=clf,
            )
            n = res.steps_run
            total = sum(res.timings.values())
            row = {
                "size": size,
                "mode": mode,
                "steps": n,
                "steps_per_s": n / total if total else float("inf"),
                "ms": {k: 1e3 * v / n for k, v in res.timings.items()},
                "share": res.timing_shares(),
            }
            rows.append(row)
    wall = time.perf_counter() - t_all

    stages = list(rows[0]["ms"])
    print(f"online mapping benchmark: {which}, torch threads {args.threads}, {steps} steps/episode")
    print("| size | localisation | steps/s | vs target 10 | " + " | ".join(stages) + " |")
    print("| --- | --- | --- | --- | " + " | ".join("---" for _ in stages) + " |")
    for r in rows:
        cells = [f"{r['ms'][s]:.1f} ms ({100 * r['share'][s]:.0f}%)" for s in stages]
        print(
            f"| {r['size']}² | {r['mode']} | {r['steps_per_s']:.1f} | "
            f"{r['steps_per_s'] / 10.0:.2f}x | " + " | ".join(cells) + " |"
        )
    by = {(r["size"], r["mode"]): r["steps_per_s"] for r in rows}
    for size in sizes:
        base = by[(size, "odometry")]
        for mode in modes[1:]:
            print(f"ratio {mode}/odometry step time at {size}²: {base / by[(size, mode)]:.2f}")
    if len(sizes) > 1:
        ratio = by[(128, "pose_graph")] / by[(224, "pose_graph")]
        print(f"ratio 224²/128² step time (pose_graph): {ratio:.2f}")
    print(f"wall time {wall:.1f} s")
    return {"rows": rows, "classifier": which}


if __name__ == "__main__":
    main()
