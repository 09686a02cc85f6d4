"""Stage 1 of the grasp detector: shared-depth coordinates and row-wise contact quality."""

import numpy as np

from quadwbg_ms.perception.grasp_contacts import contact_quality
from quadwbg_ms.perception.grasp_detector import AntipodalGraspDetector, _gripper_coords
from quadwbg_ms.perception.pointcloud import estimate_normals

DOWN = np.array([0.0, 0.0, 1.0])  # camera looking straight down at a floor at z = 0.5


def _box_cloud(size=(0.06, 0.04, 0.05), spacing=0.004, seed=0):
    """Visible faces (top, two sides) of a box seen from a camera above and in front."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    top_z = 0.5 - sz
    gx, gy = np.meshgrid(np.arange(-sx / 2, sx / 2, spacing), np.arange(-sy / 2, sy / 2, spacing))
    top = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, top_z)], 1)
    hx, hz = np.meshgrid(np.arange(-sx / 2, sx / 2, spacing), np.arange(top_z, 0.5, spacing))
    front = np.stack([hx.ravel(), np.full(hx.size, -sy / 2), hz.ravel()], 1)
    hy, hz2 = np.meshgrid(np.arange(-sy / 2, sy / 2, spacing), np.arange(top_z, 0.5, spacing))
    side = np.stack([np.full(hy.size, -sx / 2), hy.ravel(), hz2.ravel()], 1)
    cloud = np.concatenate([top, front, side]) + rng.normal(0, 2e-4, (len(top) + len(front) + len(side), 3))
    return cloud + np.array([0.01, 0.08, 0.0])  # off the optical axis: oblique rays


def _stage1(det, obj):
    normals, _ = estimate_normals(obj, det.config.normal_neighbours, np.zeros(3))
    R, anchors = det._candidates(obj, normals, np.zeros(3), DOWN)
    return normals, R, anchors, det._fit_width_and_quality(obj, normals, np.zeros(3), R, anchors, DOWN)


def test_stage1_candidates_are_centred_between_their_contacts():
    """Each survivor, re-checked from scratch at its own centre: the pads' region holds the
    target's points symmetrically about the centre and the width spans them plus the margins."""
    det = AntipodalGraspDetector()
    c, g = det.config, det.config.gripper
    obj = _box_cloud()
    _, R0, _, (R, t, width, quality, _) = _stage1(det, obj)
    assert 0 < len(t) < len(R0) * len(c.centre_depths_m)
    assert np.all((quality >= 0) & (quality <= 1))
    x, y, z = _gripper_coords(obj, R, t)
    slab = (np.abs(z) < g.finger_height_m / 2) & (x > c.fingertip_depth_m - g.finger_length_m) \
        & (x < c.fingertip_depth_m) & (np.abs(y) < g.max_width_m / 2 + g.finger_thickness_m)
    assert np.all(slab.sum(axis=1) >= c.min_inner_points)
    y_min = np.where(slab, y, np.inf).min(axis=1)
    y_max = np.where(slab, y, -np.inf).max(axis=1)
    np.testing.assert_allclose(y_min, -y_max, atol=1e-5)
    np.testing.assert_allclose(width, np.maximum(y_max - y_min + 2 * c.width_margin_m, g.min_width_m), atol=1e-5)
    assert np.all(width <= g.max_width_m + 1e-6)
    # the fingers, swept from the full opening, and the palm miss the target's points
    hit, _ = g.collision_and_inner((x, y, z), width, np.full(len(t), c.fingertip_depth_m), g.max_width_m)
    assert not hit.any()
    # each survivor is one of the candidate rotations, pushed one of the centre depths in from
    # its anchor along the approach, then re-centred along the closing only
    _, R_all, anchors = _stage1(det, obj)[:3]
    same_rotation = np.abs(R_all[None] - R[:, None]).max(axis=(2, 3)) < 1e-9  # (survivors, M)
    diff = t[:, None] - anchors[None]
    along = np.einsum("cmk,ck->cm", diff, R[:, :, 0])
    across = np.abs(np.einsum("cmk,ck->cm", diff, R[:, :, 2]))
    at_depth = np.min(np.abs(along[..., None] - np.asarray(c.centre_depths_m)), axis=2) < 1e-6
    assert np.all((same_rotation & (across < 1e-6) & at_depth).any(axis=1))

def test_contact_quality_is_row_wise():
    """Scoring a subset of candidates gives the subset of the scores of all of them (stage 1
    scores only the candidates that fit the opening)."""
    det = AntipodalGraspDetector()
    c, g = det.config, det.config.gripper
    obj = _box_cloud(seed=1)
    normals, _, _, (R, t, _, _, _) = _stage1(det, obj)
    x, y, z = _gripper_coords(obj, R, t)
    slab = (np.abs(z) < g.finger_height_m / 2) & (x > c.fingertip_depth_m - g.finger_length_m) \
        & (x < c.fingertip_depth_m) & (np.abs(y) < g.max_width_m / 2 + g.finger_thickness_m)
    y_min = np.where(slab, y, np.inf).min(axis=1)
    y_max = np.where(slab, y, -np.inf).max(axis=1)
    full = contact_quality(c, obj, normals, np.zeros(3), R, t, (x, y, z), slab, y_min, y_max, DOWN)
    assert full.max() > 0.5  # a box has well-opposed faces
    sub = np.random.default_rng(0).choice(len(t), size=len(t) // 3, replace=False)
    part = contact_quality(c, obj, normals, np.zeros(3), R[sub], t[sub], (x[sub], y[sub], z[sub]), slab[sub],
                           y_min[sub], y_max[sub], DOWN)
    np.testing.assert_allclose(part, full[sub], rtol=1e-5, atol=1e-6)
