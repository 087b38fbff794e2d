"""Registration: warping an egocentric map into a window of the global map.

Frames (docs/ARCHITECTURE.md):

* The egocentric map is ``(2 + C, L, L)``, 5 cm cells, the agent in cell ``(L - 1, L // 2)``
  facing up: ego cell ``(i, j)`` is centred on base-frame ``forward = (L - 1 - i) * res``,
  ``left = (L // 2 - j) * res``.
* The global map is a :class:`semreg.geometry.GridFrame` (image-oriented; cell ``(R, C)``
  centred on world ``(x0 + C * res, y0 - R * res)``).

Method (inverse mapping, the accumulated global state is never resampled): every global cell
centre of the window is mapped into the ego frame, giving fractional ego coordinates
``(i, j)``; the ego map is sampled there bilinearly. The window is the bounding box of the
rotated bilinear support ``(-1, L) x (-1, L)`` of the ego map, so a ``L x L`` map touches at
most about ``L (|cos θ| + |sin θ|) + 2`` cells per side, never the whole map.

The 4 corner indices and weights of every window cell are computed once per pose and stored
as a sparse CSR matrix ``W`` (one row per window cell, 4 entries for cells inside the support,
none outside) over the ego map zero-padded by one cell before and two after; all channels are
then warped by one sparse-dense product ``W @ X`` with ``X`` the padded ego map laid out
channels-last ``(P * P, K)``. Thanks to the padding no corner needs a validity mask.

Validity: probabilities are averaged *weighted by the explored channel*, so unseen ego cells
never dilute seen ones. With explored ``e``, occupancy ``o``, region distribution ``p`` and
``p' = p / Σ_k p_k`` (renormalised on the ego grid):

* ``weight = Σ_c w_c e_c`` (bilinear explored probability, in ``[0, 1]``);
* ``occupancy = Σ_c w_c e_c o_c / weight``;
* ``weighted_probs_k = Σ_c w_c e_c p'_kc`` and ``probs_k = weighted_probs_k / weight`` (sums
  to one where ``weight > 0``, to float rounding; zeros elsewhere).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from semreg.errors import MapError
from semreg.geometry import GridFrame, check_vec3

F32 = NDArray[np.float32]

#: cos/sin within this of 0 or ±1, and pose cell coordinates within this of an integer, are
#: snapped, so poses on the lattice at multiples of 90 degrees copy cells exactly
#: (cos(pi/2) is 6e-17, not 0).
SNAP_EPS = 1e-9


def _snap_unit(v: float) -> float:
    for target in (0.0, 1.0, -1.0):
        if abs(v - target) < SNAP_EPS:
            return target
    return v


def _snap_int(v: float) -> float:
    r = round(v)
    return float(r) if abs(v - r) < SNAP_EPS else v


@dataclass(frozen=True)
class Window:
    """A rectangular block of global cells: rows ``[r0, r1)``, cols ``[c0, c1)``."""

    r0: int
    r1: int
    c0: int
    c1: int

    @property
    def shape(self) -> tuple[int, int]:
        return (self.r1 - self.r0, self.c1 - self.c0)

    @property
    def slices(self) -> tuple[slice, slice]:
        """``(rows, cols)`` slices for indexing a ``(G, G, ...)`` array."""
        return (slice(self.r0, self.r1), slice(self.c0, self.c1))


class Evidence:
    """Ego evidence warped onto a global window (float32, channels-first like the maps).

    Attributes:
        weight: ``(h, w)`` bilinear explored probability in ``[0, 1]`` (visibility weight).
        occupancy: ``(h, w)`` explored-weighted occupancy probability (0 where weight is 0).
        probs: ``(C, h, w)`` explored-weighted region distribution; sums to one where
            ``weight > 0``, zeros elsewhere (computed on first access when built from
            ``weighted_probs``).
        weighted_probs: ``(C, h, w)`` ``weight · probs`` (soft counts; may be a strided view).

    Give ``probs`` or ``weighted_probs`` (or both, consistent); the other is derived.
    """

    __slots__ = ("_probs", "_weighted", "occupancy", "weight")

    def __init__(
        self,
        weight: F32,
        occupancy: F32,
        probs: F32 | None = None,
        *,
        weighted_probs: F32 | None = None,
    ) -> None:
        if probs is None and weighted_probs is None:
            raise MapError("Evidence needs probs or weighted_probs")
        self.weight = weight
        self.occupancy = occupancy
        self._probs = probs
        self._weighted = weighted_probs

    @property
    def probs_array(self) -> F32:
        """Whichever of ``probs`` / ``weighted_probs`` is stored (for shape/dtype checks)."""
        arr = self._probs if self._probs is not None else self._weighted
        assert arr is not None
        return arr

    @property
    def probs(self) -> F32:
        if self._probs is None:
            assert self._weighted is not None
            w = self.weight
            inv = np.divide(1.0, w, out=np.zeros_like(w), where=w > 0.0)
            # One pass: reads the (possibly strided) soft counts, writes contiguous probs.
            self._probs = np.multiply(self._weighted, inv, dtype=np.float32, order="C")
        return self._probs

    @property
    def weighted_probs(self) -> F32:
        if self._weighted is None:
            assert self._probs is not None
            self._weighted = np.multiply(self._probs, self.weight, dtype=np.float32, order="C")
        return self._weighted


def crop_evidence(evidence: Evidence, window: Window) -> tuple[Evidence, Window]:
    """The evidence and window cut to the bounding box of the cells with ``weight > 0``.

    ``window`` is the global window ``evidence`` covers. Returns views (no copies; lazily
    derived ``probs`` are then computed on the crop only, with the same arithmetic per cell).
    An evidence with no positive weight keeps its full window (the caller's update is a
    no-op there either way). Only for strategies whose update leaves ``weight = 0`` cells
    bit-for-bit unchanged (:attr:`~semreg.maps.base.BaseFusion.zero_weight_noop`).
    """
    w = evidence.weight
    rows = np.flatnonzero(w.max(axis=1) > 0.0)
    if rows.size == 0:
        return evidence, window
    cols = np.flatnonzero(w[rows[0] : rows[-1] + 1].max(axis=0) > 0.0)
    a, b = int(rows[0]), int(rows[-1]) + 1
    c, d = int(cols[0]), int(cols[-1]) + 1
    h, wd = window.shape
    if (a, b, c, d) == (0, h, 0, wd):
        return evidence, window
    sub = Window(window.r0 + a, window.r0 + b, window.c0 + c, window.c0 + d)
    probs = evidence._probs
    weighted = evidence._weighted
    cropped = Evidence(
        w[a:b, c:d],
        evidence.occupancy[a:b, c:d],
        None if probs is None else probs[:, a:b, c:d],
        weighted_probs=None if weighted is None else weighted[:, a:b, c:d],
    )
    return cropped, sub


def padded_size(ego_size: int) -> int:
    """Side of the zero-padded ego grid the warp samples: one row/column of zeros before the
    map and two after, so every bilinear corner of the support is in range without masks."""
    return ego_size + 3


@dataclass(frozen=True)
class Warp:
    """Precomputed inverse warp of an ``L x L`` ego map onto a global window for one pose.

    Attributes:
        window: the global cells covered (bounding box of the ego support plus ``pad``).
        matrix: CSR ``(h * w, P * P)`` float32 bilinear weights, 4 entries per window cell
            inside the ego support, none outside, over the
            zero-padded ego grid of side ``P = L + 3`` (ego cell ``(i, j)`` is padded cell
            ``(i + 1, j + 1)``).
        ego_size: ``L``.
    """

    window: Window
    matrix: sp.csr_matrix
    ego_size: int

    def apply(self, ego_map: F32) -> Evidence:
        """Warp a validated ego map ``(2 + C, L, L)`` float32 into :class:`Evidence`."""
        if ego_map.ndim != 3 or ego_map.shape[1:] != (self.ego_size, self.ego_size):
            raise MapError(
                f"warp is for {self.ego_size}x{self.ego_size} ego maps, got {ego_map.shape}"
            )
        k, size, _ = ego_map.shape
        h, w = self.window.shape
        side = padded_size(size)
        explored = ego_map[1]
        # Products [e*o, e, e*p'_1, ..., e*p'_C] channels-first (contiguous, fast), with p'
        # renormalised on the ego grid so that Σ_k warped(e p'_k) = warped(e) = weight.
        prod = np.empty((k, size, size), dtype=np.float32)
        np.multiply(ego_map[0], explored, out=prod[0])
        prod[1] = explored
        total = ego_map[2:].sum(axis=0)
        scale = np.divide(explored, total, out=np.zeros_like(total), where=total > 0.0)
        np.multiply(ego_map[2:], scale, out=prod[2:])
        # ... then one strided copy into the zero-padded channels-last grid (P*P, K).
        x = np.zeros((side, side, k), dtype=np.float32)
        x[1 : size + 1, 1 : size + 1] = prod.transpose(1, 2, 0)
        y = np.asarray(self.matrix @ x.reshape(side * side, k), dtype=np.float32)  # (h*w, K)
        yv = y.reshape(h, w, k)
        weight = np.minimum(yv[..., 1], np.float32(1.0))
        seen = weight > 0.0
        occupancy = np.divide(yv[..., 0], weight, out=np.zeros_like(weight), where=seen)
        np.minimum(occupancy, 1.0, out=occupancy)
        # Soft counts e·p' as a channels-first view of the product (no copy); probs derive
        # from it on demand. Components are non-negative: zero weight means zero counts.
        weighted = yv[..., 2:].transpose(2, 0, 1)
        return Evidence(weight=weight, occupancy=occupancy, weighted_probs=weighted)


def ego_support_window(
    pose: NDArray[np.float64], frame: GridFrame, ego_size: int, ego_resolution: float, pad: int = 0
) -> Window:
    """Bounding box (global cells) of the rotated bilinear support of an ego map at ``pose``.

    ``pose`` is ``(x, y, θ)`` world metres/radians. The window is grown by ``pad`` cells on
    every side. It may extend outside ``frame`` (the caller checks).
    """
    px, py, th = float(pose[0]), float(pose[1]), float(pose[2])
    cos, sin = math.cos(th), math.sin(th)
    res = frame.resolution
    scale = ego_resolution / res
    cpx = (px - frame.x0) / res
    rpy = (frame.y0 - py) / res
    lo, hi = -1.0, float(ego_size)
    rows, cols = [], []
    for i in (lo, hi):
        for j in (lo, hi):
            fwd = (ego_size - 1 - i) * scale
            left = (ego_size // 2 - j) * scale
            cols.append(cpx + cos * fwd - sin * left)
            rows.append(rpy - sin * fwd - cos * left)
    r0 = math.ceil(min(rows) - 1e-9) - pad
    r1 = math.floor(max(rows) + 1e-9) + 1 + pad
    c0 = math.ceil(min(cols) - 1e-9) - pad
    c1 = math.floor(max(cols) + 1e-9) + 1 + pad
    return Window(r0, r1, c0, c1)


def check_window(window: Window, frame: GridFrame, pose: NDArray[np.float64]) -> None:
    """Raise :class:`MapError` unless ``window`` lies inside ``frame`` (no silent clipping)."""
    if window.r0 < 0 or window.c0 < 0 or window.r1 > frame.rows or window.c1 > frame.cols:
        raise MapError(
            f"pose {tuple(float(v) for v in pose)} puts the egocentric map window rows "
            f"[{window.r0}, {window.r1}) cols [{window.c0}, {window.c1}) outside the "
            f"{frame.rows}x{frame.cols} global map; make the map larger or re-centre it"
        )


@dataclass(frozen=True)
class WarpGeometry:
    """The pose-dependent constants of the inverse warp (shared by both backends).

    Attributes:
        window: the global cells covered (checked inside the map).
        cos, sin: ``cos θ``, ``sin θ`` snapped to 0/±1 within :data:`SNAP_EPS`.
        scale: global / ego resolution ``k``.
        cpx, rpy: the pose's fractional global column and row (snapped to integers).
        ego_size: ``L``.

    Global cell ``(R, C)`` maps to fractional ego cell
    ``i = (L - 1 - k cos (C - cpx)) + (-k sin (rpy - R))``,
    ``j = (L // 2 + k sin (C - cpx)) + (-k cos (rpy - R))`` (float64, in this order).
    """

    window: Window
    cos: float
    sin: float
    scale: float
    cpx: float
    rpy: float
    ego_size: int


def warp_geometry(
    pose: NDArray[np.float64],
    frame: GridFrame,
    ego_size: int,
    ego_resolution: float | None = None,
    pad: int = 0,
    bounded: bool = True,
) -> WarpGeometry:
    """Window and constants of the inverse warp for ``pose`` (see :func:`compute_warp`).

    With ``bounded=False`` only ``frame``'s origin and resolution matter (the tiled map's
    lattice) and the window may have any sign.

    Raises:
        MapError: if ``bounded`` and the window leaves ``frame``.
    """
    ego_res = frame.resolution if ego_resolution is None else ego_resolution
    window = ego_support_window(pose, frame, ego_size, ego_res, pad)
    if bounded:
        check_window(window, frame, pose)
    cos, sin = _snap_unit(math.cos(float(pose[2]))), _snap_unit(math.sin(float(pose[2])))
    res = frame.resolution
    return WarpGeometry(
        window=window,
        cos=cos,
        sin=sin,
        scale=res / ego_res,
        cpx=_snap_int((float(pose[0]) - frame.x0) / res),  # pose column (fractional)
        rpy=_snap_int((frame.y0 - float(pose[1])) / res),  # pose row (fractional)
        ego_size=int(ego_size),
    )


def compute_warp(
    pose: NDArray[np.float64],
    frame: GridFrame,
    ego_size: int,
    ego_resolution: float | None = None,
    pad: int = 0,
    bounded: bool = True,
) -> Warp:
    """Precompute the bilinear inverse warp of an ``L x L`` ego map placed at ``pose``.

    Args:
        pose: ``(3,)`` float64 ``(x, y, θ)`` world metres/radians (validated by the caller).
        frame: the global map's grid frame.
        ego_size: ``L``; the agent sits in ego cell ``(L - 1, L // 2)`` facing up.
        ego_resolution: metres per ego cell (default: the global resolution).
        pad: extra cells of zero evidence around the support (for spatial kernels).
        bounded: refuse a window outside ``frame`` (False: ``frame`` is only a lattice).

    Raises:
        MapError: if ``bounded`` and the window leaves ``frame``.
    """
    geometry = warp_geometry(pose, frame, ego_size, ego_resolution, pad, bounded)
    window = geometry.window
    h, w = window.shape
    cos, sin, k = geometry.cos, geometry.sin, geometry.scale
    cpx, rpy = geometry.cpx, geometry.rpy
    du = np.arange(window.c0, window.c1, dtype=np.float64) - cpx  # C - cpx, per column
    dv = rpy - np.arange(window.r0, window.r1, dtype=np.float64)  # rpy - R, per row
    # forward/res_e = k (cos du + sin dv); left/res_e = k (cos dv - sin du). Separable: a column
    # term plus a row term (float64, so lattice poses stay exact).
    i = ((ego_size - 1) - k * cos * du)[None, :] + (-k * sin * dv)[:, None]
    j = ((ego_size // 2) + k * sin * du)[None, :] + (-k * cos * dv)[:, None]
    # Only window cells inside the open support (-1, L)^2 get entries; rows outside stay empty
    # (the product's cost is proportional to the entries, and rotated windows are half empty).
    lim = float(ego_size)
    inside = ((i > -1.0) & (i < lim) & (j > -1.0) & (j < lim)).ravel()
    n = h * w
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(inside, out=indptr[1:])
    indptr *= 4
    i = i.ravel()[inside]
    j = j.ravel()[inside]
    i0 = np.floor(i)
    j0 = np.floor(j)
    fi = (i - i0).astype(np.float32)
    fj = (j - j0).astype(np.float32)
    # Padded cell (i0 + 1, j0 + 1) is in [0, L]; its 3 neighbours in [0, L + 1]: in range.
    side = padded_size(ego_size)
    base = (i0.astype(np.int32) + 1) * side + (j0.astype(np.int32) + 1)
    m = base.size
    indices = np.empty((m, 4), dtype=np.int32)
    indices[:, 0] = base
    indices[:, 1] = base + 1
    indices[:, 2] = base + side
    indices[:, 3] = base + side + 1
    gi = 1.0 - fi
    gj = 1.0 - fj
    data = np.empty((m, 4), dtype=np.float32)
    np.multiply(gi, gj, out=data[:, 0])
    np.multiply(gi, fj, out=data[:, 1])
    np.multiply(fi, gj, out=data[:, 2])
    np.multiply(fi, fj, out=data[:, 3])
    matrix = sp.csr_matrix(
        (data.ravel(), indices.ravel(), indptr), shape=(n, side * side), copy=False
    )
    return Warp(window=window, matrix=matrix, ego_size=ego_size)


def validate_pose(pose: object) -> NDArray[np.float64]:
    """Return ``pose`` as a ``(3,)`` float64 ``(x, y, θ)``; :class:`MapError` if malformed."""
    return check_vec3(pose, "pose", MapError)


def check_ego_layout(ego_map: object, num_classes: int, ego_size: int) -> F32:
    """The type, dtype and shape checks of :func:`validate_ego_map` (values unchecked).

    Raises:
        MapError: not a float32 numpy array of shape ``(2 + C, L, L)``.
    """
    if not isinstance(ego_map, np.ndarray):
        raise MapError(f"ego map must be a numpy array, got {type(ego_map).__name__}")
    a = ego_map
    if a.dtype != np.float32:
        raise MapError(f"ego map must be float32, got {a.dtype}")
    expect = (2 + num_classes, ego_size, ego_size)
    if a.ndim != 3 or a.shape[1:] != expect[1:]:
        raise MapError(f"ego map must have shape {expect} = (2 + C, L, L), got {a.shape}")
    if a.shape[0] != expect[0]:
        raise MapError(
            f"ego map has {a.shape[0] - 2} region channels but the map has {num_classes} labels "
            f"(shape {a.shape}, expected {expect})"
        )
    return a


def validate_ego_map(ego_map: object, num_classes: int, ego_size: int, tol: float) -> F32:
    """Check an egocentric map and return it as a float32 array (no copy).

    Requirements: ``numpy.ndarray`` float32 of shape ``(2 + C, L, L)``; finite; occupancy and
    explored in ``[0, 1]``; region channels ``>= 0`` and summing to one within ``tol`` in every
    cell whose explored probability is > 0.

    Raises:
        MapError: naming the first problem found.
    """
    a = check_ego_layout(ego_map, num_classes, ego_size)
    lo = a.min(axis=(1, 2))
    hi = a.max(axis=(1, 2))
    # NaN propagates through min/max, so this one test also catches NaN and inf.
    if not (np.all(lo >= 0.0) and np.all(hi[:2] <= 1.0) and np.all(hi[2:] <= 1.0 + tol)):
        if not np.all(np.isfinite(a)):
            raise MapError("ego map holds NaN or inf")
        if np.any(lo < 0.0):
            bad = int(np.flatnonzero(lo < 0.0)[0])
            raise MapError(f"ego map channel {bad} is negative (min {lo[bad]:.4g})")
        raise MapError(
            f"ego map probabilities exceed 1 (occupancy max {hi[0]:.4g}, explored max "
            f"{hi[1]:.4g}, region max {hi[2:].max():.4g})"
        )
    sums = a[2:].sum(axis=0)
    err = np.abs(sums - 1.0)
    bad_mask = (err > tol) & (a[1] > 0.0)
    if bad_mask.any():
        r, c = np.argwhere(bad_mask)[0]
        raise MapError(
            f"ego map region channels must sum to one (±{tol}) where explored > 0; cell "
            f"({r}, {c}) sums to {sums[r, c]:.6f}"
        )
    return a
