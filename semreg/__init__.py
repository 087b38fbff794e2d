"""semreg: probabilistic indoor semantic region mapping with factor-graph localisation."""

from __future__ import annotations

import logging

from semreg.errors import SemregError
from semreg.labels import LABELS, NUM_CLASSES

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = ["LABELS", "NUM_CLASSES", "SemregError", "__version__"]
