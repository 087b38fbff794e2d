"""Per-frame cost of localisation on 224² depth, one core: odometry alone with each
registration backend (KISS-ICP, planar point-to-line), the pose graph update alone, and the
full ``Localizer.step`` in ``pose_graph`` mode with each backend (which also runs the
loop-closure search every few steps and the marginal covariance).

Frames come from the embedded house simulator (``semreg.sim``, ``seed_noisy``) when it is
importable, else from :mod:`localization.synthetic`'s box world.

Run: ``.venv/bin/python benchmarks/localization_frame.py [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Sequence

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from localization import CameraModel, Localizer, LocalizerConfig
from localization.factories import make_odometry
from localization.graph import PoseGraph
from localization.presets import PLANAR_SETTING


def _frames(
    size: int, n: int, preset: str = "seed_noisy"
) -> tuple[list[np.ndarray], np.ndarray, CameraModel, str]:
    try:
        from evaluation.experiments.localization_ate import record_episode

        rec = record_episode(preset, 3, n - 1, size)
        return list(rec.depth), rec.odometry, rec.camera, f"semreg.sim house 3, {preset}"
    except ImportError:
        from localization.synthetic import BoxWorld, biased_odometry, box_world_loop

        cam = CameraModel.from_hfov(size)
        world = BoxWorld()
        poses, _ = box_world_loop(world, laps=max(1, n // 80 + 1))
        poses = poses[:n]
        odo = np.vstack([np.zeros(3), biased_odometry(poses, np.random.default_rng(0))])
        return [world.render_depth(p, cam) for p in poses], odo, cam, "box world"


def _timed(
    step: Callable[[np.ndarray, np.ndarray], object], depths: list[np.ndarray], odo: np.ndarray
) -> list[float]:
    """Wall time (s) of ``step(depth, odometry)`` for every frame, in order."""
    times = []
    for k, d in enumerate(depths):
        t = time.perf_counter()
        step(d, odo[k])
        times.append(time.perf_counter() - t)
    return times


def _reference_ms(repeats: int = 60) -> float:
    """Median wall time (ms) of a fixed workload shaped like a planar step's (a k-d tree over
    2 000 2-D points, 2 000 nearest-neighbour queries, 50 small solves), so the step times
    can be read against the machine's speed of the day: the same code's medians moved by
    about 3x between sessions on this shared machine (docs/results/localization.md)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    pts = rng.uniform(-4.0, 4.0, (2000, 2))
    q = pts + rng.normal(0.0, 0.02, pts.shape)
    a = rng.normal(size=(50, 3, 3)) + 3.0 * np.eye(3)
    b = rng.normal(size=(50, 3))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        cKDTree(pts).query(q, distance_upper_bound=0.1)
        for m, v in zip(a, b, strict=True):
            np.linalg.solve(m, v)
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="60 frames instead of 300")
    ap.add_argument("--size", type=int, default=224)
    args = ap.parse_args(argv)
    n = 60 if args.quick else 300
    depths, odo, cam, source = _frames(args.size, n)
    ref_before = _reference_ms()

    cfg = LocalizerConfig(mode="pose_graph")
    o = make_odometry(cfg, cam)
    t_odo = []
    steps = []
    for k, d in enumerate(depths):
        t = time.perf_counter()
        steps.append(o.step(d, odo[k]))
        t_odo.append(time.perf_counter() - t)
    g = PoseGraph((0.0, 0.0, 0.0))
    t_graph = []
    for s in steps[1:]:
        t = time.perf_counter()
        g.add_odometry(s.delta, s.covariance)
        t_graph.append(time.perf_counter() - t)
    loc = Localizer(cfg, cam, (0.0, 0.0, 0.0))
    t_full = _timed(loc.step, depths, odo)
    pcfg = LocalizerConfig(mode="pose_graph", icp={"backend": "planar"})
    po = make_odometry(pcfg, cam)
    t_podo = _timed(po.step, depths, odo)
    ploc = Localizer(pcfg, cam, (0.0, 0.0, 0.0))
    t_pfull = _timed(ploc.step, depths, odo)
    # the earlier experiment setting: planar seeded by KISS-ICP, calibration on
    scfg = LocalizerConfig(
        mode="pose_graph",
        icp={"backend": "planar"},
        planar={"kiss_seed": True},
        calibration={"enabled": True},
    )
    sloc = Localizer(scfg, cam, (0.0, 0.0, 0.0))
    t_sfull = _timed(sloc.step, depths, odo)
    # the experiment's setting for each preset (planar + correlative search; the calibration
    # on for seed_noisy, off for the bare commands of actuation_only, whose wider prior also
    # widens the correlative window)
    try:
        from evaluation.experiments.localization_ate import (
            default_experiment_config,
            with_stored_calibration,
        )

        ccfg = default_experiment_config("seed_noisy")
        acfg = default_experiment_config("actuation_only")
    except ImportError:
        with_stored_calibration = None  # type: ignore[assignment]
        ccfg = LocalizerConfig(
            icp={"backend": "planar"}, planar=PLANAR_SETTING, calibration={"enabled": True}
        )
        acfg = LocalizerConfig(icp={"backend": "planar"}, planar=PLANAR_SETTING)
    cloc = Localizer(ccfg, cam, (0.0, 0.0, 0.0))
    t_cfull = _timed(cloc.step, depths, odo)
    # as the experiment runs it: started from a stored calibration (offsets and prior σ), here
    # of a short calibration run (120 steps at 64²: only the frames' cost is measured)
    t_kfull: list[float] | None = None
    k_note = "not run (no simulator)"
    if with_stored_calibration is not None:
        kcfg = with_stored_calibration(ccfg, "seed_noisy", 120, 64)
        if kcfg is not ccfg:
            kloc = Localizer(kcfg, cam, (0.0, 0.0, 0.0))
            t_kfull = _timed(kloc.step, depths, odo)
        else:
            k_note = "not run (the calibration run did not calibrate)"
    # the same without the wall-direction heading, and with the window map and neither
    # (what each of the two mechanisms costs per frame)
    nd = ccfg.model_dump()
    nd["planar"] = {**nd["planar"], "wall_sigma": 0.0}
    nloc = Localizer(LocalizerConfig(**nd), cam, (0.0, 0.0, 0.0))
    t_nfull = _timed(nloc.step, depths, odo)
    wd = ccfg.model_dump()
    wd["planar"] = {**wd["planar"], "map_radius": 0.0, "wall_sigma": 0.0}
    wloc = Localizer(LocalizerConfig(**wd), cam, (0.0, 0.0, 0.0))
    t_wfull = _timed(wloc.step, depths, odo)
    a_depths, a_odo, a_cam, a_source = _frames(args.size, n, "actuation_only")
    aloc = Localizer(acfg, a_cam, (0.0, 0.0, 0.0))
    t_afull = _timed(aloc.step, a_depths, a_odo)
    loc_nc = Localizer(
        LocalizerConfig(mode="pose_graph", graph={"report_covariance": False}), cam, (0.0, 0.0, 0.0)
    )
    t_nc = _timed(loc_nc.step, depths, odo)

    ref_after = _reference_ms()

    def ms(x: list[float], q: float = 50) -> float:
        return 1e3 * float(np.percentile(x[1:], q))

    ref = 0.5 * (ref_before + ref_after)

    rows = [
        ("frames", f"{len(depths)} x {args.size}x{args.size} ({source})"),
        (
            "KISS-ICP odometry (depth -> delta), median / p90",
            f"{ms(t_odo):.2f} / {ms(t_odo, 90):.2f} ms",
        ),
        ("iSAM2 odometry update, median / p90", f"{ms(t_graph):.3f} / {ms(t_graph, 90):.3f} ms"),
        ("Localizer.step pose_graph, median / p90", f"{ms(t_full):.2f} / {ms(t_full, 90):.2f} ms"),
        ("  without marginal covariance, median", f"{ms(t_nc):.2f} ms"),
        ("odometry share of the full step (median)", f"{ms(t_odo) / ms(t_full):.2f}"),
        ("target: full step median <= 15 ms", "met" if ms(t_full) <= 15.0 else "NOT met"),
        (
            "planar odometry (depth -> delta), median / p90",
            f"{ms(t_podo):.2f} / {ms(t_podo, 90):.2f} ms",
        ),
        (
            "Localizer.step pose_graph, planar, median / p90",
            f"{ms(t_pfull):.2f} / {ms(t_pfull, 90):.2f} ms",
        ),
        ("planar / KISS-ICP odometry time (median)", f"{ms(t_podo) / ms(t_odo):.2f}"),
        ("target (planar): full step median <= 15 ms", "met" if ms(t_pfull) <= 15.0 else "NOT met"),
        (
            "Localizer.step pose_graph, planar + KISS seed + calibration, median / p90",
            f"{ms(t_sfull):.2f} / {ms(t_sfull, 90):.2f} ms",
        ),
        (
            "Localizer.step pose_graph, experiment setting (seed_noisy), median / p90",
            f"{ms(t_cfull):.2f} / {ms(t_cfull, 90):.2f} ms",
        ),
        (
            "  the same started from a stored calibration, median / p90",
            k_note if t_kfull is None else f"{ms(t_kfull):.2f} / {ms(t_kfull, 90):.2f} ms",
        ),
        (
            "  the same without the wall-direction heading (wall_sigma 0), median / p90",
            f"{ms(t_nfull):.2f} / {ms(t_nfull, 90):.2f} ms",
        ),
        (
            "  with / without the wall-direction heading (median)",
            f"{ms(t_cfull) / ms(t_nfull):.2f}",
        ),
        (
            "  window map, no wall heading, median / p90",
            f"{ms(t_wfull):.2f} / {ms(t_wfull, 90):.2f} ms",
        ),
        (
            "  experiment setting / window map full step time (median)",
            f"{ms(t_cfull) / ms(t_wfull):.2f}",
        ),
        (
            f"  experiment setting (actuation_only; {a_source}), median / p90",
            f"{ms(t_afull):.2f} / {ms(t_afull, 90):.2f} ms",
        ),
        ("correlative / KISS-seeded full step time (median)", f"{ms(t_cfull) / ms(t_sfull):.2f}"),
        (
            "target (experiment setting, both presets): median <= 15 ms",
            "met" if max(ms(t_cfull), ms(t_afull)) <= 15.0 else "NOT met",
        ),
        (
            "reference workload (k-d tree + small solves), median before / after",
            f"{ref_before:.3f} / {ref_after:.3f} ms",
        ),
        (
            "experiment setting / reference workload (seed_noisy, actuation_only)",
            f"{ms(t_cfull) / ref:.2f}, {ms(t_afull) / ref:.2f}",
        ),
    ]
    try:  # the BLAS kernel changes both the timings and the rounding (docs/localization.md)
        from evaluation.experiments.localization_ate import numeric_environment

        rows.append(("OpenBLAS kernel", str(numeric_environment()["blas_core"])))
    except ImportError:
        pass
    w = max(len(r[0]) for r in rows)
    for label, value in rows:
        print(f"{label:<{w}}  {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
