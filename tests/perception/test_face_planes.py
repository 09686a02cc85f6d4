"""Planar faces of the target depth and the far-band fill from them (perception/face_planes.py)."""

import numpy as np
import pytest

from quadwbg_ms.perception.face_planes import (
    FacePlaneConfig,
    far_top_edge_points,
    fill_from_face_planes,
    fit_face_planes,
)
from quadwbg_ms.perception.pointcloud import complete_depth_in_mask


def _top_face(seed: int = 0):
    """A box top seen obliquely: depth recedes upwards in the image (1/z affine in u, v), stereo
    noise and a quantisation ripple; the far band (rows 20-27) lost, the rows next to it (28-30)
    flattened to row 31's depth, as SGBM does before the floor behind."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:100, 0:120].astype(np.float64)
    truth = (1.0 / (1.6 + 0.004 * (v - 50) + 0.0005 * (u - 60))).astype(np.float32)
    noisy = truth + rng.normal(0, 0.001, truth.shape) + 0.002 * np.sin(v / 2.0)
    mask = np.zeros(truth.shape, bool)
    mask[20:80, 30:90] = True
    raw = noisy.astype(np.float32)
    raw[20:28] = 0.0
    raw[28:31] = raw[31]
    return truth, raw, mask


def test_fit_finds_the_planes_of_two_faces():
    truth, _, mask = _top_face()
    v, u = np.mgrid[0:100, 0:120]
    side = (1.0 / (1.5 - 0.006 * (v - 50))).astype(np.float32)  # a second face below row 60
    depth = np.where(v >= 60, side, truth)
    vs, us = np.nonzero(mask)
    faces = fit_face_planes(us, vs, depth[vs, us], FacePlaneConfig(min_share=0.2))
    assert len(faces) == 2
    np.testing.assert_allclose(faces[0], [1.6 - 0.2 - 0.03, 0.0005, 0.004], atol=1e-6)  # the larger (top) face
    np.testing.assert_allclose(faces[1], [1.5 + 0.3, 0.0, -0.006], atol=1e-6)


def test_far_band_is_filled_from_the_whole_face():
    truth, raw, mask = _top_face()
    local = complete_depth_in_mask(raw, mask, fit="plane")
    faces = complete_depth_in_mask(raw, mask, fit="plane", faces=FacePlaneConfig())
    band = mask & (np.arange(100)[:, None] < 28)
    assert np.all(faces[band] > 0), "the whole far band gets depth"
    assert np.mean(local[band] > 0) < 0.95, "the local fill leaves the outermost rows of the band empty"
    err_local = np.abs(local[band & (local > 0)] - truth[band & (local > 0)]).max()
    err_faces = np.abs(faces[band] - truth[band]).max()
    assert err_local > 0.008 and err_faces < 0.003, (err_local, err_faces)
    kept = mask & (raw > 0)
    np.testing.assert_array_equal(faces[kept], local[kept])  # valid depth: as the local completion
    np.testing.assert_array_equal(faces[~mask], raw[~mask])


def test_far_only_leaves_the_near_side_to_the_local_fill():
    truth, raw, mask = _top_face()
    raw = raw.copy()
    raw[72:80] = 0.0  # the near band lost too: the top plane comes towards the camera there
    far = complete_depth_in_mask(raw, mask, fit="plane", faces=FacePlaneConfig(far_only=True))
    both = complete_depth_in_mask(raw, mask, fit="plane", faces=FacePlaneConfig(far_only=False))
    local = complete_depth_in_mask(raw, mask, fit="plane")
    near = mask & (np.arange(100)[:, None] >= 72)
    np.testing.assert_array_equal(far[near], local[near])
    assert not np.array_equal(both[near], local[near])
    assert np.all(far[mask & (np.arange(100)[:, None] < 28)] > 0)


def test_a_sphere_has_no_face():
    v, u = np.mgrid[0:100, 0:100].astype(np.float32)
    rho2 = ((u - 50) ** 2 + (v - 50) ** 2) / 30.0 ** 2
    mask = rho2 < 1.0
    depth = np.where(mask, 0.6 - 0.035 * np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0)), 0.0).astype(np.float32)
    vs, us = np.nonzero(mask)
    assert fit_face_planes(us, vs, depth[vs, us]) == []
    kept = np.where(mask & (rho2 < 0.8 ** 2), depth, np.nan)
    filled = np.where(mask, 0.5, np.nan)
    np.testing.assert_array_equal(fill_from_face_planes(kept, filled, mask), filled)


K = np.array([[300.0, 0.0, 60.0], [0.0, 300.0, 50.0], [0.0, 0.0, 1.0]])
UP = np.array([0.0, -1.0, -1.0]) / np.sqrt(2.0)  # camera pitched 45 deg down (OpenCV: y down, z forward)


def _floor_view(seed: int = 0, camera_height_m: float = 0.5):
    """A horizontal face 0.5 m below a camera pitched down: z = -h / (up . ray), the far band lost."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:100, 0:120].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    truth = (-camera_height_m / (rays @ UP)).astype(np.float32)
    mask = np.zeros(truth.shape, bool)
    mask[20:80, 30:90] = True
    raw = (truth + rng.normal(0, 0.001, truth.shape)).astype(np.float32)
    raw[20:28] = 0.0
    return truth, raw, mask, rays


