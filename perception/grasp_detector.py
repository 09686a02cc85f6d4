"""Model-free 6-DoF parallel-jaw grasp detection on a masked point cloud.

Candidates: at sampled surface anchors, approach along the inward normal, along the camera
ray and (gravity known) straight down; close along ``num_rotations`` directions about the
approach and along the directions square to the target (anchor normal, edges of its
minimum-area bounding rectangle seen along the view and along gravity); push the grasp
centre into the object by a few depths. Stage 1 (object points only): the pads' closing
region gives the width and re-centres the grasp between the outermost contacts; quality =
how well the contact normals oppose each other along the closing line (unseen faces: an
occluded-side prior, parallel to a seen opposite face, or a rim's parallel wall), times
the contact patch across the pads and the engagement along them; candidates whose re-centred
gripper (fingers swept from the full opening) hits the target are dropped. Stage 2 (best
candidates only; with gravity known, those whose fingers reach below the support are dropped
first and the scene points in the support's depth-noise band are laid flat under it): reject
those whose fingers, palm or approach corridor hit the scene or the target's mirrored unseen
back (ignored if it blocks every grasp; skipped for top-down grasps on a level top face's
edges with ``level_edge.skip_mirror``), or that would squeeze scene points. Then threshold
(without the centring term), score, NMS. Every stage is one batched numpy operation over
candidates x points; stage 1 computes the points' coordinates once per rotation and anchor
(the centre depths only shift them along the approach) and scores the contacts
(:func:`~.grasp_contacts.contact_quality`) only on the candidates that fit the opening and miss
the target, over their pads' points alone.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .errors import EmptyCloudError
from .grasp_contacts import LevelEdgeConfig, contact_quality
from .grasp_group import GraspGroup
from .gripper import GripperGeometry
from .pointcloud import crop_ball, estimate_normals, min_area_rectangle_axes, voxel_downsample
from .support_plane import SupportConfig, SupportLevel, estimate_support, flatten_support

__all__ = ["GraspDetectorConfig", "AntipodalGraspDetector"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GraspDetectorConfig:
    """Parameters of :class:`AntipodalGraspDetector`."""

    gripper: GripperGeometry = field(default_factory=GripperGeometry)
    """Gripper dimensions (2F-85-like by default)."""
    object_voxel_m: float = 0.005
    """Voxel size of the target cloud."""
    max_object_points: int = 500
    """The voxel grows (by sqrt of the excess) until the target cloud has at most this many points."""
    scene_voxel_m: float = 0.006
    """Voxel size of the scene cloud used for collisions."""
    max_scene_points: int = 1500
    """Same cap for the scene cloud."""
    normal_neighbours: int = 10
    """Neighbours of the PCA normal estimate."""
    num_anchors: int = 48
    """Surface points at which candidates are generated."""
    num_rotations: int = 6
    """Closing directions per approach, spread over [0, pi)."""
    centre_depths_m: tuple[float, ...] = (0.005, 0.01, 0.02, 0.03)
    """How far the grasp centre is pushed into the surface from the anchor."""
    fingertip_depth_m: float = 0.02
    """Fingertip reach past the grasp centre (graspnetAPI ``depth``)."""
    width_margin_m: float = 0.005
    """Clearance added on each side of the outermost contacts."""
    contact_band_m: float = 0.004
    """Points within this distance of the outermost contact count as that contact."""
    min_inner_points: int = 8
    """Target points needed between the pads."""
    friction_coefficient: float = 0.5
    """Contact friction; a contact normal outside the friction cone about the closing line
    scores 0, one on the line scores 1 (linear in the cosine in between)."""
    min_lateral_normal: float = 0.8
    """A contact counts as seen only if its normal's part across the approach is at least
    this long (the pad can press on it) and is then scored by the friction cone; otherwise
    its true contact face is unseen and it gets the occluded-side prior."""
    occluded_side_prior: float = 0.4
    """Quality given to a contact whose surface faces the camera (its true contact face is
    unseen from a single view, e.g. the top edge of a box)."""
    approach_weight: float = 0.2
    """Share of the score that rewards approaching along the camera ray."""
    centre_weight: float = 0.7
    """Share of the score that rewards grasp centres near the target's centroid (measured across
    the approach axis): grasps through the middle hold with less torque and do not pinch corners."""
    centre_vertical_weight: float = 0.5
    """With gravity known, the centring distance also counts this times the grasp centre's
    height above or below the centroid (the part along the approach that the
    across-the-approach distance leaves out for tilted and top-down approaches): a grasp high
    on a tall target (the top of a drill's body, a bottle's cap) lets the target swing about
    the closing line when the arm moves. Half weight: a cup's rim, a few centimetres above
    its centroid, stays the cup's best grasp. 0 = off."""
    centre_sigma_m: float = 0.03
    """Length scale of the centring term ``exp(-(d / sigma)^2)``."""
    centre_behind_visible: float = 1.0
    """Where the centring term puts the target's centre along the viewing direction: the
    visible points' centroid (0) moved this fraction of the way to the plane of their deepest
    points (the mirror plane of :func:`_mirror_unseen_back`; 1 = the centroid of the visible
    points and their mirror, exact for a sphere or a cylinder seen from the side). A single
    view sees the front of the target: its visible centroid lies in front of the centre, and a
    grasp through it from an oblique approach closes on a chord off the middle."""
    centre_reach_weight: float = 1.5
    """The centring distance also counts this times how far the target's centre (see
    ``centre_behind_visible``) lies beyond the middle of the pads along the approach, beyond
    ``centre_reach_tolerance_m``, and scaled by the approach's part across gravity when gravity
    is known (the height part is ``centre_vertical_weight``'s): a grasp whose pads close in
    front of a ball's widest section squeezes it out. 0 = off."""
    centre_reach_tolerance_m: float = 0.01
    """Shortfall along the approach that ``centre_reach_weight`` ignores."""
    mirror_unseen_back: bool = True
    """Collision-check the fingers also against the target's visible points mirrored behind it
    (a stand-in for its unseen back, see :func:`_mirror_unseen_back`). If that leaves no grasp
    (the mirror is wrong for concave targets: a bowl's mirrored near wall lies outside its far
    rim), the check is repeated against the visible points and the scene only."""
    support_clearance_m: float = 0.003
    """With gravity known, the fingers at the grasp width may reach at most this far below the
    support (see :meth:`AntipodalGraspDetector._above_support`): the support under and behind
    the target is often occluded, so the scene check alone lets a finger pass under it (a
    closing line nearly along gravity, pinching a bowl between its rim and the floor)."""
    support: SupportConfig = field(default_factory=SupportConfig)
    """How the support's height and its depth-noise band are estimated (gravity known)."""
    flatten_support_band: bool = True
    """With gravity known and a robust support estimate, the scene points in the support's
    noise band are laid flat 1 mm under the fingers' lowest allowed height before the
    collision check (:func:`~.support_plane.flatten_support`): the noisy stereo floor blocked
    every grasp on flat boxes. The palm, the corridor and fingers swept from the full opening
    still hit the flattened floor if they go below it."""
    min_contact_extent_m: float = 0.012
    """Contact patch length across the pads (along their height) for full quality; shorter
    patches scale a contact's quality down linearly. A pad that meets the target only at a
    corner or an oblique edge (the closing line crosses a box diagonally) touches it over a
    few millimetres and lets it turn out of the grasp."""
    parallel_face_prior: float = 0.7
    """An unseen contact face opposite a seen, well-aligned one scores at least this times the
    seen one's quality: most objects have parallel opposite faces (boxes, whose back faces a
    single view never sees). A closing line across a box diagonal sees an oblique face and
    gets nothing from this."""
    contact_length_m: float = 0.025
    """Contact length along the approach (how deep the pads reach over the target) for full
    credit of the engagement term."""
    contact_length_weight: float = 0.3
    """Share of the quality that rewards deep engagement (long contacts resist the torque of
    a heavy target and the shake)."""
    thin_wall_m: float = 0.02
    """A target at most this thick between the pads, taken from above (approach within
    ``thin_wall_max_tilt_rad`` of gravity), is a wall whose top edge lies between the pads
    (the rim of a cup or bowl; often one face of it is seen, the rim itself is a few
    millimetres and lost in the voxels): its unseen face is taken parallel to the seen one,
    so each contact scores at least ``thin_wall_prior`` times the other."""
    thin_wall_prior: float = 0.8
    """Confidence in the parallel-face assumption of ``thin_wall_m``."""
    thin_wall_max_tilt_rad: float = float(np.deg2rad(25.0))
    """Largest angle between the approach and gravity for the thin-wall (rim) rule."""
    thin_wall_min_normal_along_approach: float = -0.3
    """A rim's outer face runs along the approach (or is undercut); a thin sheet facing away
    from the target's centroid whose mean normal turns up towards the palm by more than this
    (the flank of a ball or a lying cylinder above its equator, a sliver of a solid) gets no
    thin-wall credit. Inner walls (facing the target's centroid from more than twice
    ``thin_wall_m`` away, e.g. a bowl's far side) may slope."""
    thin_wall_top_tolerance_m: float = 0.015
    """A rim is the top of the target: a thin sheet whose upper end lies further than this
    below the target's highest point (the side of a drill's battery under its handle) gets
    no thin-wall credit."""
    level_edge: LevelEdgeConfig = field(default_factory=LevelEdgeConfig)
    """Top-down contacts on the unseen side of a level top face: the wall under its edge taken
    vertical (:class:`~.grasp_contacts.LevelEdgeConfig`)."""
    aligned_closings: bool = True
    """Besides the ``num_rotations`` closing directions, close along the anchor normal and
    along the axes of the target's minimum-area bounding rectangle seen along the camera
    ray and along gravity (square to box faces), each projected across the approach."""
    open_on_approach: bool = True
    """The fingers approach fully open (``gripper.max_width_m``, as the executor commands):
    the collision checks sweep them from that opening to the grasp width. False: check the
    fingers at the grasp width only."""
    min_score: float = 0.2
    """Grasps whose score without the centring term is below this are dropped ("no grasp"
    rather than a bad one); the centring term only ranks the rest, so a target that can
    only be taken off-centre (the rim of a bowl) still gets its best grasp."""
    max_scene_points_inside: int = 2
    """Candidates with more non-target points between the pads are rejected."""
    stage2_candidates: int = 256
    """Candidates passed to the collision check."""
    nms_translation_m: float = 0.02
    """NMS translation threshold."""
    nms_rotation_rad: float = float(np.deg2rad(30.0))
    """NMS rotation threshold."""
    max_grasps: int = 50
    """Grasps returned at most."""
    seed: int = 0
    """Seed of the anchor sampling (the detector is deterministic for a given cloud)."""


