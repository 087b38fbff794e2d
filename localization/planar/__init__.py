"""Planar point-to-line scan-to-map odometry: the second registration backend.

Why it exists (measured, docs/results/localization.md): KISS-ICP's point-to-point registration on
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

from localization.planar.alignment import align_point_to_line, register_scans
from localization.planar.correlative import correlative_search
from localization.planar.front import RIVAL_CHI2, PlanarScanOdometry, _widen_by_rivals
from localization.planar.params import PlanarParams
from localization.planar.scan import (
    Scan2D,
    _length,
    merge_scans,
    merge_scans_labelled,
    vertical_scan,
)
from localization.planar.scan_map import PersistentScanMap
from localization.planar.walls import WALL_MIN_POINTS, _quarter_wrap, wall_direction

__all__ = [
    "RIVAL_CHI2",
    "WALL_MIN_POINTS",
    "PersistentScanMap",
    "PlanarParams",
    "PlanarScanOdometry",
    "Scan2D",
    "_length",
    "_quarter_wrap",
    "_widen_by_rivals",
    "align_point_to_line",
    "correlative_search",
    "merge_scans",
    "merge_scans_labelled",
    "register_scans",
    "vertical_scan",
    "wall_direction",
]
