"""Grasps on known geometry: antipodal across a cylinder, within the opening, collision-free."""

import numpy as np
import pytest

from quadwbg_ms.perception import (
    AntipodalGraspDetector,
    EmptyCloudError,
    GripperGeometry,
    StereoDepth,
    backproject_depth,
    transform_points,
)
from quadwbg_ms.perception.support_plane import estimate_support
from quadwbg_ms.perception.synthetic_trajectory import CYLINDER_AXIS, TARGET_ID

CYL_CENTRE = np.array([0.0, 0.0, 0.03])
CYL_RADIUS = 0.03


def _stereo_clouds(view):
    f = view.frame
    depth = StereoDepth().compute(f.ir_left, f.ir_right, f.K_ir, f.baseline_m).depth_m
    mask = view.seg_gt == TARGET_ID  # ground-truth mask: this test isolates the detector
    return backproject_depth(depth, f.K_ir, mask), backproject_depth(depth, f.K_ir, ~mask)


def _axis_distance(points):
    rel = points - CYL_CENTRE
    return np.linalg.norm(rel - np.outer(rel @ CYLINDER_AXIS, CYLINDER_AXIS), axis=1)


def test_cylinder_grasps_are_antipodal_across_axis(cylinder_view):
    obj, scene = _stereo_clouds(cylinder_view)
    grasps = AntipodalGraspDetector().detect(obj, scene)
    assert len(grasps) >= 1
    world = grasps.transform(cylinder_view.T_world_from_irleft)
    best = world[:3] if len(world) >= 3 else world
    closing = best.closing_vectors
    assert np.all(np.abs(closing @ CYLINDER_AXIS) < np.sin(np.deg2rad(25)))  # across the axis
    assert np.all(best.widths >= 2 * CYL_RADIUS - 0.01)
    assert np.all(world.widths <= GripperGeometry().max_width_m)
    assert np.all(_axis_distance(best.translations) < CYL_RADIUS)  # centre inside the cylinder
    assert np.all(np.diff(world.scores) <= 0)


def test_grasp_fingers_do_not_enter_floor_or_cylinder(cylinder_view):
    obj, scene = _stereo_clouds(cylinder_view)
    grasps = AntipodalGraspDetector().detect(obj, scene).transform(cylinder_view.T_world_from_irleft)
    g = GripperGeometry()
    top = grasps[:3]  # the ones a robot would execute; see the single-view caveat in the report
    for R, t, w, d in zip(top.rotation_matrices, top.translations, top.widths, top.depths):
        for centre, half in g.finger_boxes(w, d)[:3]:  # fingers and palm
            corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * half + centre
            world = corners @ R.T + t
            assert world[:, 2].min() > -0.005  # above the floor
            along = (world - CYL_CENTRE) @ CYLINDER_AXIS
            inside = (_axis_distance(world) < CYL_RADIUS - 0.004) & (np.abs(along) < 0.08)
            assert not inside.any()


def test_full_cylinder_cloud_from_any_side():
    # analytic 360-degree surface samples of an upright cylinder (a bottle): closing is horizontal
    rng = np.random.default_rng(0)
    phi = rng.uniform(0, 2 * np.pi, 3000)
    z = rng.uniform(-0.06, 0.06, 3000)
    pts = np.stack([0.025 * np.cos(phi), 0.025 * np.sin(phi), z], axis=1) + [0.0, 0.0, 0.5]
    grasps = AntipodalGraspDetector().detect(pts, viewpoint=np.array([0.0, -0.5, 0.5]))
    assert len(grasps) >= 1
    assert np.all(np.abs(grasps.closing_vectors[:, 2]) < 0.3)  # closing across the (z) axis
    assert np.all(np.abs(grasps.widths - 0.05) < 0.02)


def test_object_wider_than_opening_gives_no_grasp():
    # surface samples of a 20 x 20 x 12 cm block: nothing fits in an 85 mm gripper
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1.0, 1.0, (6000, 3))
    face = rng.integers(0, 3, 6000)
    pts[np.arange(6000), face] = np.sign(pts[np.arange(6000), face])  # push onto a face
    pts = pts * [0.1, 0.1, 0.06] + [0.0, 0.0, 0.45]
    grasps = AntipodalGraspDetector().detect(pts, viewpoint=np.zeros(3))
    assert len(grasps) == 0


def test_empty_cloud_raises():
    with pytest.raises(EmptyCloudError):
        AntipodalGraspDetector().detect(np.zeros((3, 3)))


def test_detector_is_deterministic(cylinder_view):
    obj, scene = _stereo_clouds(cylinder_view)
    a = AntipodalGraspDetector().detect(obj, scene).to_array()
    b = AntipodalGraspDetector().detect(obj, scene).to_array()
    assert np.array_equal(a, b)


