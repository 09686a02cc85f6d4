"""End-to-end: reset/step on synthetic frames, frames of grasps, and clear errors on bad input."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from quadwbg_ms.perception import (
    Annotation,
    EmptyCloudError,
    EmptyMaskError,
    GraspGroup,
    InvalidFrameError,
    NotInitialisedError,
    Perception,
    PerceptionError,
    TargetOutOfViewError,
    grasps_to_tcp_poses,
    mask_iou,
)
from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID


def test_reset_and_steps_track_and_grasp(cylinder_trajectory):
    p = Perception()
    first = cylinder_trajectory[0]
    vs, us = np.nonzero(first.seg_gt_rgb == TARGET_ID)
    mask, grasps = p.reset(first.frame, Annotation.from_box((us.min(), vs.min(), us.max(), vs.max())))
    assert mask_iou(mask, first.seg_gt == TARGET_ID) > 0.85
    for view in cylinder_trajectory[1:4]:
        mask, grasps = p.step(view.frame)
        assert isinstance(grasps, GraspGroup)
        assert mask_iou(mask, view.seg_gt == TARGET_ID) > 0.85
        assert len(grasps) > 0
        # grasp centres lie on the target: near its ideal 3D points (camera frame)
        ideal = view.depth_gt_m
        v, u = np.nonzero(view.seg_gt == TARGET_ID)
        z = ideal[v, u]
        K = view.frame.K_ir
        target_pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
        d = np.linalg.norm(grasps.translations[:, None] - target_pts[None], axis=-1).min(axis=1)
        assert np.all(d < 0.04)
    out = p.last_output
    assert set(out.timings_ms) == {"stereo", "registration", "tracking", "grasps"}
    # base-frame TCP poses agree with transforming the camera-frame grasps
    poses = grasps_to_tcp_poses(grasps, view.frame.T_base_from_cam)
    expected = grasps.translations @ view.frame.T_base_from_cam[:3, :3].T + view.frame.T_base_from_cam[:3, 3]
    assert np.allclose(poses[:, :3, 3], expected)


def test_step_before_reset_raises(cylinder_view):
    with pytest.raises(NotInitialisedError):
        Perception().step(cylinder_view.frame)


def test_transparent_target_gives_error_or_no_wrong_grasp(transparent_view):
    p = Perception()
    ann = Annotation.from_mask(transparent_view.seg_gt_rgb == TARGET_ID)
    try:
        _, grasps = p.reset(transparent_view.frame, ann)
    except EmptyCloudError:
        return
    # stereo sees the floor through the sphere: any grasp must not be "on" the sphere's floor patch
    ideal_top = transparent_view.depth_gt_m[transparent_view.seg_gt == TARGET_ID].min()
    assert len(grasps) == 0 or np.all(grasps.translations[:, 2] > ideal_top - 0.01)


def test_bad_inputs_raise_clear_errors(cylinder_view):
    f = cylinder_view.frame
    with pytest.raises(InvalidFrameError):
        dataclasses.replace(f, rgb=f.rgb[..., 0])
    with pytest.raises(InvalidFrameError):
        dataclasses.replace(f, K_ir=np.zeros((3, 3)))
    bad_T = f.T_base_from_cam.copy()
    bad_T[:3, :3] *= 2.0
    with pytest.raises(InvalidFrameError):
        dataclasses.replace(f, T_base_from_cam=bad_T)
    with pytest.raises(EmptyMaskError):
        Perception().reset(f, Annotation("mask", "rgb", mask=np.zeros(f.rgb.shape[:2], bool)))
    assert issubclass(TargetOutOfViewError, PerceptionError) and issubclass(EmptyCloudError, PerceptionError)


def test_masks_only_mode_is_fast_path(cylinder_trajectory):
    from quadwbg_ms.perception import PerceptionConfig

    p = Perception(PerceptionConfig(detect_grasps=False))
    first = cylinder_trajectory[0]
    p.reset(first.frame, Annotation.from_mask(first.seg_gt_rgb == TARGET_ID))
    mask, grasps = p.step(cylinder_trajectory[1].frame)
    assert len(grasps) == 0 and mask.any()


def test_masks_only_mode_still_gives_the_target_cloud(cylinder_trajectory):
    from quadwbg_ms.perception import PerceptionConfig

    p = Perception(PerceptionConfig(detect_grasps=False))
    first = cylinder_trajectory[0]
    p.reset(first.frame, Annotation.from_mask(first.seg_gt_rgb == TARGET_ID))
    p.step(cylinder_trajectory[1].frame)
    assert len(p.last_output.object_points) > 30 and p.initialised


def test_reacquire_from_expected_points_after_a_loss(cylinder_trajectory):
    """Ground-truth target points of a later view, moved into its camera frame, restart the tracking there."""
    view = cylinder_trajectory[5]
    v, u = np.nonzero(view.seg_gt == TARGET_ID)
    z = view.depth_gt_m[v, u]
    K = view.frame.K_ir
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    p = Perception()
    assert not p.initialised
    mask, _ = p.reacquire(view.frame, pts)
    assert p.initialised and mask_iou(mask, view.seg_gt == TARGET_ID) > 0.8
    with pytest.raises(TargetOutOfViewError):
        p.reacquire(view.frame, pts + np.array([5.0, 0.0, 0.0]))  # far outside the image
    with pytest.raises(TargetOutOfViewError):
        p.reacquire(view.frame, -pts)  # behind the camera


def test_reacquire_in_region_restarts_on_the_accepted_pixels_with_one_stereo_match(cylinder_view):
    """A lost target re-acquired from a candidate region and a point rule (within 1 cm of the target's
    ideal cloud): the new mask covers the target, the tracker runs again, and the frame's stereo match
    is computed once for the rule and the restart."""
    view = cylinder_view
    true = view.seg_gt == TARGET_ID
    v, u = np.nonzero(true)
    z = view.depth_gt_m[v, u]
    K = view.frame.K_ir
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    tree = cKDTree(pts)
    region = np.zeros_like(true)
    region[max(v.min() - 15, 0):v.max() + 15, max(u.min() - 15, 0):u.max() + 15] = True
    p = Perception()
    calls = []
    compute = p.stereo.compute
    p.stereo.compute = lambda *a, **k: calls.append(1) or compute(*a, **k)
    mask = p.reacquire_in_region(view.frame, region, lambda q: tree.query(q)[0] <= 0.01)
    assert mask is not None and p.initialised
    assert mask_iou(mask, true) > 0.9 and not (mask & ~region).any()
    assert len(calls) == 1
    p.step(view.frame)  # tracking goes on from the new mask
    assert mask_iou(p.last_output.mask, true) > 0.9


def test_reacquire_in_region_without_accepted_pixels_or_region(cylinder_view):
    p = Perception()
    region = np.ones(cylinder_view.seg_gt.shape, bool)
    assert p.reacquire_in_region(cylinder_view.frame, region, lambda q: np.zeros(len(q), bool)) is None
    assert not p.initialised
    with pytest.raises(TargetOutOfViewError):
        p.reacquire_in_region(cylinder_view.frame, np.zeros_like(region), lambda q: np.ones(len(q), bool))
