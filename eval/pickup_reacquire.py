"""Where a lost target is searched in the planner pick-up: a vertical cylinder around its first cloud.

The target stands still until it is grasped, so its place in the world is known from the first
(annotated) frame's target cloud. :class:`TargetAnchor` is that cylinder; its image region and its
point rule feed :meth:`quadwbg_ms.perception.Perception.reacquire_in_region`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TargetAnchor"]


@dataclass(frozen=True)
class TargetAnchor:
    """A vertical cylinder (world frame) around the target."""

    centre: np.ndarray
    """A point on the axis (world, m). Shape: (3,)."""
    radius_m: float
    """Radius (m)."""
    z_lo_m: float
    """Bottom (world z, m): just below the cloud's lowest points (the support's top)."""
    z_hi_m: float
    """Top (world z, m)."""

    @classmethod
    def from_points(cls, points_world: np.ndarray, margin_m: float) -> TargetAnchor | None:
        """The cylinder around a target cloud (median axis, 95th-percentile radius clipped to 3-15 cm,
        2nd-98th percentile heights), grown by ``margin_m``; None for fewer than 3 points.
        Shape: (N, 3)."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        if len(pts) < 3:
            return None
        centre = np.median(pts, axis=0)
        spread = float(np.percentile(np.linalg.norm(pts[:, :2] - centre[:2], axis=1), 95))
        z_lo, z_hi = np.percentile(pts[:, 2], [2, 98])
        return cls(centre, float(np.clip(spread, 0.03, 0.15)) + margin_m, float(z_lo) - 0.01, float(z_hi) + margin_m)

    def image_region(self, K: np.ndarray, cam_from_world: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """The image area the cylinder covers (convex hull of its projected rims; empty when part of it is
        behind the camera). Shape: (H, W) bool."""
        import cv2

        from quadwbg_ms.perception import transform_points

        h, w = shape
        ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
        rim = np.stack(np.broadcast_arrays(self.centre[0] + self.radius_m * np.cos(ang)[:, None],
                                           self.centre[1] + self.radius_m * np.sin(ang)[:, None],
                                           np.array([[self.z_lo_m, self.z_hi_m]])), -1).reshape(-1, 3)
        rim_cam = transform_points(cam_from_world, rim)
        region = np.zeros((h, w), np.uint8)
        if (rim_cam[:, 2] > 0.05).all():
            uv = (K @ (rim_cam / rim_cam[:, 2:3]).T).T[:, :2]
            cv2.fillConvexPoly(region, cv2.convexHull(np.round(np.clip(uv, -w, 2 * w)).astype(np.int32)), 1)
        return region.astype(bool)

    def contains(self, points_world: np.ndarray, above_bottom_m: float = 0.0) -> np.ndarray:
        """Points inside the cylinder, at least ``above_bottom_m`` above its bottom (drops the support).
        Shape: (N, 3) -> (N,) bool."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return ((np.linalg.norm(pts[:, :2] - self.centre[:2], axis=1) <= self.radius_m)
                & (pts[:, 2] >= self.z_lo_m + above_bottom_m) & (pts[:, 2] <= self.z_hi_m))
