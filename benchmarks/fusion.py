"""Map-layer speed: steps/s per fusion strategy and ratios measured in the same run.

For each strategy (moving average, Bayesian, Dirichlet), L = 101, C = 14, one thread
(numpy/scipy single-threaded kernels, numba kernels without ``parallel``,
``torch.set_num_threads(1)``), for both backends of the tiled map (``numba``: one fused
compiled pass over the touched tiles per step; ``numpy``: the reference implementation):

* ms per :meth:`GlobalRegionMap.integrate` step (validation + warp + fusion) on the tiled map
  (no size; tiles allocated during the warm-up pass), steps/s;
* ratio to the dense numba step the map used before tiles (the same fused pass over one
  dense ``(C, G, G)`` state at G = 2001, ``benchmarks/dense_kernel.py``, timed here);
* ratio to a full-map registration done the OccupancyAnticipation way (paste the ego map into
  a G x G canvas, ``affine_grid`` + ``grid_sample`` over the whole map, moving average over
  the whole map; torch, measured here);
* ratio to a plain copy of the window's state bytes (the physical floor).

Timing protocol: CPU time of this (single-threaded) process, ``time.process_time``, so that
waiting for a core on a shared machine does not count; a warm-up pass over the trajectory
(touches the pages), then ``--passes`` timed passes; the reported time per step is the best
pass's mean (least disturbed by other processes).

The numba kernels are compiled (or loaded from numba's on-disk cache) before timing; that
time is printed.

Run: ``.venv/bin/python benchmarks/fusion.py [--quick]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from semreg._io import atomic_write_json
from semreg.geometry import GridFrame
from semreg.maps import GlobalRegionMap, OccupancyLayer, compute_warp, make_fusion
from semreg.maps.fused import Backend, FusedStepper, kernel_params, numba_available
from semreg.maps.registration import check_ego_layout, warp_geometry
from semreg.maps.tiles import TILE_SIZE
from semreg.maps.warmup import warm_up

FUSIONS = ("moving_average", "bayesian", "dirichlet")


@dataclass
class Row:
    fusion: str
    backend: str
    ms_per_step: float
    steps_per_s: float
    registration_ms: float
    speedup_vs_full_map: float
    ratio_to_dense_numba: float
    ratio_to_memcpy: float


def make_egos(rng: np.random.Generator, n: int, num_classes: int, size: int) -> list[NDArray]:
    """``n`` plausible ego maps: a forward cone explored, softmax region channels."""
    rows, cols = np.mgrid[0:size, 0:size]
    fwd = (size - 1 - rows).astype(np.float64)
    left = (size // 2 - cols).astype(np.float64)
    cone = (np.abs(left) <= fwd * math.tan(math.radians(45))) & (np.hypot(fwd, left) < size - 1)
    out = []
    for _ in range(n):
        ego = np.zeros((2 + num_classes, size, size), np.float32)
        ego[1] = cone * rng.uniform(0.6, 1.0, (size, size))
        ego[0] = cone * (rng.random((size, size)) < 0.1)
        logits = rng.normal(0.0, 2.0, (num_classes, size, size))
        p = np.exp(logits - logits.max(axis=0))
        ego[2:] = p / p.sum(axis=0)
        ego[2:] /= ego[2:].sum(axis=0)
        out.append(ego)
    return out


def make_trajectory(rng: np.random.Generator, n: int) -> list[NDArray[np.float64]]:
    """A random walk of the seed's actions (0.25 m forward, ±10° turns) from the origin."""
    poses = [np.zeros(3)]
    for _ in range(n - 1):
        x, y, t = (float(v) for v in poses[-1])
        a = rng.choice(3, p=[0.6, 0.2, 0.2])
        if a == 0:
            x, y = x + 0.25 * math.cos(t), y + 0.25 * math.sin(t)
        else:
            t = math.remainder(t + (1 if a == 1 else -1) * math.radians(10), 2 * math.pi)
        poses.append(np.array([x, y, t]))
    return poses


def best_pass_ms(steps: dict[str, Callable[[int], None]], n: int, passes: int) -> dict[str, float]:
    """Warm each step function up over ``n`` steps, then time ``passes`` passes of each,
    interleaved (so all see the same machine load); the best pass's mean ms per step."""
    for step in steps.values():
        for k in range(n):
            step(k)
    best = dict.fromkeys(steps, math.inf)
    for _ in range(passes):
        for name, step in steps.items():
            t0 = time.process_time()
            for k in range(n):
                step(k)
            best[name] = min(best[name], (time.process_time() - t0) / n)
    return {name: v * 1e3 for name, v in best.items()}


def map_step(
    fusion: str, egos: list, poses: list, backend: str = "numpy", tile_size: int | None = None
) -> Callable[[int], None]:
    """One :meth:`GlobalRegionMap.integrate` per call on the tiled map (no size; tiles of
    ``tile_size`` cells, None = the default)."""
    gmap = GlobalRegionMap(
        num_classes=egos[0].shape[0] - 2, fusion=fusion, backend=backend, tile_size=tile_size
    )

    def step(k: int) -> None:
        gmap.integrate(egos[k % len(egos)], poses[k])

    return step


