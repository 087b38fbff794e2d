"""Real robot data: ROS 1 / ROS 2 bags in (``BagReader``), simulated episodes out as bags
(``BagWriter``, ``record_episode``), and mapping a bag (``map_bag``).

The ``ros`` extra (``rosbags``) is needed to read or write a bag; importing this package
does not need it (a :class:`~semreg.errors.MissingExtraError` says so when it is used).
See docs/ros.md for topics, frames and encodings.
"""

from __future__ import annotations

from semreg.ros.reader import (
    DEPTH_TOPIC,
    GT_TOPIC,
    INFO_TOPIC,
    ODOM_TOPIC,
    RGB_TOPIC,
    BagReader,
    require_rosbags,
)
from semreg.ros.writer import BagWriter

__all__ = [
    "DEPTH_TOPIC",
    "GT_TOPIC",
    "INFO_TOPIC",
    "ODOM_TOPIC",
    "RGB_TOPIC",
    "BagReader",
    "BagWriter",
    "require_rosbags",
]
