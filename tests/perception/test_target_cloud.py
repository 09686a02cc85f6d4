"""Target-cloud clean-up: depth completion inside the mask and removal of detached blobs."""

import numpy as np

from quadwbg_ms.perception import Annotation, Perception, PerceptionConfig
from quadwbg_ms.perception.pointcloud import complete_depth_in_mask, drop_detached
from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID


def _plane_with_holes(seed: int = 0):
    rng = np.random.default_rng(seed)
    depth = (0.6 + 0.0005 * np.arange(120)[None, :] + rng.normal(0, 0.003, (100, 120))).astype(np.float32)
    mask = np.zeros(depth.shape, bool)
    mask[20:80, 30:90] = True
    holes = depth.copy()
    holes[30:40, 35:45] = 0.0          # an interior hole
    holes[20:80, 86:90] = 0.0          # the far edge lost (flying-pixel / RGB-edge bands)
    holes[50, 50] = 1.5                # a flying pixel
    return depth, holes, mask


def test_completion_fills_the_mask_and_removes_outliers():
    truth, raw, mask = _plane_with_holes()
    plane = 0.6 + 0.0005 * np.arange(120)[None, :].repeat(100, 0)
    out = complete_depth_in_mask(raw, mask)
    assert np.mean(out[mask] > 0) > 0.95, "the mask gets depth (the outermost pixels of a lost band may stay empty)"
    assert np.all(out[20:80, 30:88] > 0), "all but the outermost column"
    filled = mask & (out > 0)
    assert np.abs(out[filled] - plane[filled]).max() < 0.006
    assert np.abs(out[filled] - plane[filled]).mean() < 0.5 * np.abs(truth[filled] - plane[filled]).mean(), \
        "the masked median smooths the noise"
    np.testing.assert_array_equal(out[~mask], raw[~mask])  # outside the mask: untouched


def test_completion_does_not_invent_depth_without_support():
    raw = np.zeros((50, 50), np.float32)
    mask = np.zeros_like(raw, bool)
    mask[10:40, 10:40] = True
    raw[10:13, 10:13] = 0.5  # 9 valid pixels in a corner: fills grow from the rim, a few pixels per pass
    out = complete_depth_in_mask(raw, mask, fill_passes=2)
    assert 9 < np.count_nonzero(out) < mask.sum()
    assert np.count_nonzero(complete_depth_in_mask(np.zeros_like(raw), mask)) == 0


def test_drop_detached_removes_small_far_blobs_only():
    rng = np.random.default_rng(1)
    body = rng.uniform([-0.03, -0.03, 0.5], [0.03, 0.03, 0.52], (2000, 3))
    blob = rng.uniform([0.10, 0.0, 0.55], [0.11, 0.01, 0.56], (100, 3))
    kept = drop_detached(np.concatenate([body, blob]))
    assert len(kept) == len(body) and kept[:, 0].max() < 0.04
    handle = rng.uniform([-0.01, 0.03, 0.5], [0.01, 0.09, 0.52], (800, 3))  # attached part of the target
    assert len(drop_detached(np.concatenate([body, handle]))) == 2800


def test_pipeline_completes_the_stereo_target_cloud(cylinder_view):
    ann = Annotation.from_mask(cylinder_view.seg_gt_rgb == TARGET_ID)
    on, off = Perception(), Perception(PerceptionConfig(complete_target_depth=False))
    on.reset(cylinder_view.frame, ann)
    off.reset(cylinder_view.frame, ann)
    assert len(on.last_output.object_points) > len(off.last_output.object_points)
    np.testing.assert_array_equal(on.last_output.depth_m, off.last_output.depth_m)  # raw depth out, unchanged


def _sphere_depth(radius_px: float = 30.0, z0: float = 0.6, r_m: float = 0.035):
    """Z-depth of a sphere's front facing the camera (orthographic, 1 px = r_m / radius_px)."""
    v, u = np.mgrid[0:100, 0:100].astype(np.float32)
    rho2 = ((u - 50) ** 2 + (v - 50) ** 2) / radius_px ** 2
    mask = rho2 < 1.0
    depth = np.where(mask, z0 - r_m * np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0)), 0.0).astype(np.float32)
    return depth, mask, rho2


def test_plane_fit_fills_a_curved_rim_closer_than_the_median():
    truth, mask, rho2 = _sphere_depth()
    raw = truth.copy()
    raw[rho2 > 0.8 ** 2] = 0.0  # the rim band lost (flying pixels, discontinuity band)
    rim = mask & (rho2 > 0.8 ** 2)
    errors = {}
    for fit in ("median", "plane"):
        out = complete_depth_in_mask(raw, mask, fit=fit)
        filled = rim & (out > 0)
        assert filled.sum() > 0.5 * rim.sum()
        errors[fit] = float(np.mean(out[filled] - truth[filled]))  # < 0: towards the camera
        np.testing.assert_array_equal(out[~mask], raw[~mask])
    assert errors["median"] < -0.003, "the median pulls the rim towards the camera"
    assert abs(errors["plane"]) < 0.6 * abs(errors["median"])


def test_detached_patch_is_dropped_before_completion():
    from quadwbg_ms.perception.pointcloud import drop_detached_depth

    truth, _, mask = _plane_with_holes()
    raw = truth.copy()
    raw[45:55, 60:70] = 0.69  # a patch of the target matched to the support 9 cm behind
    K = np.array([[300.0, 0, 60], [0, 300.0, 50], [0, 0, 1]])
    cleaned = drop_detached_depth(raw, K, mask)
    assert np.all(cleaned[45:55, 60:70] == 0)
    np.testing.assert_array_equal(cleaned[:, :55], raw[:, :55])
    out = complete_depth_in_mask(cleaned, mask)
    assert np.all(np.abs(out[47:53, 62:68] - 0.63) < 0.01), "the hole is filled from the target around it"
    assert np.all(np.abs(complete_depth_in_mask(raw, mask)[47:53, 62:68] - 0.69) < 0.01), \
        "without: the patch stays"
