"""Register RGB images / masks into the depth (IR-left) view using depth.

For every IR-left pixel the 3D point (from depth) is projected into the RGB camera; the
resulting lookup maps warp colour images (bilinear) and masks (nearest) into the depth
view. Depth holes are filled for this purpose only (far-side dilation, then the median),
which is accurate enough at the D415's 17.5 mm IR-RGB offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import pixel_rays, project_points

__all__ = ["RegistrationMaps", "registration_maps", "fill_depth_holes"]


def fill_depth_holes(depth_m: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Fill invalid depth with the farthest valid neighbour, then with the median depth.

    Holes of active stereo sit mostly in the occlusion shadow of foreground objects, whose
    true depth is the background's, hence the far-side (max) fill.

    Args:
        depth_m: Depth with 0 = invalid. Shape: (H, W).
        iterations: Number of 5x5 max-filter passes.

    Returns:
        Depth with no zero (unless the input had no valid pixel). Shape: (H, W).
    """
    out = depth_m.astype(np.float32).copy()
    kernel = np.ones((5, 5), np.uint8)
    for _ in range(iterations):
        holes = out <= 0
        if not holes.any():
            return out
        out[holes] = cv2.dilate(out, kernel)[holes]
    holes = out <= 0
    if holes.any() and (~holes).any():
        out[holes] = np.median(out[~holes])
    return out


@dataclass
class RegistrationMaps:
    """RGB pixel coordinates of every depth-view pixel."""

    map_x: np.ndarray
    """RGB column of each IR-left pixel, float32. Shape: (H, W)."""
    map_y: np.ndarray
    """RGB row of each IR-left pixel, float32. Shape: (H, W)."""

    def warp_image(self, image_rgb_view: np.ndarray) -> np.ndarray:
        """Colour (or grey) image from the RGB view resampled into the depth view (bilinear)."""
        return cv2.remap(image_rgb_view, self.map_x, self.map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)

    def warp_mask(self, mask_rgb_view: np.ndarray) -> np.ndarray:
        """Boolean mask from the RGB view resampled into the depth view (nearest)."""
        out = cv2.remap(mask_rgb_view.astype(np.uint8), self.map_x, self.map_y, cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out > 0

    def rgb_point_to_depth_view(self, u_rgb: float, v_rgb: float) -> tuple[int, int]:
        """Depth-view pixel ``(u, v)`` whose RGB projection is closest to an RGB pixel."""
        d2 = (self.map_x - u_rgb) ** 2 + (self.map_y - v_rgb) ** 2
        v, u = np.unravel_index(int(np.argmin(d2)), d2.shape)
        return int(u), int(v)


def registration_maps(depth_m: np.ndarray, K_depth: np.ndarray, K_rgb: np.ndarray,
                      T_rgb_from_depth: np.ndarray, fill_holes: bool = True) -> RegistrationMaps:
    """Lookup maps from the depth view into the RGB image.

    Args:
        depth_m: Depth of the depth (IR-left) view, 0 = invalid. Shape: (H, W).
        K_depth: Intrinsics of the depth view. Shape: (3, 3).
        K_rgb: Intrinsics of the RGB camera. Shape: (3, 3).
        T_rgb_from_depth: Extrinsic, depth-frame points to RGB-frame points. Shape: (4, 4).
        fill_holes: Fill depth holes (see :func:`fill_depth_holes`) before projecting.

    Returns:
        The maps.
    """
    h, w = depth_m.shape
    z = fill_depth_holes(depth_m) if fill_holes else depth_m.astype(np.float32)
    if not np.any(z > 0):
        z = np.ones_like(z)  # no depth at all: assume 1 m, the warp is then a pure shift
    pts = pixel_rays(K_depth, h, w) * z[..., None]
    pts_rgb = pts @ T_rgb_from_depth[:3, :3].T + T_rgb_from_depth[:3, 3]
    uv, _ = project_points(pts_rgb, K_rgb)
    return RegistrationMaps(uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32))
