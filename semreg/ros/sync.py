"""Time alignment of a bag's streams: depth paired with colour, odometry at colour stamps.

Pure numpy over integer nanosecond stamps; nothing here reads a file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from semreg.errors import BagSyncError
from semreg.geometry import wrap_angle

Stamps = NDArray[np.int64]


def check_monotonic(stamps: Stamps, where: str) -> None:
    """Raise :class:`BagSyncError` naming ``where`` unless ``stamps`` strictly increase."""
    s = np.asarray(stamps, dtype=np.int64)
    if s.size > 1:
        bad = np.nonzero(np.diff(s) <= 0)[0]
        if bad.size:
            i = int(bad[0])
            raise BagSyncError(
                f"{where}: stamps are not increasing (message {i + 1} at {s[i + 1] * 1e-9:.9f} s "
                f"follows {s[i] * 1e-9:.9f} s); {bad.size} such step(s)"
            )


def pair_nearest(
    color: Stamps, depth: Stamps, tolerance_ns: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Pair every colour stamp with the nearest depth stamp within ``tolerance_ns``.

    Both inputs (N,), (M,) must increase. A depth frame is used at most once: when two colour
    frames want the same depth frame, the closer keeps it. Returns ``(color_idx, depth_idx)``
    of the pairs, increasing; unpaired colour frames are left out.
    """
    c = np.asarray(color, dtype=np.int64)
    d = np.asarray(depth, dtype=np.int64)
    if c.size == 0 or d.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    j = np.searchsorted(d, c)
    lo = np.clip(j - 1, 0, d.size - 1)
    hi = np.clip(j, 0, d.size - 1)
    near = np.where(np.abs(d[lo] - c) <= np.abs(d[hi] - c), lo, hi)
    gap = np.abs(d[near] - c)
    ok = gap <= tolerance_ns
    ci, di, g = np.nonzero(ok)[0], near[ok], gap[ok]
    # A depth frame claimed twice goes to the closer colour frame (stable: the earlier wins ties).
    order = np.lexsort((ci, g, di))
    first = np.ones(order.size, bool)
    first[1:] = di[order][1:] != di[order][:-1]
    keep = np.sort(order[first])
    return ci[keep].astype(np.int64), di[keep].astype(np.int64)


@dataclass(frozen=True)
class PoseTrack:
    """A 2-D pose stream: ``stamps`` (N,) int ns, increasing; ``poses`` (N, 3) (x m, y m,
    θ rad) in its parent frame (odom)."""

    stamps: Stamps
    poses: NDArray[np.float64]

    def __post_init__(self) -> None:
        if self.poses.shape != (self.stamps.shape[0], 3):
            raise BagSyncError(
                f"pose track needs (N,) stamps and (N, 3) poses, got {self.stamps.shape} and "
                f"{self.poses.shape}"
            )

    def interpolate(
        self, query: Stamps, tolerance_ns: int
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Poses at the ``query`` stamps (M,): linear in x, y and in the (unwrapped) heading
        between the two samples around each query. A query is valid when a sample lies
        within ``tolerance_ns`` of it on each side it needs: a query between two samples
        needs both within the tolerance of it; one exactly on a sample needs only that
        sample; outside the track it is invalid. Returns ``(poses (M, 3), valid (M,))``;
        invalid rows are NaN."""
        q = np.asarray(query, dtype=np.int64)
        s = self.stamps
        out = np.full((q.size, 3), np.nan)
        valid = np.zeros(q.size, bool)
        if s.size == 0 or q.size == 0:
            return out, valid
        theta = np.unwrap(self.poses[:, 2])
        j = np.searchsorted(s, q, side="left")
        exact = (j < s.size) & (s[np.minimum(j, s.size - 1)] == q)
        if exact.any():
            jj = j[exact]
            out[exact] = self.poses[jj]
            valid[exact] = True
        between = ~exact & (j > 0) & (j < s.size)
        if between.any():
            j1 = j[between]
            j0 = j1 - 1
            t0, t1, tq = s[j0], s[j1], q[between]
            near = ((tq - t0) <= tolerance_ns) & ((t1 - tq) <= tolerance_ns)
            a = ((tq - t0) / (t1 - t0).astype(np.float64))[:, None]
            p0, p1 = self.poses[j0], self.poses[j1]
            xy = p0[:, :2] + a * (p1[:, :2] - p0[:, :2])
            th = theta[j0] + a[:, 0] * (theta[j1] - theta[j0])
            vals = np.concatenate([xy, wrap_angle(th)[:, None]], axis=1)
            idx = np.nonzero(between)[0]
            out[idx[near]] = vals[near]
            valid[idx[near]] = True
        return out, valid
