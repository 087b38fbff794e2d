"""The planar odometry front class: :class:`PlanarScanOdometry` runs the stages of one frame
(scan, heading search and alignment against the local map, correlative start, rival
minima, health, wall heading, turn check, keyframes); see :mod:`localization.planar`."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from localization._copying import deepcopy_sharing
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
from localization.planar.alignment import _correspondences, align_point_to_line
from localization.planar.correlative import correlative_search
from localization.planar.params import PlanarParams
from localization.planar.scan import (
    Scan2D,
    _normal_spread,
    _rot,
    merge_scans,
    merge_scans_labelled,
    vertical_scan,
)
from localization.planar.scan_map import PersistentScanMap
from localization.planar.walls import _quarter_wrap, wall_direction

FloatArray = NDArray[np.float64]


#: A rival minimum is a separate basin when its offset's squared Mahalanobis distance under
#: the step's covariance exceeds this (χ²(3) at 99.9 %, the pose graph's closure gate).
RIVAL_CHI2 = CHI2_3DOF_999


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

    def __deepcopy__(self, memo: dict[int, Any]) -> PlanarScanOdometry:
        # keyframes (pose, scan, frame) and the (points, normals, tree) map are replaced or
        # appended, never changed in place: a checkpoint shares them
        return deepcopy_sharing(self, memo, frozenset({"_keyframes", "_map"}))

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
