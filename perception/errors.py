"""Exception hierarchy of the perception package.

Every error raised on purpose by :mod:`quadwbg_ms.perception` derives from
:class:`PerceptionError`, so a control loop can catch one type and fall back to
"no grasp" while still telling the reasons apart.
"""

from __future__ import annotations

__all__ = [
    "PerceptionError",
    "InvalidFrameError",
    "InvalidAnnotationError",
    "EmptyMaskError",
    "EmptyCloudError",
    "TargetOutOfViewError",
    "NotInitialisedError",
]


class PerceptionError(Exception):
    """Base class of all perception errors."""


class InvalidFrameError(PerceptionError, ValueError):
    """A sensor frame has the wrong shape, dtype or a non-finite / non-rigid transform."""


class InvalidAnnotationError(PerceptionError, ValueError):
    """The first-frame annotation is malformed (wrong shape, box outside the image, ...)."""


class EmptyMaskError(PerceptionError):
    """A target mask (annotation or segmentation result) has no pixel."""


class EmptyCloudError(PerceptionError):
    """The masked target has too few valid depth points to build a point cloud."""


class TargetOutOfViewError(PerceptionError):
    """The tracked target left the image (or became too small to track)."""


class NotInitialisedError(PerceptionError, RuntimeError):
    """``step`` was called before ``reset`` gave the first annotation."""
