"""Point-cloud helpers: masked cloud from depth, voxel down-sampling, PCA normals, bounding rectangle.

All vectorised numpy / scipy (cKDTree); no Open3D needed at run time.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .camera import backproject_depth
from .errors import EmptyCloudError
from .face_planes import FacePlaneConfig, fill_from_face_planes

__all__ = ["masked_cloud", "complete_depth_in_mask", "drop_detached", "attached_to_main_body", "drop_detached_depth",
           "voxel_downsample", "estimate_normals",
           "crop_ball", "min_area_rectangle_axes"]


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


def _window_median(values: np.ndarray, window: int, at: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Lower median and count of the finite values in each ``window`` x ``window`` neighbourhood.

    Args:
        values: NaN = no value. Shape: (H, W).
        at: Only these pixels (the others get NaN and 0). Shape: (H, W), bool.

    Returns:
        median (NaN where a neighbourhood has no finite value), count. Each Shape: (H, W).
    """
    r = window // 2
    padded = np.pad(values, r, constant_values=np.nan)
    stack = np.lib.stride_tricks.sliding_window_view(padded, (window, window))
    median = np.full(values.shape, np.nan, np.float32)
    count = np.zeros(values.shape, np.int64)
    rows, cols = np.nonzero(np.ones(values.shape, bool) if at is None else at)
    if len(rows) == 0:
        return median, count
    win = stack[rows, cols].reshape(len(rows), -1)
    finite = np.isfinite(win)
    n = finite.sum(axis=1)
    ranked = np.sort(np.where(finite, win, np.inf), axis=1)
    med = np.take_along_axis(ranked, np.maximum((n - 1) // 2, 0)[:, None], axis=1)[:, 0]
    median[rows, cols] = np.where(n > 0, med, np.nan)
    count[rows, cols] = n
    return median, count


def _window_plane(values: np.ndarray, window: int, at: np.ndarray, clamp_m: float = 0.01) -> np.ndarray:
    """Least-squares plane ``z = a + b du + c dv`` through the finite values of each ``window`` x
    ``window`` neighbourhood, evaluated at its centre (``a``); NaN where a neighbourhood has fewer
    than 3 finite values or they are collinear. Unlike the median it is unbiased on a slope whose
    neighbourhood is one-sided (the rim of a curved target, a hole's border). The result is kept
    within ``clamp_m`` of the neighbourhood's values.

    Shape: (H, W), (H, W) bool -> (H, W)
    """
    r = window // 2
    out = np.full(values.shape, np.nan, np.float32)
    rows, cols = np.nonzero(at)
    if len(rows) == 0:
        return out
    padded = np.pad(values, r, constant_values=np.nan)
    win = np.lib.stride_tricks.sliding_window_view(padded, (window, window))[rows, cols].reshape(len(rows), -1)
    finite = np.isfinite(win)
    w = finite.astype(np.float32)
    z = np.where(finite, win, 0.0).astype(np.float32)
    dv, du = (g.ravel().astype(np.float32) for g in np.mgrid[-r:r + 1, -r:r + 1])
    # moments of the weights (one matrix product each): normal equations of the 3-parameter fit
    m = w @ np.stack([np.ones_like(du), du, dv, du * du, du * dv, dv * dv], axis=1)  # (N, 6)
    rhs = (w * z) @ np.stack([np.ones_like(du), du, dv], axis=1)  # (N, 3)
    m = m.astype(np.float64)
    rhs = rhs.astype(np.float64)
    s0, su, sv, suu, suv, svv = m.T
    # Cramer's rule for the intercept of [[s0, su, sv], [su, suu, suv], [sv, suv, svv]] x = rhs
    c0, c1, c2 = suu * svv - suv * suv, su * svv - suv * sv, su * suv - suu * sv
    det = s0 * c0 - su * c1 + sv * c2
    good = (s0 >= 3) & (np.abs(det) > 1e-6)
    num = rhs[:, 0] * c0 - su * (rhs[:, 1] * svv - suv * rhs[:, 2]) + sv * (rhs[:, 1] * suv - suu * rhs[:, 2])
    a = np.where(good, num / np.where(good, det, 1.0), np.nan)
    lo = np.where(finite, win, np.inf).min(axis=1) - clamp_m
    hi = np.where(finite, win, -np.inf).max(axis=1) + clamp_m
    a = np.clip(a, lo, hi)
    out[rows, cols] = a
    return out


def complete_depth_in_mask(depth_m: np.ndarray, mask: np.ndarray, window: int = 5, outlier_m: float = 0.012,
                           fill_passes: int = 4, min_support: int = 6, smooth: bool = True,
                           fit: str = "median", faces: FacePlaneConfig | None = None,
                           K: np.ndarray | None = None, up: np.ndarray | None = None) -> np.ndarray:
    """Clean and complete stereo depth inside a target mask (the mask's own pixels only).

    Stereo leaves holes on the target (occlusion bands, weak texture, the flying-pixel and
    RGB-edge bands at its silhouette) and wrong values at its edges; a grasp detector then
    sees a target cut short on one side and centres its grasp off the middle. The mask comes
    from RGB and keeps the true silhouette. Per pixel of the mask, over the masked valid
    pixels of its ``window`` neighbourhood: a value further than ``outlier_m`` from the local
    median is dropped; with ``smooth`` every kept value becomes that median (a masked median
    filter: stereo noise of a few mm turns point normals by tens of degrees at 5 mm voxels);
    then ``fill_passes`` passes give each masked pixel without depth the median of the
    neighbourhood when at least ``min_support`` masked pixels there have depth (each pass
    grows the filled area by ``window // 2`` pixels, so holes are filled from their rim,
    never across the silhouette). Pixels outside the mask are returned unchanged. With
    ``fit="plane"`` the smoothed and the filled values are the neighbourhood's least-squares
    plane at the pixel instead of its median (see :func:`_window_plane`): at the rim of a
    curved target the neighbourhood lies on the target's inner side, and its median pulls the
    rim towards the camera (a flat lip whose normals face the camera). With ``faces``, the
    holes next to a planar face of the target (a box's top) then get that face's plane, fitted
    over the whole face (:func:`~quadwbg_ms.perception.face_planes.fill_from_face_planes`).

    Args:
        depth_m: Depth, 0 = invalid. Shape: (H, W).
        mask: Target mask in the depth view. Shape: (H, W).
        faces: Fill from the target's planar faces (None: the local fill only).
        K: Intrinsics, with ``up``: only (near-)horizontal faces fill. Shape: (3, 3).
        up: Against gravity, camera frame. Shape: (3,).

    Returns:
        Depth, 0 = invalid, float32. Shape: (H, W).
    """
    out = np.asarray(depth_m, dtype=np.float32).copy()
    m = np.asarray(mask, bool)
    if not m.any():
        return out
    vs, us = np.nonzero(m)
    pad = window // 2 + 1
    v0, v1 = max(int(vs.min()) - pad, 0), min(int(vs.max()) + pad + 1, m.shape[0])
    u0, u1 = max(int(us.min()) - pad, 0), min(int(us.max()) + pad + 1, m.shape[1])
    crop_m = m[v0:v1, u0:u1]
    d = out[v0:v1, u0:u1]
    values = np.where(crop_m & (d > 0), d, np.nan).astype(np.float32)
    median, count = _window_median(values, window, np.isfinite(values))
    keep = np.isfinite(values) & (np.abs(values - median) <= outlier_m) & (count >= min_support // 2)
    if fit not in ("median", "plane"):
        raise ValueError(f"fit must be 'median' or 'plane', got {fit!r}")
    kept = np.where(keep, values, np.nan)
    if smooth and fit == "plane":
        plane = _window_plane(kept, window, keep)
        values = np.where(keep, np.where(np.isfinite(plane), plane, median), np.nan)
    else:
        values = np.where(keep, median if smooth else values, np.nan)
    kept_values = values
    for _ in range(fill_passes):
        todo = crop_m & np.isnan(values)
        if not todo.any():
            break
        median, count = _window_median(values, window, todo)
        fill = todo & (count >= min_support)
        if not fill.any():
            break
        if fit == "plane":
            plane = _window_plane(values, window, fill)
            median = np.where(np.isfinite(plane), plane, median)
        values = np.where(fill, median, values)
    if faces is not None:
        K_crop = None
        if K is not None:
            K_crop = np.array(K, dtype=np.float64)
            K_crop[0, 2] -= u0
            K_crop[1, 2] -= v0
        values = fill_from_face_planes(kept_values, values, crop_m, faces, K_crop, up)
    out[v0:v1, u0:u1] = np.where(crop_m, np.nan_to_num(values, nan=0.0), d)
    return out


def drop_detached(points: np.ndarray, voxel_m: float = 0.005, gap_voxels: int = 1, keep_ratio: float = 0.25,
                  max_cells: int = 4_000_000) -> np.ndarray:
    """Remove the parts of a cloud detached from its main body (stereo blobs under the mask).

    The points are binned into ``voxel_m`` voxels; occupied voxels, dilated by ``gap_voxels``
    (gaps up to about ``(2 * gap_voxels + 1) * voxel_m`` are bridged), are split into
    26-connected components; components with fewer than ``keep_ratio`` times the points of
    the largest one are dropped (e.g. a patch of the support or of a mismatched depth that the
    mask covers, centimetres off the target's surface).

    Shape: (N, 3) -> (M, 3); the input unchanged when it is empty or spans too many voxels.
    """
    return points[attached_to_main_body(points, voxel_m, gap_voxels, keep_ratio, max_cells)]


def attached_to_main_body(points: np.ndarray, voxel_m: float = 0.005, gap_voxels: int = 1,
                          keep_ratio: float = 0.25, max_cells: int = 4_000_000) -> np.ndarray:
    """Which points :func:`drop_detached` keeps. Shape: (N, 3) -> (N,) bool"""
    from scipy import ndimage

    keep = np.ones(points.shape[0], bool)
    if points.shape[0] == 0:
        return keep
    cells = np.floor(points / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0) - gap_voxels
    shape = cells.max(axis=0) + gap_voxels + 1
    if int(np.prod(shape)) > max_cells:
        return keep
    grid = np.zeros(shape, bool)
    grid[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    if gap_voxels > 0:
        grid = ndimage.binary_dilation(grid, np.ones((3, 3, 3), bool), iterations=gap_voxels)
    labels, n = ndimage.label(grid, np.ones((3, 3, 3), bool))
    if n <= 1:
        return keep
    lab = labels[cells[:, 0], cells[:, 1], cells[:, 2]]
    sizes = np.bincount(lab, minlength=n + 1)
    sizes[0] = 0
    return sizes[lab] >= keep_ratio * sizes.max()


def drop_detached_depth(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray, **kwargs) -> np.ndarray:
    """The depth with the mask's pixels whose points are detached from the target's main body
    (:func:`drop_detached`) set to 0, e.g. a weakly textured patch of the target that SGBM
    matched to the support behind it; other pixels unchanged. Before
    :func:`complete_depth_in_mask`, so that its fill grows from the target's own depth only.

    Shape: (H, W), (3, 3), (H, W) -> (H, W)
    """
    m = np.asarray(mask, bool) & np.isfinite(depth_m) & (depth_m > 0)
    keep = attached_to_main_body(backproject_depth(depth_m, K, m), **kwargs)
    if keep.all():
        return depth_m
    out = np.array(depth_m, copy=True)
    vs, us = np.nonzero(m)
    out[vs[~keep], us[~keep]] = 0.0
    return out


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
