"""Planar faces of a target in its depth image, and hole filling from them.

Stereo loses the far band of a box's top face (the last rows before the floor far behind have no
match, the rows next to them are flattened); a fill that grows from the rim with a small local
fit (:func:`~quadwbg_ms.perception.pointcloud.complete_depth_in_mask`) continues whatever slope
those few rows have, 10-20 mm off at the face's far edge. Here the dominant planes of the mask's
valid depth are found (sequential RANSAC, then least squares on the inliers, each plane over the
whole face) and the holes next to a face's pixels get that plane's depth. With gravity known only
a level face at the target's top fills, and only on its far side (``FacePlaneConfig``): stereo
depth of a small ball or of a drill's body also holds near-planar patches.

A plane in the camera frame is affine in inverse depth over the image, ``1 / z = a + b u + c v``
(pinhole camera), so the fit needs no intrinsics (its normal does). Vectorised numpy / scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .camera import rays_through

__all__ = ["FacePlaneConfig", "fit_face_planes", "face_normal", "fill_from_face_planes", "far_top_edge_points",
           "TopEdgeConfig"]


@dataclass(frozen=True)
class FacePlaneConfig:
    """Parameters of :func:`fit_face_planes` and :func:`fill_from_face_planes`."""

    inlier_m: float = 0.003
    """A pixel lies on a plane when its depth is within this of the plane's (RANSAC and refit)."""
    member_m: float = 0.008
    """A valid pixel counts as a face's pixel (for the hole labelling) within this of its plane."""
    min_share: float = 0.2
    """A plane is a face only with at least this share of the mask's valid pixels as inliers
    (curved targets: a tangent plane holds a thin strip only)."""
    min_pixels: int = 60
    """... and at least this many inliers."""
    max_bend_m: float = 0.0018
    """... and only if a quadric fitted to its inliers departs from the plane by at most this
    (95th percentile over the inliers): a plane through a ball's cap holds a disk of it within
    ``inlier_m``, bowl-shaped (2.7-3 mm here), a box face with stereo ripple < 1.1 mm."""
    max_faces: int = 3
    """At most this many faces (a box shows up to three)."""
    iterations: int = 120
    """RANSAC samples per face."""
    max_fill_px: float = 12.0
    """Holes further than this (pixels) from their face's pixels are left as they are."""
    slack_px: float = 4.0
    """A hole is filled from a face only if the face's pixels are at most this much further away
    than the nearest valid pixel of any kind (e.g. a few flattened rows in between)."""
    max_tilt_deg: float = 15.0
    """With gravity known, only faces whose normal is within this of ``up`` fill holes (the top
    face of a target on a support: its far band is the one stereo loses; a ball's or a drill's
    stereo depth also has near-planar patches, facing the camera or vertical)."""
    top_margin_m: float = 0.008
    """... and whose pixels lie at most this below the target's top (98th percentile height of its
    valid pixels): a top face, not a drill's base plate or a bowl's floor with more above them."""
    max_step_m: float = 0.03
    """A hole is filled only where its face's plane lies within this of the plane's depth at the
    nearest face pixel (a plane seen at a grazing angle recedes fast)."""
    far_only: bool = True
    """Fill only the holes that lie, seen from their nearest face pixel, within ``far_cone_deg``
    of the image direction in which the face's plane recedes from the camera: the far band
    behind a top face, not the side faces in front of it or beside it (continuing the top plane
    there puts points outside a box, or above a lying cylinder's flanks)."""
    far_cone_deg: float = 60.0
    """Half-angle of that cone."""
    seed: int = 0
    """RANSAC random seed (the result is deterministic)."""


@dataclass(frozen=True)
class TopEdgeConfig:
    """Parameters of :func:`far_top_edge_points`."""

    top_quantile: float = 0.1
    """The top's height is the one this share of the target's points exceed (stereo leaves a
    lip of points along the camera rays above a box's near edge)..."""
    top_band_m: float = 0.01
    """... and the plane's height the median of the points within this of it."""
    flat_band_m: float = 0.006
    """A point within this of the plane lies on the flat top..."""
    min_top_share: float = 0.3
    """... at least this share of the cloud must..."""
    min_top_ratio: float = 2.0
    """... and this many times as many as in the band as wide under it: a box's top is a spike
    in the cloud's heights over its side faces, a ball (whose area is the same for every band
    of height) or a lying drill's body has none."""
    far_cone_deg: float = 60.0
    """Half-angle, in the image, about the direction in which the plane recedes."""
    inset_px: float = 1.0
    """The rays pass this far inside the outline pixels' centres, along the outline's normal (a
    tracked or annotated mask runs up to a pixel wide of the edge: a box looked 2-3 mm wider,
    too wide for the opening with the detector's margins)."""


