"""Cost of the transactional ``Localizer.step``: the checkpoint every step takes (so that a
failure inside the odometry or GTSAM can be rolled back) against the step itself, on 224²
depth, one core, ``pose_graph`` mode, each registration backend; and the cost of one
rollback that must rebuild iSAM2 from its journal. Times are CPU time of this thread
(``time.thread_time``), so a shared, loaded machine does not inflate them.

Frames come from the embedded house simulator (``semreg.sim``, ``seed_noisy``).

Run: ``.venv/bin/python benchmarks/localizer_checkpoint.py [--steps N]``.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from localization import Localizer, LocalizerConfig
from localization.presets import PLANAR_SETTING


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args(argv)
    from evaluation.experiments.localization_ate import record_episode

    rec = record_episode("seed_noisy", 3, args.steps - 1, 224)
    print(f"semreg.sim house 3, seed_noisy, {args.steps} steps at 224², one core")
    print("backend | step CPU ms (median, last 50) | checkpoint CPU ms | ratio | rollback CPU ms")
    planar = {
        "icp": {"backend": "planar"},
        "planar": PLANAR_SETTING,
        "calibration": {"enabled": True},
    }
    for name, options in (("kiss", {}), ("planar", planar)):
        cfg = LocalizerConfig.model_validate({"mode": "pose_graph", **options})
        loc = Localizer(cfg, rec.camera)
        steps, cps = [], []
        for k, d in enumerate(rec.depth):
            t0 = time.thread_time()
            loc.checkpoint()
            t1 = time.thread_time()
            loc.step(d, rec.odometry[k])  # takes its own checkpoint too
            t2 = time.thread_time()
            cps.append(t1 - t0)
            steps.append(t2 - t1)
        saved = loc.checkpoint()
        loc.step(rec.depth[-1], np.zeros(3))  # one more step: the graph's solver moves on
        t0 = time.thread_time()
        loc.rollback(saved)  # replays the iSAM2 journal
        rb = time.thread_time() - t0
        step_ms = 1e3 * float(np.median(steps[-50:]))
        cp_ms = 1e3 * float(np.median(cps[-50:]))
        print(f"{name} | {step_ms:.2f} | {cp_ms:.3f} | {cp_ms / step_ms:.3f} | {1e3 * rb:.1f}")


if __name__ == "__main__":
    main()
