"""Results and records of the pose graph (no gtsam): corrections, closure decisions and
records, the batch check's report."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PoseCorrection:
    """Past pose estimates moved: ``poses`` (N, 3) all current estimates (index = key),
    ``max_shift`` the largest translation change (m), ``moved`` the keys that moved by more than
    the threshold, ``reason`` what caused it."""

    poses: FloatArray
    max_shift: float
    moved: NDArray[np.int64]
    reason: str


@dataclass(frozen=True)
class LoopClosureDecision:
    """Outcome of :meth:`PoseGraph.add_loop_closure`: ``accepted``, why, the gate's squared
    Mahalanobis distance, the Huber threshold used (whitened units), the closure's id (its
    position in :attr:`PoseGraph.loop_closures`; None when rejected), and the correction event
    the update caused (if any). A closure the χ² gate or the online consistency check turned
    away is *parked* when the graph reconsiders closures (``max_parked`` > 0): ``accepted``
    is False, but it has an id (its record has ``parked`` True) and the batch check may
    re-admit it."""

    accepted: bool
    reason: str
    mahalanobis2: float
    kernel_k: float
    closure_id: int | None
    correction: PoseCorrection | None = None


@dataclass
class LoopClosureRecord:
    """A loop closure kept by the graph: ``active`` while its factor is in iSAM2 (False once
    GNC, the consistency check or the user removed it); ``parked`` while it waits, turned
    away by an online gate (or removed by GNC, with ``PoseGraph(repark_removed=True)``), for
    the batch check to reconsider it (``isam_index`` -1); ``gnc_rejections`` counts the
    batch checks whose GNC removed it."""

    i: int
    j: int
    measured: FloatArray
    covariance: FloatArray
    kernel_k: float
    isam_index: int
    active: bool = True
    parked: bool = False
    gnc_rejections: int = 0


@dataclass
class _Edge:
    i: int
    j: int
    measured: FloatArray
    covariance: FloatArray


@dataclass(frozen=True)
class GncReport:
    """Batch check: closure ids kept and removed (``removed`` includes ``inconsistent``, the
    ones the pairwise-consistency check dropped before GNC), GNC weights per closure GNC
    saw; ``readmitted``: parked closures the consistency check put back (they are in
    ``kept`` unless GNC then removed them). With ``repark_removed``, closures GNC removed
    for the first time are in ``removed`` and wait in the parked pool."""

    kept: list[int]
    removed: list[int]
    weights: dict[int, float] = field(default_factory=dict)
    correction: PoseCorrection | None = None
    inconsistent: list[int] = field(default_factory=list)
    readmitted: list[int] = field(default_factory=list)