def _dense_kernel() -> ModuleType:
    """``benchmarks/dense_kernel.py`` (beside this file; loaded by path so that the tests,
    which load this file by path too, find it)."""
    name = "semreg_bench_dense_kernel"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, Path(__file__).with_name("dense_kernel.py")
        )
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def dense_state(fusion: str, size: int, num_classes: int) -> dict[str, NDArray]:
    """Fresh dense ``(…, G, G)`` state of a strategy and the occupancy layer."""
    strategy = make_fusion(fusion, num_classes)
    occ = OccupancyLayer()
    strategy.reset((size, size))
    occ.reset((size, size))
    out = {f"fusion/{k}": v for k, v in strategy.state().items()}
    out.update({f"occupancy/{k}": v for k, v in occ.state().items()})
    return out


def dense_numba_step(fusion: str, size: int, egos: list, poses: list) -> Callable[[int], None]:
    """The map step before tiles: layout check + padded product grid + the dense kernel."""
    dense_fused_step = _dense_kernel().dense_fused_step
    num_classes, ego_size = egos[0].shape[0] - 2, egos[0].shape[1]
    strategy = make_fusion(fusion, num_classes)
    occ = OccupancyLayer()
    kind, names, (f0, f1, f2), has_clamp = kernel_params(strategy)
    arrays = dense_state(fusion, size, num_classes)
    frame = GridFrame.centered(size, 0.05, (0.0, 0.0))
    stepper = FusedStepper()
    f32 = np.float32

    def step(k: int) -> None:
        ego = check_ego_layout(egos[k % len(egos)], num_classes, ego_size)
        stepper.load(ego, 2e-3)
        g = warp_geometry(poses[k], frame, ego_size, 0.05)
        w = g.window
        dense_fused_step(
            stepper._buffer, ego_size, w.r0, w.r1, w.c0, w.c1, g.scale * g.cos,
            g.scale * g.sin, g.cpx, g.rpy, 0, arrays["occupancy/occupancy"],
            arrays["occupancy/explored"], f32(1.0 - occ.momentum),
            f32(occ.explored_threshold), f32(occ.eps), f32(occ.clamp), kind,
            arrays[f"fusion/{names[0]}"], arrays[f"fusion/{names[1]}"], f0, f1, f2, has_clamp,
        )  # fmt: skip

    return step


def registration_step(size: int, egos: list, poses: list) -> Callable[[int], None]:
    """Window + warp + bilinear of all channels + normalised probabilities, no fusion."""
    frame = GridFrame.centered(size, 0.05, (0.0, 0.0))

    def step(k: int) -> None:
        warp = compute_warp(poses[k], frame, egos[0].shape[1])
        warp.apply(egos[k % len(egos)]).probs  # noqa: B018  (forces the lazy normalisation)

    return step


def memcpy_step(fusion: str, size: int, egos: list, poses: list) -> Callable[[int], None]:
    """Copy the window's bytes of every state array (what one step must at least touch)."""
    arrays = list(dense_state(fusion, size, egos[0].shape[0] - 2).values())
    frame = GridFrame.centered(size, 0.05, (0.0, 0.0))
    windows = [warp_geometry(p, frame, egos[0].shape[1]).window for p in poses]
    hmax = max(w.shape[0] for w in windows)
    wmax = max(w.shape[1] for w in windows)
    bufs = [np.empty((*a.shape[:-2], hmax, wmax), a.dtype) for a in arrays]

    def step(k: int) -> None:
        win = windows[k]
        h, w = win.shape
        rs, cs = win.slices
        for a, b in zip(arrays, bufs, strict=True):
            np.copyto(b[..., :h, :w], a[..., rs, cs])

    return step


