"""How the online pose graph's per-step cost grows over a long episode: one house explored for
``--steps`` steps (128² depth, the experiment's setting for each preset), the odometry run
once, then ``Localizer.step_odometry`` timed step by step in ``pose_graph`` mode (loop
closures, batch checks and the marginal covariance included; the registration itself is
:mod:`benchmarks.localization_frame`'s subject and left out here).

Prints, per preset: the median and mean graph-step time over each tenth of the episode, the
ratios of the last tenth to the second (the first has no revisits yet), the slowest step (a
batch GNC check, which re-solves the whole graph), and, on the final graph,
``PoseGraph.estimate()`` against reading every pose from Python (the path it replaced), and
the same replay with ``GraphConfig.condense_batch`` (the batch check on the closures' end
poses only), all measured in the same run.

Run: ``.venv/bin/python benchmarks/localization_long.py [--quick] [--steps N]``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Sequence

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from localization import Localizer
from localization.factories import make_odometry
from localization.trajectory import ate


def _python_estimate(loc: Localizer) -> np.ndarray:
    """Every pose read one by one from the iSAM2 estimate (the former ``estimate()``)."""
    assert loc.graph is not None
    values = loc.graph.isam.calculateEstimate()
    rows = []
    for k in range(loc.graph.n_poses):
        p = values.atPose2(k)
        rows.append([p.x(), p.y(), p.theta()])
    return np.array(rows)


def _best_of(f: Callable[[], object], repeat: int = 5) -> float:
    """Fastest of ``repeat`` calls of ``f()`` (s)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def run_preset(preset: str, steps: int, size: int, house: int) -> list[tuple[str, str]]:
    from evaluation.experiments.localization_ate import (
        default_experiment_config,
        record_episode,
    )

    rec = record_episode(preset, house, steps, size)
    cfg = default_experiment_config(preset).model_copy(update={"mode": "pose_graph"})
    odo = make_odometry(cfg, rec.camera)
    n = len(rec.poses)
    zero = np.zeros(3)
    runs = [odo.step(rec.depth[k], rec.odometry[k] if k else zero) for k in range(n)]

    def replay(condense: bool) -> tuple[Localizer, np.ndarray]:
        graph = cfg.graph.model_copy(update={"condense_batch": condense})
        loc = Localizer(cfg.model_copy(update={"graph": graph}), rec.camera, rec.poses[0])
        t = np.empty(n)
        for k in range(n):
            t0 = time.perf_counter()
            loc.step_odometry(runs[k], rec.odometry[k] if k else zero)
            t[k] = time.perf_counter() - t0
        return loc, t

    loc_c, t_c = replay(True)
    loc, t = replay(False)
    assert loc.graph is not None and loc_c.graph is not None
    same = [r.active for r in loc.graph.loop_closures] == [
        r.active for r in loc_c.graph.loop_closures
    ]
    shift = float(np.abs(loc.trajectory() - loc_c.trajectory())[:, :2].max())
    last_c = 1e3 * np.array_split(t_c[1:], 10)[-1]
    # the first tenth has no revisits yet (closures need min_gap steps), so growth is read
    # from the second tenth to the last
    bins = np.array_split(1e3 * t[1:], 10)
    first, last = bins[1], bins[-1]
    est = loc.graph.estimate()
    if not np.array_equal(est, _python_estimate(loc)):
        raise AssertionError("estimate() differs from the per-pose read")
    t_new = _best_of(loc.graph.estimate)
    t_old = _best_of(lambda: _python_estimate(loc))
    rmse = ate(loc.trajectory(), rec.poses).rmse
    active = sum(c.active for c in loc.graph.loop_closures)
    return [
        (f"[{preset}] episode", f"house {house}, {n - 1} steps, {size}x{size}"),
        (
            f"[{preset}] graph step median per tenth",
            " ".join(f"{np.median(b):.2f}" for b in bins) + " ms",
        ),
        (
            f"[{preset}] graph step mean per tenth",
            " ".join(f"{b.mean():.2f}" for b in bins) + " ms",
        ),
        (
            f"[{preset}] last / second tenth, median; mean",
            f"{np.median(last) / np.median(first):.2f}; {last.mean() / first.mean():.2f}",
        ),
        (
            f"[{preset}] slowest step (a batch check)",
            f"{1e3 * t.max():.1f} ms at step {t.argmax()}",
        ),
        (
            f"[{preset}] condense_batch: mean step, last tenth; slowest step",
            f"{last_c.mean():.2f} ms; {1e3 * t_c.max():.1f} ms "
            f"(ratios full / condensed {last.mean() / last_c.mean():.2f}; "
            f"{t.max() / t_c.max():.2f})",
        ),
        (
            f"[{preset}] condense_batch: same closures active; largest position difference",
            f"{'yes' if same else 'NO'}; {shift:.2e} m",
        ),
        (
            f"[{preset}] estimate() of {n} poses: extractPose2 / per-pose read",
            f"{1e3 * t_new:.2f} / {1e3 * t_old:.2f} ms (ratio {t_old / t_new:.1f})",
        ),
        (f"[{preset}] closures active, ATE", f"{active}, {rmse:.3f} m"),
    ]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="600 steps instead of 2000")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--house", type=int, default=3)
    args = ap.parse_args(argv)
    steps = args.steps or (600 if args.quick else 2000)
    try:
        import semreg.sim  # noqa: F401
    except ImportError:
        print("localization_long: needs the semreg simulator for a long episode; skipped")
        return 0
    rows: list[tuple[str, str]] = []
    for preset in ("seed_noisy", "actuation_only"):
        rows += run_preset(preset, steps, args.size, args.house)
    w = max(len(r[0]) for r in rows)
    for label, value in rows:
        print(f"{label:<{w}}  {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
