"""The fusion protocol, the :class:`Fusion` enum and the validating base class.

A fusion strategy owns the per-cell region state of the whole global map (stored
channels-first ``(C, G, G)`` like every map in the project: class reductions are then
elementwise over planes) and updates it from
:class:`~semreg.maps.registration.Evidence` warped onto a window. The public
:meth:`BaseFusion.integrate` validates, then calls the subclass's ``_integrate_impl``.

Read accessors take an ``index``: a pair ``(rows, cols)`` of slices (a block, giving
``(C, h, w)``) or of equal-length integer arrays (points, giving ``(C, N)``).
"""

from __future__ import annotations

import abc
import enum
import math
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from semreg.errors import MapError
from semreg.maps.registration import Evidence, Window

F32 = NDArray[np.float32]
Index = tuple[slice | NDArray[np.intp], slice | NDArray[np.intp]]

#: Tolerance on ``|Σ_k p_k - 1|`` for region distributions (absolute, per cell). Loose enough
#: for float16 keyframes (about 1e-3 relative error) and for float32 network softmax outputs.
PROB_SUM_TOL = 2e-3


class Fusion(str, enum.Enum):
    """Names of the built-in fusion strategies."""

    MOVING_AVERAGE = "moving_average"
    BAYESIAN = "bayesian"
    DIRICHLET = "dirichlet"

    @classmethod
    def resolve(cls, value: str | Fusion) -> Fusion:
        """Map a name (case-insensitive, ``-`` or ``_``) or a member to a member."""
        if isinstance(value, Fusion):
            return value
        if not isinstance(value, str):
            raise MapError(f"fusion must be a name or Fusion, got {type(value).__name__}")
        key = value.strip().lower().replace("-", "_").replace(" ", "_")
        for member in cls:
            if member.value == key:
                return member
        raise MapError(f"unknown fusion {value!r}; expected one of {[m.value for m in cls]}")


@runtime_checkable
class FusionStrategy(Protocol):
    """What :class:`~semreg.maps.global_map.GlobalRegionMap` needs from a fusion strategy."""

    #: Registry name (a :class:`Fusion` value for built-ins), stored in map files.
    name: str
    num_classes: int
    #: Cells the update may spread beyond the warped evidence (spatial kernels), per side.
    margin: int

    def reset(self, shape: tuple[int, int]) -> None:
        """Allocate empty state for a ``shape = (G_rows, G_cols)`` map (lazy zeros)."""

    def integrate(self, window: Window, evidence: Evidence, *, validate: bool = True) -> None:
        """Fuse ``evidence`` (shapes ``window.shape``) into the state under ``window``."""

    def probabilities(self, index: Index) -> F32:
        """Fused region distribution ``(C, ...)``, summing to one where observed, else 0."""

    def observed(self, index: Index) -> NDArray[np.bool_]:
        """``(...)`` cells that have received any region evidence."""

    def uncertainty(self, index: Index) -> F32:
        """``(...)`` entropy (nats) of the fused distribution; ``log C`` where unobserved."""

    def params(self) -> dict[str, Any]:
        """JSON-serialisable constructor arguments (saved in map files)."""

    def state(self) -> dict[str, NDArray[Any]]:
        """The state arrays by name (saved in map files)."""

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        """Replace the state by ``arrays`` (as returned by :meth:`state`); validates."""

    def spawn(self) -> FusionStrategy:
        """A new strategy with the same parameters and no state."""


def entropy(probs: F32, observed: NDArray[np.bool_]) -> F32:
    """Shannon entropy (nats) over axis 0 of ``(C, ...)``; ``log C`` where not ``observed``."""
    c = probs.shape[0]
    p = np.maximum(probs, np.float32(1e-30))
    h = -(probs * np.log(p)).sum(axis=0, dtype=np.float32)
    return np.where(observed, np.maximum(h, 0.0), np.float32(math.log(c))).astype(np.float32)


