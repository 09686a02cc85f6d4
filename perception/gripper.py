"""Parallel-jaw gripper geometry (Robotiq 2F-85-like) as boxes, in graspnetAPI's gripper frame.

Gripper frame: x = approach, y = closing direction, z = x cross y; origin = grasp centre
between the fingers. The fingertips reach ``depth`` past the centre along x; the finger
pads span ``x in [depth - finger_length_m, depth]``. This is graspnetAPI's
``ModelFreeCollisionDetector`` layout with the 2F-85's dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GripperGeometry"]


@dataclass(frozen=True)
class GripperGeometry:
    """Dimensions of the gripper, metres."""

    max_width_m: float = 0.085
    """Largest opening between the finger pads."""
    min_width_m: float = 0.005
    """Smallest width reported for a grasp."""
    finger_length_m: float = 0.038
    """Pad length along the approach direction."""
    finger_height_m: float = 0.022
    """Pad width across the closing plane (graspnetAPI's ``height``)."""
    finger_thickness_m: float = 0.01
    """Finger thickness along the closing direction (graspnetAPI's ``finger_width``)."""
    palm_thickness_m: float = 0.01
    """Thickness of the palm plate behind the fingers, along the approach."""
    approach_clearance_m: float = 0.05
    """Length of the free corridor required behind the palm (the approach path)."""

    def finger_boxes(self, width_m: float, depth_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Collision boxes of the gripper in its own frame (for visualisation or a simulator).

        Args:
            width_m: Opening between the pads.
            depth_m: How far the fingertips reach past the grasp centre.

        Returns:
            ``(centre, half_extents)`` pairs for left finger, right finger, palm and
            approach corridor, each Shape: (3,).
        """
        fl, ft, fh = self.finger_length_m, self.finger_thickness_m, self.finger_height_m
        x_pad = depth_m - fl / 2
        half_span = width_m / 2 + ft
        boxes = [
            (np.array([x_pad, -(width_m / 2 + ft / 2), 0.0]), np.array([fl / 2, ft / 2, fh / 2])),
            (np.array([x_pad, width_m / 2 + ft / 2, 0.0]), np.array([fl / 2, ft / 2, fh / 2])),
            (np.array([depth_m - fl - self.palm_thickness_m / 2, 0.0, 0.0]),
             np.array([self.palm_thickness_m / 2, half_span, fh / 2])),
            (np.array([depth_m - fl - self.palm_thickness_m - self.approach_clearance_m / 2, 0.0, 0.0]),
             np.array([self.approach_clearance_m / 2, half_span, fh / 2])),
        ]
        return boxes

    def collision_and_inner(self, local: tuple[np.ndarray, np.ndarray, np.ndarray], width_m: np.ndarray,
                            depth_m: np.ndarray, open_width_m: float | np.ndarray | None = None
                            ) -> tuple[np.ndarray, np.ndarray]:
        """Which points hit the gripper and which lie between the pads.

        Args:
            local: ``(x, y, z)`` of the points in each candidate's gripper frame, each
                Shape: (C, N).
            width_m: Opening of each candidate. Shape: (C,).
            depth_m: Fingertip depth of each candidate. Shape: (C,).
            open_width_m: Opening of the fingers while they approach (a gripper that opens
                fully before each grasp: ``max_width_m``). The fingers then sweep
                ``|y| in [width / 2, open_width / 2 + finger_thickness]`` and the palm and
                corridor span the open fingers. None: the fingers approach at ``width_m``.

        Returns:
            hit: Point inside a finger, the palm or the approach corridor. Shape: (C, N).
            inner: Point in the closing region between the pads. Shape: (C, N).
        """
        x, y, z = local
        w = width_m[:, None] / 2
        w_open = w if open_width_m is None else np.maximum(np.asarray(open_width_m, float).reshape(-1, 1) / 2, w)
        d = depth_m[:, None]
        fl, ft = self.finger_length_m, self.finger_thickness_m
        in_height = np.abs(z) < self.finger_height_m / 2
        in_pad_x = (x > d - fl) & (x < d)
        in_span = np.abs(y) < w_open + ft
        fingers = in_pad_x & (np.abs(y) >= w) & in_span
        behind = (x <= d - fl) & (x > d - fl - self.palm_thickness_m - self.approach_clearance_m) & in_span
        hit = in_height & (fingers | behind)
        inner = in_height & in_pad_x & (np.abs(y) < w)
        return hit, inner
