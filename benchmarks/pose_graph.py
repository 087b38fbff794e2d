"""Pose-graph timings: w10000 batch Levenberg–Marquardt, incremental iSAM2 over w10000, and
the iSAM2 step time at step 1000 versus step 100 on an odometry-only chain.

Run: ``.venv/bin/python benchmarks/pose_graph.py [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gtsam
import numpy as np

from localization.graph import PoseGraph
from localization.io import optimize_batch, read_pose_graph


def _incremental(
    graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, n: int
) -> tuple[float, int]:
    """Feed poses 0..n-1 with every factor whose keys are all ≤ k, one iSAM2 update per pose."""
    by_key: dict[int, list[int]] = {}
    for fi in range(graph.size()):
        f = graph.at(fi)
        if f is None:
            continue
        keys = list(f.keys())
        by_key.setdefault(max(keys), []).append(fi)
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(0.01)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    prior = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-3]))
    t0 = time.perf_counter()
    prev = initial.atPose2(0)
    for k in range(n):
        g = gtsam.NonlinearFactorGraph()
        v = gtsam.Values()
        if k == 0:
            g.add(gtsam.PriorFactorPose2(0, initial.atPose2(0), prior))
            v.insert(0, initial.atPose2(0))
        else:
            # initialise from the previous estimate composed with the file's relative guess
            v.insert(k, prev.compose(initial.atPose2(k - 1).between(initial.atPose2(k))))
        for fi in by_key.get(k, []):
            g.add(graph.at(fi))
        isam.update(g, v)
        prev = isam.calculateEstimatePose2(k)
    return time.perf_counter() - t0, n


def _chain_step_times(n: int) -> np.ndarray:
    g = PoseGraph((0.0, 0.0, 0.0))
    cov = np.diag([0.02**2, 0.02**2, 0.01**2])
    rng = np.random.default_rng(0)
    times = np.empty(n)
    for k in range(n):
        d = np.array([0.25, 0.0, 0.0]) if k % 4 else np.array([0.0, 0.0, 0.17])
        d = d + rng.normal(0, [0.01, 0.01, 0.005])
        t = time.perf_counter()
        g.add_odometry(d, cov)
        times[k] = time.perf_counter() - t
    return times


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="w100 instead of w10000")
    ap.add_argument(
        "--incremental", type=int, default=2000, help="poses fed to iSAM2 one by one (default 2000)"
    )
    args = ap.parse_args(argv)

    name = "w100.graph" if args.quick else "w10000.graph"
    path = gtsam.findExampleDataFile(name)
    t = time.perf_counter()
    graph, initial, _ = read_pose_graph(path)
    t_load = time.perf_counter() - t
    t = time.perf_counter()
    res = optimize_batch(graph, initial)
    t_lm = time.perf_counter() - t
    n_inc = min(initial.size(), args.incremental)
    t_inc, n = _incremental(graph, initial, n_inc)
    n_chain = 1100
    times = _chain_step_times(n_chain)
    med100 = float(np.median(times[90:111]))
    med1000 = float(np.median(times[990:1011]))

    rows = [
        (f"{name}: poses / factors", f"{initial.size()} / {graph.size()}"),
        (f"{name}: load (validate + gtsam)", f"{t_load:.3f} s"),
        (f"{name}: batch LM", f"{t_lm:.3f} s, {res.iterations} iterations"),
        (f"{name}: error initial -> final", f"{res.initial_error:.4g} -> {res.final_error:.4g}"),
        (f"{name}: iSAM2 incremental, {n} poses", f"{t_inc:.3f} s ({1e3 * t_inc / n:.2f} ms/pose)"),
        ("iSAM2 incremental / batch LM time", f"{t_inc / t_lm:.2f}"),
        ("chain (no loop): iSAM2 step median at 100", f"{1e3 * med100:.3f} ms"),
        ("chain (no loop): iSAM2 step median at 1000", f"{1e3 * med1000:.3f} ms"),
        ("ratio step 1000 / step 100 (target <= 2)", f"{med1000 / med100:.2f}"),
    ]
    w = max(len(r[0]) for r in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
