"""Bayesian fusion: a per-cell categorical posterior, the product of likelihoods in log space.

Each observation is treated as a likelihood ``p(z | k) ∝ p_k`` of the class ``k`` of the cell
(the classifier's distribution read as a likelihood, uniform prior). Per cell with visibility
weight ``w``::

    ℓ_k   = log(max(p_k, floor)) / T           (log-likelihood, tempered by T)
    L_k  ← L_k + w (ℓ_k - ℓ_0)                 (weighted by the explored probability)
    L_k  ← L_k - max_k' L_k'                   (renormalise: max is 0)
    L_k  ← max(L_k, -max_log_ratio)            (optional clamp)

and the posterior is ``softmax(L)``. ``T = 1``, ``floor → 0`` and no clamp is plain Bayes,
which the seed found brittle under over-confident classifiers: one confident mistake needs
many correct views to undo. ``T > 1`` (tempering), a probability ``floor`` and the
log-ratio clamp bound the damage; all are parameters so the experiment stays possible.

A uniform observation adds exactly zero (the ``- ℓ_0`` shift), so it is a bit-exact no-op;
without the clamp the posterior is independent of the order of observations (up to float
rounding). State: ``log_posterior (C, G, G)`` float32 (max 0 per observed cell, zeros =
uniform prior) and ``weight (G, G)`` float32 cumulative visibility weight.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.maps.base import F32, BaseFusion, Fusion, Index, check_float
from semreg.maps.registration import Evidence, Window


class BayesianFusion(BaseFusion):
    """Per-cell categorical posterior from tempered, floored log-likelihoods.

    Args:
        num_classes: C.
        temperature: T > 0; log-likelihoods are divided by T (T = 1 is plain Bayes).
        prob_floor: probabilities are floored at this value before the log, in (0, 1/C].
        max_log_ratio: if set (> 0), clamp ``log p_max - log p_k`` of the posterior to it.
    """

    name = Fusion.BAYESIAN.value
    zero_weight_noop = True  # zero weight: zero gain / zero log-likelihood / zero counts

    def __init__(
        self,
        num_classes: int = 14,
        temperature: float = 1.0,
        prob_floor: float = 1e-6,
        max_log_ratio: float | None = None,
    ) -> None:
        super().__init__(num_classes)
        self.temperature = check_float(temperature, "temperature", 0.0, 1e6, open_low=True)
        self.prob_floor = check_float(
            prob_floor, "prob_floor", 0.0, 1.0 / self.num_classes, open_low=True
        )
        if max_log_ratio is not None:
            max_log_ratio = check_float(max_log_ratio, "max_log_ratio", 0.0, 1e6, open_low=True)
        self.max_log_ratio = max_log_ratio

    def params(self) -> dict[str, Any]:
        return {
            "num_classes": self.num_classes,
            "temperature": self.temperature,
            "prob_floor": self.prob_floor,
            "max_log_ratio": self.max_log_ratio,
        }

    def _allocate(self, shape: tuple[int, int]) -> dict[str, NDArray[Any]]:
        return {
            "log_posterior": np.zeros((self.num_classes, *shape), dtype=np.float32),
            "weight": np.zeros(shape, dtype=np.float32),
        }

    def _integrate_impl(self, window: Window, evidence: Evidence) -> None:
        rs, cs = window.slices
        log_post = self._arrays["log_posterior"][:, rs, cs]
        count = self._arrays["weight"][rs, cs]
        w = evidence.weight
        # log max(p_k, floor) - log max(p_0, floor), from the soft counts y = w p without
        # normalising: max(y_k, floor w) = w max(p_k, floor). Where w = 0 every class reads the
        # same tiny floor, so the update there is exactly zero.
        floor = np.maximum(w * np.float32(self.prob_floor), np.float32(np.finfo(np.float32).tiny))
        log_lik = np.maximum(evidence.weighted_probs, floor, order="C")
        np.log(log_lik, out=log_lik)
        log_lik -= log_lik[0].copy()  # a per-cell shift leaves the posterior unchanged
        scale = w if self.temperature == 1.0 else w * np.float32(1.0 / self.temperature)
        log_lik *= scale
        log_post += log_lik
        log_post -= log_post.max(axis=0)
        if self.max_log_ratio is not None:
            np.maximum(log_post, np.float32(-self.max_log_ratio), out=log_post)
        count += w

    def log_probabilities(self, index: Index) -> F32:
        """Normalised log posterior ``(C, ...)`` (natural log); ``-log C`` where unobserved."""
        log_post = self._arrays["log_posterior"][(slice(None), *index)].astype(np.float32)
        lse = np.log(np.exp(log_post).sum(axis=0))
        return (log_post - lse).astype(np.float32)

    def probabilities(self, index: Index) -> F32:
        log_post = self._arrays["log_posterior"][(slice(None), *index)]
        p = np.exp(log_post)
        p /= p.sum(axis=0)
        seen = self._arrays["weight"][index] > 0.0
        return np.where(seen, p, np.float32(0.0)).astype(np.float32)

    def observed(self, index: Index) -> NDArray[np.bool_]:
        return np.asarray(self._arrays["weight"][index] > 0.0)
