"""Analytic box worlds for tests and benchmarks: exact z-depth by ray casting.

A :class:`BoxWorld` is one rectangular room (floor z = 0, ceiling ``ceiling`` m) with solid
axis-aligned box obstacles inside. :meth:`BoxWorld.render_depth` ray-casts an exact z-depth
image (metres, 0 = no return beyond ``max_range``) for a camera on an agent at a 2-D pose.
It exists so that :mod:`localization` can be tested without the ``semreg`` simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.geometry import CameraModel, as_pose, se2_compose, wrap_angle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BoxWorld:
    """Room ``[x0, x1] x [y0, y1]`` (metres), ceiling height, and solid boxes
    ``(bx0, by0, bx1, by1, top)`` standing on the floor."""

    x0: float = -3.0
    y0: float = -2.5
    x1: float = 3.0
    y1: float = 2.5
    ceiling: float = 2.6
    boxes: tuple[tuple[float, float, float, float, float], ...] = field(
        default=(
            (-0.8, -0.6, 0.8, 0.6, 1.0),
            (2.2, 1.6, 2.8, 2.3, 1.8),
            (-2.9, -2.4, -2.3, -1.5, 0.7),
            (1.2, -2.5, 1.5, -1.6, 2.6),
        )
    )

    def free(self, xy: ArrayLike, margin: float = 0.25) -> bool:
        """True where a disc of radius ``margin`` at ``xy`` touches no wall or box."""
        x, y = float(np.asarray(xy)[0]), float(np.asarray(xy)[1])
        if not (
            self.x0 + margin <= x <= self.x1 - margin and self.y0 + margin <= y <= self.y1 - margin
        ):
            return False
        for bx0, by0, bx1, by1, _ in self.boxes:
            if bx0 - margin < x < bx1 + margin and by0 - margin < y < by1 + margin:
                return False
        return True

    def render_depth(
        self, pose: ArrayLike, camera: CameraModel, max_range: float = 10.0
    ) -> NDArray[np.float32]:
        """Exact z-depth (H, W) float32 metres for an agent at ``pose`` (x, y, θ); 0 = none.

        The camera frame is mapped to the world by ``camera.T_base_cam`` and the pose.
        """
        p = as_pose(pose).reshape(3)
        u = (np.arange(camera.width) + 0.5 - camera.cx) / camera.fx
        v = (np.arange(camera.height) + 0.5 - camera.cy) / camera.fy
        uu, vv = np.meshgrid(u, v)
        d_cam = np.stack([uu, vv, np.ones_like(uu)], axis=-1)  # z-depth 1 along each ray
        t_bc = camera.T_base_cam
        c, s = math.cos(p[2]), math.sin(p[2])
        r_wb = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        r = r_wb @ t_bc[:3, :3]
        o = r_wb @ t_bc[:3, 3] + np.array([p[0], p[1], 0.0])
        d = d_cam @ r.T  # world direction per pixel, scaled so that t is z-depth
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.full(d.shape[:2], np.inf)
            # room interior: exit through the nearest bounding plane
            for axis, lo, hi in (
                (0, self.x0, self.x1),
                (1, self.y0, self.y1),
                (2, 0.0, self.ceiling),
            ):
                da = d[..., axis]
                ta = np.where(
                    da > 0, (hi - o[axis]) / da, np.where(da < 0, (lo - o[axis]) / da, np.inf)
                )
                t = np.minimum(t, ta)
            for bx0, by0, bx1, by1, top in self.boxes:
                tmin = np.zeros(d.shape[:2])
                tmax = np.full(d.shape[:2], np.inf)
                for axis, lo, hi in ((0, bx0, bx1), (1, by0, by1), (2, 0.0, top)):
                    da = d[..., axis]
                    t1 = (lo - o[axis]) / da
                    t2 = (hi - o[axis]) / da
                    tn = np.where(
                        da == 0,
                        np.where((o[axis] > lo) & (o[axis] < hi), -np.inf, np.inf),
                        np.minimum(t1, t2),
                    )
                    tf = np.where(
                        da == 0,
                        np.where((o[axis] > lo) & (o[axis] < hi), np.inf, -np.inf),
                        np.maximum(t1, t2),
                    )
                    tmin = np.maximum(tmin, tn)
                    tmax = np.minimum(tmax, tf)
                hit = (tmin <= tmax) & (tmin > 0)
                t = np.where(hit, np.minimum(t, tmin), t)
        depth = np.where(np.isfinite(t) & (t <= max_range), t, 0.0)
        return depth.astype(np.float32)


def box_world_loop(world: BoxWorld | None = None, laps: int = 1) -> tuple[FloatArray, list[str]]:
    """A closed rectangular tour around the world's central box with discrete actions.

    Returns ``(poses (N + 1, 3), actions (N,))`` with ``forward`` 0.25 m and ``left`` 10°
    moves; the tour returns to its start pose, so loop closures are available.
    """
    w = world or BoxWorld()
    del w
    actions: list[str] = []
    for _ in range(laps):
        for straight in (12, 10, 12, 10):
            actions += ["forward"] * straight + ["left"] * 9
    return integrate_actions((-1.5, -1.3, 0.0), actions), actions


def integrate_actions(start: ArrayLike, actions: list[str]) -> FloatArray:
    """Noise-free poses (N + 1, 3) from discrete actions (forward 0.25 m, left/right 10°)."""
    poses = [as_pose(start).reshape(3)]
    for a in actions:
        poses.append(se2_compose(poses[-1], commanded_delta(a)))
    return np.array(poses)


def commanded_delta(action: str) -> FloatArray:
    """The noise-free (dx, dy, dθ) of a discrete action name."""
    if action == "forward":
        return np.array([0.25, 0.0, 0.0])
    if action in ("left", "right"):
        return np.array([0.0, 0.0, math.radians(10.0) * (1.0 if action == "left" else -1.0)])
    raise ValueError(f"unknown action {action!r}")


def biased_odometry(
    poses: ArrayLike,
    rng: np.random.Generator,
    trans_bias: float = 0.025,
    rot_bias: float = 0.0157,
    trans_sigma: float = 0.01,
    rot_sigma: float = 0.005,
) -> FloatArray:
    """Reported relative motions (N, 3) for true poses (N + 1, 3): truth plus a bias of
    ``trans_bias`` m per forward metre-step (along the motion) and ``rot_bias`` rad per turn
    (in the turn's direction), plus Gaussian noise — a drifting odometer like the seed's."""
    from localization.geometry import se2_between

    p = as_pose(poses).reshape(-1, 3)
    d = se2_between(p[:-1], p[1:])
    out = d.copy()
    moving = np.abs(d[:, 0]) > 1e-6
    out[moving, 0] += trans_bias * np.sign(d[moving, 0])
    turning = np.abs(d[:, 2]) > 1e-6
    out[turning, 2] += rot_bias * np.sign(d[turning, 2])
    out[:, :2] += rng.normal(0.0, trans_sigma, (len(d), 2)) * moving[:, None]
    out[:, 2] += rng.normal(0.0, rot_sigma, len(d)) * (moving | turning)
    out[:, 2] = wrap_angle(out[:, 2])
    return out
