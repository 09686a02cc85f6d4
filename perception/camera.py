"""Pinhole-camera helpers in the OpenCV convention (x right, y down, z forward).

All functions are vectorised over pixels / points and free of any simulator import.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "D415_BASELINE_M",
    "d415_intrinsics",
    "pixel_rays",
    "rays_through",
    "backproject_depth",
    "project_points",
    "transform_points",
    "invert_transform",
]

D415_BASELINE_M: float = 0.0545
"""Baseline of the RealSense D415 IR pair (left to right camera), metres."""

_D415_FX_AT_WIDTH = {640: 448.5, 424: 297.2}


def d415_intrinsics(width: int = 640, height: int = 360, fx_px: float | None = None) -> np.ndarray:
    """Intrinsics of the D415 depth (IR) camera at a given resolution.

    Args:
        width: Image width in pixels.
        height: Image height in pixels.
        fx_px: Focal length in pixels; defaults to the D415 value for 640 or 424 px wide
            images, otherwise scaled from 640 px.

    Returns:
        K: Camera matrix with square pixels and the principal point at the image centre.
        Shape: (3, 3).
    """
    if fx_px is None:
        fx_px = _D415_FX_AT_WIDTH.get(width, 448.5 * width / 640.0)
    return np.array(
        [[fx_px, 0.0, (width - 1) / 2.0], [0.0, fx_px, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


def pixel_rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Rays through every pixel centre, scaled so that their z component is 1.

    Args:
        K: Camera matrix. Shape: (3, 3).
        height: Image height in pixels.
        width: Image width in pixels.

    Returns:
        rays: ``(x, y, 1)`` in the camera frame. Shape: (H, W, 3).
    """
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def rays_through(u: np.ndarray, v: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Rays through pixel coordinates (sub-pixel allowed), scaled so that their z component is 1.

    Shape: (N,), (N,), (3, 3) -> (N, 3)
    """
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)


def backproject_depth(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Back-project a z-depth image to 3D points in the camera frame.

    Args:
        depth_m: Z-depth in metres, 0 (or non-finite) = invalid. Shape: (H, W).
        K: Camera matrix. Shape: (3, 3).
        mask: Optional boolean selection of pixels. Shape: (H, W).

    Returns:
        points: Valid (and selected) points, row-major pixel order. Shape: (N, 3).
    """
    valid = np.isfinite(depth_m) & (depth_m > 0)
    if mask is not None:
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    z = depth_m[v, u].astype(np.float64)
    return rays_through(u, v, K) * z[:, None]


def project_points(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points to pixel coordinates.

    Args:
        points: Points in the camera frame. Shape: (..., 3).
        K: Camera matrix. Shape: (3, 3).

    Returns:
        uv: Pixel coordinates ``(u, v)``; undefined where ``z <= 0``. Shape: (..., 2).
        z_m: Depth of each point in metres. Shape: (...).
    """
    z = points[..., 2]
    safe_z = np.where(z > 1e-9, z, 1.0)
    u = K[0, 0] * points[..., 0] / safe_z + K[0, 2]
    v = K[1, 1] * points[..., 1] / safe_z + K[1, 2]
    return np.stack([u, v], axis=-1), z


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a rigid 4x4 transform to points.

    Args:
        T: Homogeneous transform ``T_dst_from_src``. Shape: (4, 4).
        points: Points in the source frame. Shape: (..., 3).

    Returns:
        Points in the destination frame. Shape: (..., 3).
    """
    return points @ T[:3, :3].T + T[:3, 3]


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Invert a rigid transform without a general matrix inverse.

    Args:
        T: Homogeneous rigid transform. Shape: (4, 4).

    Returns:
        The inverse transform. Shape: (4, 4).
    """
    R = T[:3, :3]
    out = np.eye(4, dtype=np.float64)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out
