"""Correlative search: every pose of a window on a grid, scored against a distance transform of
the local map (a second start for the alignment)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from localization.geometry import (
    wrap_angle,
)

FloatArray = NDArray[np.float64]


def correlative_search(
    points: FloatArray,
    map_points: FloatArray,
    center: FloatArray,
    span: tuple[float, float],
    step: tuple[float, float],
    cap: float,
) -> tuple[FloatArray, float, float]:
    """Exhaustive (correlative) search of the poses ``center + (dx, dy, dθ)`` with
    ``|dx|, |dy| ≤ span[0]`` (m) and ``|dθ| ≤ span[1]`` (rad) on a grid of ``step``, for the
    one that puts the scan ``points`` (N, 2, base frame) closest to ``map_points`` (M, 2,
    odometry frame).

    The cost of a pose is the mean of ``min(d, cap)²`` over the points, ``d`` the distance to
    the nearest map point, looked up in a Euclidean distance transform of the map rasterised
    at ``step[0] / 2`` over the region the rotated and shifted scan can reach — a coarse
    global search that does not depend on a starting point, unlike Gauss–Newton, so it
    recovers prior errors of several grid steps (bare commanded motion under actuation
    noise). Returns ``(best pose (3,), its cost, the cost at center)`` (costs in m²).
    """
    c = np.asarray(center, dtype=np.float64).reshape(3)
    if len(points) == 0 or len(map_points) == 0:
        return c.copy(), cap * cap, cap * cap
    cell = 0.5 * step[0]
    nth = math.floor(span[1] / step[1] + 1e-9)
    nxy = math.floor(span[0] / step[0] + 1e-9)
    dth = np.arange(-nth, nth + 1) * step[1]
    dxy = np.arange(-nxy, nxy + 1) * step[0]
    th = c[2] + dth
    cs, sn = np.cos(th), np.sin(th)
    # (H, N, 2): the scan rotated by each heading, translated to the centre
    rx = cs[:, None] * points[None, :, 0] - sn[:, None] * points[None, :, 1] + c[0]
    ry = sn[:, None] * points[None, :, 0] + cs[:, None] * points[None, :, 1] + c[1]
    reach = dxy[-1] + cap
    lo = np.array([rx.min() - reach, ry.min() - reach])
    hi = np.array([rx.max() + reach, ry.max() + reach])
    shape = np.ceil((hi - lo) / cell).astype(np.int64) + 1
    inside = np.all((map_points >= lo) & (map_points <= hi), axis=1)
    grid = np.ones(tuple(shape), dtype=bool)
    mk = np.floor((map_points[inside] - lo) / cell).astype(np.int64)
    grid[mk[:, 0], mk[:, 1]] = False
    if grid.all():
        return c.copy(), cap * cap, cap * cap
    dist = np.minimum(distance_transform_edt(grid) * cell, cap)
    cost_grid = dist * dist
    ox, oy = np.meshgrid(dxy, dxy, indexing="ij")
    ox, oy = ox.ravel(), oy.ravel()  # (T,) = (D·D,), x offset major
    # the cell row depends only on the x offset and the column only on the y offset, so they
    # are computed per (heading, offset, point) on D offsets, not D² (same values), and
    # combined into one flat index: (H, D, D, N) → (H, T, N)
    ix = np.floor((rx[:, None, :] + dxy[None, :, None] - lo[0]) / cell).astype(np.int64)
    iy = np.floor((ry[:, None, :] + dxy[None, :, None] - lo[1]) / cell).astype(np.int64)
    flat = (ix * shape[1])[:, :, None, :] + iy[:, None, :, :]
    # every index is inside the grid by construction (reach covers the offsets)
    costs = cost_grid.ravel()[flat.reshape(len(th), len(ox), -1)].mean(axis=2)  # (H, T)
    h, t = np.unravel_index(int(np.argmin(costs)), costs.shape)
    at_center = float(costs[nth, len(ox) // 2])
    best = np.array([c[0] + ox[t], c[1] + oy[t], float(wrap_angle(th[h]))])
    return best, float(costs[h, t]), at_center
