"""Dirichlet fusion: per-cell concentrations from soft counts (Gan et al.'s BKI, continuous form).

Each cell holds a Dirichlet ``Dir(α)`` over the C classes, ``α = α₀ + n`` with a symmetric
prior ``α₀`` and soft counts ``n`` (the state). An observation adds ``s · w · p`` to ``n``: the
warped class distribution ``p`` times the visibility weight ``w`` (warped explored probability)
times ``evidence_weight`` s. With ``length_scale`` ℓ set, each cell's evidence is spread to the
cells within ℓ by Gan et al.'s sparse kernel (Melkumyan & Ramos' covSparse)::

    k(d) = σ₀ [ (2 + cos(2π d/ℓ)) / 3 · (1 - d/ℓ) + sin(2π d/ℓ) / (2π) ]   for d < ℓ, else 0

Outputs: predictive mean ``E_k = α_k / Σα``, variance ``E_k (1 - E_k) / (Σα + 1)`` and total
evidence ``Σ n`` as a confidence map. Counts only grow (all increments are non-negative).
State: ``counts (C, G, G)`` float32 and ``evidence (G, G)`` float32, the running total of the
(kernel-spread) visibility weights ``s · w``: it equals ``Σ_k n_k`` up to float rounding and the
±2e-3 sum tolerance of the distributions, and spares confidence and the observed mask a pass
over all classes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from semreg.maps.base import F32, BaseFusion, Fusion, Index, check_float
from semreg.maps.registration import Evidence, Window


def sparse_kernel(length_scale: float, resolution: float, scale: float = 1.0) -> F32:
    """covSparse kernel ``(2R + 1, 2R + 1)`` on the grid (metres), ``R = ceil(ℓ / res)``."""
    radius = math.ceil(length_scale / resolution)
    offs = np.arange(-radius, radius + 1, dtype=np.float64) * resolution
    d = np.hypot(offs[:, None], offs[None, :]) / length_scale
    two_pi_d = 2.0 * math.pi * d
    k = scale * ((2.0 + np.cos(two_pi_d)) / 3.0 * (1.0 - d) + np.sin(two_pi_d) / (2.0 * math.pi))
    k = np.where(d < 1.0, np.maximum(k, 0.0), 0.0)
    return k.astype(np.float32)


class DirichletFusion(BaseFusion):
    """Per-cell Dirichlet concentrations accumulated from soft counts.

    Args:
        num_classes: C.
        alpha0: symmetric prior concentration α₀ > 0 (Gan et al. use about 1e-3).
        evidence_weight: counts added by a fully explored, fully visible observation, > 0.
        length_scale: ℓ in metres of the sparse spatial kernel, or None (no spreading).
        kernel_scale: σ₀ of the kernel (its value at distance 0), > 0.
        resolution: metres per cell (needed for the kernel), default 0.05.
    """

    name = Fusion.DIRICHLET.value
    zero_weight_noop = True  # zero weight: zero gain / zero log-likelihood / zero counts

    def __init__(
        self,
        num_classes: int = 14,
        alpha0: float = 0.01,
        evidence_weight: float = 1.0,
        length_scale: float | None = None,
        kernel_scale: float = 1.0,
        resolution: float = 0.05,
    ) -> None:
        super().__init__(num_classes)
        self.alpha0 = check_float(alpha0, "alpha0", 0.0, 1e6, open_low=True)
        self.evidence_weight = check_float(
            evidence_weight, "evidence_weight", 0.0, 1e6, open_low=True
        )
        self.kernel_scale = check_float(kernel_scale, "kernel_scale", 0.0, 1e6, open_low=True)
        self.resolution = check_float(resolution, "resolution", 0.0, 1e3, open_low=True)
        self.length_scale: float | None = None
        self._kernel: F32 | None = None
        self.margin = 0
        if length_scale is not None:
            self.length_scale = check_float(length_scale, "length_scale", 0.0, 100.0, open_low=True)
            self._kernel = sparse_kernel(self.length_scale, self.resolution, self.kernel_scale)
            self.margin = self._kernel.shape[0] // 2

    def params(self) -> dict[str, Any]:
        return {
            "num_classes": self.num_classes,
            "alpha0": self.alpha0,
            "evidence_weight": self.evidence_weight,
            "length_scale": self.length_scale,
            "kernel_scale": self.kernel_scale,
            "resolution": self.resolution,
        }

    def _allocate(self, shape: tuple[int, int]) -> dict[str, NDArray[Any]]:
        return {
            "counts": np.zeros((self.num_classes, *shape), dtype=np.float32),
            "evidence": np.zeros(shape, dtype=np.float32),
        }

    def _integrate_impl(self, window: Window, evidence: Evidence) -> None:
        rs, cs = window.slices
        counts = self._arrays["counts"][:, rs, cs]
        delta = evidence.weighted_probs  # w · p, possibly a strided view: not modified
        if self.evidence_weight != 1.0:
            delta = delta * np.float32(self.evidence_weight)
        if self._kernel is not None:
            delta = ndimage.correlate(delta, self._kernel[None], mode="constant", cval=0.0).astype(
                np.float32
            )
            np.maximum(delta, 0.0, out=delta)
        counts += delta
        # Σ_k w p_k = w (distributions sum to one): the total without a pass over classes.
        total = evidence.weight
        if self.evidence_weight != 1.0:
            total = total * np.float32(self.evidence_weight)
        if self._kernel is not None:
            total = ndimage.correlate(total, self._kernel, mode="constant", cval=0.0)
            np.maximum(total, 0.0, out=total)
        self._arrays["evidence"][rs, cs] += total

    def alpha(self, index: Index) -> F32:
        """Concentrations ``α = α₀ + n`` ``(C, ...)``."""
        counts = self._arrays["counts"][(slice(None), *index)]
        return (counts + np.float32(self.alpha0)).astype(np.float32)

    def confidence(self, index: Index) -> F32:
        """Total evidence ``(...)``: the accumulated ``s · w`` (= ``Σ_k n_k`` up to rounding);
        0 where unobserved."""
        return np.asarray(self._arrays["evidence"][index], dtype=np.float32)

    def probabilities(self, index: Index) -> F32:
        alpha = self.alpha(index)
        mean = alpha / alpha.sum(axis=0)
        seen = self.observed(index)
        return np.where(seen, mean, np.float32(0.0)).astype(np.float32)

    def variance(self, index: Index) -> F32:
        """Predictive variance ``E_k (1 - E_k) / (Σα + 1)`` ``(C, ...)``; prior's where unseen."""
        alpha = self.alpha(index)
        total = alpha.sum(axis=0)
        mean = alpha / total
        return (mean * (1.0 - mean) / (total + 1.0)).astype(np.float32)

    def observed(self, index: Index) -> NDArray[np.bool_]:
        return np.asarray(self.confidence(index) > 0.0)
