"""Shared helpers of the data tests: a grid-world house source (no renderer needed)."""

from __future__ import annotations

from typing import Any

from semreg.data.extract import ExtractConfig
from semreg.explore.gridworld import GridWorld, rooms_grid_world
from semreg.geometry import Intrinsics


class GridWorldSource:
    """House source over :func:`rooms_grid_world`; optionally fails at one seed (simulated
    interruption)."""

    def __init__(self, fail_at: int | None = None, version: str = "gridworld-1") -> None:
        self.fail_at = fail_at
        self.version = version
        self.made: list[int] = []

    @property
    def versions(self) -> dict[str, str]:
        return {"sim_version": self.version, "appearance_version": "gray-1"}

    def make(self, seed: int, config: ExtractConfig) -> tuple[Any, Any, Intrinsics]:
        if self.fail_at is not None and seed == self.fail_at:
            raise KeyboardInterrupt(f"simulated interruption at house {seed}")
        self.made.append(seed)
        w: GridWorld = rooms_grid_world(
            seed, nx=2, ny=2, intrinsics=Intrinsics.from_hfov(config.image_size)
        )
        return w, w, w.intrinsics
