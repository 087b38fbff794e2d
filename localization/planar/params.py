"""The planar matcher's settings (:class:`PlanarParams`), checked at construction."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from localization.errors import LocalizationConfigError

FloatArray = NDArray[np.float64]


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
