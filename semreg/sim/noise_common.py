"""Shared pieces of the noise models: protocols, argument checks, truncated-normal sampling.

Every model in :mod:`semreg.sim.noise` follows the same rules:

* it holds only its parameters (no random state, nothing changes between calls);
* every stochastic call takes a :class:`numpy.random.Generator`, so the same seed gives the
  same output;
* bad parameters or inputs raise :class:`~semreg.errors.NoiseError` before anything else.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr, ndtri

from semreg.errors import NoiseError
from semreg.geometry import check_vec3
from semreg.sim.actions import Action

FloatArray = NDArray[np.float64]


# ------------------------------------------------------------------------------ protocols
@runtime_checkable
class ActuationNoise(Protocol):
    """Turns a discrete action into the motion the robot actually tries to make."""

    def sample(self, action: Action, rng: np.random.Generator) -> FloatArray:
        """Intended true relative motion ``(dx, dy, dtheta)`` (m, m, rad), shape (3,), in the
        base frame at the start of the action: the commanded motion plus actuation noise."""
        ...


@runtime_checkable
class PoseSensor(Protocol):
    """An odometer: reports the relative motion of one step from the motion executed."""

    def report(
        self, executed_delta: ArrayLike, action: Action, rng: np.random.Generator
    ) -> FloatArray:
        """Reported relative motion ``(dx, dy, dtheta)`` (m, m, rad), shape (3,), base frame
        at the start of the step, given the executed (true) motion of shape (3,)."""
        ...


@runtime_checkable
class DepthNoise(Protocol):
    """Corrupts a depth image."""

    def apply(self, depth: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        """Noisy copy of ``depth``: (H, W) (or (H, W, 1)) float32 metres, 0 = no return."""
        ...


@runtime_checkable
class RGBNoise(Protocol):
    """Corrupts a colour image."""

    def apply(self, rgb: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        """Noisy copy of ``rgb``: (H, W, 3) uint8."""
        ...


# ------------------------------------------------------------------------------- named enums
_E = TypeVar("_E", bound="Resolvable")


class Resolvable(str, Enum):
    """A str Enum with a case-insensitive :meth:`resolve` that raises NoiseError."""

    @classmethod
    def resolve(cls: type[_E], value: object) -> _E:
        """Map a name (any case, ``_``/``-``/space interchangeable) or a member to the member."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            key = value.strip().lower().replace("_", "-").replace(" ", "-")
            for member in cls:
                if member.value == key:
                    return member
        what = cls.__doc__.splitlines()[0].rstrip(".").lower() if cls.__doc__ else cls.__name__
        raise NoiseError(f"unknown {what} {value!r}; expected one of {[m.value for m in cls]}")


# -------------------------------------------------------------------------- argument checks
def check_rng(rng: object) -> np.random.Generator:
    """Return ``rng`` if it is a :class:`numpy.random.Generator`, else raise NoiseError."""
    if not isinstance(rng, np.random.Generator):
        raise NoiseError(
            f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), "
            f"got {type(rng).__name__}"
        )
    return rng


def check_action(action: object) -> Action:
    """Return ``action`` as an :class:`Action` (names accepted), else raise NoiseError."""
    if isinstance(action, Action):
        return action
    if isinstance(action, str):
        try:
            return Action(action.strip().lower())
        except ValueError:
            pass
    raise NoiseError(f"unknown action {action!r}; expected one of {[a.value for a in Action]}")


def check_scalar(value: object, name: str, *, minimum: float = 0.0) -> float:
    """A finite real number ``>= minimum`` (default non-negative), else NoiseError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise NoiseError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise NoiseError(f"{name} must be finite, got {v}")
    if v < minimum:
        raise NoiseError(f"{name} must be >= {minimum}, got {v}")
    return v


def check_delta(delta: ArrayLike, name: str = "executed_delta") -> FloatArray:
    """A finite relative motion of shape (3,) as float64, else NoiseError."""
    return check_vec3(delta, name, NoiseError, "(dx, dy, dtheta)")


def check_depth(depth: object) -> NDArray[np.float32]:
    """A depth image (H, W) or (H, W, 1), float32, finite, non-negative, else NoiseError."""
    if not isinstance(depth, np.ndarray):
        raise NoiseError(f"depth must be a numpy array, got {type(depth).__name__}")
    if depth.dtype != np.float32:
        raise NoiseError(f"depth must be float32 metres, got dtype {depth.dtype}")
    if not (depth.ndim == 2 or (depth.ndim == 3 and depth.shape[2] == 1)):
        raise NoiseError(f"depth must have shape (H, W) or (H, W, 1), got {depth.shape}")
    if depth.shape[0] < 1 or depth.shape[1] < 1:
        raise NoiseError(f"depth must be non-empty, got shape {depth.shape}")
    if not np.all(np.isfinite(depth)):
        raise NoiseError("depth contains NaN or inf; use 0 for pixels with no return")
    if np.any(depth < 0):
        raise NoiseError("depth contains negative values; depth is metres >= 0 (0 = no return)")
    return depth


def check_rgb(rgb: object) -> NDArray[np.uint8]:
    """A colour image (H, W, 3) uint8, else NoiseError."""
    if not isinstance(rgb, np.ndarray):
        raise NoiseError(f"rgb must be a numpy array, got {type(rgb).__name__}")
    if rgb.dtype != np.uint8:
        raise NoiseError(f"rgb must be uint8, got dtype {rgb.dtype}")
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise NoiseError(f"rgb must have shape (H, W, 3), got {rgb.shape}")
    return rgb


# ------------------------------------------------------------------- truncated normal sampling
def truncated_normal(
    rng: np.random.Generator,
    mean: ArrayLike,
    std: ArrayLike,
    lower: ArrayLike,
    upper: ArrayLike,
    size: tuple[int, ...] | None = None,
) -> FloatArray:
    """Samples of N(mean, std²) truncated to ``[lower, upper]`` (absolute bounds, not in σ).

    Inverse-CDF sampling: ``u ~ U(Φ(a), Φ(b))``, ``x = mean + std·Φ⁻¹(u)`` with
    ``a = (lower − mean)/std``, ``b = (upper − mean)/std``. Exact for the bounds used here
    (within about 8σ of the mean). Where ``std == 0`` the sample is ``mean`` (clipped to the
    bounds). All arguments broadcast; ``size`` defaults to their broadcast shape.
    """
    m, s, lo, hi = np.broadcast_arrays(
        np.asarray(mean, np.float64),
        np.asarray(std, np.float64),
        np.asarray(lower, np.float64),
        np.asarray(upper, np.float64),
    )
    shape = m.shape if size is None else size
    safe = np.where(s > 0, s, 1.0)
    a = ndtr((lo - m) / safe)
    b = ndtr((hi - m) / safe)
    u = a + rng.random(shape) * (b - a)
    # Keep u strictly inside (0, 1) so ndtri stays finite at the ends.
    u = np.clip(u, np.nextafter(a, 1.0), np.nextafter(b, 0.0))
    x = m + safe * ndtri(u)
    x = np.clip(x, lo, hi)
    return np.where(s > 0, x, np.clip(m, lo, hi)).astype(np.float64)
