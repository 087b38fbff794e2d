"""evaluation: metrics, baselines, experiments and reports built on semreg and localization."""

from __future__ import annotations

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
