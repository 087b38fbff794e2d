"""Simulator speed: renderer FPS at 128² and 224² on one thread, Env.step rate, generator time.

Run: ``.venv/bin/python benchmarks/render.py`` (``--quick`` for a smoke run). Prints a table
with every rate and its ratio to the 100 FPS target, all measured in the same run. Rates come
from CPU time of this (single-threaded) process, which is what one dedicated core delivers
even when the machine is shared; the wall-clock rate is printed beside it.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402

import numpy as np  # noqa: E402

from semreg.geometry import Intrinsics  # noqa: E402
from semreg.sim import Env, EnvConfig, HouseConfig, NumpyRenderer, generate_house  # noqa: E402

TARGET_FPS = 100.0


def _render_fps(
    seeds: Sequence[int], size: int, poses_per_house: int
) -> tuple[float, float, float]:
    """Per-house FPS of NumpyRenderer.render at size x size from CPU time (the rate one
    dedicated core gives): median and slowest house; and the median from wall-clock time."""
    rates = []
    wall_rates = []
    for s in seeds:
        house = generate_house(s)
        r = NumpyRenderer(house, Intrinsics.from_hfov(size))
        rng = np.random.default_rng(s)
        poses = [house.sample_navigable_pose(rng) for _ in range(poses_per_house)]
        r.render(poses[0])  # warm-up
        t, tw = time.process_time(), time.perf_counter()
        for p in poses:
            r.render(p)
        rates.append(len(poses) / (time.process_time() - t))
        wall_rates.append(len(poses) / (time.perf_counter() - tw))
    return statistics.median(rates), min(rates), statistics.median(wall_rates)


def _step_fps(seed: int, size: int, noise: str, steps: int) -> float:
    house = generate_house(seed)
    env = Env(house, EnvConfig(width=size, height=size, noise=noise), seed=seed)
    env.reset()
    rng = np.random.default_rng(seed)
    actions = rng.choice(["forward", "forward", "left", "right"], size=steps)
    t = time.process_time()
    for a in actions:
        env.step(str(a))
    return steps / (time.process_time() - t)


def _gen_time(seeds: Sequence[int], furnish: bool) -> float:
    cfg = HouseConfig(furnish=furnish)
    t = time.process_time()
    for s in seeds:
        generate_house(s, cfg)
    return (time.process_time() - t) / len(seeds)


def main(argv: Sequence[str] | None = None) -> list[tuple[str, float, str]]:
    """Run the benchmark, print the table and return its rows (name, value, unit/ratio)."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="few houses and poses (smoke run)")
    args = ap.parse_args(argv)
    n_houses, n_poses, n_steps, n_gen = (2, 15, 15, 3) if args.quick else (8, 150, 300, 40)
    seeds = list(range(100, 100 + n_houses))
    rows: list[tuple[str, float, str]] = []
    for size in (128, 224):
        med, worst, wall = _render_fps(seeds, size, n_poses)
        for what, v in (("median house", med), ("slowest house", worst), ("wall clock", wall)):
            rows.append((f"render {size}x{size} FPS ({what})", v, f"{v / TARGET_FPS:.2f}x target"))
    for noise in ("none", "seed_noisy"):
        fps = _step_fps(seeds[0], 224, noise, n_steps)
        rows.append(
            (f"Env.step 224x224 noise={noise} steps/s", fps, f"{fps / TARGET_FPS:.2f}x target")
        )
    gen_seeds = list(range(1000, 1000 + n_gen))
    full = _gen_time(gen_seeds, furnish=True)
    bare = _gen_time(gen_seeds, furnish=False)
    rows.append(("generate_house s/house (furnished)", full, f"{full / bare:.2f}x unfurnished"))
    rows.append(("generate_house s/house (no furniture)", bare, "1.00x"))
    width = max(len(r[0]) for r in rows)
    print(f"{'quantity':<{width}}  {'value':>10}  ratio")
    for name, value, ratio in rows:
        print(f"{name:<{width}}  {value:>10.3f}  {ratio}")
    return rows


if __name__ == "__main__":
    main()