def _gripper_coords(points: np.ndarray, R: np.ndarray, t: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points in every candidate's gripper frame, one GEMM per axis, float32.

    Args:
        points: Shape: (N, 3).
        R: Candidate rotations (columns = gripper axes). Shape: (C, 3, 3).
        t: Candidate centres. Shape: (C, 3).

    Returns:
        x, y, z: Coordinates ``(p - t_c) . axis_c`` along approach, closing and pad normal.
        Each Shape: (C, N).
    """
    p = points.T.astype(np.float32)
    out = []
    for k in range(3):
        axis = R[:, :, k].astype(np.float32)
        out.append(axis @ p - np.einsum("cj,cj->c", axis, t.astype(np.float32))[:, None])
    return out[0], out[1], out[2]


def _capped_downsample(points: np.ndarray, voxel_m: float, max_points: int) -> np.ndarray:
    """Voxel down-sampling whose voxel grows until at most ``max_points`` remain."""
    out = voxel_downsample(points, voxel_m)
    for _ in range(4):
        if out.shape[0] <= max_points:
            break
        voxel_m *= float(np.sqrt(out.shape[0] / max_points)) * 1.05
        out = voxel_downsample(points, voxel_m)
    return out


def _orthonormal_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to each row of ``a`` (Shape: (N, 3))."""
    helper = np.where(np.abs(a[:, [0]]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    u = np.cross(a, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(a, u)


class AntipodalGraspDetector:
    """Geometric grasp detector; outputs graspnetAPI grasps in the input (camera) frame."""

    def __init__(self, config: GraspDetectorConfig | None = None):
        self.config = config or GraspDetectorConfig()

    def detect(self, object_points: np.ndarray, scene_points: np.ndarray | None = None,
               viewpoint: np.ndarray | None = None, object_id: int = -1,
               down: np.ndarray | None = None) -> GraspGroup:
        """Grasps on the target.

        Args:
            object_points: Target cloud, camera frame, metres. Shape: (N, 3).
            scene_points: Non-target points (support, clutter) for collisions. Shape: (S, 3).
            viewpoint: Camera centre in the cloud frame (origin by default). Shape: (3,).
            object_id: Written into the grasps' ``object_id`` column.
            down: Gravity direction in the cloud frame, when known (the robot knows it): adds
                top-down approach candidates at every anchor (rims of cups and bowls, box tops).
                Shape: (3,).

        Returns:
            Grasps sorted by score after NMS; empty when none is collision-free and good
            enough.

        Raises:
            EmptyCloudError: If the target cloud is too small to estimate normals.
        """
        c, g = self.config, self.config.gripper
        vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, float)
        obj = _capped_downsample(np.asarray(object_points, float), c.object_voxel_m, c.max_object_points)
        if obj.shape[0] < max(c.min_inner_points, 10):
            raise EmptyCloudError(f"target cloud has {obj.shape[0]} points after down-sampling")
        normals, _ = estimate_normals(obj, c.normal_neighbours, vp)
        centroid = obj.mean(axis=0)
        reach = float(np.max(np.linalg.norm(obj - centroid, axis=1))) + g.max_width_m + g.approach_clearance_m
        scene = np.zeros((0, 3)) if scene_points is None or len(scene_points) == 0 else \
            _capped_downsample(crop_ball(np.asarray(scene_points, float), centroid, reach), c.scene_voxel_m,
                               c.max_scene_points)

        R, anchors = self._candidates(obj, normals, vp, down)
        R, t, width, quality, on_edge = self._fit_width_and_quality(obj, normals, vp, R, anchors, down)
        if len(t) == 0:
            return GraspGroup()
        view = t - vp
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        approach_align = np.clip(np.einsum("ij,ij->i", R[:, :, 0], view), 0.0, 1.0)
        offset = t - _centre_estimate(obj, vp, c.centre_behind_visible)
        along = np.einsum("ij,ij->i", offset, R[:, :, 0])
        offset -= along[:, None] * R[:, :, 0]  # across the approach
        d2 = np.sum(offset * offset, axis=1)
        if c.centre_reach_weight > 0:
            pad_middle = c.fingertip_depth_m - 0.5 * g.finger_length_m  # along the approach
            short = np.clip(-along - pad_middle - c.centre_reach_tolerance_m, 0.0, None)
            if down is not None:
                a_down = R[:, :, 0] @ (np.asarray(down, float) / np.linalg.norm(down))
                short = short * np.sqrt(np.clip(1.0 - a_down * a_down, 0.0, 1.0))
            d2 = d2 + (c.centre_reach_weight * short) ** 2
        if c.centre_vertical_weight > 0 and down is not None:
            d_unit = np.asarray(down, float) / np.linalg.norm(down)
            d2 = d2 + (c.centre_vertical_weight * along * (R[:, :, 0] @ d_unit)) ** 2  # height left out
        centring = np.exp(-d2 / c.centre_sigma_m ** 2)
        uncentred = quality * ((1.0 - c.approach_weight) + c.approach_weight * approach_align)
        score = uncentred * ((1.0 - c.centre_weight) + c.centre_weight * centring)
        keep = uncentred >= c.min_score
        if down is not None:
            up = -np.asarray(down, float) / np.linalg.norm(down)
            level = estimate_support(obj @ up, scene @ up, c.support)
            keep &= self._above_support(level, up, R, t, width)
            if c.flatten_support_band:
                scene = flatten_support(scene, up, level, c.support_clearance_m + 0.001)
        order = np.argsort(-score[keep])[: c.stage2_candidates]
        R, t, width, score, on_edge = (x[keep][order] for x in (R, t, width, score, on_edge))
        if len(t) == 0:
            return GraspGroup()
        free = self._collision_free(obj, scene, R, t, width)
        if c.mirror_unseen_back and free.any():  # checked on the free candidates only (each stands alone)
            # under a level top's edges the walls are taken vertical: the back lies under the top
            skip = on_edge & c.level_edge.skip_mirror
            idx = np.flatnonzero(free & ~skip)
            back = self._collision_free(_mirror_unseen_back(obj, vp), np.zeros((0, 3)), R[idx], t[idx], width[idx]) \
                if len(idx) else np.zeros(0, dtype=bool)
            if back.any() or (free & skip).any():  # dropped when it would block every grasp
                free[idx[~back]] = False
        n = int(free.sum())
        if n == 0:
            logger.debug("all %d grasp candidates collide", len(t))
            return GraspGroup()
        grasps = GraspGroup.from_components(score[free], width[free], np.full(n, g.finger_height_m),
                                            np.full(n, c.fingertip_depth_m), R[free], t[free], object_id)
        return grasps.nms(c.nms_translation_m, c.nms_rotation_rad)[: c.max_grasps]

    def _candidates(self, obj: np.ndarray, normals: np.ndarray, vp: np.ndarray, down: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Candidate rotations (M, 3, 3) and their anchors (M, 3); each is pushed into the surface
        by every one of ``centre_depths_m`` in stage 1."""
        c = self.config
        rng = np.random.default_rng(c.seed)
        k = min(c.num_anchors, obj.shape[0])
        idx = rng.choice(obj.shape[0], size=k, replace=False)
        p, n = obj[idx], normals[idx]
        ray = p - vp
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        approaches = [-n, ray]
        view = obj.mean(axis=0) - vp
        axes = [min_area_rectangle_axes(obj, view / np.linalg.norm(view))]  # square to the target
        if down is not None:
            d = np.asarray(down, float) / np.linalg.norm(down)
            approaches.append(np.broadcast_to(d, p.shape))
            axes.append(min_area_rectangle_axes(obj, d))
        families = len(approaches)
        approaches = np.concatenate(approaches, axis=0)  # (A, 3), A = 2k or 3k
        anchors = np.tile(p, (families, 1))
        u, w = _orthonormal_basis(approaches)
        theta = np.arange(c.num_rotations) * np.pi / c.num_rotations
        closing = np.cos(theta)[None, :, None] * u[:, None] + np.sin(theta)[None, :, None] * w[:, None]
        if c.aligned_closings:
            directions = np.concatenate([np.tile(n, (families, 1))[:, None],
                                         np.broadcast_to(np.concatenate(axes)[None], (len(u), 2 * len(axes), 3))],
                                        axis=1)  # (A, m, 3)
            along = np.einsum("amk,ak->am", directions, approaches)
            lateral = directions - along[..., None] * approaches[:, None]
            norm = np.linalg.norm(lateral, axis=2, keepdims=True)
            # a direction (nearly) along the approach has no usable lateral part: fall back to u
            lateral = np.where(norm > 0.5, lateral / np.maximum(norm, 1e-9), u[:, None])
            closing = np.concatenate([closing, lateral], axis=1)
        a = np.broadcast_to(approaches[:, None], closing.shape)
        R = np.stack([a, closing, np.cross(a, closing)], axis=-1).reshape(-1, 3, 3)  # columns
        return R, np.repeat(anchors, closing.shape[1], axis=0)

    def _fit_width_and_quality(self, obj, normals, vp, R, anchors, down=None):
        """Stage 1: width, re-centring and antipodal quality from the target points alone.

        Every rotation ``R`` (Shape: (M, 3, 3)) at its anchor (Shape: (M, 3)) is tried at each
        of the ``centre_depths_m`` along its approach: C = M x D candidates, which share their
        coordinates across the approach (a depth only shifts x). The width and the re-centred
        gripper's collision with the target's own points are found for every candidate; the
        contact quality (most of the work) only for those that fit the opening and do not hit
        the target. Returns the survivors' ``R``, re-centred centres, width, quality and whether a
        contact is an unseen level top edge (:class:`~.grasp_contacts.LevelEdgeConfig`).
        """
        c, g = self.config, self.config.gripper
        depths = np.asarray(c.centre_depths_m)
        x0, y, z = _gripper_coords(obj, R, anchors)  # each (M, N), x from the anchor
        across = (np.abs(z) < g.finger_height_m / 2) & (np.abs(y) < g.max_width_m / 2 + g.finger_thickness_m)
        # pads at x in (fingertip - finger length, fingertip) from a centre pushed d in
        slab = np.stack([across & (x0 > d + c.fingertip_depth_m - g.finger_length_m) & (x0 < d + c.fingertip_depth_m)
                         for d in depths], axis=1)  # (M, D, N)
        count = slab.sum(axis=2)
        y_min = np.where(slab, y[:, None], np.inf).min(axis=2)
        y_max = np.where(slab, y[:, None], -np.inf).max(axis=2)
        width = y_max - y_min + 2 * c.width_margin_m
        # The target must end inside the opening: points in the outer finger-thickness band of
        # the search window mean it continues beyond the fingers' reach.
        ok = (count >= c.min_inner_points) & (width <= g.max_width_m) & (y_max < g.max_width_m / 2) \
            & (y_min > -g.max_width_m / 2)
        m, k = np.nonzero(ok)  # rotation and depth of each candidate that fits
        shift = 0.5 * (y_min[m, k] + y_max[m, k])
        width = np.clip(width[m, k], g.min_width_m, None)
        x = x0[m] - depths[k].astype(np.float32)[:, None]
        y, z, slab = y[m], z[m], slab[m, k]
        # the target's own visible points must not hit the re-centred gripper (cheap here, where
        # the coordinates exist; keeps such candidates from crowding stage 2)
        open_width = g.max_width_m if c.open_on_approach else None
        hit, _ = g.collision_and_inner((x, y - shift[:, None].astype(np.float32), z), width,
                                       np.full(len(m), c.fingertip_depth_m), open_width)
        free = ~hit.any(axis=1)
        m, k, shift, width = m[free], k[free], shift[free], width[free]
        R = R[m]
        t = anchors[m] + depths[k][:, None] * R[:, :, 0]
        y_min, y_max = y_min[m, k], y_max[m, k]
        quality, edges = contact_quality(c, obj, normals, vp, R, t, (x[free], y[free], z[free]), slab[free],
                                         y_min, y_max, down, return_edges=True)
        return R, t + shift[:, None] * R[:, :, 1], width, quality, edges.any(axis=1)

    def _above_support(self, level: SupportLevel, up: np.ndarray, R: np.ndarray, t: np.ndarray,
                       width: np.ndarray) -> np.ndarray:
        """Candidates whose fingers stay above the support. Shape: (C,)

        The support (:func:`~.support_plane.estimate_support`) is the floor or table around the
        target: a ball's lowest visible point lies well above it.
        """
        c, g = self.config, self.config.gripper
        support = level.height_m
        along = R.transpose(0, 2, 1) @ up  # up in each gripper frame, (C, 3)
        d = c.fingertip_depth_m
        half_span = width / 2 + g.finger_thickness_m  # at the grasp width: a lightly brushed floor is harmless
        lowest = t @ up + np.minimum(d * along[:, 0], (d - g.finger_length_m) * along[:, 0]) \
            - half_span * np.abs(along[:, 1]) - 0.5 * g.finger_height_m * np.abs(along[:, 2])
        return lowest >= support - c.support_clearance_m

    def _collision_free(self, obj, scene, R, t, width) -> np.ndarray:
        """Stage 2: no point in fingers / palm / corridor, no scene point between the pads."""
        c, g = self.config, self.config.gripper
        depth = np.full(len(t), c.fingertip_depth_m)
        open_width = g.max_width_m if c.open_on_approach else None
        hit_obj, _ = g.collision_and_inner(_gripper_coords(obj, R, t), width, depth, open_width)
        free = ~hit_obj.any(axis=1)
        if scene.shape[0]:
            hit, inner = g.collision_and_inner(_gripper_coords(scene, R, t), width, depth, open_width)
            free &= ~hit.any(axis=1) & (inner.sum(axis=1) <= c.max_scene_points_inside)
        return free


def _centre_estimate(obj: np.ndarray, viewpoint: np.ndarray, behind: float,
                     depth_quantile: float = 0.95) -> np.ndarray:
    """The target's centre for the centring term: the visible centroid moved ``behind`` of the
    way along the viewing direction to the mirror plane of :func:`_mirror_unseen_back`. Shape: (3,)"""
    centroid = obj.mean(axis=0)
    if behind == 0:
        return centroid
    view, depth, plane = _mirror_plane(obj, viewpoint, depth_quantile)
    return centroid + behind * (plane - float(depth.mean())) * view


def _mirror_plane(obj: np.ndarray, viewpoint: np.ndarray,
                  depth_quantile: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The viewing direction (viewpoint to the visible centroid, unit), each visible point's depth along
    it and the depth of the mirror plane (the ``depth_quantile`` of those depths) of
    :func:`_mirror_unseen_back`. Shape: (N, 3) -> (3,), (N,), float"""
    view = obj.mean(axis=0) - viewpoint
    view /= max(float(np.linalg.norm(view)), 1e-9)
    depth = (obj - viewpoint) @ view
    return view, depth, float(np.quantile(depth, depth_quantile))


def _mirror_unseen_back(obj: np.ndarray, viewpoint: np.ndarray, depth_quantile: float = 0.95) -> np.ndarray:
    """Stand-in points for the target's unseen back, for the finger collision check.

    A single view sees only the front of the target. Its visible points are mirrored about
    the plane, normal to the viewing direction, through the deepest visible points (the
    ``depth_quantile`` of their depth): exact for a cylinder or sphere seen from the side
    (the silhouette lies on the mirror plane), conservative (thicker) for boxes.

    Shape: (N, 3) -> (N, 3)
    """
    view, depth, plane = _mirror_plane(obj, viewpoint, depth_quantile)
    return obj + 2.0 * (plane - depth)[:, None] * view[None]