def test_only_a_horizontal_top_face_fills_with_gravity_known():
    truth, raw, mask, rays = _floor_view()
    band = mask & (np.arange(100)[:, None] < 28)
    cfg = FacePlaneConfig(far_only=True)
    local = complete_depth_in_mask(raw, mask, fit="plane")
    level = complete_depth_in_mask(raw, mask, fit="plane", faces=cfg, K=K, up=UP)
    assert np.all(level[band] > 0) and np.abs(level[band] - truth[band]).max() < 0.003
    tilted_up = np.array([0.0, -np.sin(np.deg2rad(80)), -np.cos(np.deg2rad(80))])  # the face is 35 deg off level
    tilted = complete_depth_in_mask(raw, mask, fit="plane", faces=cfg, K=K, up=tilted_up)
    np.testing.assert_array_equal(tilted, local)
    # a part of the target 4 cm above the face: the face is not the target's top (a drill's base, a bowl's floor)
    raised = raw.copy()
    block = (slice(60, 80), slice(30, 45))
    raised[block] = (-(0.5 - 0.04) / (rays[block] @ UP)).astype(np.float32)
    np.testing.assert_array_equal(complete_depth_in_mask(raised, mask, fit="plane", faces=cfg, K=K, up=UP),
                                  complete_depth_in_mask(raised, mask, fit="plane"))


def test_pipeline_face_fill_on_a_rendered_box(rig, front_pose):
    from quadwbg_ms.perception import Annotation, Perception, PerceptionConfig
    from quadwbg_ms.perception.synthetic_render import render_view
    from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID, tabletop_scene

    view = render_view(tabletop_scene("box"), rig, front_pose, seed=0)  # box 60 x 100 x 80 mm at the origin
    ann = Annotation.from_mask(view.seg_gt_rgb == TARGET_ID)
    on = Perception(PerceptionConfig(fill_from_faces=True, detect_grasps=False))
    off = Perception(PerceptionConfig(detect_grasps=False))
    on.reset(view.frame, ann)
    off.reset(view.frame, ann)
    T = view.frame.T_base_from_cam
    pts_on, pts_off = (p.last_output.object_points @ T[:3, :3].T + T[:3, 3] for p in (on, off))
    assert len(pts_on) > len(pts_off), "the top face's far band gets more depth"
    new = pts_on[~np.isin(np.round(pts_on, 6).view("f8,f8,f8"), np.round(pts_off, 6).view("f8,f8,f8"))[:, 0]]
    assert len(new) > 0
    assert np.all(np.abs(new[:, 0]) < 0.04) and np.all(np.abs(new[:, 1]) < 0.06), "new points stay on the box"
    assert np.all(np.abs(new[:, 2] - 0.08) < 0.01), "on its top face"


