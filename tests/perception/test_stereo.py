"""Active stereo depth: bounded error on textured opaque surfaces, real failure modes elsewhere."""

import dataclasses

import cv2
import numpy as np
import pytest

from quadwbg_ms.perception import InvalidFrameError, StereoConfig, StereoDepth, depth_error_stats
from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID


def _depth(view, **cfg):
    f = view.frame
    return StereoDepth(StereoConfig(**cfg)).compute(f.ir_left, f.ir_right, f.K_ir, f.baseline_m).depth_m


@pytest.mark.parametrize("lr_check", ["internal", "full"])
def test_error_bounded_on_textured_opaque(cylinder_view, lr_check):
    depth = _depth(cylinder_view, lr_check=lr_check)
    for region in (cylinder_view.seg_gt == TARGET_ID, cylinder_view.seg_gt == 0):
        s = depth_error_stats(depth, cylinder_view.depth_gt_m, region)
        assert s.valid_fraction > 0.6
        assert s.median_abs_error_m < 0.005
        assert s.p90_abs_error_m < 0.015
        assert s.outlier_fraction < 0.05


def test_holes_at_occlusion_edges(cylinder_view):
    depth = _depth(cylinder_view)
    gt = cylinder_view.depth_gt_m.astype(np.float32)
    k = np.ones((7, 7), np.uint8)
    edges = (cv2.dilate(gt, k) - cv2.erode(gt, k)) > 0.03
    w = gt.shape[1]
    inside = np.zeros_like(edges)
    inside[:, 100:w] = True  # ignore SGBM's left border without disparities
    hole_rate_edges = np.mean(depth[edges & inside] == 0)
    hole_rate_elsewhere = np.mean(depth[~edges & inside] == 0)
    assert hole_rate_edges > 2 * hole_rate_elsewhere
    assert np.all(depth[:, :50] == 0)  # the left band has no right-view match, as on the D415


def test_transparent_target_gets_background_or_no_depth(transparent_view):
    depth = _depth(transparent_view)
    s = depth_error_stats(depth, transparent_view.depth_gt_m, transparent_view.seg_gt == TARGET_ID)
    # the dots land on the floor behind: stereo reports the floor (centimetres too far)
    assert s.valid_fraction < 0.3 or s.median_abs_error_m > 0.02


def test_specular_target_has_wrong_or_missing_depth(specular_view, cylinder_view):
    depth = _depth(specular_view)
    region = specular_view.seg_gt == TARGET_ID
    s = depth_error_stats(depth, specular_view.depth_gt_m, region)
    opaque = depth_error_stats(_depth(cylinder_view), cylinder_view.depth_gt_m, cylinder_view.seg_gt == TARGET_ID)
    bad = 1.0 - s.valid_fraction * (1.0 - s.outlier_fraction)
    bad_opaque = 1.0 - opaque.valid_fraction * (1.0 - opaque.outlier_fraction)
    assert bad > bad_opaque + 0.1


def test_rgb_edge_fusion_removes_only_few_pixels(cylinder_view):
    from quadwbg_ms.perception import registration_maps

    f = cylinder_view.frame
    sd = StereoDepth()
    depth = sd.compute(f.ir_left, f.ir_right, f.K_ir, f.baseline_m).depth_m
    rgb_ir = registration_maps(depth, f.K_ir, f.K_rgb, f.T_rgb_from_irleft).warp_image(f.rgb)
    fused = sd.apply_rgb_edges(depth, rgb_ir)
    assert np.all(fused[fused > 0] == depth[fused > 0])
    removed = (depth > 0) & (fused == 0)
    assert 0 < removed.sum() < 0.05 * (depth > 0).sum()


def test_bad_inputs_raise(cylinder_view):
    f = cylinder_view.frame
    sd = StereoDepth()
    with pytest.raises(InvalidFrameError):
        sd.compute(f.ir_left, f.ir_right[:, :-1], f.K_ir, f.baseline_m)
    with pytest.raises(InvalidFrameError):
        sd.compute(f.ir_left.astype(np.float32), f.ir_right, f.K_ir, f.baseline_m)
    with pytest.raises(InvalidFrameError):  # 32 px wide cannot hold 96 disparities
        sd.compute(f.ir_left[:, :32].copy(), f.ir_right[:, :32].copy(), f.K_ir, f.baseline_m)
    with pytest.raises(InvalidFrameError):
        dataclasses.replace(f, ir_left=f.ir_left[:, :-2])
