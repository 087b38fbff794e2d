"""localization: a self-contained 2-D SLAM back end (odometry, pose graph, loop closure, I/O).

It imports nothing from semreg.
"""

from __future__ import annotations

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
