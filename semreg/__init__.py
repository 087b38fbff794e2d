"""semreg: probabilistic indoor semantic region mapping with factor-graph localisation."""

from __future__ import annotations

import logging
from typing import Any

from semreg.errors import SemregError
from semreg.labels import LABELS, NUM_CLASSES

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = ["LABELS", "NUM_CLASSES", "OnlineRegionMapper", "SemregError", "__version__"]


def __getattr__(name: str) -> Any:
    # Lazy so that `import semreg` stays light (no torch, no GTSAM) for label/geometry users.
    if name == "OnlineRegionMapper":
        from semreg.online import OnlineRegionMapper

        return OnlineRegionMapper
    raise AttributeError(f"module 'semreg' has no attribute {name!r}")
