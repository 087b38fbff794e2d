"""Checkpoints and transactions of :class:`~localization.pipeline.Localizer`: a call that
fails after its input checks (inside KISS-ICP, the planar registration, the keyframe store
or GTSAM) leaves the localiser as it was.

A checkpoint saves every attribute of the localiser but its fixed ones (config, camera …):
components with their own cheap checkpoint (:class:`Transactional`: the pose graph, which
journals its iSAM2 updates instead of copying the solver, and the keyframe store, which
shares its clouds) save themselves; lists are copied one level, arrays copied, anything
else deep-copied (the odometry front ends share what they never change in place).
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar, runtime_checkable

import numpy as np

from localization.errors import LocalizationError, StepError

__all__ = [
    "LocalizerCheckpoint",
    "Transactional",
    "checkpoint_of",
    "rollback_to",
    "transactional",
    "transactional_after",
]

_T = TypeVar("_T")

#: Localiser attributes no call changes: left out of checkpoints.
_FIXED_STATE = frozenset(
    {"config", "camera", "mode", "_initial", "_noise", "_loop_params", "_last_checkpoint"}
)


@runtime_checkable
class Transactional(Protocol):
    """A component that checkpoints itself more cheaply than a deep copy (the pose graph:
    its solver cannot be copied in O(1); the keyframe store: it shares its clouds)."""

    def checkpoint(self) -> Any: ...

    def rollback(self, saved: Any) -> None: ...


@dataclass(frozen=True)
class LocalizerCheckpoint:
    """A :class:`Localizer`'s state (:meth:`Localizer.checkpoint`); opaque to callers."""

    owner: int
    state: dict[str, tuple[str, Any, Any]]


def _save(value: Any) -> tuple[str, Any, Any]:
    """(how, object, saved) for one attribute. Lists are copied one level: a step appends
    new poses and never changes one in place."""
    if isinstance(value, Transactional):
        return "own", value, value.checkpoint()
    if isinstance(value, list):
        return "list", None, list(value)
    if isinstance(value, np.ndarray):
        return "array", None, value.copy()
    if value is None or isinstance(value, bool | int | float | str):
        return "value", None, value
    return "deep", None, copy.deepcopy(value)


def _load(entry: tuple[str, Any, Any]) -> Any:
    """The attribute's value restored from :func:`_save`'s entry (which stays reusable)."""
    how, obj, saved = entry
    if how == "own":
        obj.rollback(saved)
        return obj
    if how == "list":
        return list(saved)
    if how == "array":
        return saved.copy()
    if how == "deep":
        return copy.deepcopy(saved)
    return saved


def checkpoint_of(loc: Any) -> LocalizerCheckpoint:
    """A checkpoint of every attribute of ``loc`` but the fixed ones (:data:`_FIXED_STATE`)."""
    state = {name: _save(v) for name, v in vars(loc).items() if name not in _FIXED_STATE}
    return LocalizerCheckpoint(id(loc), state)


def rollback_to(loc: Any, saved: LocalizerCheckpoint) -> None:
    """Restore ``loc`` to ``saved`` (a checkpoint of it); LocalizationError otherwise."""
    if not isinstance(saved, LocalizerCheckpoint) or saved.owner != id(loc):
        raise LocalizationError("rollback needs a checkpoint of this localiser")
    for name, entry in saved.state.items():
        setattr(loc, name, _load(entry))


def transactional(method: Callable[..., _T]) -> Callable[..., _T]:
    """A :class:`~localization.pipeline.Localizer` method run as a transaction: a checkpoint
    first, a rollback when it raises. A failure inside the odometry or GTSAM that is not a
    :class:`LocalizationError` becomes a :class:`StepError` (the original chained), so
    callers catch one type; anything else (an interrupt) is re-raised after the rollback.
    Wrapping the whole method keeps each method's body as the modes define it."""

    return _transaction(method, None)


def transactional_after(
    precheck: Callable[..., object],
) -> Callable[[Callable[..., _T]], Callable[..., _T]]:
    """:func:`transactional`, with ``precheck(self, *args, **kwargs)`` run before the
    checkpoint is taken: input checks that change nothing and cost constant time (the
    odometry's plausibility bound) then refuse a glitch without paying for a checkpoint."""

    def wrap(method: Callable[..., _T]) -> Callable[..., _T]:
        return _transaction(method, precheck)

    return wrap


def _transaction(
    method: Callable[..., _T], precheck: Callable[..., object] | None
) -> Callable[..., _T]:
    @functools.wraps(method)
    def run(self: Any, *args: Any, **kwargs: Any) -> _T:  # a Localizer
        if precheck is not None:
            precheck(self, *args, **kwargs)
        saved = checkpoint_of(self)
        try:
            result = method(self, *args, **kwargs)
        except BaseException as exc:
            rollback_to(self, saved)
            if isinstance(exc, LocalizationError) or not isinstance(exc, Exception):
                raise
            raise StepError(
                f"{method.__name__} at step {self.n_steps} failed inside the localiser "
                f"({type(exc).__name__}: {exc}); its state is as before the call"
            ) from exc
        self._last_checkpoint = saved
        return result

    return run