class BaseFusion(abc.ABC):
    """Validation, state bookkeeping and common outputs shared by the built-in strategies.

    Subclasses set :attr:`name`, declare their state arrays in :meth:`_allocate` and implement
    :meth:`_integrate_impl`, :meth:`probabilities` and :meth:`observed`.
    """

    name: str = ""
    margin: int = 0
    #: True when an update leaves every cell with visibility weight 0 bit-for-bit unchanged
    #: (and ``margin == 0``): the map may then hand the strategy only the bounding box of the
    #: cells with weight > 0 (:func:`~semreg.maps.registration.crop_evidence`).
    zero_weight_noop: bool = False

    def __init__(self, num_classes: int) -> None:
        if not isinstance(num_classes, int | np.integer) or int(num_classes) < 2:
            raise MapError(f"num_classes must be an int >= 2, got {num_classes!r}")
        self.num_classes = int(num_classes)
        self._arrays: dict[str, NDArray[Any]] = {}
        self._shape: tuple[int, int] | None = None

    # ------------------------------------------------------------------ state bookkeeping
    @abc.abstractmethod
    def _allocate(self, shape: tuple[int, int]) -> dict[str, NDArray[Any]]:
        """Fresh state arrays for a map of ``shape`` (use ``np.zeros``: pages are lazy)."""

    def reset(self, shape: tuple[int, int]) -> None:
        """Allocate empty state for a ``(rows, cols)`` map."""
        rows, cols = (int(v) for v in shape)
        if rows <= 0 or cols <= 0:
            raise MapError(f"map shape must be positive, got {shape}")
        self._arrays = self._allocate((rows, cols))
        self._shape = (rows, cols)

    @property
    def shape(self) -> tuple[int, int]:
        if self._shape is None:
            raise MapError(f"{type(self).__name__} has no state yet; call reset(shape) first")
        return self._shape

    def state(self) -> dict[str, NDArray[Any]]:
        """The state arrays by name (views, not copies)."""
        self.shape  # noqa: B018  (raises if not reset)
        return dict(self._arrays)

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        """Replace the state by ``arrays``; names, shapes and dtypes must match a fresh state."""
        ref = self._allocate_like(arrays)
        for key, proto in ref.items():
            if key not in arrays:
                raise MapError(f"{self.name} state lacks array {key!r}")
            arr = np.asarray(arrays[key])
            if arr.shape != proto.shape or arr.dtype != proto.dtype:
                raise MapError(
                    f"{self.name} state {key!r} must be {proto.dtype}{proto.shape}, got "
                    f"{arr.dtype}{arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise MapError(f"{self.name} state {key!r} holds NaN or inf")
        extra = set(arrays) - set(ref)
        if extra:
            raise MapError(f"{self.name} state has unknown arrays {sorted(extra)}")
        self._arrays = {k: np.array(arrays[k], copy=True) for k in ref}
        first = next(iter(ref.values()))
        self._shape = (int(first.shape[-2]), int(first.shape[-1]))

    def _allocate_like(self, arrays: dict[str, NDArray[Any]]) -> dict[str, NDArray[Any]]:
        if not arrays:
            raise MapError(f"{self.name} state is empty")
        first = np.asarray(next(iter(arrays.values())))
        if first.ndim < 2:
            raise MapError(f"{self.name} state arrays must be at least 2-D")
        rows, cols = int(first.shape[-2]), int(first.shape[-1])
        # np.zeros maps pages lazily, so this prototype costs no memory.
        return self._allocate((rows, cols))

    def spawn(self) -> BaseFusion:
        """A new strategy with the same parameters and no state."""
        return type(self)(**self.params())

    @abc.abstractmethod
    def params(self) -> dict[str, Any]:
        """JSON-serialisable constructor arguments."""

    # ---------------------------------------------------------------------------- update
    def integrate(self, window: Window, evidence: Evidence, *, validate: bool = True) -> None:
        """Validate ``evidence`` for ``window`` and fuse it.

        Args:
            window: global cells ``[r0, r1) x [c0, c1)`` inside the map.
            evidence: ``weight (h, w)``, ``occupancy (h, w)``, ``probs (C, h, w)`` float32.
            validate: also check values (finite, ranges, sums within :data:`PROB_SUM_TOL`);
                shapes and bounds are always checked. The map passes False after validating
                the ego map the evidence was warped from.

        Raises:
            MapError: on any bad input, before the state changes.
        """
        rows, cols = self.shape
        if window.r0 < 0 or window.c0 < 0 or window.r1 > rows or window.c1 > cols:
            raise MapError(f"window {window} outside the {rows}x{cols} map")
        h, w = window.shape
        if h <= 0 or w <= 0:
            raise MapError(f"window {window} is empty")
        if not isinstance(evidence, Evidence):
            raise MapError(f"evidence must be an Evidence, got {type(evidence).__name__}")
        expect = {
            "weight": (h, w),
            "occupancy": (h, w),
            "probs_array": (self.num_classes, h, w),
        }
        for key, shape in expect.items():
            arr = getattr(evidence, key)
            if not isinstance(arr, np.ndarray) or arr.shape != shape or arr.dtype != np.float32:
                got = (getattr(arr, "dtype", type(arr)), getattr(arr, "shape", None))
                raise MapError(f"evidence.{key} must be float32{shape}, got {got}")
        if validate:
            validate_evidence(evidence)
        self._integrate_impl(window, evidence)

    @abc.abstractmethod
    def _integrate_impl(self, window: Window, evidence: Evidence) -> None:
        """Fuse validated evidence (no checks, no exceptions)."""

    # --------------------------------------------------------------------------- outputs
    @abc.abstractmethod
    def probabilities(self, index: Index) -> F32:
        """Fused distribution ``(C, ...)`` float32, sums to one where observed, else 0."""

    @abc.abstractmethod
    def observed(self, index: Index) -> NDArray[np.bool_]:
        """Cells that have received region evidence."""

    def uncertainty(self, index: Index) -> F32:
        """Entropy (nats) of the fused distribution; ``log C`` where unobserved."""
        return entropy(self.probabilities(index), self.observed(index))


def validate_evidence(evidence: Evidence) -> None:
    """Raise :class:`MapError` unless evidence values are finite and in range."""
    for key in ("weight", "occupancy", "probs"):
        arr = getattr(evidence, key)
        if not np.all(np.isfinite(arr)):
            raise MapError(f"evidence.{key} holds NaN or inf")
        if arr.size and (arr.min() < 0.0 or arr.max() > 1.0):
            raise MapError(f"evidence.{key} must lie in [0, 1]")
    sums = evidence.probs.sum(axis=0, dtype=np.float64)
    seen = evidence.weight > 0.0
    if np.any(np.abs(sums[seen] - 1.0) > PROB_SUM_TOL):
        raise MapError(
            f"evidence.probs must sum to one (±{PROB_SUM_TOL}) where weight > 0, got sums in "
            f"[{sums[seen].min():.6f}, {sums[seen].max():.6f}]"
        )


def check_float(value: Any, name: str, low: float, high: float, *, open_low: bool = False) -> float:
    """Return ``value`` as float if finite and in ``[low, high]`` (``(low, high]`` if
    ``open_low``), else raise :class:`MapError`."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise MapError(f"{name} must be a number, got {value!r}") from exc
    ok = math.isfinite(v) and (v > low if open_low else v >= low) and v <= high
    if not ok:
        bracket = "(" if open_low else "["
        raise MapError(f"{name} must be in {bracket}{low}, {high}], got {value!r}")
    return v
