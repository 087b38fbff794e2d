"""Map-layer memory and re-fusion time: the tiled map against the dense one, in one run.

* **Exploration**: an online episode (simulator, frontier explorer, ``--ego`` ego maps, the
  shipped classifier, ground-truth poses, Dirichlet fusion, keyframes kept) of ``--steps``
  steps in the largest of the first ``--houses`` generated houses. Reported: the map state
  (allocated tiles) and the keyframe store, beside what the dense map the episode runner
  used to size from the house (house + 6 m) and dense float16 keyframes would hold.
* **Long drive**: a synthetic 1 km drive (0.25 m steps, gentle random turns, 90° cone ego
  maps, moving average): map state every 100 m, MiB per 100 m, beside the dense state of
  the path's bounding box.
* **Tile size**: for both runs, the tiles and MiB that other tile sides would hold (from the
  cells written: a tile is allocated exactly when one of its cells gets evidence, so the
  count for any side follows from them); the map uses :data:`semreg.maps.TILE_SIZE`.
* **Re-fusion**: ``--keyframes`` keyframes along a walk on a 24 m x 14 m floor, then a
  correction:
  every pose moved (a rotation about the start, the worst case) and only the last fifth
  moved (a loop closure near the end); CPU seconds of :meth:`GlobalRegionMap.rebuild` on one
  core (numba backend when available).

Run: ``.venv/bin/python benchmarks/map_memory.py [--quick]``.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg._io import atomic_write_json
from semreg.maps import GlobalRegionMap

MIB = 2.0**20
C, L = 14, 101
#: Tile sides compared (146 = ``max_window_side(101)``, the smallest with <= 4 tiles a step).
TILE_SIDES = (64, 128, 146, 160, 192, 256)


def tiles_by_side(gmap: GlobalRegionMap, weight: str) -> dict[str, dict[str, float]]:
    """Tiles and MiB of state a map with tiles of each of :data:`TILE_SIDES` would hold after
    the same run: the tiles holding a cell with ``weight`` (a state pool name) > 0."""
    store = gmap._tiles
    t = store.tile_size
    cells = []
    for (i, j), slot in store.slots.items():
        r, c = np.nonzero(store.pools[weight][slot] > 0)
        cells.append(np.stack([r + i * t, c + j * t], axis=1))
    written = np.concatenate(cells) if cells else np.zeros((0, 2), np.int64)
    per_cell = store.tile_nbytes / t**2
    out = {}
    for side in TILE_SIDES:
        n = len(np.unique(written // side, axis=0))
        out[str(side)] = {"tiles": float(n), "mib": n * side * side * per_cell / MIB}
    return out


def cone_ego(rng: np.random.Generator, one_distribution: bool) -> NDArray[np.float32]:
    """A 90° forward cone explored; one distribution painted on it (as the projection
    mappers do) or softmax noise per cell."""
    rows, cols = np.mgrid[0:L, 0:L]
    fwd = (L - 1 - rows).astype(np.float64)
    left = (L // 2 - cols).astype(np.float64)
    cone = (np.abs(left) <= fwd) & (np.hypot(fwd, left) < L - 1)
    ego = np.zeros((2 + C, L, L), np.float32)
    ego[1] = cone
    ego[0] = cone & (rng.random((L, L)) < 0.1)
    if one_distribution:
        p = rng.dirichlet(np.ones(C)).astype(np.float32)
        ego[2:] = (p / p.sum())[:, None, None]
    else:
        logits = rng.normal(0.0, 2.0, (C, L, L))
        q = np.exp(logits - logits.max(axis=0))
        ego[2:] = q / q.sum(axis=0)
        ego[2:] /= ego[2:].sum(axis=0)
    return ego


def exploration(steps: int, houses: int, image_size: int, ego: str | None) -> dict[str, Any]:
    from evaluation.episodes import map_section_for, run_episode
    from semreg.online import OnlineConfig
    from semreg.sim.house import HouseConfig, generate_house

    sizes = {s: generate_house(s, HouseConfig()).frame for s in range(houses)}
    seed = max(sizes, key=lambda s: sizes[s].rows * sizes[s].cols)
    frame = sizes[seed]
    online = OnlineConfig.build(map={"fusion": "dirichlet", "keep_keyframes": True})
    if ego is not None:
        online = online.updated(ego={"kind": ego})
    res = run_episode(
        seed, steps=steps, localization="ground_truth", image_size=image_size, online=online
    )
    assert res.mapper is not None
    gmap = res.mapper.global_map
    old = map_section_for(frame, 0.05)["size"]
    dense_state = old * old * (C + 3) * 4
    dense_keyframes = len(gmap.keyframes) * (C + 2) * L * L * 2
    return {
        "house_seed": seed,
        "ego": online.ego.kind.value,
        "house_m": [frame.cols * 0.05, frame.rows * 0.05],
        "steps": res.steps_run,
        "tiles": gmap.num_tiles,
        "map_mib": gmap.nbytes / MIB,
        "keyframes": len(gmap.keyframes),
        "keyframes_mib": gmap.keyframes.nbytes / MIB,
        "dense_size": old,
        "dense_map_mib": dense_state / MIB,
        "dense_keyframes_mib": dense_keyframes / MIB,
        "tile_size": gmap.tile_size,
        "by_tile_side": tiles_by_side(gmap, "fusion/evidence"),
    }


def long_drive(km: float, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    egos = [cone_ego(rng, True) for _ in range(8)]
    gmap = GlobalRegionMap(fusion="moving_average")
    pose = np.zeros(3)
    steps = round(km * 1000 / 0.25)
    marks = []
    lo, hi = np.zeros(2), np.zeros(2)
    for k in range(steps):
        gmap.integrate(egos[k % len(egos)], pose)
        lo, hi = np.minimum(lo, pose[:2]), np.maximum(hi, pose[:2])
        if rng.random() < 0.15:
            pose[2] = math.remainder(pose[2] + rng.choice([-1, 1]) * math.radians(10), 2 * math.pi)
        pose[:2] += 0.25 * np.array([math.cos(pose[2]), math.sin(pose[2])])
        if (k + 1) % 400 == 0:  # every 100 m
            box = (hi - lo) / 0.05 + L * 1.5
            marks.append(
                {
                    "path_m": (k + 1) * 0.25,
                    "map_mib": gmap.nbytes / MIB,
                    "dense_box_mib": float(box[0] * box[1]) * (C + 3) * 4 / MIB,
                }
            )
    per_100m = np.diff([0.0] + [m["map_mib"] for m in marks])
    by_side = tiles_by_side(gmap, "fusion/weight")
    for v in by_side.values():
        v["mib_per_100m"] = v["mib"] / (steps * 0.25 / 100.0)
    return {
        "marks": marks,
        "mib_per_100m": float(np.mean(per_100m)),
        "tiles": gmap.num_tiles,
        "by_tile_side": by_side,
    }


def refusion(n: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    gmap = GlobalRegionMap(fusion="dirichlet", keep_keyframes=True)
    poses = [np.zeros(3)]
    for _ in range(n - 1):
        x, y, t = (float(v) for v in poses[-1])
        t = math.remainder(t + rng.choice([0.0, 0.1745, -0.1745], p=[0.6, 0.2, 0.2]), 2 * math.pi)
        nx, ny = x + 0.25 * math.cos(t), y + 0.25 * math.sin(t)
        if abs(nx) > 12 or abs(ny) > 7:  # turn back at the walls of a 24 m x 14 m floor
            t, nx, ny = math.remainder(t + math.pi, 2 * math.pi), x, y
        poses.append(np.array([nx, ny, t]))
    egos = [cone_ego(rng, True) for _ in poses]
    for k, p in enumerate(poses):
        gmap.integrate(egos[k], p, keyframe_id=k)
    arr = np.stack(poses)
    rot = 0.01  # rad about the start: every pose moves
    c, s = math.cos(rot), math.sin(rot)
    moved = arr.copy()
    moved[:, 0], moved[:, 1] = c * arr[:, 0] - s * arr[:, 1], s * arr[:, 0] + c * arr[:, 1]
    moved[:, 2] += rot
    tail = arr.copy()
    tail[-n // 5 :, :2] += np.array([0.12, -0.08])
    out: dict[str, float] = {"keyframes": float(n), "tiles": float(gmap.num_tiles)}
    for name, target in (("all_moved_s", moved), ("last_fifth_moved_s", tail)):
        gmap.rebuild(arr)  # back to the original (a no-op when nothing moved)
        t0 = time.process_time()
        gmap.rebuild(target)
        out[name] = time.process_time() - t0
    t0 = time.process_time()
    again = GlobalRegionMap(fusion="dirichlet")
    for ego, p in zip(egos, poses, strict=True):
        again.integrate(ego, p)
    out["step_by_step_s"] = time.process_time() - t0
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs (CI)")
    parser.add_argument("--steps", type=int, default=1000, help="exploration steps")
    parser.add_argument("--houses", type=int, default=40, help="houses to pick the largest of")
    parser.add_argument("--km", type=float, default=1.0, help="length of the drive")
    parser.add_argument("--keyframes", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ego", default=None, help="ego mapper kind (default: the online one)")
    parser.add_argument("--json", default=None, help="also write the results to this file")
    args = parser.parse_args(argv)
    if args.quick:
        args.steps, args.houses, args.km, args.keyframes = 10, 1, 0.1, 30
    from semreg.maps.warmup import warm_up

    warm_up()
    ex = exploration(args.steps, args.houses, 128, args.ego)
    drive = long_drive(args.km, args.seed)
    ref = refusion(args.keyframes, args.seed)
    print(
        f"exploration: house {ex['house_seed']} ({ex['house_m'][0]:.1f} x {ex['house_m'][1]:.1f}"
        f" m), {ex['steps']} steps, {ex['ego']} ego maps, Dirichlet, keyframes kept"
    )
    print(f"{'':<24}{'tiled':>10}{'dense':>10}{'ratio':>8}")
    for name, a, b in (
        ("map state MiB", ex["map_mib"], ex["dense_map_mib"]),
        ("keyframe store MiB", ex["keyframes_mib"], ex["dense_keyframes_mib"]),
    ):
        print(f"{name:<24}{a:>10.2f}{b:>10.1f}{b / a:>8.1f}")
    t = ex["tile_size"]
    print(f"  ({ex['tiles']} tiles of {t} x {t}; dense: G = {ex['dense_size']}, house + 6 m)")
    print(f"long drive: {args.km:g} km, moving average; {drive['tiles']} tiles")
    print(f"{'path m':>8}{'tiled MiB':>11}{'dense box MiB':>15}")
    for m in drive["marks"]:
        print(f"{m['path_m']:>8.0f}{m['map_mib']:>11.1f}{m['dense_box_mib']:>15.0f}")
    print(f"MiB per 100 m: {drive['mib_per_100m']:.2f}")
    print(f"tile side: {'side':>6}{'house tiles':>13}{'house MiB':>11}{'drive MiB/100 m':>17}")
    for side in TILE_SIDES:
        h, d = ex["by_tile_side"][str(side)], drive["by_tile_side"][str(side)]
        print(f"{'':<11}{side:>6}{h['tiles']:>13.0f}{h['mib']:>11.2f}{d['mib_per_100m']:>17.2f}")
    print(
        f"re-fusion of {int(ref['keyframes'])} keyframes ({int(ref['tiles'])} tiles), CPU s, one "
        f"core: every pose moved {ref['all_moved_s']:.3f}, last fifth moved "
        f"{ref['last_fifth_moved_s']:.3f}; integrating them step by step "
        f"{ref['step_by_step_s']:.3f}"
    )
    out = {"exploration": ex, "drive": drive, "refusion": ref}
    if args.json:
        atomic_write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
