"""Moving-average fusion of region distributions (the seed's choice).

Two forms, per cell, with ``p`` the warped region distribution and ``w`` the visibility
weight (warped explored probability) of the new observation:

* ``"momentum"`` (OccupancyAnticipation's registration): where ``w > explored_threshold``, a
  cell never filled takes ``p``; a filled one becomes ``β P + (1 - β) p``. Elsewhere unchanged.
* ``"count"``: a running mean weighted by ``w``: ``P ← (N P + w p) / (N + w)``, ``N ← N + w``.

Both are written ``P ← P + a (p - P)`` with a per-cell gain ``a``, so averaging an observation
into a cell that already holds it leaves the cell exactly unchanged.
State: ``mean (C, G, G)`` float32 and ``weight (G, G)`` float32 (number of updates for
momentum, cumulative visibility weight for count).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import MapError
from semreg.maps.base import F32, BaseFusion, Fusion, Index, check_float
from semreg.maps.registration import Evidence, Window

MODES = ("momentum", "count")


class MovingAverageFusion(BaseFusion):
    """Per-cell running average of the region distribution.

    Args:
        num_classes: C.
        mode: ``"momentum"`` (β form) or ``"count"`` (count-weighted running mean).
        momentum: β in ``[0, 1)`` (momentum form), default 0.9.
        explored_threshold: minimum visibility weight for a momentum update, in ``[0, 1)``.
    """

    name = Fusion.MOVING_AVERAGE.value
    zero_weight_noop = True  # zero weight: zero gain / zero log-likelihood / zero counts

    def __init__(
        self,
        num_classes: int = 14,
        mode: str = "momentum",
        momentum: float = 0.9,
        explored_threshold: float = 0.5,
    ) -> None:
        super().__init__(num_classes)
        if mode not in MODES:
            raise MapError(f"moving-average mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.momentum = check_float(momentum, "momentum", 0.0, 1.0)
        if self.momentum >= 1.0:
            raise MapError("momentum must be < 1 (β = 1 would never update)")
        self.explored_threshold = check_float(explored_threshold, "explored_threshold", 0.0, 1.0)
        if self.explored_threshold >= 1.0:
            raise MapError("explored_threshold must be < 1")

    def params(self) -> dict[str, Any]:
        return {
            "num_classes": self.num_classes,
            "mode": self.mode,
            "momentum": self.momentum,
            "explored_threshold": self.explored_threshold,
        }

    def _allocate(self, shape: tuple[int, int]) -> dict[str, NDArray[Any]]:
        return {
            "mean": np.zeros((self.num_classes, *shape), dtype=np.float32),
            "weight": np.zeros(shape, dtype=np.float32),
        }

    def _integrate_impl(self, window: Window, evidence: Evidence) -> None:
        rs, cs = window.slices
        mean = self._arrays["mean"][:, rs, cs]
        count = self._arrays["weight"][rs, cs]
        w = evidence.weight
        if self.mode == "momentum":
            update = w > self.explored_threshold
            gain = np.where(count > 0.0, np.float32(1.0 - self.momentum), np.float32(1.0))
            gain = np.where(update, gain, np.float32(0.0))
            count += update
        else:
            total = count + w
            gain = np.divide(w, total, out=np.zeros_like(w), where=total > 0.0)
            count[...] = total
        diff = evidence.probs - mean
        diff *= gain
        mean += diff

    def probabilities(self, index: Index) -> F32:
        mean = self._arrays["mean"][(slice(None), *index)]
        seen = self._arrays["weight"][index] > 0.0
        return np.where(seen, mean, np.float32(0.0)).astype(np.float32)

    def observed(self, index: Index) -> NDArray[np.bool_]:
        return np.asarray(self._arrays["weight"][index] > 0.0)
