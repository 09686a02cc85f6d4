"""The level-top-edge prior of top-down grasps (grasp_contacts.LevelEdgeConfig), on synthetic views."""

from dataclasses import replace

import numpy as np
import pytest
from pinhole_views import visible_points

from quadwbg_ms.perception import AntipodalGraspDetector, GraspDetectorConfig
from quadwbg_ms.perception.grasp_contacts import LevelEdgeConfig, contact_quality
from quadwbg_ms.perception.grasp_detector import _gripper_coords
from quadwbg_ms.perception.pointcloud import estimate_normals

DOWN = np.array([0.0, 0.0, -1.0])
ON = LevelEdgeConfig()  # on by default
OFF = LevelEdgeConfig(prior=0.0, skip_mirror=False)


def _view(target: np.ndarray, elevation_deg: float, azimuth_deg: float, distance_m: float = 0.6):
    """Visible target and floor points, and the camera position (the camera looks at the origin)."""
    e, a = np.deg2rad(elevation_deg), np.deg2rad(azimuth_deg)
    eye = distance_m * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    g = np.arange(-0.2, 0.2, 0.004)
    fx, fy = np.meshgrid(g, g)
    floor = np.stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)], axis=1)
    everything = np.concatenate([target, floor])
    label = np.r_[np.ones(len(target), bool), np.zeros(len(floor), bool)]
    seen = visible_points(everything, eye)
    return everything[seen[label[seen]]], everything[seen[~label[seen]]], eye


def _box(half=(0.0425, 0.0365, 0.014), n=30000, seed=0):
    """Surface samples of a box lying on the floor (the flat gelatin box by default)."""
    rng = np.random.default_rng(seed)
    half = np.asarray(half)
    pts = rng.uniform(-1, 1, (n, 3))
    face = rng.integers(0, 3, n)
    pts[np.arange(n), face] = np.sign(pts[np.arange(n), face])
    return pts * half + [0.0, 0.0, half[2]]


def _ball(radius=0.035, n=20000, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True) + [0.0, 0.0, radius]


def _scored(obj, eye, level_edge):
    """Stage-1 candidates and their quality, edge flags, with the given rule."""
    det = AntipodalGraspDetector(GraspDetectorConfig(level_edge=level_edge))
    c, g = det.config, det.config.gripper
    normals, _ = estimate_normals(obj, c.normal_neighbours, eye)
    R, anchors = det._candidates(obj, normals, eye, DOWN)
    R, t, width, quality, on_edge = det._fit_width_and_quality(obj, normals, eye, R, anchors, DOWN)
    x, y, z = _gripper_coords(obj, R, t)
    slab = (np.abs(z) < g.finger_height_m / 2) & (x > c.fingertip_depth_m - g.finger_length_m) \
        & (x < c.fingertip_depth_m) & (np.abs(y) < g.max_width_m / 2 + g.finger_thickness_m)
    y_min = np.where(slab, y, np.inf).min(axis=1)
    y_max = np.where(slab, y, -np.inf).max(axis=1)
    q, edges = contact_quality(c, obj, normals, eye, R, t, (x, y, z), slab, y_min, y_max, DOWN, return_edges=True)
    return R, quality, on_edge, q, edges


def _top_down(R, tilt_deg=10.0):
    return R[:, :, 0] @ DOWN >= np.cos(np.deg2rad(tilt_deg))


def test_switched_off_it_finds_no_edges():
    obj, _, eye = _view(_box(), 45.0, 20.0)
    R, quality, on_edge, q, edges = _scored(obj, eye, OFF)
    assert not on_edge.any() and not edges.any()
    assert np.array_equal(quality.shape, q.shape)


@pytest.mark.parametrize("elevation_deg, azimuth_deg", [(30.0, 0.0), (45.0, 20.0), (60.0, 200.0)])
def test_flat_box_from_above_gets_its_unseen_top_edges(elevation_deg, azimuth_deg):
    """The flat box's top-down candidates across its top (side faces a few rows high or unseen)
    are capped by the occluded-side prior; the level-edge rule raises the square ones only."""
    obj, _, eye = _view(_box(), elevation_deg, azimuth_deg)
    R0, q0, _, _, _ = _scored(obj, eye, OFF)
    R1, q1, on_edge, _, edges = _scored(obj, eye, ON)
    np.testing.assert_allclose(R0, R1)  # same candidates, only their quality changes
    np.testing.assert_array_equal(on_edge, edges.any(axis=1))
    top_down = _top_down(R1)
    closing = R1[:, :, 1]
    square = np.abs(closing[:, :2]).max(axis=1) > np.cos(np.deg2rad(5.0))  # along a box axis
    assert (on_edge & top_down & square).any()
    assert not on_edge[~_top_down(R1, 25.0)].any()  # never on side or oblique approaches
    assert np.all(q1 >= q0 - 1e-6)
    assert q1[top_down & square].max() >= 0.45
    # a closing 30 deg off the box's axes (outside the friction cone) gains nothing
    diagonal = top_down & (np.abs(closing[:, :2]).max(axis=1) < np.cos(np.deg2rad(30.0)))
    np.testing.assert_allclose(q1[diagonal], q0[diagonal], atol=1e-6)


def test_closing_across_the_view_on_a_flat_box_is_raised_from_the_occluded_prior():
    """Seen low along its length, neither of the flat box's side faces under the closing is
    seen: the occluded-side prior caps the grasp (the gelatin box's no-grasp on stereo)."""
    obj, _, eye = _view(_box(), 30.0, 0.0)
    R0, q0, _, _, _ = _scored(obj, eye, OFF)
    _, q1, _, _, _ = _scored(obj, eye, ON)
    across = _top_down(R0) & (np.abs(R0[:, 1, 1]) > np.cos(np.deg2rad(5.0)))
    assert q0[across].max() < 0.2 < 0.45 < q1[across].max()


def test_ball_is_left_alone():
    """The outermost points in a ball's pads lie below its top and face sideways; only at a low
    view can the top of its far silhouette pass for a level edge, and then rarely."""
    for elevation, azimuth in ((45.0, 20.0), (70.0, 200.0), (30.0, 100.0)):
        obj, _, eye = _view(_ball(), elevation, azimuth)
        _, q0, _, _, _ = _scored(obj, eye, OFF)
        _, q1, on_edge, _, _ = _scored(obj, eye, ON)
        assert on_edge.mean() < 0.005
        np.testing.assert_allclose(q1, q0)


def test_flat_box_keeps_a_square_top_down_grasp_with_the_rule():
    obj, scene, eye = _view(_box(), 45.0, 20.0)
    det = AntipodalGraspDetector(replace(GraspDetectorConfig(), level_edge=ON))
    grasps = det.detect(obj, scene, viewpoint=eye, down=DOWN)
    assert len(grasps) >= 1
    best = grasps.rotation_matrices[0]
    assert np.max(np.abs(best[:2, 1])) > np.cos(np.deg2rad(12.0))  # square to the box's faces
    assert grasps.widths[0] <= det.config.gripper.max_width_m
