"""Coverage benchmark: hierarchical frontier explorer vs random walk in procedural houses.

Coverage = fraction of a house's navigable cells on which a floor point of some depth image
fell (true pose; :class:`semreg.explore.coverage.CoverageTracker`), after 500 and 1000 steps,
mean over houses, both agents from the same start pose in the same run. Also reports the
explorer's mean time per ``act`` call.

    .venv/bin/python benchmarks/explore.py            # 5 houses, 1000 steps, 128² (~1.5-2.5 min)
    .venv/bin/python benchmarks/explore.py --full     # the issue's 20 houses (~6.5 min)
    .venv/bin/python benchmarks/explore.py --quick    # 3 houses, 300 steps

``--noise actuation_only`` (or ``seed_noisy``) runs both agents with that simulator noise and
gives the explorer the *reported* pose (odometry integrated from the start) instead of the true
one (``--pose true`` keeps the true pose: only the explorer's handling of the noisy motion and
depth is then measured); coverage is still scored at the true pose. ``--persistence`` and
``--interval`` override the frontier policy's goal-persistence bonus and η (defaults: the
explorer's).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any

import numpy as np


def run_agent(
    house_seed: int,
    agent_name: str,
    steps: int,
    checkpoints: Sequence[int],
    image_size: int,
    noise: str = "none",
    explorer_overrides: dict[str, Any] | None = None,
    true_pose: bool = False,
) -> tuple[dict[int, float], float]:
    """Coverage at each checkpoint and mean act() seconds of one agent in one house.

    With ``noise`` other than ``"none"`` the agent is given ``obs["reported_pose"]`` (the
    drifting odometry estimate), never the true pose; coverage uses the true pose."""
    from semreg.explore import Explorer, ExplorerConfig, RandomWalk
    from semreg.explore.coverage import CoverageTracker
    from semreg.sim import Env, EnvConfig, generate_house

    house = generate_house(house_seed)
    env = Env(house, EnvConfig(width=image_size, height=image_size, noise=noise), seed=house_seed)
    obs = env.reset()
    pose_key = "pose" if noise == "none" or true_pose else "reported_pose"
    agent: Explorer | RandomWalk
    if agent_name == "explorer":
        cfg = ExplorerConfig(max_steps=steps)
        for key, value in (explorer_overrides or {}).items():
            if key == "persistence":
                cfg.global_.params["persistence"] = value
            elif key == "interval":
                cfg.global_.interval = value
        agent = Explorer(cfg, env.intrinsics, seed=house_seed)
    else:
        agent = RandomWalk(max_steps=steps, seed=house_seed)
    agent.reset(obs[pose_key])
    cov = CoverageTracker(house.frame, house.navigable_grid, env.intrinsics, stride=2)
    cov.update(obs["depth"], obs["pose"])
    out: dict[int, float] = {}
    t_act = 0.0
    n_act = 0
    for step in range(1, steps + 1):
        if not agent.done:
            # the agent sees depth + bump flag, and gets the pose estimate (true pose only
            # without noise)
            t0 = time.perf_counter()
            action = agent.act({"depth": obs["depth"], "collided": obs["collided"]}, obs[pose_key])
            t_act += time.perf_counter() - t0
            n_act += 1
            obs = env.step(action)
            cov.update(obs["depth"], obs["pose"])
        if step in checkpoints:
            out[step] = cov.fraction
    return out, t_act / max(1, n_act)


def main(argv: Sequence[str] | None = None) -> dict[str, dict[int, float]]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="3 houses, 300 steps")
    p.add_argument("--full", action="store_true", help="the issue's 20 houses (~6.5 min)")
    p.add_argument(
        "--houses", type=int, default=None, help="default 5 (20 with --full, 3 with --quick)"
    )
    p.add_argument(
        "--noise", default="none", help="simulator noise preset; explorer gets reported_pose"
    )
    p.add_argument("--persistence", type=float, default=None, help="frontier goal persistence")
    p.add_argument("--interval", type=int, default=None, help="η, steps between goal choices")
    p.add_argument("--seed-start", type=int, default=5000, help="first house seed")
    p.add_argument(
        "--pose",
        choices=("reported", "true"),
        default="reported",
        help="pose given to the agents under --noise (default: the reported odometry)",
    )
    p.add_argument("--image-size", type=int, default=128)
    args = p.parse_args(argv)
    default_houses = 3 if args.quick else (20 if args.full else 5)
    houses = args.houses if args.houses is not None else default_houses
    overrides: dict[str, Any] = {}
    if args.persistence is not None:
        overrides["persistence"] = args.persistence
    if args.interval is not None:
        overrides["interval"] = args.interval
    checkpoints = (100, 300) if args.quick else (500, 1000)
    steps = max(checkpoints)
    res: dict[str, dict[int, list[float]]] = {
        a: {c: [] for c in checkpoints} for a in ("explorer", "random")
    }
    act_s: list[float] = []
    t0 = time.perf_counter()
    for h in range(args.seed_start, args.seed_start + houses):
        for name in ("explorer", "random"):
            cov, dt = run_agent(
                h,
                name,
                steps,
                checkpoints,
                args.image_size,
                args.noise,
                overrides,
                true_pose=args.pose == "true",
            )
            for c in checkpoints:
                res[name][c].append(cov[c])
            if name == "explorer":
                act_s.append(dt)
    wall = time.perf_counter() - t0
    means = {a: {c: float(np.mean(v)) for c, v in d.items()} for a, d in res.items()}
    print(
        f"coverage of navigable area, {houses} houses (seeds {args.seed_start}.."
        f"{args.seed_start + houses - 1}), {args.image_size}² images, noise {args.noise}"
        + (f" ({args.pose} pose)" if args.noise != "none" else "")
        + (f", overrides {overrides}" if overrides else "")
    )
    print(f"{'steps':>6} | {'explorer':>9} | {'random':>9} | {'ratio':>6} | {'ours>rand':>9}")
    for c in checkpoints:
        e, r = np.array(res["explorer"][c]), np.array(res["random"][c])
        print(
            f"{c:>6} | {e.mean():9.3f} | {r.mean():9.3f} | {e.mean() / max(r.mean(), 1e-9):6.2f} | "
            f"{int((e > r).sum()):>4}/{houses}"
        )
    print(f"explorer act(): {1000 * float(np.mean(act_s)):.2f} ms/step mean; total {wall:.1f} s")
    return means


if __name__ == "__main__":
    main()
