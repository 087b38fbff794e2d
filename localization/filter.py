"""Recursive filtering baseline: a filterpy UKF over (x, y, θ) with a delayed state.

The state is ``[x_k, x_{k-1}]`` (6,): the current pose and the previous one. *Predict* moves
the current pose by the reported odometry (``x_k ⊕ u``, noise rotated into the world frame)
and copies it into the delayed slot; *update* uses the ICP relative pose as the measurement
``h(s) = x_{k-1}^-1 ⊕ x_k``. The delayed state makes the relative measurement exact (no
double-counting of the previous pose's uncertainty). Angles are handled by custom residual
and mean functions (wrapped differences, circular weighted means), so the filter is correct
across ±π. This is the filtering counterpart of the pose graph: it never revises the past.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from numpy.typing import ArrayLike, NDArray

from localization.geometry import (
    as_covariance,
    as_pose,
    se2_between,
    se2_compose,
    se2_rotation_jacobian,
    wrap_angle,
)

FloatArray = NDArray[np.float64]

_ANGLES_X = (2, 5)


def _residual_x(a: FloatArray, b: FloatArray) -> FloatArray:
    r = np.asarray(a, dtype=np.float64) - b
    for i in _ANGLES_X:
        r[i] = wrap_angle(r[i])
    return r


def _residual_z(a: FloatArray, b: FloatArray) -> FloatArray:
    r = np.asarray(a, dtype=np.float64) - b
    r[2] = wrap_angle(r[2])
    return r


def _circular_mean(sigmas: FloatArray, wm: FloatArray, angles: tuple[int, ...]) -> FloatArray:
    m = np.dot(wm, sigmas)
    for i in angles:
        m[i] = np.arctan2(np.dot(wm, np.sin(sigmas[:, i])), np.dot(wm, np.cos(sigmas[:, i])))
    return m


def _mean_x(sigmas: FloatArray, wm: FloatArray) -> FloatArray:
    return _circular_mean(sigmas, wm, _ANGLES_X)


def _mean_z(sigmas: FloatArray, wm: FloatArray) -> FloatArray:
    return _circular_mean(sigmas, wm, (2,))


def _fx(s: FloatArray, dt: float, u: FloatArray) -> FloatArray:
    del dt
    return np.concatenate([se2_compose(s[:3], u), s[:3]])


def _hx(s: FloatArray) -> FloatArray:
    return se2_between(s[3:], s[:3])


class UkfFilter:
    """UKF pose filter (see the module docstring).

    Args:
        initial_pose: (3,) world pose. initial_covariance: (3, 3).
        alpha, beta, kappa: Merwe scaled sigma-point parameters.
    """

    def __init__(
        self,
        initial_pose: ArrayLike = (0.0, 0.0, 0.0),
        initial_covariance: ArrayLike | None = None,
        alpha: float = 0.3,
        beta: float = 2.0,
        kappa: float = 0.0,
    ) -> None:
        p0 = as_pose(initial_pose, "initial_pose").reshape(3)
        cov = (
            np.diag([1e-6, 1e-6, 1e-6])
            if initial_covariance is None
            else as_covariance(initial_covariance, "initial_covariance")
        )
        points = MerweScaledSigmaPoints(
            6, alpha=alpha, beta=beta, kappa=kappa, subtract=_residual_x
        )
        self._ukf = UnscentedKalmanFilter(
            dim_x=6,
            dim_z=3,
            dt=1.0,
            hx=_hx,
            fx=_fx,
            points=points,
            x_mean_fn=_mean_x,
            z_mean_fn=_mean_z,
            residual_x=_residual_x,
            residual_z=_residual_z,
        )
        self._ukf.x = np.concatenate([p0, p0])
        big = np.zeros((6, 6))
        big[:3, :3] = cov
        big[3:, 3:] = cov
        big[:3, 3:] = cov
        big[3:, :3] = cov
        self._ukf.P = big + np.eye(6) * 1e-12
        self._jitter = 1e-10

    @property
    def pose(self) -> FloatArray:
        """Current pose estimate (3,)."""
        return np.array(self._ukf.x[:3])

    @property
    def covariance(self) -> FloatArray:
        """Current pose covariance (3, 3), world frame."""
        p = np.array(self._ukf.P[:3, :3])
        return 0.5 * (p + p.T)

    def predict(self, odometry: ArrayLike, covariance: ArrayLike) -> None:
        """Move by the reported motion (3,) with its base-frame covariance (3, 3)."""
        u = as_pose(odometry, "odometry").reshape(3)
        cov = as_covariance(covariance, "odometry covariance")
        j = se2_rotation_jacobian(self._ukf.x[:3])
        q = np.eye(6) * self._jitter
        q[:3, :3] += j @ cov @ j.T
        self._ukf.Q = q
        self._ukf.predict(u=u)
        self._symmetrise()

    def update_relative(self, delta: ArrayLike, covariance: ArrayLike) -> None:
        """Measurement update with a relative pose (3,) between the previous and the current
        pose (previous base frame) and its covariance (3, 3)."""
        z = as_pose(delta, "delta").reshape(3)
        r = as_covariance(covariance, "measurement covariance")
        self._ukf.update(z, R=r)
        self._symmetrise()

    def _symmetrise(self) -> None:
        p = self._ukf.P
        self._ukf.P = 0.5 * (p + p.T)
        self._ukf.x[2] = wrap_angle(self._ukf.x[2])
        self._ukf.x[5] = wrap_angle(self._ukf.x[5])
