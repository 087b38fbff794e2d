"""A run's coordinates within an evaluation experiment, in a module of their own so the
engine (:mod:`evaluation.runner`) and the experiments it runs both use them without
importing each other."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["RunKey"]


@dataclass(frozen=True, order=True)
class RunKey:
    """One run's coordinates within an experiment (the experiment is the folder's)."""

    setting: str
    house: int
    seed: int

    @property
    def run_id(self) -> str:
        """File stem: ``<setting>__h<house>__s<seed>`` (setting names are file-safe)."""
        return f"{self.setting}__h{self.house:07d}__s{self.seed}"

    def as_dict(self) -> dict[str, Any]:
        """``{house, seed, setting}``."""
        return {"house": self.house, "seed": self.seed, "setting": self.setting}
