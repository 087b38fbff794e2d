"""Typed exceptions for semreg.

Every error raised by the library on bad input derives from :class:`SemregError`, and from
``ValueError`` too, so callers that only know the standard library still catch it. Each area of
the library has its own subclass; errors are raised before any state changes.
"""

from __future__ import annotations


class SemregError(ValueError):
    """Base class of every error semreg raises on bad input or bad state."""


class ConfigError(SemregError):
    """A configuration value is out of range or of the wrong type."""


class GeometryError(SemregError):
    """Bad poses, intrinsics, depth images or grid frames."""


class LabelError(SemregError):
    """Unknown region label or a label set that does not match."""


class SimError(SemregError):
    """Simulator misuse: bad start pose, unknown action, wrong image size, bad seed."""


class NoiseError(SemregError):
    """Sensor/actuation noise model misuse: unknown controller or preset, bad parameters."""


class MapError(SemregError):
    """Map layer misuse: wrong shapes, non-finite evidence, window outside the map."""


class DataError(SemregError):
    """Offline dataset misuse: unknown split, overlapping seeds, corrupt or foreign shards."""


class ClassifierError(SemregError):
    """Region classifier misuse: bad images, empty batches, mismatched checkpoints."""


class MapperError(SemregError):
    """Neural ego-mapper misuse: bad images or depth, mismatched checkpoints or configs."""


class ExploreError(SemregError):
    """Exploration misuse: bad goals or maps."""


class FormatError(SemregError):
    """A file is corrupt, of another format version, or of another label set."""


class PipelineError(SemregError):
    """Online pipeline misuse: malformed observations, output folders already used."""


class MissingExtraError(SemregError):
    """An optional part was asked for but its extra (e.g. ``ros``, ``rerun``) is not installed."""


class RosError(SemregError):
    """A ROS bag cannot be read as asked: missing topic, unsupported encoding, unpaired or
    out-of-order frames, a truncated or foreign file. The message names the file and topic."""


class BagTopicError(RosError):
    """A topic the reader needs is not in the bag (the message lists the topics it has)."""


class BagEncodingError(RosError):
    """An image encoding or compressed format the reader does not decode."""


class BagSyncError(RosError):
    """Stamps out of order, images of different sizes, or frames without odometry."""
