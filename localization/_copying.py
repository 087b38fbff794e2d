"""Deep copies that share what is never changed in place (a localiser takes one of its
odometry front end as a checkpoint every step, :meth:`localization.Localizer.checkpoint`)."""

from __future__ import annotations

import copy
from collections import deque
from typing import Any, TypeVar

_T = TypeVar("_T")


def deepcopy_sharing(obj: _T, memo: dict[int, Any], shallow: frozenset[str]) -> _T:
    """A deep copy of ``obj`` whose attributes named in ``shallow`` — containers whose items
    are replaced or appended, never changed in place (the last keyframes' (pose, scan)
    tuples, the calibration's sample pairs, a (points, normals, tree) map) — are copied one
    level: a new list/deque/tuple of the same items. Copying those items was 80 % of a
    planar front end's checkpoint (1 400 small objects per step)."""
    new = object.__new__(type(obj))
    memo[id(obj)] = new
    for name, value in vars(obj).items():
        if name in shallow:
            if isinstance(value, deque):
                value = deque(value, maxlen=value.maxlen)
            elif isinstance(value, list):
                value = list(value)
        else:
            value = copy.deepcopy(value, memo)
        setattr(new, name, value)
    return new
