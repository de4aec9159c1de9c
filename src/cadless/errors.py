"""The error tree of cadless.

Every error cadless raises on purpose derives from :class:`CadlessError`. Errors caused by
bad input (a file, a field, a parameter) also derive from :class:`ValueError`, so callers
that only care about "the input was wrong" can catch that. Stage errors carry their context
(frame index, threshold, counts) in the message, which is always one line.
"""

from __future__ import annotations


class CadlessError(Exception):
    """Base of all errors raised by cadless."""


class InputError(CadlessError, ValueError):
    """Bad input: a file, a field or a parameter is not what was expected."""


class ScanFormatError(InputError):
    """A scan folder (``scan.json`` or its images) breaks the scan-folder contract."""


class ConfigError(InputError):
    """A job file or configuration value is invalid."""


class StageError(CadlessError):
    """A pipeline stage could not produce a result from valid input."""


class EmptyRegionError(StageError):
    """A region (working area, crop, selection) contains no data."""


class PlaneNotFoundError(StageError):
    """No table plane with enough inliers was found."""


class WorkpieceNotFoundError(StageError):
    """Nothing that looks like a workpiece remains after table removal and cropping."""


class ResourceLimitError(StageError):
    """A requested computation would exceed the memory or size limits."""


class UnreachableError(StageError):
    """A pose cannot be reached by the robot."""


class OdometryFailedError(StageError):
    """RGB-D odometry between two frames failed or is implausible."""
