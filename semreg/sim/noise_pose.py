"""Pose (odometer) noise: the seed's biased ``NoisyPoseSensor`` and plain Gaussian noise.

:class:`NoisyPoseSensor` re-implements the odometer of the seed's code base
(OccupancyAnticipation / Focus-on-Impact, ``habitat_extensions/sensors.py``, parameters from
``habitat_extensions/config/default.py``). Each step it takes the *executed* relative motion,
writes it in polar form ``(rho, phi, dtheta)`` — distance travelled, direction of travel in the
start frame, heading change — and reports::

    rho'    = rho    + n_fwd · sign(rho)        n_fwd ~ N(0.025 m,   1e-6 m²)   truncated ±2σ
    phi'    = phi                               (the direction of travel is kept)
    dtheta' = dtheta + n_rot · sign(dtheta)     n_rot ~ N(0.0157 rad, 1e-6 rad²) truncated ±2σ

    reported delta = (rho' cos phi, rho' sin phi, dtheta')

Because both noise means are positive and signed by the motion, the odometer is **biased**: it
over-reports every distance by ~2.5 cm (10 % of a 0.25 m step) and every rotation by ~0.9° in
the direction turned; the Env integrates the reports into ``reported_pose``, which therefore
drifts. A motion component that is exactly zero gets no noise (``sign(0) = 0``). Differences
from the seed's code: our ``dtheta`` is wrapped to (−π, π] before its sign is taken (the seed
subtracts raw headings), and the 3-D height change of the seed has no counterpart here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from semreg.sim.actions import Action
from semreg.sim.noise_common import (
    FloatArray,
    check_action,
    check_delta,
    check_rng,
    check_scalar,
    truncated_normal,
)


def _finite(value: object, name: str) -> float:
    return check_scalar(value, name, minimum=-math.inf)


@dataclass(frozen=True)
class NoisyPoseSensor:
    """The seed's biased odometer (see the module docstring for the exact model).

    Args:
        forward_mean: mean of the distance noise, metres (seed: 0.025).
        forward_variance: its **variance**, m² (seed: 1e-6; σ = 1 mm).
        rotation_mean: mean of the rotation noise, radians (seed: 0.0157).
        rotation_variance: its **variance**, rad² (seed: 1e-6).
        truncation_sigmas: each noise is truncated to ``mean ± truncation_sigmas·σ`` (seed: 2).
        noise_multiplier: scales both noise samples (0 = the true motion is reported).

    Raises:
        NoiseError: non-finite means, negative variances/truncation/multiplier.
    """

    forward_mean: float = 0.025
    forward_variance: float = 1e-6
    rotation_mean: float = 0.0157
    rotation_variance: float = 1e-6
    truncation_sigmas: float = 2.0
    noise_multiplier: float = 1.0

    def __post_init__(self) -> None:
        for name in ("forward_mean", "rotation_mean"):
            object.__setattr__(self, name, _finite(getattr(self, name), name))
        for name in ("forward_variance", "rotation_variance", "truncation_sigmas"):
            object.__setattr__(self, name, check_scalar(getattr(self, name), name))
        object.__setattr__(
            self, "noise_multiplier", check_scalar(self.noise_multiplier, "noise_multiplier")
        )

    def _noise(self, mean: float, var: float, rng: np.random.Generator) -> float:
        std = math.sqrt(var)
        half = self.truncation_sigmas * std
        x = truncated_normal(rng, mean, std, mean - half, mean + half)
        return float(self.noise_multiplier * x)

    def report(
        self, executed_delta: ArrayLike, action: Action | str, rng: np.random.Generator
    ) -> FloatArray:
        """Reported relative motion for one step.

        Args:
            executed_delta: (3,) true motion ``(dx, dy, dtheta)`` (m, m, rad), base frame at
                the start of the step.
            action: the action of the step (validated; the seed's sensor does not use it).
            rng: random generator.

        Returns:
            (3,) float64 reported ``(dx, dy, dtheta)`` in the same frame.
        """
        d = check_delta(executed_delta)
        check_action(action)
        check_rng(rng)
        n_fwd = self._noise(self.forward_mean, self.forward_variance, rng)
        n_rot = self._noise(self.rotation_mean, self.rotation_variance, rng)
        rho = math.hypot(d[0], d[1])
        phi = math.atan2(d[1], d[0])
        dtheta = math.remainder(d[2], 2.0 * math.pi)
        rho_r = rho + n_fwd * float(np.sign(rho))
        dtheta_r = dtheta + n_rot * float(np.sign(dtheta))
        return np.array([rho_r * math.cos(phi), rho_r * math.sin(phi), dtheta_r])


@dataclass(frozen=True)
class GaussianPoseNoise:
    """Zero-mean Gaussian noise on a relative motion, independent per component and step.

    Used as a pose sensor (:meth:`report`: executed motion + noise) or as actuation noise
    (:meth:`sample`: commanded motion + noise).

    Args:
        sigma_x: σ of the forward component, metres.
        sigma_y: σ of the lateral component, metres.
        sigma_theta: σ of the heading component, radians.

    Raises:
        NoiseError: negative or non-finite σ.
    """

    sigma_x: float = 0.01
    sigma_y: float = 0.01
    sigma_theta: float = math.radians(1.0)

    def __post_init__(self) -> None:
        for name in ("sigma_x", "sigma_y", "sigma_theta"):
            object.__setattr__(self, name, check_scalar(getattr(self, name), name))

    @property
    def sigmas(self) -> FloatArray:
        """(3,) standard deviations ``(σx m, σy m, σθ rad)``."""
        return np.array([self.sigma_x, self.sigma_y, self.sigma_theta])

    def report(
        self, executed_delta: ArrayLike, action: Action | str, rng: np.random.Generator
    ) -> FloatArray:
        """(3,) reported motion = ``executed_delta`` + N(0, diag(σ²)), base frame."""
        d = check_delta(executed_delta)
        check_action(action)
        check_rng(rng)
        return d + self.sigmas * rng.standard_normal(3)

    def sample(self, action: Action | str, rng: np.random.Generator) -> FloatArray:
        """(3,) intended motion = commanded motion of ``action`` + N(0, diag(σ²)), base frame."""
        a = check_action(action)
        check_rng(rng)
        return a.commanded_delta() + self.sigmas * rng.standard_normal(3)
