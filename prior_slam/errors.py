"""The package's error types.

Every error a core function raises on bad input is a PriorSlamError (a ValueError), and its
message names the field and the value, e.g. ``unsupported depth encoding 'rgb8'``. Nodes catch
PriorSlamError in callbacks, log it throttled and drop the message; the CLI turns it into one
line on stderr and exit code 2.
"""
from __future__ import annotations


class PriorSlamError(ValueError):
    """Base class of every error prior_slam raises on bad input."""


class ConfigError(PriorSlamError):
    """A parameter or configuration field is out of range or inconsistent."""


class PlanError(PriorSlamError):
    """A floor plan (its YAML or its image) cannot be used."""


class MapFileError(PriorSlamError):
    """A map YAML or image cannot be read, or is not a valid map."""


class DepthImageError(PriorSlamError):
    """A depth image or camera model cannot be converted to a scan."""


class ScanError(PriorSlamError):
    """A laser scan is malformed (sizes, angles, ranges)."""


class PoseError(PriorSlamError):
    """A pose, odometry or transform is malformed (NaN, non-unit quaternion, time jump)."""


class OdomGapError(PoseError):
    """A scan's stamp falls between two odometry messages too far apart to interpolate."""


class BagError(PriorSlamError):
    """A bag cannot be read or written (missing, truncated, unknown topic or type)."""


class TrajectoryError(PriorSlamError):
    """A trajectory or relations file cannot be read or evaluated."""


class OutputExistsError(PriorSlamError):
    """An output exists and the user did not allow overwriting it."""


class LogFileError(PriorSlamError):
    """A sensor log (CARMEN .clf / .log) cannot be read: missing, truncated or malformed."""
