"""Backend selection and the fused (numba) map step.

The numpy implementation (:class:`~semreg.maps.registration.Warp` + the strategies'
``integrate``) makes about 15 passes over the window per step. The ``"numba"`` backend does
the whole step — inverse warp, bilinear gather with the validity mask, occupancy layer and
fusion update — in one compiled pass (:mod:`semreg.maps._kernels`), for the built-in
strategies: moving average (momentum and count), Bayesian, and Dirichlet without spatial
kernel. Everything else (the Dirichlet spatial kernel, third-party strategies, subclasses)
takes the numpy path, which stays the reference implementation.

``Backend.resolve(None)`` is ``"numba"`` when numba imports, else ``"numpy"`` (logged, never
an error). Kernels compile on first use and are cached on disk (``cache=True``).
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import MapError
from semreg.maps.bayesian import BayesianFusion
from semreg.maps.dirichlet import DirichletFusion
from semreg.maps.moving_average import MovingAverageFusion
from semreg.maps.occupancy import OccupancyLayer, OccupancyMode
from semreg.maps.registration import WarpGeometry, padded_size

log = logging.getLogger(__name__)

_KERNELS: ModuleType | None = None
_IMPORT_ERROR: str | None = None
try:
    from semreg.maps import _kernels as _kernel_module

    _KERNELS = _kernel_module
except Exception as exc:  # any import failure (numba missing or broken): use numpy
    _IMPORT_ERROR = f"{type(exc).__name__}: {exc}"


#: Slot-table entry of an unallocated tile (the kernel flags it when it would write to it).
MISSING = -2


def numba_available() -> bool:
    """True when the numba kernels imported."""
    return _KERNELS is not None


class Backend(str, enum.Enum):
    """Implementation of the map step: compiled fused kernels or the numpy reference."""

    NUMBA = "numba"
    NUMPY = "numpy"

    @classmethod
    def resolve(cls, value: str | Backend | None) -> Backend:
        """Name (case-insensitive) or member → member; None → numba if importable.

        Asking for ``"numba"`` without numba logs a warning and returns NUMPY (never fails).

        Raises:
            MapError: unknown name.
        """
        if value is None:
            member = cls.NUMBA
        elif isinstance(value, Backend):
            member = value
        elif isinstance(value, str):
            key = value.strip().lower()
            found = [m for m in cls if m.value == key]
            if not found:
                raise MapError(
                    f"unknown map backend {value!r}; expected one of {[m.value for m in cls]}"
                )
            member = found[0]
        else:
            raise MapError(f"backend must be a name or Backend, got {type(value).__name__}")
        if member is cls.NUMBA and _KERNELS is None:
            level = logging.INFO if value is None else logging.WARNING
            log.log(level, "numba unavailable (%s); using the numpy map backend", _IMPORT_ERROR)
            return cls.NUMPY
        return member


def supports(fusion: object, occupancy: object) -> bool:
    """Whether the fused kernel implements this exact fusion + occupancy pair."""
    if _KERNELS is None or type(occupancy) is not OccupancyLayer:
        return False
    if type(fusion) in (MovingAverageFusion, BayesianFusion):
        return True
    return type(fusion) is DirichletFusion and fusion._kernel is None


def kernel_params(
    fusion: Any,
) -> tuple[int, tuple[str, str], tuple[np.float32, np.float32, np.float32], bool]:
    """The kernel's strategy code, the names of its ``(state, weight)`` arrays, its float32
    parameters ``(f0, f1, f2)`` and the clamp flag for a supported built-in ``fusion``
    (see :func:`semreg.maps._kernels.fused_step`)."""
    kernels = _KERNELS
    assert kernels is not None
    f32 = np.float32
    f0 = f1 = f2 = f32(0.0)
    has_clamp = False
    if type(fusion) is MovingAverageFusion:
        names = ("mean", "weight")
        if fusion.mode == "momentum":
            kind = kernels.KIND_MOMENTUM
            f0, f1 = f32(1.0 - fusion.momentum), f32(fusion.explored_threshold)
        else:
            kind = kernels.KIND_COUNT
    elif type(fusion) is BayesianFusion:
        kind = kernels.KIND_BAYESIAN
        names = ("log_posterior", "weight")
        f0 = f32(fusion.prob_floor)
        f1 = f32(1.0) if fusion.temperature == 1.0 else f32(1.0 / fusion.temperature)
        if fusion.max_log_ratio is not None:
            has_clamp, f2 = True, f32(-fusion.max_log_ratio)
    else:
        kind = kernels.KIND_DIRICHLET
        names = ("counts", "evidence")
        f0 = f32(fusion.evidence_weight)
    return int(kind), names, (f0, f1, f2), has_clamp


class FusedStepper:
    """Runs the fused kernels; owns the padded product buffer (reused across steps)."""

    def __init__(self) -> None:
        self._buffer: NDArray[np.float32] | None = None
        self._scale: NDArray[np.float32] | None = None

    def _buffers(
        self, channels: int, ego_size: int
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        side = padded_size(ego_size)
        if self._buffer is None or self._buffer.shape != (side, side, channels):
            self._buffer = np.zeros((side, side, channels), dtype=np.float32)
            self._scale = np.zeros((ego_size, ego_size), dtype=np.float32)
        assert self._scale is not None
        return self._buffer, self._scale

    def load(self, ego: NDArray[np.float32], tol: float) -> bool:
        """Build the padded product grid of a ``(2 + C, L, L)`` float32 ego map (layout
        checked); True when its values may be invalid (then validate it before :meth:`run`).
        """
        kernels = _KERNELS
        assert kernels is not None
        ego = np.ascontiguousarray(ego, dtype=np.float32)
        x, scale = self._buffers(ego.shape[0], ego.shape[1])
        # A slightly tighter tolerance keeps the cheap test a superset of the validator's.
        return bool(kernels.prepare_padded(ego, x, scale, np.float32(tol * (1.0 - 1e-3))))

    def run(
        self,
        geometry: WarpGeometry,
        pools: dict[str, NDArray[Any]],
        lut: NDArray[np.int64],
        flags: NDArray[np.uint8],
        origin: tuple[int, int],
        tile: int,
        params: KernelArgs,
    ) -> None:
        """Fuse the ego map last given to :meth:`load` (validated) at ``geometry`` into tiled
        state in place.

        ``pools`` are the tile pools by name (``"fusion/<name>"`` ``(S, ..., T, T)``,
        ``"occupancy/<name>"`` ``(S, T, T)``); ``lut (n_i, n_j)`` the slot of each tile over
        the window (-1: leave it; :data:`MISSING`: unallocated, and ``flags (n_i, n_j)``
        uint8 is set where the step would write); ``origin`` the lattice cell
        ``(row, col)`` of the first tile's corner; ``T = tile``; ``params`` from
        :func:`kernel_args`.
        """
        kernels = _KERNELS
        assert kernels is not None
        x = self._buffer
        assert x is not None
        win = geometry.window
        k = geometry.scale
        occ_mode, occ_name, occ_f = params.occupancy
        kind, (state_name, weight_name), fusion_f, has_clamp = params.fusion
        kernels.fused_step(
            x,
            geometry.ego_size,
            win.r0,
            win.r1,
            win.c0,
            win.c1,
            k * geometry.cos,
            k * geometry.sin,
            geometry.cpx,
            geometry.rpy,
            lut,
            flags,
            origin[0],
            origin[1],
            tile,
            occ_mode,
            pools[occ_name],
            pools["occupancy/explored"],
            *occ_f,
            kind,
            pools[state_name],
            pools[weight_name],
            *fusion_f,
            has_clamp,
        )


@dataclass(frozen=True)
class KernelArgs:
    """The kernel's constant arguments for one occupancy layer + fusion pair:
    ``occupancy = (mode, pool name, (gain, threshold, eps, clamp))`` and ``fusion = (kind,
    (state pool, weight pool), (f0, f1, f2), has_clamp)`` (float32 parameters)."""

    occupancy: tuple[int, str, tuple[np.float32, np.float32, np.float32, np.float32]]
    fusion: tuple[int, tuple[str, str], tuple[np.float32, np.float32, np.float32], bool]


def kernel_args(occupancy: OccupancyLayer, fusion: Any) -> KernelArgs:
    """:class:`KernelArgs` of a supported pair (computed once per map, not per step)."""
    kernels = _KERNELS
    assert kernels is not None
    f32 = np.float32
    if occupancy.mode is OccupancyMode.MOVING_AVERAGE:
        occ_mode, occ_name = kernels.OCC_MOVING_AVERAGE, "occupancy/occupancy"
    else:
        occ_mode, occ_name = kernels.OCC_LOG_ODDS, "occupancy/log_odds"
    occ_f = (
        f32(1.0 - occupancy.momentum),
        f32(occupancy.explored_threshold),
        f32(occupancy.eps),
        f32(occupancy.clamp),
    )
    kind, names, fusion_f, has_clamp = kernel_params(fusion)
    return KernelArgs(
        (int(occ_mode), occ_name, occ_f),
        (kind, (f"fusion/{names[0]}", f"fusion/{names[1]}"), fusion_f, has_clamp),
    )


__all__ = [
    "MISSING",
    "Backend",
    "FusedStepper",
    "KernelArgs",
    "kernel_args",
    "kernel_params",
    "numba_available",
    "supports",
]
