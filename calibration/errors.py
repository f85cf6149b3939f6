"""Exceptions raised by the calibration package.

All derive from :class:`ValueError`, so the ``layered3d`` CLI reports them as one line. Each
message names the input (photo, file) and says what was found and what to do.
"""

from __future__ import annotations


class CalibrationError(ValueError):
    """Input that cannot be used for a calibration step."""


class FiducialError(CalibrationError):
    """Fiducial markers missing, unknown or too few to estimate what was asked."""


class CameraModelError(CalibrationError):
    """Camera intrinsics that are missing, malformed or do not fit a photo."""
