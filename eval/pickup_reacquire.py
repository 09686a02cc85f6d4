"""Where a lost target is searched in the planner pick-up: a vertical prism around a tracked cloud.

The target stands still until it is grasped, so its place in the world is known from a tracked
frame's target cloud. :class:`TargetAnchor` is a vertical cylinder around that cloud, stretched along
the camera's line of sight by the stereo's depth uncertainty at the cloud's range (a far cloud can sit
several centimetres before or behind the target); its image region and its point rule feed
:meth:`quadwbg_ms.perception.Perception.reacquire_in_region`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["TargetAnchor"]


def _line_of_sight(centre: np.ndarray, camera_world: np.ndarray,
                   depth_sigma_per_m2: float) -> tuple[np.ndarray, float, float]:
    """The horizontal direction from the camera to ``centre`` (unit, or 0 when straight below or above),
    the half-length of the depth uncertainty along it (``depth_sigma_per_m2 · range²``, projected onto
    the horizontal) and the range (m). Shape: (3,), (3,) -> (2,), float, float."""
    sight = centre - np.asarray(camera_world, dtype=np.float64).reshape(3)
    range_m = float(np.linalg.norm(sight))
    flat = float(np.linalg.norm(sight[:2]))
    if flat <= 1e-6:
        return np.zeros(2), 0.0, range_m
    return sight[:2] / flat, float(depth_sigma_per_m2 * range_m * flat), range_m


@dataclass(frozen=True)
class TargetAnchor:
    """A vertical prism (world frame) around the target: in plan, the points within ``radius_m`` of the
    segment ``centre ± along_m · along``; in height, ``z_lo_m`` to ``z_hi_m``. With ``along_m`` 0 it is a
    cylinder."""

    centre: np.ndarray
    """A point on the axis (world, m). Shape: (3,)."""
    radius_m: float
    """Radius (m)."""
    z_lo_m: float
    """Bottom (world z, m): just below the cloud's lowest points (the support's top)."""
    z_hi_m: float
    """Top (world z, m)."""
    along: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """Horizontal direction of the camera's line of sight to the cloud (world x, y; unit or 0). Shape: (2,)."""
    along_m: float = 0.0
    """Half-length of the segment along ``along`` (m): the depth uncertainty of the cloud."""
    range_m: float = float("inf")
    """Distance from the camera to the cloud's median (m) (a nearer cloud gives a tighter prism)."""

    @classmethod
    def from_points(cls, points_world: np.ndarray, margin_m: float, camera_world: np.ndarray | None = None,
                    depth_sigma_per_m2: float = 0.0) -> TargetAnchor | None:
        """The prism around a target cloud (median axis, 95th-percentile radius clipped to 3-15 cm,
        2nd-98th percentile heights), grown by ``margin_m``; None for fewer than 3 points.

        Args:
            points_world: the cloud (world). Shape: (N, 3).
            margin_m: margin around it (m).
            camera_world: where the camera that saw it was (world); None: a cylinder. Shape: (3,).
            depth_sigma_per_m2: the stereo's depth uncertainty per squared metre of range (m/m²;
                disparity error / (focal length · baseline)): the segment's half-length is that times
                the cloud's range squared.
        """
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        if len(pts) < 3:
            return None
        centre = np.median(pts, axis=0)
        spread = float(np.percentile(np.linalg.norm(pts[:, :2] - centre[:2], axis=1), 95))
        z_lo, z_hi = np.percentile(pts[:, 2], [2, 98])
        along, along_m, range_m = (np.zeros(2), 0.0, float("inf")) if camera_world is None else \
            _line_of_sight(centre, camera_world, depth_sigma_per_m2)
        return cls(centre, float(np.clip(spread, 0.03, 0.15)) + margin_m, float(z_lo) - 0.01, float(z_hi) + margin_m,
                   along, along_m, range_m)

    @classmethod
    def around_point(cls, point_world: np.ndarray, margin_m: float, camera_world: np.ndarray,
                     depth_sigma_per_m2: float = 0.0) -> TargetAnchor:
        """The prism for a target seen without a cloud (a far mask without depth on it), around one point
        on its mask's ray (:func:`~quadwbg_ms.eval.pickup_planner_trial.mask_ray_point`): 3 cm plus
        ``margin_m`` around it in plan, stretched along the line of sight as in :meth:`from_points`; from
        2 cm below the point (the support's top lies lower for any object wider than 4 cm) to 30 cm above.
        Its ``range_m`` is infinite: any cloud replaces it. Shape: (3,), (3,)."""
        point = np.asarray(point_world, dtype=np.float64).reshape(3)
        along, along_m, _ = _line_of_sight(point, camera_world, depth_sigma_per_m2)
        return cls(point, 0.03 + margin_m, float(point[2]) - 0.02, float(point[2]) + 0.3, along, along_m)

    def _ends(self) -> np.ndarray:
        """The segment's two ends (world x, y). Shape: (2, 2)."""
        step = self.along_m * np.asarray(self.along, dtype=np.float64)
        return np.stack([self.centre[:2] - step, self.centre[:2] + step])

    def _plan_distance(self, xy: np.ndarray) -> np.ndarray:
        """Horizontal distance of points to the segment. Shape: (N, 2) -> (N,)."""
        a, b = self._ends()
        ab = b - a
        t = np.clip((xy - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        return np.linalg.norm(xy - (a + t[:, None] * ab), axis=1)

    def image_region(self, K: np.ndarray, cam_from_world: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """The image area the prism covers (convex hull of its projected rims; empty when part of it is
        behind the camera). Shape: (H, W) bool."""
        import cv2

        from quadwbg_ms.perception import transform_points

        h, w = shape
        ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
        ends = self._ends()
        rim = np.stack(np.broadcast_arrays(
            (ends[:, 0][None, :] + self.radius_m * np.cos(ang)[:, None])[:, :, None],
            (ends[:, 1][None, :] + self.radius_m * np.sin(ang)[:, None])[:, :, None],
            np.array([[[self.z_lo_m, self.z_hi_m]]])), -1).reshape(-1, 3)
        rim_cam = transform_points(cam_from_world, rim)
        region = np.zeros((h, w), np.uint8)
        if (rim_cam[:, 2] > 0.05).all():
            uv = (K @ (rim_cam / rim_cam[:, 2:3]).T).T[:, :2]
            cv2.fillConvexPoly(region, cv2.convexHull(np.round(np.clip(uv, -w, 2 * w)).astype(np.int32)), 1)
        return region.astype(bool)

    def contains(self, points_world: np.ndarray, above_bottom_m: float = 0.0) -> np.ndarray:
        """Points inside the prism, at least ``above_bottom_m`` above its bottom (drops the support).
        Shape: (N, 3) -> (N,) bool."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return ((self._plan_distance(pts[:, :2]) <= self.radius_m)
                & (pts[:, 2] >= self.z_lo_m + above_bottom_m) & (pts[:, 2] <= self.z_hi_m))