def _far_edge_in_world(view, obj_world: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """far_top_edge_points on a rendered view, in and out of the world frame."""
    T = view.frame.T_base_from_cam
    obj = (obj_world - T[:3, 3]) @ T[:3, :3]
    up = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    edge = far_top_edge_points(obj, mask, view.frame.K_ir, up)
    return edge @ T[:3, :3].T + T[:3, 3]


def _visible_cloud(view, mask: np.ndarray) -> np.ndarray:
    from quadwbg_ms.perception.camera import backproject_depth

    T = view.frame.T_base_from_cam
    pts = backproject_depth(view.depth_gt_m, view.frame.K_ir, mask & (view.depth_gt_m > 0))
    return pts @ T[:3, :3].T + T[:3, 3]


def _gap_to_far_outline(points: np.ndarray) -> np.ndarray:
    """How far points lie from the far and lateral edges of the box's top (|x| <= 30, y <= 50 mm),
    inf outside it or nearer the near edge (y = -50 mm) than those. Shape: (N, 3) -> (N,)"""
    x, y = points[:, 0], points[:, 1]
    inside = (np.abs(x) <= 0.033) & (y <= 0.053) & (y >= -0.05)  # a pixel is ~2 mm there
    gap = np.minimum(0.05 - y, 0.03 - np.abs(x))
    return np.where(inside & (gap < y + 0.05), np.abs(gap), np.inf)


def test_far_top_edge_lies_on_the_box_top_s_far_edge(rig, front_pose):
    from quadwbg_ms.perception.synthetic_render import render_view
    from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID, tabletop_scene

    view = render_view(tabletop_scene("box"), rig, front_pose, seed=0)  # box 60 x 100 x 80 mm, seen from -y
    mask = view.seg_gt == TARGET_ID
    edge = _far_edge_in_world(view, _visible_cloud(view, mask), mask)
    assert len(edge) >= 10, "the far top edge is found"
    np.testing.assert_allclose(edge[:, 2], 0.08, atol=0.002)  # on the top face's plane
    assert np.all(_gap_to_far_outline(edge) < 0.006), "on the top's far outline, up to a pixel inside it"
    far = edge[:, 1] - 0.05  # the far top edge is y = +50 mm
    assert np.mean(np.abs(far) < 0.006) > 0.7 and np.ptp(edge[np.abs(far) < 0.006, 0]) > 0.04, "most of it"


def test_far_top_edge_needs_a_flat_top(rig, front_pose):
    from quadwbg_ms.perception.synthetic_render import render_view
    from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID, tabletop_scene

    view = render_view(tabletop_scene("sphere"), rig, front_pose, seed=0)
    mask = view.seg_gt == TARGET_ID
    assert len(_far_edge_in_world(view, _visible_cloud(view, mask), mask)) == 0, "a ball has no top face"
    assert far_top_edge_points(np.zeros((0, 3)), mask, view.frame.K_ir, np.array([0.0, -1.0, 0.0])).shape == (0, 3)


def test_pipeline_adds_the_far_top_edge_on_a_rendered_box(rig, front_pose):
    from quadwbg_ms.perception import Annotation, Perception, PerceptionConfig
    from quadwbg_ms.perception.synthetic_render import render_view
    from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID, tabletop_scene

    view = render_view(tabletop_scene("box"), rig, front_pose, seed=0)  # stereo depth: the frame has no depth
    ann = Annotation.from_mask(view.seg_gt_rgb == TARGET_ID)
    on, off = Perception(), Perception(PerceptionConfig(far_top_edge=False))
    on.reset(view.frame, ann)
    off.reset(view.frame, ann)
    T = view.frame.T_base_from_cam
    pts_on, pts_off = (p.last_output.object_points @ T[:3, :3].T + T[:3, 3] for p in (on, off))
    new = pts_on[len(pts_off):]
    np.testing.assert_allclose(pts_on[:len(pts_off)], pts_off)
    assert len(new) >= 10, "the far top edge comes on top of the stereo cloud"
    assert np.all(np.abs(new[:, 2] - 0.08) < 0.006) and np.all(_gap_to_far_outline(new) < 0.008)
    assert new[:, 1].mean() > np.quantile(pts_off[:, 1], 0.95), "beyond the stereo cloud's far side"


def test_gravity_comes_from_the_body_s_imu_not_its_z_axis(rig, front_pose):
    """The same render with the body pitched 0.4 rad (a GORM base reaching a table): with
    ``gravity_source="imu"`` (the default) the frame's gravity is the world's, so the far top edge lands on
    the box top at the same world points; the body's own -z (``body_z``) tilts every height by 0.4 rad
    and gives another cloud."""
    from quadwbg_ms.perception import Annotation, Perception, PerceptionConfig
    from quadwbg_ms.perception.frame import Frame
    from quadwbg_ms.perception.synthetic_render import render_view
    from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID, tabletop_scene

    c, s = np.cos(0.4), np.sin(0.4)
    pitched = np.eye(4)
    pitched[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    pitched[:3, 3] = [0.1, -0.6, 0.3]
    clouds = []
    for base in (None, pitched):
        view = render_view(tabletop_scene("box"), rig, front_pose, seed=0, T_world_from_base=base)
        np.testing.assert_allclose(view.frame.T_base_from_cam[:3, :3] @ view.frame.down_cam, (
            np.eye(3) if base is None else base[:3, :3].T) @ [0.0, 0.0, -1.0], atol=1e-9)
        p = Perception()
        p.reset(view.frame, Annotation.from_mask(view.seg_gt_rgb == TARGET_ID))
        world = (np.eye(4) if base is None else base) @ view.frame.T_base_from_cam
        clouds.append(p.last_output.object_points @ world[:3, :3].T + world[:3, 3])
    np.testing.assert_allclose(clouds[1], clouds[0], atol=1e-6)
    tilted = Perception(PerceptionConfig(gravity_source="body_z"))
    tilted.reset(view.frame, Annotation.from_mask(view.seg_gt_rgb == TARGET_ID))
    assert tilted.last_output.object_points.shape != clouds[1].shape
    with pytest.raises(Exception, match="gravity_base"):
        Frame(**{**view.frame.__dict__, "gravity_base": np.array([0.0, 0.0, -2.0])})


def test_unknown_gravity_source_fails_when_the_config_is_made():
    from quadwbg_ms.perception import PerceptionConfig

    with pytest.raises(ValueError, match="gravity_source must be one of 'body_z', 'imu'"):
        PerceptionConfig(gravity_source="accelerometer")