def test_transform_helpers_consistent(cylinder_view):
    obj, _ = _stereo_clouds(cylinder_view)
    world = transform_points(cylinder_view.T_world_from_irleft, obj)
    assert np.median(_axis_distance(world)) == pytest.approx(CYL_RADIUS, abs=0.004)


def _box_cloud(size, centre, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    face = rng.integers(0, 3, n)
    pts[np.arange(n), face] = np.sign(pts[np.arange(n), face])
    return pts * np.asarray(size) / 2 + centre


def test_fingers_stay_above_the_support():
    from quadwbg_ms.perception import GraspDetectorConfig

    det = AntipodalGraspDetector(GraspDetectorConfig())
    down = np.array([0.0, 0.0, -1.0])
    obj = _box_cloud((0.05, 0.05, 0.05), [0.0, 0.0, 0.025])  # a cube on the floor (z = 0)
    floor = np.c_[np.random.default_rng(1).uniform(-0.15, 0.15, (400, 2)), np.zeros(400)]
    top_down = np.array([[0, 1, 0], [0, 0, -1], [-1, 0, 0]], float)  # columns: approach -z, closing x
    vertical_closing = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)  # approach x, closing -z
    R = np.stack([top_down, vertical_closing])
    t = np.array([[0.0, 0.0, 0.045], [0.0, 0.0, 0.02]])
    level = estimate_support(obj @ -down, floor @ -down)
    assert level.robust and abs(level.height_m) < 1e-9
    ok = det._above_support(level, -down, R, t, np.array([0.06, 0.06]))
    assert ok.tolist() == [True, False]  # fingertips 2.5 cm up / a finger 2 cm under the floor


def test_mirror_is_dropped_when_it_blocks_every_grasp(monkeypatch):
    # a concave target's mirrored "back" can block every grasp (a bowl's rim): the detector then
    # checks against the visible points and the scene only, instead of returning no grasp
    import quadwbg_ms.perception.grasp_detector as gd

    obj = _box_cloud((0.04, 0.06, 0.04), [0.0, 0.0, 0.5])
    plain = AntipodalGraspDetector(gd.GraspDetectorConfig(mirror_unseen_back=False)).detect(obj)
    assert len(plain) >= 1
    blob = np.random.default_rng(2).uniform(-0.15, 0.15, (3000, 3)) + [0.0, 0.0, 0.5]
    monkeypatch.setattr(gd, "_mirror_unseen_back", lambda o, vp: blob)
    fallback = AntipodalGraspDetector().detect(obj)
    assert np.array_equal(fallback.to_array(), plain.to_array())


def _front_of_sphere(centre, radius, viewpoint, n=2500, seed=0):
    """Points on the part of a sphere seen from ``viewpoint`` (minus the last 15 deg of its rim, which
    stereo loses), with 2 mm noise."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(4 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    to_cam = (viewpoint - centre) / np.linalg.norm(viewpoint - centre)
    d = d[d @ to_cam > np.sin(np.deg2rad(15.0))][:n]
    return centre + radius * d + rng.normal(0, 0.002, (len(d), 3))


def test_centre_estimate_lies_behind_the_visible_centroid():
    from quadwbg_ms.perception.grasp_detector import _centre_estimate

    centre, vp = np.array([0.0, 0.0, 0.6]), np.zeros(3)
    pts = _front_of_sphere(centre, 0.035, vp)
    assert pts.mean(axis=0)[2] < centre[2] - 0.015, "the visible centroid is in front"
    np.testing.assert_allclose(_centre_estimate(pts, vp, 0.0), pts.mean(axis=0))
    assert abs(_centre_estimate(pts, vp, 1.0)[2] - centre[2]) < 0.012



def test_reach_term_prefers_pads_over_the_middle_of_a_ball():
    # how far the ball's centre lies beyond the grasp centre along the approach, top-3 grasps, 4 views
    from quadwbg_ms.perception import GraspDetectorConfig

    centre, vp = np.array([0.0, 0.0, 0.6]), np.zeros(3)
    short = {}
    for weight in (0.0, 5.0):
        det = AntipodalGraspDetector(GraspDetectorConfig(centre_reach_weight=weight))
        values = []
        for seed in range(4):
            g = det.detect(_front_of_sphere(centre, 0.035, vp, seed=seed), viewpoint=vp)
            values += [float((R.T @ (centre - t))[0]) for R, t in zip(g.rotation_matrices[:3], g.translations[:3])]
        short[weight] = np.mean(values)
    assert short[5.0] < short[0.0] - 0.002
