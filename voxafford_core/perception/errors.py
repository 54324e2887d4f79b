"""Exceptions of the perception core.

``PerceptionPipeline.process`` never raises these for bad sensor input: it returns a result with
``success=False`` and a message. They are raised by the loaders and by the lower-level stage
functions, and the node catches :class:`PerceptionError` around anything it calls directly.
"""

from __future__ import annotations


class PerceptionError(Exception):
    """Base class of every error the perception core raises on purpose."""


class CalibrationError(PerceptionError, ValueError):
    """A calibration file or entry is missing, malformed or physically impossible."""


class UnknownFrameError(PerceptionError, LookupError):
    """A cloud came in a frame that neither the calibration nor TF places in the base frame."""

    # LookupError's str() would quote the message like a dict key.
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class CloudError(PerceptionError, ValueError):
    """A point cloud has the wrong shape or type, or nothing usable left in it."""