def time_full_map(size: int, ego: NDArray, pose: NDArray, reps: int) -> float:
    """OccupancyAnticipation-style registration + moving average over the whole G x G map."""
    k, ego_size, _ = ego.shape
    res = 0.05
    beta = 0.9
    global_map = torch.zeros(1, k, size, size)
    ego_t = torch.from_numpy(ego)[None]

    def step() -> None:
        # Paste the ego map into a G x G canvas, agent at the canvas centre.
        canvas = torch.zeros(1, k, size, size)
        c = size // 2
        canvas[:, :, c - ego_size + 1 : c + 1, c - ego_size // 2 : c + ego_size // 2 + 1] = ego_t
        # Rotate by θ and translate by the pose (normalised coordinates), one grid_sample.
        theta = float(pose[2]) - math.pi / 2
        cos, sin = math.cos(theta), math.sin(theta)
        tx = -float(pose[0]) / (res * size / 2)
        ty = float(pose[1]) / (res * size / 2)
        mat = torch.tensor([[[cos, -sin, tx], [sin, cos, ty]]], dtype=torch.float32)
        grid = F.affine_grid(mat, [1, k, size, size], align_corners=False)
        reg = F.grid_sample(canvas, grid, mode="bilinear", align_corners=False)
        # OccupancyAnticipation's moving-average aggregation over the whole map.
        unexplored = (reg[:, 1:2] <= 0.5).float()
        unfilled = (global_map[:, 1:2] == 0).float()
        mixed = reg * (1 - beta) + global_map * beta
        global_map.copy_(
            global_map * unexplored
            + mixed * (1 - unexplored) * (1 - unfilled)
            + reg * (1 - unexplored) * unfilled
        )

    step()
    best = math.inf
    for _ in range(reps):
        t0 = time.process_time()
        step()
        best = min(best, time.process_time() - t0)
    return best * 1e3


def main(argv: Sequence[str] | None = None) -> list[Row]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small maps, few steps (CI)")
    parser.add_argument("--steps", type=int, default=None, help="trajectory length")
    parser.add_argument("--passes", type=int, default=5, help="timed passes (best is kept)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the rows to this JSON file")
    parser.add_argument(
        "--other-tile",
        type=int,
        default=64,
        help="also time the numba step with tiles of this side (0: skip)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    num_classes, ego_size = 14, 101
    if args.quick:
        size, steps, passes, reps = 501, args.steps or 12, 1, 1
    else:
        size, steps, passes, reps = 2001, args.steps or 60, args.passes, 3
    rng = np.random.default_rng(args.seed)
    egos = make_egos(rng, 4, num_classes, ego_size)
    poses = make_trajectory(rng, steps)

    compile_s = warm_up(num_classes, 9)
    backends = [b.value for b in Backend] if numba_available() else [Backend.NUMPY.value]
    full_ms = time_full_map(size, egos[0], poses[-1], reps)
    reg_ms = best_pass_ms({"reg": registration_step(size, egos, poses)}, steps, passes)["reg"]
    rows = []
    tile_ratios: dict[str, float] = {}
    for fusion in FUSIONS:
        timers = {"memcpy": memcpy_step(fusion, size, egos, poses)}
        if numba_available():
            timers["dense"] = dense_numba_step(fusion, size, egos, poses)
        for b in backends:
            timers[b] = map_step(fusion, egos, poses, b)
        other = f"numba_T{args.other_tile}"
        if numba_available() and args.other_tile:
            timers[other] = map_step(fusion, egos, poses, "numba", args.other_tile)
        times = best_pass_ms(timers, steps, passes)
        if other in times:
            tile_ratios[fusion] = times["numba"] / times[other]
        for b in backends:
            ms = times[b]
            rows.append(
                Row(
                    fusion=fusion,
                    backend=b,
                    ms_per_step=ms,
                    steps_per_s=1e3 / ms,
                    registration_ms=reg_ms,
                    speedup_vs_full_map=full_ms / ms,
                    ratio_to_dense_numba=ms / times.get("dense", math.nan),
                    ratio_to_memcpy=ms / times["memcpy"],
                )
            )
    print(
        f"tiled map (T = {TILE_SIZE}), dense baselines at G={size}, L={ego_size}, C={num_classes}, "
        f"{steps} steps x {passes} passes, 1 thread, seed {args.seed}"
    )
    print(f"numba kernels compiled or loaded from cache in {compile_s:.2f} s (before timing)")
    print(f"full-map affine_grid + grid_sample + moving average (OA way): {full_ms:.1f} ms/step")
    print(f"window registration only, numpy (warp + bilinear + normalise): {reg_ms:.3f} ms/step")
    header = (
        f"{'fusion':<16}{'backend':<8}{'ms/step':>9}{'steps/s':>9}"
        f"{'x faster than full map':>24}{'x dense numba':>15}{'x memcpy':>10}"
    )
    print(header)
    for r in rows:
        print(
            f"{r.fusion:<16}{r.backend:<8}{r.ms_per_step:>9.3f}{r.steps_per_s:>9.0f}"
            f"{r.speedup_vs_full_map:>24.0f}{r.ratio_to_dense_numba:>15.2f}"
            f"{r.ratio_to_memcpy:>10.1f}"
        )
    if numba_available():
        for fusion in FUSIONS:
            by = {r.backend: r.ms_per_step for r in rows if r.fusion == fusion}
            print(f"{fusion}: numpy / numba step time = {by['numpy'] / by['numba']:.2f}")
    for fusion, ratio in tile_ratios.items():
        print(f"{fusion}: numba step, T = {TILE_SIZE} / T = {args.other_tile}: {ratio:.2f}")
    if args.json:
        atomic_write_json(
            args.json,
            {
                "size": size,
                "full_map_ms": full_ms,
                "compile_s": compile_s,
                "rows": [asdict(r) for r in rows],
                "tile_size": TILE_SIZE,
                "other_tile": args.other_tile,
                "numba_ratio_to_other_tile": tile_ratios,
            },
        )
    return rows


if __name__ == "__main__":
    main()
