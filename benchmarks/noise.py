"""Noise-model cost: per-call time of every model, and its ratio to rendering the same frame.

Run: ``.venv/bin/python benchmarks/noise.py`` (``--quick`` for a smoke run). Prints one table:
microseconds per call (CPU time of this single-threaded process) for the actuation, pose
sensor and image noise models, each with its ratio to a noise-free ``NumpyRenderer.render``
at the image size in question (or to one LoCoBot actuation sample for the motion models),
all measured in the same run on the same depth/RGB frames (a real house view).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from functools import partial  # noqa: E402

import numpy as np  # noqa: E402

from semreg.geometry import Intrinsics  # noqa: E402
from semreg.sim import NumpyRenderer, generate_house  # noqa: E402
from semreg.sim.actions import Action  # noqa: E402
from semreg.sim.noise import (  # noqa: E402
    DISTORTION_SHAPE,
    GaussianDepthNoise,
    GaussianPoseNoise,
    GaussianRGBNoise,
    LoCoBotActuationNoise,
    NoisyPoseSensor,
    RedwoodDepthNoise,
)

SEED = 100


def _us_per_call(fn: Callable[[], object], n: int) -> float:
    """Median over 3 repeats of the CPU microseconds one call of ``fn`` takes."""
    fn()  # warm-up
    reps = []
    for _ in range(3):
        t = time.process_time()
        for _ in range(n):
            fn()
        reps.append((time.process_time() - t) / n * 1e6)
    return float(np.median(reps))


def main(argv: Sequence[str] | None = None) -> list[tuple[str, float, str]]:
    """Run the benchmark, print the table and return its rows (name, µs/call, ratio)."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="few repetitions (smoke run)")
    args = ap.parse_args(argv)
    n_motion, n_image = (200, 5) if args.quick else (20000, 200)
    rng = np.random.default_rng(SEED)
    rows: list[tuple[str, float, str]] = []

    # motion models (per step), relative to one ILQR actuation sample
    ilqr = LoCoBotActuationNoise(controller="ilqr")
    base = _us_per_call(lambda: ilqr.sample(Action.FORWARD, rng), n_motion)
    rows.append(("actuation ILQR sample (forward)", base, "1.00x ILQR sample"))
    for ctrl in ("proportional", "movebase"):
        m = LoCoBotActuationNoise(controller=ctrl)
        v = _us_per_call(partial(m.sample, Action.LEFT, rng), n_motion)
        rows.append((f"actuation {ctrl} sample (left)", v, f"{v / base:.2f}x ILQR sample"))
    batch = 1000
    v = _us_per_call(lambda: ilqr.sample_batch(Action.FORWARD, batch, rng), max(1, n_motion // 100))
    rows.append(("actuation ILQR sample_batch, per sample", v / batch, f"{v / batch / base:.3f}x"))
    delta = np.array([0.25, 0.0, 0.0])
    sensor = NoisyPoseSensor()
    v = _us_per_call(lambda: sensor.report(delta, Action.FORWARD, rng), n_motion)
    rows.append(("pose sensor (seed NoisyPoseSensor) report", v, f"{v / base:.2f}x ILQR sample"))
    gauss_pose = GaussianPoseNoise()
    v = _us_per_call(lambda: gauss_pose.report(delta, Action.FORWARD, rng), n_motion)
    rows.append(("Gaussian pose noise report", v, f"{v / base:.2f}x ILQR sample"))

    # image models, relative to rendering the frame they perturb
    house = generate_house(SEED)
    pose = house.sample_navigable_pose(np.random.default_rng(SEED))
    distortion = np.random.default_rng(SEED).uniform(0.9, 1.1, DISTORTION_SHAPE)
    redwood = RedwoodDepthNoise()
    redwood_lut = RedwoodDepthNoise(distortion=distortion.astype(np.float32))
    gauss_depth, gauss_rgb = GaussianDepthNoise(), GaussianRGBNoise()
    models: list[tuple[str, Callable[[np.ndarray, np.ndarray], object]]] = [
        ("Redwood depth", lambda d, _c: redwood.apply(d, rng)),
        ("Redwood depth + distortion table", lambda d, _c: redwood_lut.apply(d, rng)),
        ("Gaussian depth", lambda d, _c: gauss_depth.apply(d, rng)),
        ("Gaussian RGB", lambda _d, c: gauss_rgb.apply(c, rng)),
    ]
    for size in (128, 224):
        renderer = NumpyRenderer(house, Intrinsics.from_hfov(size))
        out = renderer.render(pose)
        render_us = _us_per_call(partial(renderer.render, pose), n_image)
        rows.append((f"render {size}x{size} (reference)", render_us, "1.00x render"))
        for name, fn in models:
            v = _us_per_call(partial(fn, out.depth, out.rgb), n_image)
            rows.append((f"{name} {size}x{size}", v, f"{v / render_us:.2f}x render"))

    width = max(len(r[0]) for r in rows)
    print(f"{'model':<{width}}  {'us/call':>10}  ratio")
    for name, value, ratio in rows:
        print(f"{name:<{width}}  {value:>10.1f}  {ratio}")
    return rows


if __name__ == "__main__":
    main()