def _solve(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """Least-squares ``w = a + b u + c v``; None if degenerate. Shape: (N,) x3 -> (3,)"""
    A = np.stack([np.ones_like(u), u, v], axis=1)
    coef, _, rank, _ = np.linalg.lstsq(A, w, rcond=None)
    return coef if rank == 3 else None


def _plane_depth(coef: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Depth of the plane ``1 / z = a + b u + c v`` at pixels; NaN behind the camera."""
    w = coef[0] + coef[1] * u + coef[2] * v
    return np.where(w > 1e-6, 1.0 / np.maximum(w, 1e-6), np.nan)


def _bend(u: np.ndarray, v: np.ndarray, z: np.ndarray, coef: np.ndarray) -> float:
    """95th percentile of the depth gap between a quadric ``1 / z = q(u, v)`` fitted to the
    pixels and the plane. Shape: (N,) x3, (3,) -> float"""
    uc, vc = u - u.mean(), v - v.mean()
    A = np.stack([np.ones_like(uc), uc, vc, uc * uc, uc * vc, vc * vc], axis=1)
    q, _, rank, _ = np.linalg.lstsq(A, 1.0 / z, rcond=None)
    if rank < 6:
        return 0.0
    gap = np.abs(1.0 / np.maximum(A @ q, 1e-6) - _plane_depth(coef, u, v))
    return float(np.nanpercentile(gap, 95))


def fit_face_planes(u: np.ndarray, v: np.ndarray, z: np.ndarray, config: FacePlaneConfig | None = None
                    ) -> list[np.ndarray]:
    """Dominant planes of valid depth pixels, largest first (sequential RANSAC + least squares).

    Args:
        u, v: Pixel coordinates. Shape: (N,) each.
        z: Depth, metres, all valid. Shape: (N,).

    Returns:
        Per face the coefficients ``(a, b, c)`` of ``1 / z = a + b u + c v``. Shape: (3,) each.
    """
    c = config or FacePlaneConfig()
    rng = np.random.default_rng(c.seed)
    u, v, z = (np.asarray(x, np.float64) for x in (u, v, z))
    need = max(c.min_pixels, int(np.ceil(c.min_share * len(z))))
    left = np.arange(len(z))
    faces: list[np.ndarray] = []
    while len(faces) < c.max_faces and len(left) >= need:
        uu, vv, zz = u[left], v[left], z[left]
        ww = 1.0 / zz
        picks = rng.integers(0, len(left), (c.iterations, 3))
        A = np.stack([np.ones(picks.shape), uu[picks], vv[picks]], axis=2)  # (I, 3, 3): a sample per row
        good = np.abs(np.linalg.det(A)) >= 1e-3
        if not good.any():
            break
        coefs = np.linalg.solve(A[good], ww[picks[good]][..., None])[..., 0]  # (I, 3)
        counts = np.count_nonzero(np.abs(_plane_depth(coefs.T[:, :, None], uu, vv) - zz) < c.inlier_m, axis=1)
        if counts.max() < need:
            break
        best = coefs[int(np.argmax(counts))]
        for _ in range(2):  # refit on the inliers
            inl = np.abs(_plane_depth(best, uu, vv) - zz) < c.inlier_m
            if inl.sum() < need:
                break
            coef = _solve(uu[inl], vv[inl], ww[inl])
            if coef is None:
                break
            best = coef
        inl = np.abs(_plane_depth(best, uu, vv) - zz) < c.inlier_m
        if inl.sum() < need or _bend(uu[inl], vv[inl], zz[inl], best) > c.max_bend_m:
            break
        faces.append(best)
        left = left[~inl]
    return faces


def face_normal(coef: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit normal, camera frame, of the plane ``1 / z = a + b u + c v`` (from ``1 = (a + b cx +
    c cy) Z + b fx X + c fy Y``). Shape: (3,), (3, 3) -> (3,)"""
    a, b, c = coef
    n = np.array([b * K[0, 0], c * K[1, 1], a + b * K[0, 2] + c * K[1, 2]])
    return n / np.linalg.norm(n)


def fill_from_face_planes(kept: np.ndarray, filled: np.ndarray, mask: np.ndarray,
                          config: FacePlaneConfig | None = None, K: np.ndarray | None = None,
                          up: np.ndarray | None = None) -> np.ndarray:
    """Replace the hole values of a target's depth by its faces' planes where a face is next to them.

    Args:
        kept: The mask's valid (cleaned) depth, NaN elsewhere. Shape: (H, W).
        filled: The same after a local fill (the values to keep where no face applies). Shape: (H, W).
        mask: Target mask. Shape: (H, W), bool.
        K: Intrinsics of these pixel coordinates (with ``up``). Shape: (3, 3).
        up: Against gravity, camera frame: only faces within ``max_tilt_deg`` of horizontal fill
            (None: all faces). Shape: (3,).

    Returns:
        ``filled`` with the mask's pixels that have no value in ``kept``, lie within
        ``max_fill_px`` of a filling face's pixels and pass the other rules of
        :class:`FacePlaneConfig` set to that face's plane. Shape: (H, W).
    """
    c = config or FacePlaneConfig()
    valid = np.isfinite(kept) & mask
    holes = mask & ~valid
    if not holes.any() or not valid.any():
        return filled
    vs, us = np.nonzero(valid)
    faces, label, level = _faces_and_levels(kept, vs, us, c, K, up)
    if not faces:
        return filled
    d_any = ndimage.distance_transform_edt(~valid)
    hv, hu = np.nonzero(holes)
    best_d = np.full(len(hv), np.inf)
    best_z = np.full(len(hv), np.nan)
    for f, coef in enumerate(faces):
        if not level[f]:
            continue
        members = np.zeros(mask.shape, bool)
        members[vs[label == f], us[label == f]] = True
        if not members.any():
            continue
        d, (iv, iu) = ndimage.distance_transform_edt(~members, return_indices=True)
        df = d[hv, hu]
        zf = _plane_depth(coef, hu.astype(np.float64), hv.astype(np.float64))
        z_near = _plane_depth(coef, iu[hv, hu].astype(np.float64), iv[hv, hu].astype(np.float64))
        ok = (df <= c.max_fill_px) & (df <= d_any[hv, hu] + c.slack_px) & (df < best_d) & np.isfinite(zf)
        ok &= np.abs(zf - z_near) <= c.max_step_m
        if c.far_only:  # the hole lies, seen from its nearest face pixel, where the plane recedes
            step = np.stack([hu - iu[hv, hu], hv - iv[hv, hu]], axis=1).astype(np.float64)
            ok &= _receding(coef, step, c.far_cone_deg)
        best_d = np.where(ok, df, best_d)
        best_z = np.where(ok, zf, best_z)
    out = np.array(filled, copy=True)
    put = np.isfinite(best_z)
    out[hv[put], hu[put]] = best_z[put]
    return out


def _faces_and_levels(kept: np.ndarray, vs: np.ndarray, us: np.ndarray, c: FacePlaneConfig,
                      K: np.ndarray | None, up: np.ndarray | None
                      ) -> tuple[list[np.ndarray], np.ndarray, list[bool]]:
    """The faces of the valid pixels ``(vs, us)`` of ``kept``, each valid pixel's face (-1: none)
    and which faces may fill: all, or with ``up`` and ``K`` the level faces at the target's top."""
    faces = fit_face_planes(us, vs, kept[vs, us], c)
    if not faces:
        return [], np.full(len(vs), -1), []
    z = kept[vs, us]
    resid = np.stack([np.abs(_plane_depth(f, us, vs) - z) for f in faces])  # (F, N)
    label = np.where(np.nanmin(resid, axis=0) < c.member_m, np.nanargmin(resid, axis=0), -1)
    if up is None or K is None:
        return faces, label, [True] * len(faces)
    up = np.asarray(up, float) / np.linalg.norm(up)
    height = (rays_through(us, vs, K) @ up) * z
    top = float(np.percentile(height, 98))
    level = [abs(float(face_normal(f, K) @ up)) >= np.cos(np.deg2rad(c.max_tilt_deg))
             and np.any(label == i) and float(np.median(height[label == i])) >= top - c.top_margin_m
             for i, f in enumerate(faces)]
    return faces, label, level


def _receding(coef: np.ndarray, step: np.ndarray, cone_deg: float) -> np.ndarray:
    """Whether image steps (Shape: (N, 2), du dv) point within ``cone_deg`` of the direction in
    which the plane ``coef`` recedes from the camera. Shape: (N,), bool"""
    grad = -np.asarray(coef[1:3], float)  # d(1/z) < 0 along the gradient of z
    cos = step @ grad / np.maximum(np.linalg.norm(step, axis=1) * np.linalg.norm(grad), 1e-12)
    return cos >= np.cos(np.deg2rad(cone_deg))


def far_top_edge_points(obj: np.ndarray, mask: np.ndarray, K: np.ndarray, up: np.ndarray,
                        config: TopEdgeConfig | None = None) -> np.ndarray:
    """Points on the far edge of the target's level top face, from its silhouette.

    Seen from above at an angle, a box's far top edge is part of the target's outline: the
    mask's far boundary pixels see it, while stereo loses or shortens the face's far band, so a
    top-down grasp across the box came out centred off towards the camera. With gravity known
    the top face is the level plane at the top's height (the median height of the cloud's
    points in the band under its ``top_quantile`` height; :func:`fit_face_planes` finds no
    level plane in the noisy stereo depth of a small top). The rays of the mask's outline
    pixels whose outward normal points within ``far_cone_deg`` of where that plane recedes
    from the camera are intersected with it; nothing is added unless the cloud has a flat top
    (``min_top_share`` and ``min_top_ratio`` of :class:`TopEdgeConfig`; not a ball's cap).

    Args:
        obj: The target cloud, camera frame. Shape: (N, 3).
        mask: Target mask (not eroded: its outline). Shape: (H, W), bool.
        K: Intrinsics. Shape: (3, 3).
        up: Against gravity, camera frame. Shape: (3,).

    Returns:
        The edge points in the camera frame, none without a flat top. Shape: (M, 3).
    """
    c = config or TopEdgeConfig()
    none = np.zeros((0, 3))
    if len(obj) == 0 or not mask.any():
        return none
    up = np.asarray(up, float) / np.linalg.norm(up)
    height = obj @ up  # relative to the camera
    top = float(np.quantile(height, 1.0 - c.top_quantile))
    band = height[(height >= top - c.top_band_m) & (height <= top + c.top_band_m)]
    h = float(np.median(band))
    on_top = np.abs(height - h) <= c.flat_band_m
    below = (height < h - c.flat_band_m) & (height >= h - 3 * c.flat_band_m)  # a band as wide under it
    if on_top.mean() < c.min_top_share or on_top.sum() < c.min_top_ratio * below.sum() or h >= 0:
        return none
    # the level plane up . p = h as 1 / z = a + b u + c v
    coef = np.array([up[2] - up[0] * K[0, 2] / K[0, 0] - up[1] * K[1, 2] / K[1, 1],
                     up[0] / K[0, 0], up[1] / K[1, 1]]) / h
    rows, cols = np.nonzero(mask)
    v0, u0 = max(rows.min() - 6, 0), max(cols.min() - 6, 0)  # the mask's box: the filters stay local
    crop = mask[v0:rows.max() + 7, u0:cols.max() + 7]
    outline = crop & ~ndimage.binary_erosion(crop)
    bv, bu = np.nonzero(outline)
    smooth = ndimage.gaussian_filter(crop.astype(np.float64), 1.5)
    outward = -np.stack([ndimage.sobel(smooth, axis=1)[bv, bu], ndimage.sobel(smooth, axis=0)[bv, bu]], axis=1)
    ok = _receding(coef, outward, c.far_cone_deg)
    inward = -outward[ok] / np.maximum(np.linalg.norm(outward[ok], axis=1, keepdims=True), 1e-12)
    u, v = u0 + bu[ok] + c.inset_px * inward[:, 0], v0 + bv[ok] + c.inset_px * inward[:, 1]
    z = _plane_depth(coef, u, v)
    good = np.isfinite(z)
    u, v, z = u[good], v[good], z[good]
    return rays_through(u, v, K) * z[:, None]
