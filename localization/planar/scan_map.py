"""The persistent scan map: one grid of every keyframe's scan that never forgets, whose cells
near the pose form the local map (``PlanarParams.map_radius``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from localization.planar.scan import Scan2D, _cell_scan, _cell_sums, _length, _placed

FloatArray = NDArray[np.float64]


class PersistentScanMap:
    """A planar map that keeps every wall it has seen, in the odometry frame (module
    docstring, "Persistent map").

    Cells of a ``voxel`` grid hold weighted sums of points and normals. A keyframe's scan
    updates the cells it falls into while they hold fewer than ``cell_scans`` scans; a scan
    cell that is new to the grid is dropped when a mapped point within ``block`` (m) has a
    normal agreeing to at least ``normal_agreement`` (cosine) — that wall is mapped already,
    and the scan's copy of it carries the drift since it was first seen. :meth:`local` gives
    the cells near a pose as a :class:`Scan2D`.
    """

    def __init__(
        self, voxel: float, block: float, cell_scans: int, normal_agreement: float
    ) -> None:
        self.voxel, self.block = float(voxel), float(block)
        self.cell_scans, self.normal_agreement = int(cell_scans), float(normal_agreement)
        self._index: dict[int, int] = {}
        self._sw = np.zeros(0)
        self._sp = np.zeros((0, 2))
        self._sn = np.zeros((0, 2))
        self._count = np.zeros(0, np.int64)
        self._m = 0

    def __len__(self) -> int:
        return self._m

    def _reserve(self, m: int) -> None:
        if m <= len(self._sw):
            return
        size = max(m, 2 * len(self._sw), 1024)
        for name in ("_sw", "_sp", "_sn", "_count"):
            old = getattr(self, name)
            new = np.zeros((size, *old.shape[1:]), old.dtype)
            new[: len(old)] = old
            setattr(self, name, new)

    def add(
        self,
        scan: Scan2D,
        pose: FloatArray,
        blocker: tuple[FloatArray, FloatArray, cKDTree] | None = None,
    ) -> None:
        """Merge ``scan`` (base frame) placed at ``pose`` (3,, odometry frame). ``blocker``:
        mapped points (K, 2), unit normals (K, 2) and their k-d tree that new cells are tested
        against (the odometry passes its current local map; None = no test)."""
        if len(scan) == 0:
            return
        p, n = _placed(scan, pose)
        keys, _, sw, sp, sn = _cell_sums(p, n, scan.weights, self.voxel)
        get = self._index.get
        idx = np.array([get(key, -1) for key in keys.tolist()], np.int64)
        old = idx >= 0
        upd = idx[old]
        room = self._count[upd] < self.cell_scans
        upd, src = upd[room], np.flatnonzero(old)[room]
        self._sw[upd] += sw[src]
        self._sp[upd] += sp[src]
        self._sn[upd] += sn[src]
        self._count[upd] += 1
        new = np.flatnonzero(~old)
        if blocker is not None and len(new) and len(blocker[0]):
            _, normals, tree = blocker
            means = sp[new] / sw[new, None]
            ln = _length(sn[new])
            unit = sn[new] / np.maximum(ln, 1e-300)[:, None]
            d, i = tree.query(means, distance_upper_bound=self.block)
            hit = np.isfinite(d)
            agree = np.zeros(len(new), bool)
            agree[hit] = np.einsum("ij,ij->i", unit[hit], normals[i[hit]]) >= self.normal_agreement
            new = new[~(hit & agree)]
        if len(new) == 0:
            return
        start = self._m
        self._reserve(start + len(new))
        end = start + len(new)
        self._sw[start:end] = sw[new]
        self._sp[start:end] = sp[new]
        self._sn[start:end] = sn[new]
        self._count[start:end] = 1
        self._index.update(zip(keys[new].tolist(), range(start, end), strict=True))
        self._m = end

    def local(self, pose: FloatArray, radius: float) -> Scan2D:
        """The cells whose mean lies within ``radius`` (m) of ``pose`` (3,): weighted means of
        points and unit normals, summed weights; cells whose normals disagree are left out
        (as in :func:`merge_scans`). In the cells' creation order."""
        m = self._m
        off = self._sp[:m] / self._sw[:m, None] - np.asarray(pose[:2], float)
        near = off[:, 0] * off[:, 0] + off[:, 1] * off[:, 1] <= radius * radius
        return _cell_scan(self._sw[:m][near], self._sp[:m][near], self._sn[:m][near])[0]
