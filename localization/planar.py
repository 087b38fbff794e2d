"""Planar point-to-line scan-to-map odometry: the second registration backend.

Why it exists (measured, docs/localization.md): KISS-ICP's point-to-point registration on
voxel-sampled depth is biased by the sampling pattern — with exact depth and an exact motion
prior it still drifts 1 cm / 6 mrad per step in the simulator's houses (ATE 0.11–0.21 m over
500 steps) — and it does not recover from the prior errors of bare commanded actions under
LoCoBot actuation noise (up to 0.3 m / 0.3 rad). Indoor walls and furniture sides are
vertical, so the robot's planar motion can be registered in 2-D against *lines*: residuals
measured along the surface normal do not depend on where the samples fall, and a heading
search widens the basin of convergence.

One frame (:meth:`PlanarScanOdometry.step`):

1. :func:`vertical_scan`: back-project the depth image (full resolution by default), keep
   wall-band pixels on vertical surfaces (the pixel two rows below has nearly the same
   (x, y)), take the horizontal tangent between columns ``c ± b`` as the surface direction
   and its perpendicular (facing the sensor) as the normal, weight each point by the inverse
   variance of a range-dependent depth error ``σ(r) = a + b·r²`` (Redwood-like noise grows
   with r²), and merge everything into a 2-D grid (weighted means of points and normals).
2. Registration against the local map (the last ``window`` keyframe scans, merged in the
   odometry frame): Gauss–Newton on the point-to-line residuals ``nᵀ(R p + t − q)`` with a
   Cauchy kernel and a shrinking correspondence gate, **plus the reported motion as a
   Gaussian prior** — a MAP estimate, so directions the scan does not constrain (a single
   wall, a corridor) are taken from the reported motion automatically. Before it, the
   prior's heading is searched on a grid within ±3 σθ for the lowest truncated cost.
3. Health: too few points or matches → the reported motion (``source = "prior"``); an
   estimate far from the prior (the same χ² / metre / radian gates as the KISS-ICP backend)
   → the reported motion; the scan's information along some horizontal direction below the
   prior's → ``source = "icp_partial"`` with the direction in ``fallback``.
4. Covariance of the step: the inverse of the MAP information — the scan's information
   divided by ``cov_inflation`` (a Hessian covariance ignores correlated and biased
   residuals, so it is overconfident) plus the prior's — mapped to the base frame at the
   start of the step and floored. Directions the scan does not constrain keep the prior's
   variance; inflating the whole MAP covariance instead (``inflate_prior``, the first
   version) made long stretches of partial steps look metres uncertain, which widened the
   loop-closure gate and let false closures through.

A second starting point for step 2 (``correlative``): :func:`correlative_search` scores every
pose of the prior's ±3σ window on a grid against a distance transform of the local map; the
alignment runs from its best pose too and the lower truncated cost wins (as for the optional
KISS-ICP seed). Bare commanded motion under actuation noise is off by up to 0.2 m / 0.3 rad,
where the heading search at the prior's translation picks a wrong heading.

Rival minima (``ambiguity_ratio``, ``prior_start``): every start that converges to a
different minimum than the chosen one is a *rival*, reported in ``HealthReport.rivals`` as
its offset from the chosen step (in the step's frame) and its truncated cost over the
chosen one's. ``prior_start`` aligns from the prior itself as one more rival when the
heading search moved the start. Rivals never change the estimate — choosing by the
truncated cost among more starts was measured to fall onto aliases — but a rival whose cost
ratio is at most ``ambiguity_ratio`` and which lies outside the step's own covariance
(squared Mahalanobis distance > :data:`RIVAL_CHI2`; nearer rivals are the same basin, and
inflating by them loosened the consistency tests enough to re-admit a false closure,
measured) adds the outer product of its offset to the step's covariance. A turn in place
that two basins explain about equally well is then uncertain in the graph, and a loop
closure that finds the other basin can pull the heading there instead of being gated out
(held-out house 2009, step 145: 0.35 rad wrong at σθ = 0.017 rad).

Keyframe anchors (``anchors``, off by default): the registration measures the pose against
the local map's keyframes, so a full step can also report its scan's information as
:class:`~localization.odometry.StepAnchor` factors to the keyframes that hold the most of its
matched points (split by match count); the pose graph then links the step to those
keyframes instead of only to the previous pose. Measured in docs/results/localization.md:
it makes lone false closures fail the gate but loses clean accuracy in
some houses (the long-range closures that recover a gross odometry error stop arriving), so
the experiment does not use it.

Persistent map (``map_radius`` > 0, off by default): the window map forgets a room about
20 steps after it was seen, so every return to it is registered against the odometry's own
recent, drifted copy. The persistent map (:class:`PersistentScanMap`) keeps one grid for
the whole run instead, and the local map is its cells within ``map_radius`` of the pose —
KISS-ICP's voxel map behaves the same way, which is why its drift stays bounded where the
window's grows. Two rules keep the first copy of a wall the one that counts: a cell stops
averaging after ``map_cell_scans`` scans, and a scan cell new to the grid is dropped when a
mapped point within ``map_block`` has an agreeing normal (that wall is mapped, and the scan's
copy carries the drift since). New cells are tested against the current local map only, so a
wall beyond ``map_radius`` may be mapped twice. The map grows with the area seen, not with
time (about 5 000 cells, under 1 MB, after a 500-step episode of the simulator's houses).

Wall directions (``wall_sigma`` > 0, off by default): indoor walls mostly meet at right
angles, so the normals of a scan lie on one right-angle grid whose direction in the base
frame, φ (:func:`wall_direction`, modulo 90°), is a measurement of the heading against the
building: θ + φ is the same for every frame up to multiples of 90°. The first frame with a
direction fixes the grid in the odometry frame (the first frame's heading is exact by
definition); every later one updates the step's heading by a Kalman step, with the nearest
grid line as the measurement, ``wall_sigma`` as its σ and the step's heading variance as the
estimate's, before the scan enters the map — so the map, not only the trajectory, is built
at the corrected heading. This bounds the heading drift that the scan-to-map registration
leaves (the `seed_noisy` experiment, all 200 episodes: odometry mean ATE 0.074 → 0.060 m;
house 6009, 2.9° mean heading error before, 0.184 → 0.098 m). The assumption fails in rooms
whose walls are not at right angles: their scans either lack a concentrated direction (no
update) or measure a grid off by more than ``wall_gate`` (no update); a single wall at an
odd angle within the gate of a grid line pulls the heading by up to the gate, and a first
direction that is off holds the whole run off by as much (house 7000: 2.4°). With
``wall_grid_refine`` the grid is an estimate instead, its variance the first frame's heading
variance plus σ², and every later direction updates it and the heading jointly (each by its
share of the innovation's variance), so the grid tends to the mean of the directions
measured; on the `seed_noisy` episodes it repairs some houses whose first direction is off
(7002: 0.232 → 0.046 m odometry ATE) and breaks others (9016: 0.031 → 0.620 m), at the same
count against KISS-ICP, so it is off in the experiment (docs/results/localization.md).
With ``wall_grid_frames`` = n > 1 the grid is the mean direction (modulo 90°) of the first n
frames with one, each placed at its odometry heading, and no heading is corrected before it
is complete: one frame's direction is off by about 0.5° rms, the mean of n by less (the
experiment's ``seed_noisy`` setting takes n = 30; docs/results/localization.md).
A correction applied in the graph instead (a heading prior per pose) was measured to make
the trajectory worse: the odometry's positions were registered with its heading error, so
correcting the heading alone moved them (docs/results/localization.md).

Turn check (``turn_chi2`` > 0, off by default): a scan-to-map step measures the pose against
the local map, not against the previous frame. When the map holds frames placed with an
error — a fallback step on a reported turn 0.22 rad off, and the frames registered onto it
after — a later registration can snap back to the older keyframes: the pose is right again,
but the step, as a relative motion from the previous pose, carries the whole correction at
the registration's own σ (house 5011, ``actuation_only``, step 390: 0.21 rad off at
σθ 0.027). In the graph every true closure that sees the frames before it then contradicts
it. Two consecutive frames' wall directions (:func:`wall_direction`) measure the step's turn
modulo 90° without the map (two directions at ``turn_sigma`` each: about 0.7°); a step
whose heading disagrees beyond ``turn_chi2`` is registered once more onto the previous
frame's scan alone, from the walls' turn, and the step's covariance in the graph is widened
by the outer product of the difference (as for rival minima, the odometry itself is
unchanged; the graph's heading scale, ``GraphConfig.step_heading_scale``, applies to the
step's covariance before the widening, not to the widening). The graph then takes the
step from the odometry when nothing contradicts it and lets closures decide when they do.
The check needs a wall direction in both frames (474 of 500 steps in house 5011) and a step
that is off in heading: a catch-up in translation alone passes it.

Frames as in :mod:`localization.geometry`: base frame x forward, y left; the odometry frame
is the first frame's base frame; poses (x [m], y [m], θ [rad]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

from localization.calibration import CalibrationParams, OdometerCalibration
from localization.consistency import CHI2_3DOF_999
from localization.errors import DepthError, LocalizationConfigError
from localization.geometry import (
    CameraModel,
    as_pose,
    se2_between,
    se2_compose,
    se2_rotation_jacobian,
    se2_within,
    voxel_downsample,
    wrap_angle,
    wrap_angle_float,
)
from localization.odometry import (
    SOURCE_ICP,
    SOURCE_ICP_PARTIAL,
    SOURCE_PRIOR,
    CloudParams,
    HealthParams,
    HealthReport,
    KissIcpOdometry,
    MotionNoise,
    OdometryStep,
    StepAnchor,
    calibrated_prior,
    correction_gate,
    depth_to_base_grid,
)

FloatArray = NDArray[np.float64]

#: A rival minimum is a separate basin when its offset's squared Mahalanobis distance under
#: the step's covariance exceeds this (χ²(3) at 99.9 %, the pose graph's closure gate).
RIVAL_CHI2 = CHI2_3DOF_999


@dataclass(frozen=True)
class PlanarParams:
    """Planar matcher settings (metres, radians).

    ``voxel``: grid of scans and map. ``window``: keyframes in the local map; a keyframe is
    added when the pose moved ``keyframe_distance`` / ``keyframe_angle`` from the last one.
    ``kernel``: Cauchy scale of the residuals. ``info_scale``: multiplies the scan's
    information (per point ``1 / kernel²``) against the prior's. ``gate`` → ``min_gate``:
    correspondence gate, shrinking by 0.7 per iteration. ``heading_step``: heading-search grid
    (0 = no search). ``tangent_baseline``: columns either side for the surface direction.
    ``range_sigma``: ``(a, b)`` of the point weights' σ(r) = a + b·r². ``min_points``,
    ``min_fitness``: fallback when fewer scan points / matched fraction. ``normal_agreement``:
    minimum cosine between scan and map normals of a correspondence. ``cov_inflation``,
    ``cov_floor_xy``, ``cov_floor_theta``, ``inflate_prior``: see the module docstring (step
    4). ``seed_tolerance`` (m, rad): a second start this close to the first result is not
    aligned again. ``correlative``: also align from the best pose of
    :func:`correlative_search` over ±3σ of the prior (σ including the steps since the last
    full registration), at most ``correlative_max_span`` (m, rad), on a grid of
    ``correlative_step`` (m, rad), with every n-th scan point (n = ⌊N / correlative_points⌋,
    at least 1) and the distance cap ``correlative_cap`` (m). ``ambiguity_ratio``: rival
    minima with a truncated cost at most this multiple of the chosen one's widen the step's
    covariance (0 = off); ``prior_start``: also align from the prior as a rival (see the
    module docstring). ``anchors``: a full step also reports the scan's information as
    constraints to the (at most) this many keyframes of the local map that hold the most of
    its matched points (:class:`~localization.odometry.StepAnchor`; 0 = off, module
    docstring), their covariances × ``anchor_inflation``; with ``anchor_split`` the step's
    factor to the previous pose keeps only the prior's information (the scan's goes to the
    anchors), without it the step's own covariance stays and the anchors come on top. A
    step whose covariance was widened by rivals reports none, and no later step anchors to
    a keyframe before it. ``map_radius`` > 0 replaces the window by a persistent map (module
    docstring, "Persistent map"): every keyframe's scan enters one grid that never forgets,
    its cells within ``map_radius`` (m) of the pose form the local map; a cell averages the
    first ``map_cell_scans`` keyframes that see it, and a scan cell within ``map_block`` (m)
    of a mapped point whose normal agrees is not added as a new cell. 0 = the window map.
    ``wall_sigma`` > 0 (rad) turns on the wall-direction heading (module docstring, "Wall
    directions"): a scan whose normals are at least ``wall_min_concentration`` concentrated
    on one right-angle grid (|mean exp(4iα)|, 1 = every normal on it) measures the pose's
    heading modulo 90° with this σ, against the first such frame's grid; an innovation
    beyond ``wall_gate`` (rad) is ignored. 0 = off. ``wall_grid_refine``: the grid is an
    estimate with a variance (the first frame's heading variance + σ² to begin with) that
    every later direction updates along with the heading, instead of being fixed by the
    first frame. ``wall_grid_frames``: the grid is the mean direction (modulo 90°) of the
    first that many frames with a direction, each placed at its odometry heading, and no
    heading is corrected before it is complete (1 = the first frame's). ``partial_info``
    (1/m², > 0): a horizontal direction counts as unconstrained (``icp_partial``) only when
    the scan's information along it is below this as well as below the prior's; 0 = the
    prior's alone. With a near-perfect prior every scan is less informative than the prior,
    and without a floor every step would be reported as degenerate geometry.
    """

    voxel: float = 0.03
    window: int = 20
    keyframe_distance: float = 0.1
    keyframe_angle: float = 0.1
    kernel: float = 0.03
    info_scale: float = 1.0
    max_iterations: int = 20
    gate: float = 0.3
    min_gate: float = 0.06
    heading_step: float = 0.04
    tangent_baseline: int = 1
    range_sigma: tuple[float, float] = (0.005, 0.003)
    min_points: int = 10
    min_fitness: float = 0.3
    normal_agreement: float = 0.7
    cov_inflation: float = 4.0
    cov_floor_xy: float = 0.005
    cov_floor_theta: float = 0.003
    seed_tolerance: tuple[float, float] = (0.005, 0.003)
    inflate_prior: bool = False
    correlative: bool = False
    correlative_step: tuple[float, float] = (0.04, 0.03)
    correlative_max_span: tuple[float, float] = (0.4, 0.5)
    correlative_points: int = 150
    correlative_cap: float = 0.1
    ambiguity_ratio: float = 0.0
    prior_start: bool = False
    anchors: int = 0
    anchor_inflation: float = 1.0
    anchor_split: bool = True
    map_radius: float = 0.0
    map_block: float = 0.10
    map_cell_scans: int = 5
    wall_sigma: float = 0.0
    wall_min_concentration: float = 0.8
    wall_gate: float = 0.1
    wall_grid_refine: bool = False
    wall_grid_frames: int = 1
    turn_chi2: float = 0.0
    turn_sigma: float = 0.0087
    partial_info: float = 0.0

    def __post_init__(self) -> None:
        pos: tuple[float, ...] = (self.voxel, self.keyframe_distance, self.keyframe_angle)
        pos = (*pos, self.kernel, self.info_scale, self.gate, self.min_gate, self.cov_inflation)
        pos = (*pos, self.anchor_inflation)
        if not all(math.isfinite(v) and v > 0 for v in pos):
            raise LocalizationConfigError(f"planar sizes/scales must be finite and > 0: {pos}")
        if self.window < 1 or self.max_iterations < 1 or self.tangent_baseline < 1:
            raise LocalizationConfigError("window, max_iterations, tangent_baseline must be >= 1")
        if not isinstance(self.anchors, int) or self.anchors < 0:
            raise LocalizationConfigError(f"anchors must be an int >= 0, got {self.anchors!r}")
        if self.heading_step < 0 or self.min_points < 3 or not 0 <= self.min_fitness <= 1:
            raise LocalizationConfigError(
                "need heading_step >= 0, min_points >= 3 and 0 <= min_fitness <= 1"
            )
        if not (self.range_sigma[0] > 0 and self.range_sigma[1] >= 0):
            raise LocalizationConfigError(
                f"range_sigma must be (a > 0, b >= 0): {self.range_sigma}"
            )
        if not (self.cov_floor_xy >= 0 and self.cov_floor_theta >= 0):
            raise LocalizationConfigError("covariance floors must be >= 0")
        corr = (*self.correlative_step, *self.correlative_max_span, self.correlative_cap)
        if not all(math.isfinite(v) and v > 0 for v in corr) or self.correlative_points < 1:
            raise LocalizationConfigError(
                "correlative steps, spans and cap must be finite and > 0, points >= 1"
            )
        if not (math.isfinite(self.ambiguity_ratio) and self.ambiguity_ratio >= 0):
            raise LocalizationConfigError(
                f"ambiguity_ratio must be finite and >= 0 (0 = off): {self.ambiguity_ratio}"
            )
        if not all(math.isfinite(v) and v >= 0 for v in self.seed_tolerance):
            raise LocalizationConfigError(
                f"seed_tolerance must be finite (m, rad) >= 0: {self.seed_tolerance}"
            )
        if not (math.isfinite(self.map_radius) and self.map_radius >= 0):
            raise LocalizationConfigError(
                f"map_radius must be finite and >= 0 (0 = window map): {self.map_radius}"
            )
        if not (math.isfinite(self.map_block) and self.map_block >= 0):
            raise LocalizationConfigError(f"map_block must be finite and >= 0: {self.map_block}")
        if not isinstance(self.map_cell_scans, int) or self.map_cell_scans < 1:
            raise LocalizationConfigError(
                f"map_cell_scans must be an int >= 1, got {self.map_cell_scans!r}"
            )
        if not (math.isfinite(self.wall_sigma) and self.wall_sigma >= 0):
            raise LocalizationConfigError(
                f"wall_sigma must be finite and >= 0 (0 = off): {self.wall_sigma}"
            )
        if not 0 < self.wall_min_concentration <= 1:
            raise LocalizationConfigError(
                f"wall_min_concentration must be in (0, 1]: {self.wall_min_concentration}"
            )
        if not (math.isfinite(self.wall_gate) and 0 < self.wall_gate < math.pi / 4):
            raise LocalizationConfigError(
                f"wall_gate must be in (0, π/4) rad (half the grid's period): {self.wall_gate}"
            )
        if self.wall_grid_frames < 1:
            raise LocalizationConfigError(f"wall_grid_frames must be >= 1: {self.wall_grid_frames}")
        for name in ("turn_chi2", "turn_sigma", "partial_info"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (math.isfinite(v) and v >= 0):
                raise LocalizationConfigError(f"{name} must be a finite number >= 0: {v!r}")
        if self.map_radius > 0 and self.anchors:
            raise LocalizationConfigError(
                "anchors need the window map (map_radius = 0): the persistent map's cells "
                "do not belong to one keyframe"
            )


@dataclass(frozen=True)
class Scan2D:
    """A merged planar scan: points (N, 2) and unit normals (N, 2) in the base frame, and the
    summed point weights (N,) (inverse variances, 1/m²)."""

    points: FloatArray
    normals: FloatArray
    weights: FloatArray

    def __len__(self) -> int:
        return len(self.points)


def _grid_merge(p: FloatArray, n: FloatArray, w: FloatArray, voxel: float) -> Scan2D:
    return _grid_merge_labelled(p, n, w, voxel, None)[0]


def _grid_merge_labelled(
    p: FloatArray, n: FloatArray, w: FloatArray, voxel: float, labels: NDArray[np.int64] | None
) -> tuple[Scan2D, NDArray[np.int64]]:
    """:func:`_grid_merge`, and per merged point the label (M,) of its heaviest input point
    (``labels`` (N,) per input point; None: an empty array)."""
    if len(p) == 0:
        return Scan2D(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)), np.zeros(0, np.int64)
    _, inv, sw, sp, sn = _cell_sums(p, n, w, voxel)
    merged, ok = _cell_scan(sw, sp, sn)
    if labels is None:
        return merged, np.zeros(0, np.int64)
    order = np.lexsort((w, inv))  # by cell, then by weight: each cell's heaviest point last
    last = np.searchsorted(inv[order], np.arange(len(sw)), side="right") - 1
    return merged, np.asarray(labels)[order[last]][ok]


def _cell_sums(
    p: FloatArray, n: FloatArray, w: FloatArray, voxel: float
) -> tuple[NDArray[np.int64], NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
    """Points (N, 2), normals (N, 2) and weights (N,) summed per cell of a ``voxel`` grid →
    (the cells' keys (M,), sorted; each input's cell (N,); Σw (M,); Σw·p (M, 2); Σw·n (M, 2))."""
    k = np.floor(p / voxel).astype(np.int64)
    keys, inv = np.unique(k[:, 0] * 2_000_003 + k[:, 1], return_inverse=True)
    m = len(keys)
    # weighted bincounts are float64; astype(copy=False) only says so to the type checker
    sw = np.bincount(inv, w, m).astype(np.float64, copy=False)
    sp = np.stack([np.bincount(inv, w * p[:, 0], m), np.bincount(inv, w * p[:, 1], m)], 1)
    sn = np.stack([np.bincount(inv, w * n[:, 0], m), np.bincount(inv, w * n[:, 1], m)], 1)
    return keys, inv, sw, sp.astype(np.float64, copy=False), sn.astype(np.float64, copy=False)


def _cell_scan(sw: FloatArray, sp: FloatArray, sn: FloatArray) -> tuple[Scan2D, NDArray[np.bool_]]:
    """Cell sums (:func:`_cell_sums`) → the cells' weighted means of points and unit normals
    with their summed weights, and which cells they are (M,): a cell whose normals disagree
    (a corner, both sides of a thin board) has no line and is left out."""
    ln = _length(sn)
    ok = ln > 0.5 * sw
    return Scan2D(sp[ok] / sw[ok, None], sn[ok] / ln[ok, None], sw[ok]), ok


def _placed(scan: Scan2D, pose: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``scan``'s points and normals (N, 2) moved from its base frame to ``pose`` (3,)."""
    q = np.asarray(pose, float)
    r = _rot(float(q[2]))
    return scan.points @ r.T + q[:2], scan.normals @ r.T


def merge_scans(scans: list[Scan2D], poses: list[FloatArray], voxel: float) -> Scan2D:
    """Scans (each in its own base frame) placed at ``poses`` (3,) in a common frame and
    merged on a ``voxel`` grid (weighted means of points and normals; cells whose normals
    disagree are dropped) → one :class:`Scan2D` in that frame."""
    return merge_scans_labelled(scans, poses, voxel, None)[0]


def merge_scans_labelled(
    scans: list[Scan2D], poses: list[FloatArray], voxel: float, labels: list[int] | None
) -> tuple[Scan2D, NDArray[np.int64]]:
    """:func:`merge_scans`, and per merged point the label (M,) of the scan whose point
    weighs most in its cell (``labels``: one int per scan; None: an empty array)."""
    if not scans:
        return Scan2D(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)), np.zeros(0, np.int64)
    placed = [_placed(s, pose) for pose, s in zip(poses, scans, strict=True)]
    pts, nrm = [q for q, _ in placed], [v for _, v in placed]
    wts = [s.weights for s in scans]
    lab = None
    if labels is not None:
        lab = np.repeat(np.asarray(labels, np.int64), [len(s) for s in scans])
    return _grid_merge_labelled(
        np.concatenate(pts), np.concatenate(nrm), np.concatenate(wts), voxel, lab
    )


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


def _length(v: FloatArray) -> FloatArray:
    """Euclidean length over the last axis of 2-vectors (..., 2): the sum ``x² + y²`` that
    ``np.linalg.norm(v, axis=-1)`` forms, so the same bits, without its slow length-2
    reduction (a third of :func:`vertical_scan`'s time)."""
    x, y = v[..., 0], v[..., 1]
    return np.sqrt(x * x + y * y)


def _rot(theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def vertical_scan(
    base: FloatArray,
    valid: NDArray[np.bool_],
    z_band: tuple[float, float],
    params: PlanarParams,
) -> Scan2D:
    """Organised base-frame cloud (h, w, 3) + validity (h, w) → merged planar :class:`Scan2D`
    of the vertical surfaces inside the height band ``z_band`` (m above the floor)."""
    z = base[..., 2]
    xy = base[..., :2]
    band = valid & (z >= z_band[0]) & (z <= z_band[1])
    vert = np.zeros_like(band)
    if base.shape[0] >= 3:
        dz = np.abs(z[2:] - z[:-2])
        dxy = _length(xy[2:] - xy[:-2])
        vert[1:-1] = (dxy < 0.3 * dz) & valid[2:] & valid[:-2]
    ok = band & vert
    b = params.tangent_baseline
    good = np.zeros_like(ok)
    t = np.zeros_like(xy)
    if base.shape[1] > 2 * b:
        t[:, b:-b] = xy[:, 2 * b :] - xy[:, : -2 * b]
        good[:, b:-b] = ok[:, b:-b] & ok[:, 2 * b :] & ok[:, : -2 * b]
    rng = _length(xy)
    lt = _length(t)
    # a tangent much longer than the pixel footprint spans a depth edge, not a surface
    good &= (lt > 1e-9) & (lt < (0.1 * rng + 0.02) * b)
    p = xy[good]
    tt = t[good] / lt[good, None]
    n = np.stack([-tt[:, 1], tt[:, 0]], axis=1)
    n[np.einsum("ij,ij->i", n, p) > 0] *= -1.0  # face the sensor
    a, c = params.range_sigma
    w = 1.0 / (a + c * rng[good] ** 2) ** 2
    return _grid_merge(p, n, w, params.voxel)


class PlanarScanOdometry:
    """Point-to-line scan-to-map odometry driven by the reported motion (module docstring).

    Same interface as :class:`localization.odometry.KissIcpOdometry`: :meth:`step` returns an
    :class:`~localization.odometry.OdometryStep`, :meth:`advance` moves without a frame,
    :attr:`pose` is the current odometry-frame pose.

    Args:
        camera: the depth camera (intrinsics + ``T_base_cam``).
        cloud: depth → cloud parameters; ``stride`` applies to the scan, and the loop-closure
            cloud in ``OdometryStep.points`` is the wall band at stride ``2 * stride``,
            voxelised to ``closure_voxel``.
        params: matcher settings. health: fallback gates (shared with KISS-ICP).
        noise: the reported motion's covariance (the prior).
        calibration: online odometer calibration of the prior (None = off).
        kiss_seed: a KISS-ICP odometry run alongside on the same frames; its step motion is
            a second starting point of the alignment (the result with the lower truncated
            point-to-line cost wins), so scenes where 3-D structure off the vertical
            surfaces guides registration still benefit from it. None = prior only.
    """

    def __init__(
        self,
        camera: CameraModel,
        cloud: CloudParams | None = None,
        params: PlanarParams | None = None,
        health: HealthParams | None = None,
        noise: MotionNoise | None = None,
        closure_voxel: float = 0.05,
        calibration: CalibrationParams | None = None,
        kiss_seed: KissIcpOdometry | None = None,
    ) -> None:
        if not closure_voxel > 0:
            raise LocalizationConfigError(f"closure_voxel must be > 0, got {closure_voxel}")
        self.camera = camera
        self.cloud = cloud or CloudParams(stride=1)
        self.params = params or PlanarParams()
        self.health_params = health or HealthParams()
        self.noise = noise or MotionNoise()
        self.closure_voxel = float(closure_voxel)
        self._pose = np.zeros(3)
        self._started = False
        self._keyframes: list[tuple[FloatArray, Scan2D, int]] = []  # pose, scan, frame
        self._map: tuple[FloatArray, FloatArray, cKDTree] | None = None
        pp = self.params
        self._persistent = (
            PersistentScanMap(pp.voxel, pp.map_block, pp.map_cell_scans, pp.normal_agreement)
            if pp.map_radius > 0
            else None
        )
        self._map_frames = np.zeros(0, np.int64)  # per map point: its heaviest keyframe's frame
        self._frame = 0  # index of the next frame (step or advance)
        self._anchor_floor = 0  # anchors only to keyframes of this frame or later
        self._pending_cov = np.zeros((3, 3))
        self.calibration = OdometerCalibration(calibration) if calibration else None
        self.kiss_seed = kiss_seed
        self._wall_grid: float | None = None  # the walls' direction in the odometry frame
        self._wall_grid_var = 0.0  # its variance (rad²); stays 0 unless wall_grid_refine
        self._wall_votes: list[complex] = []  # exp(4i(θ + φ)) of the grid's first frames
        self._last_scan: Scan2D | None = None  # the previous frame's, for the turn check
        self._last_phi: float | None = None  # its wall direction (None: none, or no frame)

    @property
    def pose(self) -> FloatArray:
        """Current pose (3,) in the odometry frame (the first frame is the origin)."""
        return self._pose.copy()

    def advance(self, odometry: ArrayLike) -> None:
        """Move the internal pose by a reported motion (3,) without a frame."""
        u, _ = calibrated_prior(self.calibration, self.noise, odometry)
        if self._started:
            self._pose = se2_compose(self._pose, u)
        self._last_phi = None  # the next frame's turn spans this motion too
        self._frame += 1

    def _wall_update(self, pose: FloatArray, heading_var: float, phi: float) -> FloatArray:
        """``pose`` (3,) in the odometry frame with the variance of its heading (rad²), the
        heading updated by the one that the scan's wall direction ``phi`` (rad, base frame,
        modulo π/2) measures against the grid (module docstring, "Wall directions")."""
        sigma2 = self.params.wall_sigma**2
        n = self.params.wall_grid_frames
        if self._wall_grid is None and n > 1:
            # one frame's direction is off by its own error (σ about 0.5°) for the whole run;
            # the mean of the first n, placed at their odometry headings, by less
            self._wall_votes.append(complex(np.exp(4j * (pose[2] + phi))))
            if len(self._wall_votes) < n:
                return pose
            self._wall_grid = wrap_angle_float(float(np.angle(sum(self._wall_votes))) / 4)
            if self.params.wall_grid_refine:
                self._wall_grid_var = heading_var + sigma2 / n
            return pose
        if self._wall_grid is None:  # the first frame with a direction defines the grid
            self._wall_grid = wrap_angle_float(pose[2] + phi)
            if self.params.wall_grid_refine:
                self._wall_grid_var = heading_var + sigma2
            return pose
        quarter = math.pi / 2
        z = self._wall_grid - phi
        z += quarter * round((pose[2] - z) / quarter)  # the grid line nearest the estimate
        nu = wrap_angle_float(z - pose[2])
        if abs(nu) > self.params.wall_gate:
            return pose
        # the heading's Kalman step; the translation stays (moving it along its correlation
        # with the heading, the full Kalman step, was measured worse: mean odometry ATE
        # 0.100 against 0.091 m on 30 development houses, docs/results/localization.md)
        grid_var = self._wall_grid_var
        s = heading_var + grid_var + sigma2
        out = pose.copy()
        out[2] = wrap_angle_float(float(pose[2] + heading_var / s * nu))
        if grid_var > 0:
            # the grid's own step: this frame measures it as heading + phi, −nu off
            self._wall_grid = wrap_angle_float(self._wall_grid - grid_var / s * nu)
            self._wall_grid_var = grid_var - grid_var * grid_var / s
        return out

    # ---------------------------------------------------------------------------- map
    def _rebuild(self) -> None:
        if self._persistent is not None:
            pose, scan, _ = self._keyframes[-1]
            self._persistent.add(scan, pose, self._map)
            m = self._persistent.local(pose, self.params.map_radius)
            self._map = (m.points, m.normals, cKDTree(m.points)) if len(m) else None
            return
        kfs = self._keyframes[-self.params.window :]
        scans, poses = [k[1] for k in kfs], [k[0] for k in kfs]
        if self.params.anchors:
            m, self._map_frames = merge_scans_labelled(
                scans, poses, self.params.voxel, [k[2] for k in kfs]
            )
        else:
            m = merge_scans(scans, poses, self.params.voxel)
        self._map = (m.points, m.normals, cKDTree(m.points)) if len(m) else None

    def _anchors(self, scan: Scan2D, pose: FloatArray, info: FloatArray) -> tuple[StepAnchor, ...]:
        """The scan's information ``info`` (3, 3, world-frame pose parameters, before the
        inflation) at ``pose`` (3,) split over the ``params.anchors`` keyframes that hold the
        most of its matched points, in proportion to their counts."""
        assert self._map is not None
        pp = self.params
        _, mn, tree = self._map
        _, idx, ok = _correspondences(scan, pose, mn, tree, pp.min_gate, pp.normal_agreement)
        frames, counts = np.unique(self._map_frames[idx[ok]], return_counts=True)
        counts, frames = counts[frames >= self._anchor_floor], frames[frames >= self._anchor_floor]
        if len(frames) == 0:
            return ()
        top = np.argsort(-counts, kind="stable")[: pp.anchors]
        share = counts[top] / counts[top].sum()
        # a weak direction of a partial step stays weak (5 m, 1 rad), not singular
        scan_info = info / pp.cov_inflation + np.diag([1 / 25, 1 / 25, 1.0])
        rk = se2_rotation_jacobian(pose)
        cov = rk.T @ np.linalg.inv(scan_info) @ rk
        cov = 0.5 * (cov + cov.T) + np.diag(
            [pp.cov_floor_xy**2, pp.cov_floor_xy**2, pp.cov_floor_theta**2]
        )
        kf = {f: p for p, _, f in self._keyframes}
        return tuple(
            StepAnchor(
                self._frame - int(frames[t]),
                se2_between(kf[int(frames[t])], pose),
                cov * (pp.anchor_inflation / w),
            )
            for t, w in zip(top, share, strict=True)
        )

    def _truncated_cost(self, pose: FloatArray, pts: FloatArray) -> float:
        return self._truncated_costs([pose], pts)[0]

    def _truncated_costs(self, poses: list[FloatArray], pts: FloatArray) -> list[float]:
        """Sum of point-to-line residuals² capped at 5 cm of ``pts`` (N, 2) placed at each
        pose (3,) against the local map; one k-d tree query for all the poses."""
        assert self._map is not None
        mp, mn, tree = self._map
        ws = [pts @ _rot(float(pose[2])).T + pose[:2] for pose in poses]
        cap = 0.05
        d, i = tree.query(np.concatenate(ws), distance_upper_bound=2 * cap)
        out = []
        for w, dk, ik in zip(ws, d.reshape(len(ws), -1), i.reshape(len(ws), -1), strict=True):
            ok = np.isfinite(dk)
            r = np.einsum("ij,ij->i", mn[ik[ok]], w[ok] - mp[ik[ok]])
            out.append(float(np.sum(np.minimum(r**2, cap**2)) + (~ok).sum() * cap**2))
        return out

    def _correlative_seed(
        self, scan: Scan2D, prior_pose: FloatArray, prior_cov: FloatArray
    ) -> FloatArray:
        """Best pose of an exhaustive search within ±3σ of the prior (σ including earlier
        fallback steps' uncertainty, capped by ``correlative_max_span``), see
        :func:`correlative_search`."""
        assert self._map is not None
        pp = self.params
        var = prior_cov + self._pending_cov
        sxy = 3.0 * math.sqrt(float(np.linalg.eigvalsh(var[:2, :2])[-1]))
        sth = 3.0 * math.sqrt(float(var[2, 2]))
        step_xy, step_th = pp.correlative_step
        n = max(1, len(scan) // pp.correlative_points)
        pose, _, _ = correlative_search(
            scan.points[::n],
            self._map[0],
            prior_pose,
            (min(sxy, pp.correlative_max_span[0]), min(sth, pp.correlative_max_span[1])),
            (step_xy, step_th),
            pp.correlative_cap,
        )
        return pose

    def _align(
        self, scan: Scan2D, start: FloatArray, mu: FloatArray, prior_info: FloatArray
    ) -> tuple[FloatArray, FloatArray, float]:
        assert self._map is not None
        mp, mn, tree = self._map
        pose, info, frac, _ = align_point_to_line(
            scan, mp, mn, tree, start, mu, prior_info, self.params
        )
        return pose, info, frac

    # --------------------------------------------------------------------------- step
    def step(self, depth: ArrayLike, odometry: ArrayLike) -> OdometryStep:
        """Register one frame; ``odometry`` (3,) is the reported motion since the previous
        frame (ignored for the first). Raises :class:`DepthError` for a malformed depth
        image or one without a valid return, :class:`~localization.errors.PoseError` for a
        bad motion — before any state changes."""
        raw = as_pose(odometry, "odometry").reshape(3)
        prior, prior_cov = calibrated_prior(self.calibration, self.noise, raw)
        base, valid = depth_to_base_grid(depth, self.camera, self.cloud)
        if not valid.any():
            raise DepthError("depth has no valid return inside the range limits")
        scan = vertical_scan(base, valid, self.cloud.z_band, self.params)
        closure_pts = self._closure_cloud(depth, base, valid)
        kiss_delta = self.kiss_seed.step(depth, prior).delta if self.kiss_seed else None
        spread = _normal_spread(scan)
        hp, pp = self.health_params, self.params
        walls = pp.wall_sigma > 0
        phi = wall_direction(scan, pp.wall_min_concentration) if walls or pp.turn_chi2 > 0 else None
        if not self._started:
            if phi is not None and walls:
                self._wall_update(self._pose, 0.0, phi)
            if pp.turn_chi2 > 0:
                self._last_scan, self._last_phi = scan, phi
            self._keyframes.append((self._pose.copy(), scan, self._frame))
            self._rebuild()
            self._started = True
            self._frame += 1
            return OdometryStep(
                prior.copy(),
                prior_cov,
                SOURCE_PRIOR,
                None,
                HealthReport(len(scan), spread, None),
                closure_pts,
                prior,
                prior_cov,
                scan,
            )
        prior_pose = se2_compose(self._pose, prior)
        r3 = se2_rotation_jacobian(self._pose)
        prior_info = np.asarray(np.linalg.inv(r3 @ prior_cov @ r3.T), dtype=np.float64)
        fallback: str | None = None
        correction: FloatArray | None = None
        rivals: list[tuple[FloatArray, float]] = []
        new_pose, src, cov = prior_pose, SOURCE_PRIOR, prior_cov
        anchors: tuple[StepAnchor, ...] = ()
        seq_cov: FloatArray | None = None
        own = cov  # the step's covariance before any widening by rival minima
        if len(scan) < pp.min_points:
            fallback = f"few points: {len(scan)} vertical-surface cells < {pp.min_points}"
        elif self._map is None:
            fallback = "empty local map"
        else:
            start = prior_pose
            if pp.heading_step > 0:
                span = 3.0 * math.sqrt(prior_cov[2, 2])
                offs = np.arange(-span, span + 1e-12, pp.heading_step)
                offs = offs - offs[np.argmin(np.abs(offs))]  # keep 0 on the grid
                sub = scan.points[::2]
                costs = self._truncated_costs(
                    [prior_pose + np.array([0.0, 0.0, o]) for o in offs], sub
                )
                start = prior_pose + np.array([0.0, 0.0, offs[int(np.argmin(costs))]])
            est, info, frac = self._align(scan, start, prior_pose, prior_info)
            seeds = []
            if kiss_delta is not None:
                seeds.append(se2_compose(self._pose, kiss_delta))
            if pp.correlative:
                seeds.append(self._correlative_seed(scan, prior_pose, prior_cov))
            est_cost: float | None = None  # of the current est, computed when first needed
            losers: list[tuple[FloatArray, float]] = []  # converged minima that lost
            for seed in seeds:
                if se2_within(se2_between(est, seed), pp.seed_tolerance):
                    continue  # it would converge to the same minimum
                alt = self._align(scan, seed, prior_pose, prior_info)
                if not alt[1].any():
                    continue
                alt_cost = self._truncated_cost(alt[0], scan.points)
                if est_cost is None:  # an estimate without information loses to any other
                    est_cost = self._truncated_cost(est, scan.points) if info.any() else math.inf
                if alt_cost < est_cost:
                    if info.any():
                        losers.append((est, est_cost))
                    est, info, frac = alt
                    est_cost = alt_cost
                else:
                    losers.append((alt[0], alt_cost))
            if pp.prior_start and not se2_within(se2_between(start, prior_pose), pp.seed_tolerance):
                # only a hypothesis for the covariance: selecting by the truncated cost among
                # more starts was measured to fall onto aliases (docs/results/localization.md)
                alt = self._align(scan, prior_pose, prior_pose, prior_info)
                if alt[1].any():
                    losers.append((alt[0], self._truncated_cost(alt[0], scan.points)))
            if losers:
                if est_cost is None:
                    est_cost = self._truncated_cost(est, scan.points) if info.any() else math.inf
                d_est = se2_between(self._pose, est)
                seen = [est]
                for q, cost in losers:
                    if any(se2_within(se2_between(o, q), pp.seed_tolerance) for o in seen):
                        continue  # the same minimum, reached from two starts
                    seen.append(q)
                    d = se2_between(self._pose, q) - d_est
                    d[2] = float(wrap_angle(d[2]))
                    if est_cost > 0:
                        ratio = cost / est_cost
                    else:  # a perfect fit: only another perfect fit ties it
                        ratio = 1.0 if cost == 0 else math.inf
                    rivals.append((d, ratio))
            correction = se2_between(prior_pose, est)
            if frac < pp.min_fitness or not info.any():
                fallback = f"scan matched poorly: {frac:.2f} of the points < {pp.min_fitness}"
            else:
                fallback = correction_gate(
                    correction, prior_cov + self._pending_cov, hp, "scan-match"
                )
            if fallback is None:
                new_pose = est
                if pp.inflate_prior:
                    cov = r3.T @ np.linalg.inv(info + prior_info) @ r3 * pp.cov_inflation
                else:
                    cov = r3.T @ np.linalg.inv(info / pp.cov_inflation + prior_info) @ r3
                cov = 0.5 * (cov + cov.T) + np.diag(
                    [pp.cov_floor_xy**2, pp.cov_floor_xy**2, pp.cov_floor_theta**2]
                )
                own = cov
                if pp.ambiguity_ratio > 0:
                    cov = _widen_by_rivals(own, rivals, pp.ambiguity_ratio)
                if pp.anchors and np.array_equal(cov, own):
                    anchors = self._anchors(scan, est, info)
                    seq_cov = prior_cov if pp.anchor_split else cov
                elif pp.anchors:
                    # an anchor across this step would hold its relative pose at the
                    # registration's precision and undo the widening (held-out house 2009)
                    self._anchor_floor = self._frame
                src = SOURCE_ICP
                ev, vec = np.linalg.eigh(info[:2, :2])
                weak = 1.0 / prior_cov[0, 0]  # the prior's xy block is isotropic
                if pp.partial_info > 0:
                    weak = min(weak, pp.partial_info)
                if ev[0] < weak:
                    src = SOURCE_ICP_PARTIAL
                    along = r3[:2, :2].T @ vec[:, 0]
                    fallback = (
                        f"degenerate geometry: the scan constrains translation along "
                        f"({along[0]:.2f}, {along[1]:.2f}) less than the reported motion does"
                    )
        if phi is not None and walls:
            # the heading variance (the same in the step's frame and the odometry frame): the
            # registration's, or the reported motion's with what it carries from the steps
            # since the last full registration
            step_cov = cov if src != SOURCE_PRIOR else prior_cov + self._pending_cov
            new_pose = self._wall_update(new_pose, float(step_cov[2, 2]), phi)
        delta = se2_between(self._pose, new_pose)
        turn_dis: float | None = None
        turn_off: FloatArray | None = None
        if pp.turn_chi2 > 0 and phi is not None and self._last_phi is not None:
            turn_dis = _quarter_wrap(float(delta[2]) - (self._last_phi - phi))
            if turn_dis**2 > pp.turn_chi2 * (cov[2, 2] + 2.0 * pp.turn_sigma**2):
                turn_off = self._turn_offset(scan, delta, turn_dis, prior, prior_cov)
                cov = cov + np.outer(turn_off, turn_off)
                if anchors:  # as for rivals: an anchor would hold the step at its precision
                    anchors = ()
                    self._anchor_floor = self._frame
        if pp.turn_chi2 > 0:
            self._last_scan, self._last_phi = scan, phi
        if src == SOURCE_ICP and fallback is None:
            if self.calibration is not None:
                self.calibration.update(raw, delta)
            self._pending_cov = np.zeros((3, 3))
        else:
            # the widening is for the graph only: the uncertainty carried into the next
            # steps' gates and search windows stays the registration's own, so no later
            # estimate depends on the rivals
            self._pending_cov = self._pending_cov + own
            if self.calibration is not None:
                self.calibration.interrupt()
        self._pose = new_pose
        last = self._keyframes[-1][0]
        rel = se2_between(last, new_pose)
        if len(scan) and (
            math.hypot(rel[0], rel[1]) > pp.keyframe_distance
            or abs(float(rel[2])) > pp.keyframe_angle
        ):
            self._keyframes.append((new_pose.copy(), scan, self._frame))
            del self._keyframes[: -pp.window]
            self._rebuild()
        self._frame += 1
        return OdometryStep(
            delta,
            cov,
            src,
            fallback,
            HealthReport(len(scan), spread, correction, tuple(rivals), turn_dis, turn_off),
            closure_pts,
            prior,
            prior_cov,
            scan,
            anchors,
            seq_cov if anchors else None,
        )

    def _turn_offset(
        self, scan: Scan2D, delta: FloatArray, dis: float, prior: FloatArray, prior_cov: FloatArray
    ) -> FloatArray:
        """The step ``delta`` (3,) minus the registration of ``scan`` onto the previous
        frame's scan alone (m, m, rad, the previous base frame), aligned from the prior's
        translation at the turn the wall directions measure (``delta``'s heading − ``dis``)
        under the prior ``N(prior, prior_cov)``; ``(0, 0, dis)`` when that registration
        fails (too few points, fitness below ``min_fitness``, no information) or settles
        nearer the step's heading than the walls' turn."""
        pp = self.params
        heading_only = np.array([0.0, 0.0, dis])
        prev = self._last_scan
        if prev is None or min(len(prev), len(scan)) < pp.min_points:
            return heading_only
        turn = float(delta[2]) - dis
        start = np.array([prior[0], prior[1], turn])
        info0 = np.asarray(np.linalg.inv(prior_cov), dtype=np.float64)
        pose, info, frac, _ = align_point_to_line(
            scan, prev.points, prev.normals, cKDTree(prev.points), start, prior, info0, pp
        )
        if frac < pp.min_fitness or not info.any():
            return heading_only
        if abs(_quarter_wrap(float(pose[2]) - turn)) > 0.5 * abs(dis):
            return heading_only
        d = delta - pose
        d[2] = wrap_angle_float(float(d[2]))
        return d

    def _closure_cloud(
        self, depth: ArrayLike, base: FloatArray, valid: NDArray[np.bool_]
    ) -> FloatArray:
        c = self.cloud
        if c.pool:  # a pooled grid is not a subsample of the image: back-project again
            coarse = replace(c, stride=2 * c.stride, pool=False)
            base, valid = depth_to_base_grid(depth, self.camera, coarse)
        else:  # every other sample of the stride-s grid is the stride-2s grid
            base, valid = base[::2, ::2], valid[::2, ::2]
        z = base[..., 2]
        keep = valid & (z >= c.z_band[0]) & (z <= c.z_band[1])
        return voxel_downsample(base[keep], self.closure_voxel)


def _quarter_wrap(a: float) -> float:
    """``a`` (rad) wrapped into [−π/4, π/4): wall directions are defined modulo 90°."""
    q = math.pi / 2
    return (a + q / 2) % q - q / 2


def _widen_by_rivals(
    cov: FloatArray, rivals: list[tuple[FloatArray, float]], max_ratio: float
) -> FloatArray:
    """``cov`` (3, 3) plus ``d dᵀ`` for each rival ``(d, cost ratio)`` with a ratio at most
    ``max_ratio`` that is a separate basin: outside ``cov`` and outside every rival already
    added (squared Mahalanobis distance under ``cov`` > :data:`RIVAL_CHI2`), so two starts
    that settled a few millimetres apart in the same wrong basin count once."""
    info = np.linalg.inv(cov)
    added: list[FloatArray] = []
    for d, ratio in rivals:
        if ratio > max_ratio or d @ info @ d <= RIVAL_CHI2:
            continue
        if any((d - a) @ info @ (d - a) <= RIVAL_CHI2 for a in added):
            continue
        added.append(d)
    return cov + sum((np.outer(d, d) for d in added), np.zeros((3, 3)))


def _correspondences(
    scan: Scan2D,
    pose: FloatArray,
    target_normals: FloatArray,
    tree: cKDTree,
    gate: float,
    agreement: float,
) -> tuple[FloatArray, NDArray[np.intp], NDArray[np.bool_]]:
    """``scan`` placed at ``pose`` (3,): its points (N, 2) in the target frame, the index (N,)
    of each one's nearest target point (clipped into range), and whether that match is
    within ``gate`` (m) with normals agreeing to a cosine above ``agreement``."""
    r2 = _rot(float(pose[2]))
    w = scan.points @ r2.T + pose[:2]
    d, i = tree.query(w, distance_upper_bound=gate)
    ok = np.isfinite(d)
    idx = np.minimum(i, len(target_normals) - 1)
    ok &= np.einsum("ij,ij->i", scan.normals @ r2.T, target_normals[idx]) > agreement
    return w, idx, ok


def align_point_to_line(
    scan: Scan2D,
    target_points: FloatArray,
    target_normals: FloatArray,
    tree: cKDTree,
    start: FloatArray,
    mu: FloatArray,
    prior_info: FloatArray,
    params: PlanarParams,
) -> tuple[FloatArray, FloatArray, float, float]:
    """Gauss–Newton MAP alignment of ``scan`` (its base frame) onto target lines (M, 2)
    points / (M, 2) unit normals (``tree`` over the points), from ``start`` (3,), with the
    Gaussian prior ``N(mu, prior_info⁻¹)`` on the pose (zero ``prior_info`` = none).

    Returns the pose (3,) mapping scan points into the target frame, the scan's information
    (3, 3) at it (zeros when fewer than ``params.min_points`` correspondences — then the
    pose is ``mu``), the matched fraction, and the RMSE (m) of the matched point-to-line
    residuals.
    """
    p = params
    pose = start.copy()
    gate = p.gate
    info = np.zeros((3, 3))
    frac, rmse = 0.0, math.inf
    k2 = p.info_scale / p.kernel**2
    for _ in range(p.max_iterations):
        w, idx, ok = _correspondences(scan, pose, target_normals, tree, gate, p.normal_agreement)
        # the count and sum that ndarray.mean forms, without its wrapper (same values)
        matched = int(np.count_nonzero(ok))
        frac = matched / len(ok) if len(ok) else 0.0
        if matched < p.min_points:
            return mu.copy(), np.zeros((3, 3)), frac, math.inf
        q, n, pw, ps = target_points[idx[ok]], target_normals[idx[ok]], w[ok], scan.points[ok]
        res = np.einsum("ij,ij->i", n, pw - q)
        rmse = math.sqrt(float(np.sum(res * res)) / len(res))
        c, s = math.cos(pose[2]), math.sin(pose[2])
        # the same arithmetic as stacking the columns, without the per-iteration stacks
        jac = np.empty((len(res), 3))
        jac[:, :2] = n
        jac[:, 2] = n[:, 0] * (-s * ps[:, 0] - c * ps[:, 1]) + n[:, 1] * (
            c * ps[:, 0] - s * ps[:, 1]
        )
        wt = 1.0 / (1.0 + (res / p.kernel) ** 2)
        jw = jac * wt[:, None]
        info = k2 * jw.T @ jac
        grad = k2 * jw.T @ res
        e = pose - mu
        e[2] = wrap_angle_float(float(e[2]))
        step = -np.linalg.lstsq(info + prior_info, grad + prior_info @ e, rcond=None)[0]
        pose = pose + step
        pose[2] = wrap_angle_float(float(pose[2]))
        gate = max(p.min_gate, gate * 0.7)
        if np.abs(step).max() < 1e-6 and gate <= p.min_gate:
            break
    return pose, info, frac, rmse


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


def register_scans(
    source: Scan2D,
    target: Scan2D,
    initial: ArrayLike,
    params: PlanarParams | None = None,
    target_tree: cKDTree | None = None,
) -> tuple[FloatArray, FloatArray, float, float]:
    """Point-to-line registration of ``source`` onto ``target`` (both base-frame scans, e.g.
    two keyframes of a loop closure) from ``initial`` (3,) = the guessed pose of the source
    frame in the target frame, without a prior. Returns ``(pose (3,), information (3, 3),
    matched fraction, residual RMSE m)``; see :func:`align_point_to_line`. ``target_tree``:
    a cKDTree over ``target.points`` to reuse (built when None)."""
    g = as_pose(initial, "initial").reshape(3)
    if len(target) < 3 or len(source) < 3:
        return g.copy(), np.zeros((3, 3)), 0.0, math.inf
    tree = target_tree if target_tree is not None else cKDTree(target.points)
    return align_point_to_line(
        source,
        target.points,
        target.normals,
        tree,
        g,
        g,
        np.zeros((3, 3)),
        params or PlanarParams(),
    )


#: A scan needs this many cells for its wall direction (fewer: one short wall segment,
#: whose normals agree by construction).
WALL_MIN_POINTS = 30


def wall_direction(scan: Scan2D, min_concentration: float) -> float | None:
    """Direction (rad, in (−π/4, π/4], base frame) of the right-angle grid the scan's
    normals lie on — a normal at angle α votes exp(4iα), so walls 90° apart agree — or None
    when the scan has fewer than :data:`WALL_MIN_POINTS` cells or the votes' concentration
    |mean exp(4iα)| is below ``min_concentration`` (walls not at right angles, clutter).
    A normal at angle α is on the grid when α − φ is a multiple of π/2."""
    if len(scan) < WALL_MIN_POINTS:
        return None
    a = np.arctan2(scan.normals[:, 1], scan.normals[:, 0])
    c = complex(np.mean(np.exp(4j * a)))
    if abs(c) < min_concentration:
        return None
    return float(np.angle(c)) / 4


def _normal_spread(scan: Scan2D) -> float:
    """Ratio of the smaller to the larger eigenvalue of the weighted normal scatter: ~0 for
    one wall or a corridor, ~1 for well-spread surfaces (as in the KISS-ICP health check)."""
    if len(scan) < 3:
        return 0.0
    w = scan.weights / scan.weights.sum()
    ev = np.linalg.eigvalsh((scan.normals * w[:, None]).T @ scan.normals)
    return float(ev[0] / max(ev[1], 1e-12))
