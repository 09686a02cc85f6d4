"""Shape from silhouette for see-through targets (glass bottles and cups) standing on a support.

Active stereo sees through a transparent target: the depth under its mask is the support
behind it (or refraction junk), so the stereo target cloud lies on the support plane. What
is left is the mask (from RGB: the annotation and the tracker's colour/flow, which a clear
object still has) and the support plane (fitted to the scene points around the target; the
robot knows gravity). Assuming the target is a solid of revolution about a vertical axis
standing on the support (bottles, cups, glasses), its shape follows from the mask alone:

1. Support: the median height (along ``up``) of the scene points around the target.
2. Base: the mask pixels' rays meet the support plane in the target's "shadow" seen from the
   camera; its nearest part (along the horizontal viewing direction ``v``) is the near edge
   of the base.
3. Profile: the rays meet the vertical plane through the axis, normal to ``v`` (the side
   silhouette of a solid of revolution lies in that plane); per height bin the lateral
   extremes give the radius and the centre. The top of the mask there is the far edge of the
   top face, ``R tan(elevation)`` above the true top, which is corrected; the axis is put
   ``R_base`` behind the base's near edge (one fixed-point step).
4. Cloud: the front half (towards the camera) of the surface of revolution with that profile,
   and its top disk, sampled every few millimetres: a cloud the grasp detector takes as it
   takes a stereo cloud (normals, antipodal contacts, mirrored back).

All in the camera frame (OpenCV), vectorised numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import rays_through
from .support_plane import estimate_support

__all__ = ["SilhouetteConfig", "support_height", "height_above_support", "looks_opaque", "looks_see_through",
           "silhouette_height", "silhouette_solid", "inside_silhouette_solid", "solid_from_profile"]


@dataclass(frozen=True)
class SilhouetteConfig:
    """Parameters of the see-through test and of :func:`silhouette_solid`."""

    support_band_m: float = 0.012
    """Target points less than this above the support (or below it) are "on the support"."""
    min_on_support: float = 0.5
    """The target looks see-through when at least this share of its stereo points is on the
    support ..."""
    max_height_ratio: float = 0.4
    """... and its stereo cloud's 90th-percentile height is below this share of the height
    the silhouette gives (an opaque target's top is seen; a bowl's floor lies on the support
    but its rim does not)."""
    height_bin_m: float = 0.005
    """Height bins of the profile."""
    spacing_m: float = 0.004
    """Point spacing of the synthesized surface."""
    min_consistent: float = 0.6
    """A partly see-through target (at least ``min_on_support`` of its points on the support):
    its remaining stereo points are kept only if at least this share of them lies inside the
    silhouette solid (grown by ``inside_margin``); otherwise they are refraction and
    reflection junk (seen behind or beside the glass) and the silhouette solid is used."""
    inside_margin: tuple[float, float] = (1.3, 0.01)
    """A point is inside if its distance from the axis is at most ``a * R(h) + b`` and its
    height at most the top + ``b``."""
    min_mask_pixels: int = 30
    """Fewer mask pixels give no silhouette solid."""
    opaque_min_valid: float = 0.65
    """The target looks opaque (the see-through tests are skipped, the stereo cloud kept) when
    stereo matched at least this share of its mask's pixels ... (active stereo loses most of a
    glass: the dot pattern refracts differently in the two IR views; on the transparent
    variants of the grasp eval at most 51 % of the mask had depth where 15 % of the points stood
    raised, 70 % with none raised; on opaque bowls seen from above, 75-96 %)"""
    opaque_min_raised: float = 0.15
    """... and at least this share of its stereo points stands ``opaque_raised_m`` or more above
    the support: an opaque concave target seen from above (a bowl: its inside floor lies within
    ``support_band_m`` of the support, its wall and rim stand above it)."""
    opaque_raised_m: float = 0.02
    """Height above the support of a "raised" point."""


def support_height(scene_points: np.ndarray, up: np.ndarray, target_points: np.ndarray | None = None
                   ) -> float | None:
    """Height (along ``up``, camera at 0) of the support around the target, None with fewer than 20
    scene points. With the target's points given (and any): the densest height among the scene points
    at most 2 cm above the target's lowest point, its 2nd percentile (:func:`~.support_plane.estimate_support`,
    where it has enough of them); else the median of the scene points' heights. The median is not the support where
    much of the scene is not: around an 18 cm bowl on the 0.75 m table it lay 5 cm above the table top
    (the scene region spans the table, the floor beyond it and the robot), so the whole bowl counted as
    on the support, "see-through", and was replaced by its silhouette solid.
    Shape: (S, 3), (3,), (N, 3) -> float."""
    if scene_points is None or len(scene_points) < 20:
        return None
    u = np.asarray(up, float) / np.linalg.norm(up)
    scene_up = np.asarray(scene_points) @ u
    if target_points is not None and len(target_points):
        target_up = np.asarray(target_points) @ u
        low = np.quantile(target_up, 0.02)  # stray points under the target (mask edges) do not set its bottom
        level = estimate_support(target_up[target_up >= low], scene_up)
        if level.robust:
            return level.height_m
    return float(np.median(scene_up))


def height_above_support(points: np.ndarray, up: np.ndarray, h_support: float) -> np.ndarray:
    """Height of each point above the support (along ``up``, normalised here). Shape: (N, 3), (3,) -> (N,)."""
    return np.asarray(points) @ (np.asarray(up, float) / np.linalg.norm(up)) - h_support


def _frame(K: np.ndarray, mask: np.ndarray, up: np.ndarray):
    vs, us = np.nonzero(mask)
    rays = rays_through(us, vs, K)
    centre = rays.mean(axis=0)
    v = centre - (centre @ up) * up
    v /= np.linalg.norm(v)
    lateral = np.cross(up, v)
    return rays, v, lateral


def silhouette_height(mask: np.ndarray, K: np.ndarray, up: np.ndarray, h_support: float,
                      config: SilhouetteConfig | None = None) -> dict | None:
    """Profile of the solid of revolution behind a mask (see the module docstring).

    Returns:
        ``dict(axis_s, axis_l, heights, radii, top)``: the axis' distance along the horizontal
        view and lateral offset, per height bin (metres above the support) its radius, and the
        top height; None if the mask is too small or the support is not below the camera.
    """
    c = config or SilhouetteConfig()
    up = np.asarray(up, float) / np.linalg.norm(up)
    if mask.sum() < c.min_mask_pixels or h_support >= 0:
        return None
    rays, v, lateral = _frame(K, mask, up)
    down_going = rays @ up < -1e-6
    if down_going.sum() < c.min_mask_pixels:
        return None
    ground = rays[down_going] * (h_support / (rays[down_going] @ up))[:, None]
    s_near = float(np.quantile(ground @ v, 0.02))
    along = rays @ v
    ok = along > 1e-6
    rays = rays[ok]
    s_axis = s_near
    for _ in range(2):  # the axis lies a base radius behind the base's near edge
        board = rays * (s_axis / (rays @ v))[:, None]
        h = board @ up - h_support
        lat = board @ lateral
        bins = np.floor(h / c.height_bin_m).astype(np.int64)
        valid = bins >= 0
        if valid.sum() < c.min_mask_pixels:
            return None
        b = bins[valid]
        n_bins = int(b.max()) + 1
        lo = np.full(n_bins, np.inf)
        hi = np.full(n_bins, -np.inf)
        np.minimum.at(lo, b, lat[valid])
        np.maximum.at(hi, b, lat[valid])
        filled = np.isfinite(lo)
        radius = np.zeros(n_bins)
        radius[filled] = (hi[filled] - lo[filled]) / 2
        base_r = float(np.median(radius[filled][: max(3, filled.sum() // 5)]))
        s_axis = s_near + base_r
    centre = float(np.median((hi[filled] + lo[filled]) / 2))
    top_bb = float(np.quantile(h[valid], 0.99))
    top_rays = rays[valid][h[valid] >= top_bb - c.height_bin_m]
    tan_elev = float(np.median(-(top_rays @ up) / (top_rays @ v)))
    upper = filled & (np.arange(n_bins) * c.height_bin_m >= 0.6 * top_bb)
    r_top = float(np.median(radius[upper])) if upper.any() else base_r
    top = max(top_bb - r_top * max(tan_elev, 0.0), 2 * c.height_bin_m)
    keep = filled & ((np.arange(n_bins) + 0.5) * c.height_bin_m <= top)
    heights = (np.nonzero(keep)[0] + 0.5) * c.height_bin_m
    radii = radius[keep]
    if len(radii) >= 3:  # median of 3 along the height: single rows of mask noise
        padded = np.concatenate([radii[:1], radii, radii[-1:]])
        radii = np.median(np.stack([padded[:-2], padded[1:-1], padded[2:]]), axis=0)
    return dict(axis_s=s_axis, axis_l=centre, heights=heights, radii=radii, top=top, v=v, lateral=lateral,
                up=up, h_support=h_support)


def silhouette_solid(mask: np.ndarray, K: np.ndarray, up: np.ndarray, h_support: float,
                     config: SilhouetteConfig | None = None) -> np.ndarray:
    """Front half of the solid of revolution behind a mask and its top disk, camera frame.

    Args:
        mask: Target mask in the depth view. Shape: (H, W).
        K: Intrinsics of that view. Shape: (3, 3).
        up: Against gravity, camera frame. Shape: (3,).
        h_support: Support height along ``up`` (camera at 0; negative: below the camera).

    Returns:
        Points, empty when no profile is found. Shape: (N, 3).
    """
    c = config or SilhouetteConfig()
    return solid_from_profile(silhouette_height(mask, K, up, h_support, c), c)


def solid_from_profile(prof: dict | None, config: SilhouetteConfig | None = None) -> np.ndarray:
    """:func:`silhouette_solid` from a profile :func:`silhouette_height` already computed. Shape: (N, 3)."""
    c = config or SilhouetteConfig()
    if prof is None or len(prof["radii"]) == 0:
        return np.zeros((0, 3))
    up, v, lateral = prof["up"], prof["v"], prof["lateral"]
    base = prof["h_support"] * up + prof["axis_s"] * v + prof["axis_l"] * lateral
    pts = []
    for h, r in zip(prof["heights"], prof["radii"]):
        n = max(int(np.ceil(np.pi * r / c.spacing_m)), 3)
        phi = np.linspace(-np.pi / 2, np.pi / 2, n)
        ring = np.cos(phi)[:, None] * (-v) + np.sin(phi)[:, None] * lateral
        pts.append(base + h * up + r * ring)
    r_top = float(prof["radii"][-1])
    g = np.arange(-r_top, r_top + 1e-9, c.spacing_m)
    a, b = np.meshgrid(g, g)
    inside = a * a + b * b <= r_top * r_top
    disk = base + prof["top"] * up + a[inside][:, None] * v + b[inside][:, None] * lateral
    return np.concatenate(pts + [disk], axis=0)


def inside_silhouette_solid(points: np.ndarray, profile: dict, config: SilhouetteConfig | None = None
                            ) -> np.ndarray:
    """Which points lie inside the (grown) solid of revolution of :func:`silhouette_height`.

    Shape: (N, 3) -> (N,) bool; all False for a profile without heights (no solid).
    """
    c = config or SilhouetteConfig()
    if len(profile["heights"]) == 0:
        return np.zeros(len(points), dtype=bool)
    a, b = c.inside_margin
    up, v, lateral = profile["up"], profile["v"], profile["lateral"]
    base = profile["h_support"] * up + profile["axis_s"] * v + profile["axis_l"] * lateral
    q = np.asarray(points, float) - base
    h = q @ up
    r = np.hypot(q @ v, q @ lateral)
    radius = np.interp(h, profile["heights"], profile["radii"])
    return (h <= profile["top"] + b) & (r <= a * radius + b)


def looks_opaque(object_points: np.ndarray, valid_share: float, up: np.ndarray, h_support: float,
                 config: SilhouetteConfig | None = None) -> bool:
    """Whether a stereo target cloud is an opaque target's own surface although much of it lies
    on the support (see :attr:`SilhouetteConfig.opaque_min_valid`): stereo matched most of the
    mask (``valid_share``, the share of the mask's pixels with raw stereo depth) and a good share
    of the points stands above the support. Shape: (N, 3), (3,) -> bool."""
    c = config or SilhouetteConfig()
    if len(object_points) == 0 or valid_share < c.opaque_min_valid:
        return False
    h = height_above_support(object_points, up, h_support)
    return float(np.mean(h >= c.opaque_raised_m)) >= c.opaque_min_raised


def looks_see_through(object_points: np.ndarray, silhouette_top_m: float, up: np.ndarray, h_support: float,
                      config: SilhouetteConfig | None = None) -> bool:
    """Whether a stereo target cloud is the support seen through the target (see
    :class:`SilhouetteConfig`: most points on the support, and the cloud far lower than the
    silhouette says the target is)."""
    c = config or SilhouetteConfig()
    if len(object_points) == 0:
        return True
    h = height_above_support(object_points, up, h_support)
    on_support = float(np.mean(h < c.support_band_m))
    return on_support >= c.min_on_support and float(np.quantile(h, 0.9)) < c.max_height_ratio * silhouette_top_m
