"""The explicit registry of fusion strategies and the factory that builds them."""

from __future__ import annotations

from typing import Any

from semreg.errors import MapError
from semreg.maps.base import BaseFusion, Fusion, FusionStrategy
from semreg.maps.bayesian import BayesianFusion
from semreg.maps.dirichlet import DirichletFusion
from semreg.maps.moving_average import MovingAverageFusion

#: Fusion name → class. Map files store the name and rebuild the strategy from this table.
FUSIONS: dict[Fusion, type[BaseFusion]] = {
    Fusion.MOVING_AVERAGE: MovingAverageFusion,
    Fusion.BAYESIAN: BayesianFusion,
    Fusion.DIRICHLET: DirichletFusion,
}


def make_fusion(
    fusion: str | Fusion | FusionStrategy,
    num_classes: int,
    resolution: float = 0.05,
    params: dict[str, Any] | None = None,
) -> FusionStrategy:
    """Build a fusion strategy from a name, an enum member, or pass an instance through.

    Args:
        fusion: ``"moving_average" | "bayesian" | "dirichlet"``, a :class:`Fusion`, or a ready
            :class:`FusionStrategy` (then ``params`` must be empty).
        num_classes: C (an instance must agree).
        resolution: map resolution in metres (the Dirichlet kernel needs it).
        params: constructor keyword arguments of the strategy.

    Raises:
        MapError: unknown name, bad parameters, or a class-count mismatch.
    """
    kwargs = dict(params or {})
    if not isinstance(fusion, str | Fusion):
        if not isinstance(fusion, FusionStrategy):
            raise MapError(f"fusion must be a name or a FusionStrategy, got {type(fusion)}")
        if kwargs:
            raise MapError("fusion params cannot be given with a fusion instance")
        if fusion.num_classes != num_classes:
            raise MapError(f"fusion has {fusion.num_classes} classes but the map has {num_classes}")
        return fusion
    member = Fusion.resolve(fusion)
    cls = FUSIONS[member]
    kwargs.setdefault("num_classes", num_classes)
    if kwargs["num_classes"] != num_classes:
        raise MapError(f"fusion params say {kwargs['num_classes']} classes, map has {num_classes}")
    if member is Fusion.DIRICHLET:
        kwargs.setdefault("resolution", resolution)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise MapError(f"bad parameters for {member.value} fusion: {exc}") from exc
