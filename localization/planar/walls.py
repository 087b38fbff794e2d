"""Wall directions: the right-angle grid a scan's normals lie on measures the heading modulo
90° (the wall-direction heading and the turn check)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from localization.planar.scan import Scan2D

FloatArray = NDArray[np.float64]


#: A scan needs this many cells for its wall direction (fewer: one short wall segment,
#: whose normals agree by construction).
WALL_MIN_POINTS = 30


def wall_direction(scan: Scan2D, min_concentration: float) -> float | None:
    """Direction (rad, in (−π/4, π/4], base frame) of the right-angle grid the scan's
    normals lie on — a normal at angle α votes exp(4iα), so walls 90° apart agree — or None
    when the scan has fewer than :data:`WALL_MIN_POINTS` cells or the votes' concentration
    |mean exp(4iα)| is below ``min_concentration`` (walls not at right angles, clutter).
    A normal at angle α is on the grid when α − φ is a multiple of π/2."""
    if len(scan) < WALL_MIN_POINTS:
        return None
    a = np.arctan2(scan.normals[:, 1], scan.normals[:, 0])
    c = complex(np.mean(np.exp(4j * a)))
    if abs(c) < min_concentration:
        return None
    return float(np.angle(c)) / 4


def _quarter_wrap(a: float) -> float:
    """``a`` (rad) wrapped into [−π/4, π/4): wall directions are defined modulo 90°."""
    q = math.pi / 2
    return (a + q / 2) % q - q / 2
