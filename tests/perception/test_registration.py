"""RGB -> depth-view registration with the known extrinsic."""

import numpy as np

from quadwbg_ms.perception import fill_depth_holes, mask_iou, registration_maps
from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID


def test_rgb_mask_lands_on_depth_view_mask(cylinder_view):
    f = cylinder_view.frame
    maps = registration_maps(cylinder_view.depth_gt_m, f.K_ir, f.K_rgb, f.T_rgb_from_irleft)
    warped = maps.warp_mask(cylinder_view.seg_gt_rgb == TARGET_ID)
    unwarped_iou = mask_iou(cylinder_view.seg_gt_rgb == TARGET_ID, cylinder_view.seg_gt == TARGET_ID)
    assert mask_iou(warped, cylinder_view.seg_gt == TARGET_ID) > 0.95
    assert unwarped_iou < 0.9  # the 17.5 mm offset matters: without registration masks misalign


def test_fill_depth_holes():
    d = np.full((20, 20), 0.5, np.float32)
    d[5:8, 5:8] = 0.0
    filled = fill_depth_holes(d)
    assert np.all(filled > 0) and np.allclose(filled, 0.5)
