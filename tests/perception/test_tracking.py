"""First-frame annotation -> mask, and mask tracking over a camera trajectory."""

import numpy as np
import pytest

from quadwbg_ms.perception import (
    Annotation,
    AnnotationSegmenter,
    EmptyMaskError,
    FlowTracker,
    FlowTrackerConfig,
    InvalidAnnotationError,
    NotInitialisedError,
    Segmenter,
    StereoDepth,
    TargetOutOfViewError,
    Tracker,
    mask_iou,
    registration_maps,
)
from quadwbg_ms.perception.synthetic_render import look_at, render_view
from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID, tabletop_scene


def _inputs(view):
    f = view.frame
    depth = StereoDepth().compute(f.ir_left, f.ir_right, f.K_ir, f.baseline_m).depth_m
    maps = registration_maps(depth, f.K_ir, f.K_rgb, f.T_rgb_from_irleft)
    return maps.warp_image(f.rgb), depth, maps


def _annotations(view):
    gt = view.seg_gt_rgb == TARGET_ID
    vs, us = np.nonzero(gt)
    return [
        Annotation.from_mask(gt),
        Annotation.from_box((us.min(), vs.min(), us.max(), vs.max())),
        Annotation.from_point((int(np.median(us)), int(np.median(vs)))),
    ]


@pytest.mark.parametrize("kind", [0, 1, 2], ids=["mask", "box", "point"])
def test_annotation_gives_accurate_mask(cylinder_view, kind):
    rgb_ir, depth, maps = _inputs(cylinder_view)
    ann = _annotations(cylinder_view)[kind].to_depth_view(maps, cylinder_view.frame.rgb.shape[:2])
    mask = AnnotationSegmenter().segment(rgb_ir, depth, ann)
    assert mask_iou(mask, cylinder_view.seg_gt == TARGET_ID) > 0.85


def test_tracker_iou_over_trajectory(cylinder_trajectory):
    tracker = FlowTracker()
    ious = []
    for i, view in enumerate(cylinder_trajectory):
        rgb_ir, depth, maps = _inputs(view)
        if i == 0:
            ann = Annotation.from_mask(view.seg_gt_rgb == TARGET_ID).to_depth_view(maps, view.frame.rgb.shape[:2])
            tracker.init(rgb_ir, depth, AnnotationSegmenter().segment(rgb_ir, depth, ann))
            continue
        ious.append(mask_iou(tracker.track(rgb_ir, depth), view.seg_gt == TARGET_ID))
    assert np.mean(ious) >= 0.85
    assert np.min(ious) >= 0.75


def test_target_out_of_view_raises(rig):
    # the camera pans away from the target until it leaves the image
    scene = tabletop_scene("cylinder")
    eye = np.array([0.05, -0.3, 0.4])
    aims = [np.array([0.0, 0.0, 0.03]) + np.array([0.06 * k, 0.0, 0.0]) for k in range(10)]
    views = [render_view(scene, rig, look_at(eye, aim), seed=k) for k, aim in enumerate(aims)]
    tracker = FlowTracker()
    rgb_ir, depth, _ = _inputs(views[0])
    tracker.init(rgb_ir, depth, views[0].seg_gt == TARGET_ID)
    ious = []
    with pytest.raises(TargetOutOfViewError):
        for view in views[1:]:
            rgb_ir, depth, _ = _inputs(view)
            ious.append(mask_iou(tracker.track(rgb_ir, depth), view.seg_gt == TARGET_ID))
    assert len(ious) >= 2 and ious[0] > 0.8  # tracked while visible, raised once gone
    assert np.count_nonzero(views[len(ious) + 1].seg_gt == TARGET_ID) < 0.3 * np.count_nonzero(
        views[0].seg_gt == TARGET_ID)


def test_small_far_target_is_tracked(rig):
    """A target 5.5 m away covers ~36 px (a ball at the far end of the pick-up placement covers 30-60 px
    at 424x240): it is tracked, not declared lost; an absolute 30 px floor would drop it."""
    scene = tabletop_scene("cylinder")
    views = [render_view(scene, rig, look_at(np.array([0.03 * k, -5.5, 0.5]), np.array([0.0, 0.0, 0.03])), seed=k)
             for k in range(5)]
    assert all(30 <= np.count_nonzero(v.seg_gt == TARGET_ID) <= 45 for v in views)

    def track_all(config):
        tracker = FlowTracker(config)
        rgb_ir, depth, _ = _inputs(views[0])
        tracker.init(rgb_ir, depth, views[0].seg_gt == TARGET_ID)
        return [mask_iou(tracker.track(*_inputs(v)[:2]), v.seg_gt == TARGET_ID) for v in views[1:]]

    assert min(track_all(FlowTrackerConfig())) > 0.45
    with pytest.raises(TargetOutOfViewError):
        track_all(FlowTrackerConfig(min_area_px=30, min_area_fraction=0.0))


def test_bad_annotations_and_state(cylinder_view):
    rgb_ir, depth, maps = _inputs(cylinder_view)
    with pytest.raises(EmptyMaskError):
        Annotation.from_mask(np.zeros((240, 424), bool))
    with pytest.raises(InvalidAnnotationError):
        Annotation.from_box((10, 10, 5, 20))
    with pytest.raises(InvalidAnnotationError):
        Annotation.from_point((1000, 5)).to_depth_view(maps, (240, 424))
    with pytest.raises(NotInitialisedError):
        FlowTracker().track(rgb_ir, depth)
    with pytest.raises(EmptyMaskError):
        FlowTracker().init(rgb_ir, depth, np.zeros(depth.shape, bool))


def test_protocols_are_satisfied():
    assert isinstance(AnnotationSegmenter(), Segmenter)
    assert isinstance(FlowTracker(), Tracker)
