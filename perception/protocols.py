"""Interfaces that a learned segmenter (SAM) or tracker (XMem, Cutie) can implement.

All images are in the depth (IR-left) view: ``image_rgb`` is the RGB image registered to
that view (see :mod:`.registration`), ``depth_m`` the stereo depth (0 = invalid), and masks
are boolean (H, W) arrays of the same view.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .annotation import Annotation

__all__ = ["Segmenter", "Tracker"]


@runtime_checkable
class Segmenter(Protocol):
    """Turns the first-frame human annotation into a full target mask (the role of SAM)."""

    def segment(self, image_rgb: np.ndarray, depth_m: np.ndarray, annotation: Annotation) -> np.ndarray:
        """Target mask from an annotation given in the depth view.

        Args:
            image_rgb: Registered colour image, uint8. Shape: (H, W, 3).
            depth_m: Depth, 0 = invalid. Shape: (H, W).
            annotation: Mask, box or click, in the depth view.

        Returns:
            Boolean target mask. Shape: (H, W).

        Raises:
            EmptyMaskError: If no target pixel results.
        """
        ...


@runtime_checkable
class Tracker(Protocol):
    """Propagates the target mask from frame to frame (the role of XMem)."""

    def init(self, image_rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray) -> None:
        """Start tracking ``mask`` (Shape: (H, W)) in the given first frame."""
        ...

    def track(self, image_rgb: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """Target mask in a new frame.

        Returns:
            Boolean mask. Shape: (H, W).

        Raises:
            TargetOutOfViewError: If the target left the image or was lost.
        """
        ...
