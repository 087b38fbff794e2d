"""Occupancy and explored channels of the global map.

Two update rules, per cell, with ``o`` the warped occupancy and ``w`` the visibility weight
(warped explored probability) of the new observation:

* ``"moving_average"`` (OccupancyAnticipation): only where ``w > explored_threshold``, a cell
  never explored takes ``(o, w)``; an explored one becomes ``β · old + (1 - β) · new`` for both
  occupancy and explored. Elsewhere unchanged. β = ``momentum``, default 0.9.
* ``"log_odds"``: occupancy log-odds ``l ← clip(l + w · logit(clip(o, ε, 1 - ε)), ±clamp)``
  (prior 0.5); explored is a probabilistic OR ``e ← 1 - (1 - e)(1 - w)``.

Outputs are probabilities; occupancy reads 0 where a cell was never explored (the ego-map
convention), in both modes.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import MapError
from semreg.maps.base import F32, Index, check_float
from semreg.maps.registration import Evidence, Window


class OccupancyMode(str, enum.Enum):
    """How the occupancy and explored channels are fused."""

    MOVING_AVERAGE = "moving_average"
    LOG_ODDS = "log_odds"

    @classmethod
    def resolve(cls, value: str | OccupancyMode) -> OccupancyMode:
        """Map a name (case-insensitive, ``-`` or ``_``) or a member to a member."""
        if isinstance(value, OccupancyMode):
            return value
        key = str(value).strip().lower().replace("-", "_")
        for member in cls:
            if member.value == key:
                return member
        names = [m.value for m in cls]
        raise MapError(f"unknown occupancy mode {value!r}; expected one of {names}")


class OccupancyLayer:
    """Occupancy + explored state ``(G, G)`` float32 each, updated on windows.

    Args:
        mode: ``"moving_average"`` or ``"log_odds"``.
        momentum: β of the moving average, in ``[0, 1)``.
        explored_threshold: minimum ``w`` for a moving-average update, in ``[0, 1)``.
        eps: occupancy is clipped to ``[eps, 1 - eps]`` before the logit (log-odds mode).
        clamp: log-odds are clipped to ``[-clamp, clamp]`` (log-odds mode).
    """

    def __init__(
        self,
        mode: str | OccupancyMode = "moving_average",
        momentum: float = 0.9,
        explored_threshold: float = 0.5,
        eps: float = 0.01,
        clamp: float = 10.0,
    ) -> None:
        self.mode = OccupancyMode.resolve(mode)
        self.momentum = check_float(momentum, "momentum", 0.0, 1.0)
        self.explored_threshold = check_float(explored_threshold, "explored_threshold", 0.0, 1.0)
        if self.momentum >= 1.0 or self.explored_threshold >= 1.0:
            raise MapError("momentum and explored_threshold must be < 1")
        self.eps = check_float(eps, "eps", 0.0, 0.5, open_low=True)
        self.clamp = check_float(clamp, "clamp", 0.0, 1e3, open_low=True)
        self._arrays: dict[str, NDArray[np.float32]] = {}
        self._shape: tuple[int, int] | None = None

    def params(self) -> dict[str, Any]:
        """JSON-serialisable constructor arguments."""
        return {
            "mode": self.mode.value,
            "momentum": self.momentum,
            "explored_threshold": self.explored_threshold,
            "eps": self.eps,
            "clamp": self.clamp,
        }

    def spawn(self) -> OccupancyLayer:
        """A new layer with the same parameters and no state."""
        return OccupancyLayer(**self.params())

    def _allocate(self, shape: tuple[int, int]) -> dict[str, NDArray[np.float32]]:
        first = "occupancy" if self.mode is OccupancyMode.MOVING_AVERAGE else "log_odds"
        return {
            first: np.zeros(shape, dtype=np.float32),
            "explored": np.zeros(shape, dtype=np.float32),
        }

    def reset(self, shape: tuple[int, int]) -> None:
        """Allocate empty state for a ``(rows, cols)`` map."""
        self._arrays = self._allocate(shape)
        self._shape = (int(shape[0]), int(shape[1]))

    def state(self) -> dict[str, NDArray[np.float32]]:
        """State arrays by name (views)."""
        return dict(self._arrays)

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        """Replace the state; names, shapes (2-D, equal) and dtype float32 must match."""
        names = set(self._allocate((1, 1)))
        if set(arrays) != names:
            raise MapError(f"occupancy state must hold {sorted(names)}, got {sorted(arrays)}")
        shapes = {np.asarray(a).shape for a in arrays.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 2:
            raise MapError(f"occupancy state arrays must be equal 2-D shapes, got {shapes}")
        for key, arr in arrays.items():
            a = np.asarray(arr)
            if a.dtype != np.float32 or not np.all(np.isfinite(a)):
                raise MapError(f"occupancy state {key!r} must be finite float32")
        self._arrays = {k: np.array(v, dtype=np.float32, copy=True) for k, v in arrays.items()}
        shape = next(iter(shapes))
        self._shape = (int(shape[0]), int(shape[1]))

    def integrate(self, window: Window, evidence: Evidence) -> None:
        """Fuse warped occupancy/visibility into the window (evidence already validated)."""
        rs, cs = window.slices
        explored = self._arrays["explored"][rs, cs]
        w = evidence.weight
        o = evidence.occupancy
        if self.mode is OccupancyMode.MOVING_AVERAGE:
            occ = self._arrays["occupancy"][rs, cs]
            update = w > self.explored_threshold
            gain = np.where(explored > 0.0, np.float32(1.0 - self.momentum), np.float32(1.0))
            gain = np.where(update, gain, np.float32(0.0))
            occ += gain * (o - occ)
            explored += gain * (w - explored)
        else:
            log_odds = self._arrays["log_odds"][rs, cs]
            p = np.clip(o, self.eps, 1.0 - self.eps)
            step = np.log(p / (1.0 - p)) * w
            log_odds += step
            np.clip(log_odds, -self.clamp, self.clamp, out=log_odds)
            explored[...] = 1.0 - (1.0 - explored) * (1.0 - w)

    def explored(self, index: Index) -> F32:
        """Explored probability ``(...)`` in ``[0, 1]``."""
        return np.asarray(self._arrays["explored"][index], dtype=np.float32)

    def occupancy(self, index: Index) -> F32:
        """Occupancy probability ``(...)``; 0 where never explored."""
        explored = self._arrays["explored"][index]
        if self.mode is OccupancyMode.MOVING_AVERAGE:
            occ = self._arrays["occupancy"][index]
        else:
            occ = (1.0 / (1.0 + np.exp(-self._arrays["log_odds"][index]))).astype(np.float32)
        return np.where(explored > 0.0, occ, np.float32(0.0)).astype(np.float32)
