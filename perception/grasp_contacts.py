"""Antipodal contact quality of parallel-jaw grasp candidates (stage 1 of the grasp detector).

Given the target's points in each candidate's gripper frame and the points between the pads
(the slab), :func:`contact_quality` scores how well the two outermost contacts hold: contact
normals opposing each other along the closing line (within the friction cone), with priors for
contact faces a single view cannot see (:class:`LevelEdgeConfig`: a level top face's unseen
edge), times the contact patch across the pads and the engagement along them. Row-wise over
candidates: scoring a subset of candidates gives the same values as scoring all of them and
taking the subset.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .pointcloud import min_area_rectangle_axes

if TYPE_CHECKING:
    from .grasp_detector import GraspDetectorConfig

__all__ = ["LevelEdgeConfig", "contact_quality"]


@dataclass(frozen=True)
class LevelEdgeConfig:
    """The level-top-edge prior for top-down grasps (gravity known).

    Taken from above, the contact band of a box whose side face the camera does not see holds
    only the edge of its level top face: normals along the approach, so the occluded-side
    prior caps it (the flat gelatin box kept no grasp on stereo depth). Under the edge of a
    level top face, the wall is typically vertical (boxes, cans) and square to the edges of
    the top's outline. A contact is such an edge when the approach is near gravity, most of
    its band's points lie on the target's top with level normals, they span the pads, and the
    closing is square (within the friction cone) to an edge of the top face's minimum-area
    rectangle seen along gravity; it then scores at least ``prior`` times that squareness
    (1 = square, 0 at the cone's edge). A ball's outermost points in the pads lie below its
    top and face sideways; a cup's or bowl's far rim shows its inner wall (a seen contact).

    """

    prior: float = 0.7
    """Confidence in the vertical-wall assumption (0 = off)."""
    max_tilt_rad: float = float(np.deg2rad(20.0))
    """Largest angle between the approach and gravity."""
    max_normal_tilt_rad: float = float(np.deg2rad(25.0))
    """A band point whose normal is within this of up lies on a level face."""
    top_tolerance_m: float = 0.01
    """A band point at most this far below the target's top lies on its top..."""
    top_quantile: float = 0.1
    """...the top being the height that this share of the target's points exceed (stereo
    leaves a lip of points along the camera rays above a box's near edge)."""
    min_top_share: float = 0.75
    """Share of the contact band's points that must be level top-face points (the rest: a
    corner of a seen side face, noise); a seen side wall's band fails it."""
    min_edge_extent_m: float = 0.008
    """The level top-face points of the band must span this much across the pads: a straight
    edge runs across the whole pad, the top of a ball's far silhouette meets it in a point or two."""
    skip_mirror: bool = True
    """A top-down candidate with such a contact skips the detector's mirrored-back collision
    check: with the walls vertical, the target's unseen back lies under its top face, whose
    outline the fingers already clear; the mirror of a box seen from above (its plane tilted
    with the view) sticks out beyond the far top edge where the far finger goes down."""

    @property
    def active(self) -> bool:
        """Whether the level top edges need to be found at all."""
        return self.prior > 0 or self.skip_mirror


def contact_quality(config: GraspDetectorConfig, obj: np.ndarray, normals: np.ndarray, viewpoint: np.ndarray,
                    R: np.ndarray, t: np.ndarray, local: tuple[np.ndarray, np.ndarray, np.ndarray],
                    slab: np.ndarray, y_min: np.ndarray, y_max: np.ndarray,
                    down: np.ndarray | None = None, return_edges: bool = False
                    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Antipodal quality of each candidate in [0, 1].

    Single-view clouds miss the true contacts of curved objects (they sit at the silhouette),
    so alignment is measured on the normal's lateral part (closing + pad-normal components);
    the approach component only says that the surface still turns towards the pads beyond the
    visible points. An unseen contact face (normal facing the camera) gets the occluded-side
    prior, or parallel to a well-aligned seen face opposite (box sides, whose tops are seen but
    not their back faces); with gravity known, a thin sheet taken from above (a rim) has its
    unseen back face parallel to the seen one.

    Args:
        config: The detector's configuration.
        obj: Target points. Shape: (N, 3).
        normals: Their unit normals, towards the viewpoint. Shape: (N, 3).
        viewpoint: Camera centre. Shape: (3,).
        R: Candidate rotations (columns: approach, closing, pad normal). Shape: (C, 3, 3).
        t: Candidate centres before re-centring. Shape: (C, 3).
        local: ``(x, y, z)`` of ``obj`` in each candidate's frame, each Shape: (C, N).
        slab: Points in the pads' closing region. Shape: (C, N).
        y_min, y_max: Outermost slab points along the closing. Shape: (C,).
        down: Gravity direction in the cloud frame, when known. Shape: (3,).
        return_edges: Also return which contacts are unseen level top edges (see
            :class:`LevelEdgeConfig`; all False without gravity or with the rule off).

    Returns:
        Quality, Shape: (C,); with ``return_edges`` also the edge flags of the ``y_min`` and the
        ``y_max`` contact, Shape: (C, 2).
    """
    c = config
    x, y, z = local
    top = x.min(axis=1)  # the target's nearest point along the approach, over all its points
    # Only the slab's points take part: compact them to the front of (C, K) rows, K = the
    # largest slab (a fraction of the N target points).
    rows, cols = np.nonzero(slab)
    num = len(slab)
    count = np.bincount(rows, minlength=num)
    width = max(int(count.max(initial=0)), 1)
    pos = np.arange(len(rows)) - (np.cumsum(count) - count)[rows]
    valid = np.zeros((num, width), dtype=bool)
    valid[rows, pos] = True

    def compact(values: np.ndarray) -> np.ndarray:
        """Per-slab-point values, Shape: (P,), into (C, K) rows (0 where no point)."""
        out = np.zeros((num, width), dtype=np.float32)
        out[rows, pos] = values
        return out

    xs, ys, zs = (compact(a[rows, cols]) for a in (x, y, z))
    n = normals[cols]
    n_x, n_y, n_z = (compact(np.einsum("pk,pk->p", R[rows, :, i], n)) for i in range(3))
    lateral = np.sqrt(n_y * n_y + n_z * n_z) + 1e-6
    view_dir = obj - viewpoint
    view_dir /= np.linalg.norm(view_dir, axis=1, keepdims=True)
    facing = compact(np.clip(-np.einsum("nk,nk->n", normals, view_dir), 0.0, 1.0)[cols])
    cos_cone = float(np.cos(np.arctan(c.friction_coefficient)))
    confidence = lateral >= c.min_lateral_normal
    bands, aligns, seen_q, patch, length = [], [], [], [], []
    for sign, extreme in ((-1.0, y_min), (1.0, y_max)):
        band = valid & (np.abs(ys - extreme[:, None]) <= c.contact_band_m)
        align = np.clip((sign * n_y / lateral - cos_cone) / (1.0 - cos_cone), 0.0, 1.0)
        seen = band & confidence
        seen_q.append(np.where(seen, align, 0.0).sum(axis=1) / np.maximum(seen.sum(axis=1), 1))
        patch.append(np.clip(_band_extent(zs, band) / c.min_contact_extent_m, 0.0, 1.0))
        length.append(_band_extent(xs, band))
        bands.append(band)
        aligns.append(align)
    side_q = []
    for i in (0, 1):
        unseen_q = np.maximum(c.occluded_side_prior * facing, c.parallel_face_prior * seen_q[1 - i][:, None])
        q = np.where(confidence, aligns[i], unseen_q)
        side_q.append(np.where(bands[i], q, 0.0).sum(axis=1) / np.maximum(bands[i].sum(axis=1), 1))
    if down is not None:
        # (From above, the wall of a box is never a lone sheet: the box's top lies beside it.)
        d = np.asarray(down, float) / np.linalg.norm(down)
        slope = n_x.sum(axis=1) / np.maximum(count, 1)
        # the inner wall of a bowl faces its centre (and may turn up); a solid's flank faces out
        inner = np.sign(n_y.sum(axis=1)) * np.einsum("ck,ck->c", obj.mean(axis=0) - t, R[:, :, 1]) \
            > 2.0 * c.thin_wall_m
        rim = ((y_max - y_min) <= c.thin_wall_m) & (R[:, :, 0] @ d >= np.cos(c.thin_wall_max_tilt_rad)) \
            & ((slope >= c.thin_wall_min_normal_along_approach) | inner) \
            & (np.where(valid, xs, np.inf).min(axis=1) - top <= c.thin_wall_top_tolerance_m)
        side_q = [np.where(rim, np.maximum(side_q[i], c.thin_wall_prior * side_q[1 - i]), side_q[i])
                  for i in (0, 1)]
    edges = np.zeros((num, 2), dtype=bool)
    if down is not None and c.level_edge.active:
        heights = -(obj @ d)
        below_top = np.quantile(heights, 1.0 - c.level_edge.top_quantile) - heights
        drop = compact(below_top[cols])
        top_face = (np.abs(below_top) <= c.level_edge.top_tolerance_m) \
            & (normals @ d <= -np.cos(c.level_edge.max_normal_tilt_rad))
        outline = obj[top_face] if top_face.sum() >= 10 else obj
        edges, square = _level_edges(c.level_edge, outline, d, R, zs, n_x, drop, bands, confidence, cos_cone)
        side_q = [np.where(edges[:, i], np.maximum(side_q[i], c.level_edge.prior * square), side_q[i])
                  for i in (0, 1)]
    engaged = np.clip(np.maximum(length[0], length[1]) / c.contact_length_m, 0.0, 1.0)
    quality = np.minimum(side_q[0] * patch[0], side_q[1] * patch[1]) \
        * ((1.0 - c.contact_length_weight) + c.contact_length_weight * engaged)
    return (quality, edges) if return_edges else quality


def _level_edges(cfg: LevelEdgeConfig, outline: np.ndarray, down: np.ndarray, R: np.ndarray, zs: np.ndarray,
                 n_x: np.ndarray, drop: np.ndarray, bands: list[np.ndarray], confidence: np.ndarray,
                 cos_cone: float) -> tuple[np.ndarray, np.ndarray]:
    """The unseen level top-edge contacts of top-down candidates (see :class:`LevelEdgeConfig`).

    Args:
        cfg: The prior's parameters.
        outline: The target's top-face points (level, at its top), whose minimum-area rectangle
            seen along gravity gives the edges' directions; stereo's lip of points along the
            camera rays above a box's near edge turns the whole cloud's rectangle. Shape: (M, 3).
        down: Unit gravity direction. Shape: (3,).
        R: Candidate rotations. Shape: (C, 3, 3).
        zs: Slab points' coordinate along the pads' normal (across the pads). Shape: (C, K).
        n_x: Their normal's part along the approach. Shape: (C, K).
        drop: How far they lie below the target's top (see ``top_quantile``). Shape: (C, K).
        bands: The two contact bands. Each Shape: (C, K).
        confidence: Slab points whose normal the pads can press on. Shape: (C, K).
        cos_cone: Cosine of the friction cone's half-angle.

    Returns:
        Which of the two contacts are such edges (only where the closing is square to the
        outline, within the friction cone), Shape: (C, 2); how square the closing is to the
        target's outline seen along gravity, in [0, 1], Shape: (C,).
    """
    topdown = R[:, :, 0] @ down >= np.cos(cfg.max_tilt_rad)
    closing = R[:, :, 1] - (R[:, :, 1] @ down)[:, None] * down
    closing /= np.maximum(np.linalg.norm(closing, axis=1, keepdims=True), 1e-9)
    square_cos = np.abs(closing @ min_area_rectangle_axes(outline, down).T).max(axis=1)
    square = np.clip((square_cos - cos_cone) / (1.0 - cos_cone), 0.0, 1.0)
    level_top = (n_x <= -np.cos(cfg.max_normal_tilt_rad)) & (drop <= cfg.top_tolerance_m) & ~confidence
    edges = []
    for band in bands:
        num = band.sum(axis=1)
        on_top = band & level_top
        edges.append(topdown & (square > 0) & (num > 0) & (on_top.sum(axis=1) >= cfg.min_top_share * num)
                     & (_band_extent(zs, on_top) >= cfg.min_edge_extent_m))
    return np.stack(edges, axis=1), square


def _band_extent(coord: np.ndarray, band: np.ndarray) -> np.ndarray:
    """Range of ``coord`` over each row's band points, 0 for an empty band. Shape: (C, N) -> (C,)"""
    extent = np.where(band, coord, -np.inf).max(axis=1) - np.where(band, coord, np.inf).min(axis=1)
    return np.where(band.any(axis=1), extent, 0.0)
