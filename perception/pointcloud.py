"""Point-cloud helpers: masked cloud from depth, voxel down-sampling, PCA normals, bounding rectangle.

All vectorised numpy / scipy (cKDTree); no Open3D needed at run time.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .camera import backproject_depth
from .errors import EmptyCloudError

__all__ = ["masked_cloud", "voxel_downsample", "estimate_normals", "crop_ball", "min_area_rectangle_axes"]


def masked_cloud(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray, min_points: int = 30,
                 erode_px: int = 0) -> np.ndarray:
    """3D points of the valid-depth pixels under a mask, camera frame.

    Args:
        depth_m: Depth, 0 = invalid. Shape: (H, W).
        K: Intrinsics. Shape: (3, 3).
        mask: Target mask. Shape: (H, W).
        min_points: Fewer valid points than this raise :class:`EmptyCloudError`.
        erode_px: Erode the mask by this many pixels first (drops boundary pixels, which
            carry most of the stereo and segmentation errors).

    Returns:
        points: Shape: (N, 3).

    Raises:
        EmptyCloudError: If fewer than ``min_points`` masked pixels have depth.
    """
    m = mask.astype(bool)
    if erode_px > 0:
        eroded = cv2.erode(m.astype(np.uint8), np.ones((2 * erode_px + 1,) * 2, np.uint8)) > 0
        if np.count_nonzero(eroded & (depth_m > 0)) >= min_points:
            m = eroded
    pts = backproject_depth(depth_m, K, m)
    if pts.shape[0] < min_points:
        raise EmptyCloudError(
            f"only {pts.shape[0]} of {int(m.sum())} masked pixels have valid depth (need {min_points}); "
            "the target may be transparent, specular or too close"
        )
    return pts


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Average the points falling in each voxel.

    Args:
        points: Shape: (N, 3).
        voxel_m: Voxel edge length, metres.

    Returns:
        One point per occupied voxel, in first-occurrence order. Shape: (M, 3).
    """
    if points.shape[0] == 0 or voxel_m <= 0:
        return points.copy()
    cells = np.floor(points / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]  # one int64 key per voxel
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    counts = np.bincount(inverse)
    out = np.stack([np.bincount(inverse, weights=points[:, i]) for i in range(3)], axis=1) / counts[:, None]
    return out[np.argsort(first)]


def estimate_normals(points: np.ndarray, k: int = 12, viewpoint: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals by PCA of the k nearest neighbours, oriented towards a viewpoint.

    Args:
        points: Shape: (N, 3).
        k: Neighbours per point (including itself).
        viewpoint: Normals are flipped to face this point (the camera). Shape: (3,).
            Defaults to the origin.

    Returns:
        normals: Shape: (N, 3).
        curvature: Surface variation ``l0 / (l0 + l1 + l2)`` in [0, 1/3]. Shape: (N,).
    """
    n = points.shape[0]
    if n < 3:
        raise EmptyCloudError(f"need at least 3 points for normals, got {n}")
    k = min(k, n)
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx]  # (N, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / k
    evals, evecs = np.linalg.eigh(cov)
    normals = evecs[:, :, 0]
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, float)
    flip = np.einsum("ij,ij->i", normals, vp - points) < 0
    normals[flip] *= -1.0
    curvature = evals[:, 0] / np.maximum(evals.sum(axis=1), 1e-12)
    return normals, curvature


def crop_ball(points: np.ndarray, centre: np.ndarray, radius_m: float) -> np.ndarray:
    """Points within ``radius_m`` of ``centre``. Shape: (M, 3)."""
    d2 = np.sum((points - centre) ** 2, axis=1)
    return points[d2 <= radius_m * radius_m]


def min_area_rectangle_axes(points: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Edge directions of the smallest rectangle around the points seen along ``axis``.

    The points are projected onto the plane normal to ``axis``; of the rectangles aligned
    with an edge of the projection's convex hull, the one of least area is taken (rotating
    calipers, all edges at once). For a box seen along any axis its edges are the box's face
    normals projected into that plane.

    Shape: (N, 3), (3,) -> (2, 3); rows are unit vectors normal to ``axis``.
    """
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    uv = np.stack([points @ u, points @ w], axis=1)
    try:
        hull = uv[ConvexHull(uv).vertices]
    except QhullError:  # degenerate (collinear) projection
        return np.stack([u, w])
    edges = np.roll(hull, -1, axis=0) - hull
    edges /= np.maximum(np.linalg.norm(edges, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    along, across = edges @ hull.T, normal @ hull.T  # (E, H)
    area = np.ptp(along, axis=1) * np.ptp(across, axis=1)
    e = edges[int(np.argmin(area))]
    first = e[0] * u + e[1] * w
    return np.stack([first, np.cross(axis, first)])
