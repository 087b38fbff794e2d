"""Helpers of the mapper tests: the tiny network used throughout."""

from __future__ import annotations

from typing import Any

from semreg.mapper.config import MapperConfig

#: A network small enough that a few epochs on a few hundred views take seconds.
TINY: dict[str, Any] = {
    "image_size": 64,
    "trunk_widths": (8, 8, 16, 16),
    "topdown_widths": (4, 8, 8, 16),
    "lift_channels": 8,
}
TRAIN_HOUSES = (3000, 3001, 3002)


def tiny_config(**overrides: Any) -> MapperConfig:
    """The tiny network with ``overrides``."""
    return MapperConfig.build(**{**TINY, **overrides})
