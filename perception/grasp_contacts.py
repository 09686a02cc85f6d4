"""Antipodal contact quality of parallel-jaw grasp candidates (stage 1 of the grasp detector).

Given the target's points in each candidate's gripper frame and the points between the pads
(the slab), :func:`contact_quality` scores how well the two outermost contacts hold: contact
normals opposing each other along the closing line (within the friction cone), with priors for
contact faces a single view cannot see, times the contact patch across the pads and the
engagement along them. Row-wise over candidates: scoring a subset of candidates gives the
same values as scoring all of them and taking the subset.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .grasp_detector import GraspDetectorConfig

__all__ = ["contact_quality"]


def contact_quality(config: GraspDetectorConfig, obj: np.ndarray, normals: np.ndarray, viewpoint: np.ndarray,
                    R: np.ndarray, t: np.ndarray, local: tuple[np.ndarray, np.ndarray, np.ndarray],
                    slab: np.ndarray, y_min: np.ndarray, y_max: np.ndarray,
                    down: np.ndarray | None = None) -> np.ndarray:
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

    Returns:
        Quality. Shape: (C,).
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
    engaged = np.clip(np.maximum(length[0], length[1]) / c.contact_length_m, 0.0, 1.0)
    return np.minimum(side_q[0] * patch[0], side_q[1] * patch[1]) \
        * ((1.0 - c.contact_length_weight) + c.contact_length_weight * engaged)


def _band_extent(coord: np.ndarray, band: np.ndarray) -> np.ndarray:
    """Range of ``coord`` over each row's band points, 0 for an empty band. Shape: (C, N) -> (C,)"""
    extent = np.where(band, coord, -np.inf).max(axis=1) - np.where(band, coord, np.inf).min(axis=1)
    return np.where(band.any(axis=1), extent, 0.0)
