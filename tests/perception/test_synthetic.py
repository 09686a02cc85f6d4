"""The analytic ray caster gives the known geometry."""

import numpy as np

from quadwbg_ms.perception.synthetic_render import look_at, render_view
from quadwbg_ms.perception.synthetic_scene import Scene, cylinder, plane, sphere


def test_plane_depth_matches_analytic(rig):
    T = look_at(np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 0.0]), up=np.array([0.0, 1.0, 0.0]))
    view = render_view(Scene([plane(0.0)]), rig, T)
    assert np.allclose(view.depth_gt_m, 0.5, atol=1e-6)  # fronto-parallel plane: constant z-depth


def test_sphere_and_cylinder_hits(rig):
    T = look_at(np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 0.0]), up=np.array([0.0, 1.0, 0.0]))
    scene = Scene([plane(0.0), sphere([0.0, 0.0, 0.05], 0.05, object_id=1),
                   cylinder([0.15, 0.0, 0.02], 0.02, 0.05, axis=(0, 1, 0), object_id=2)])
    view = render_view(scene, rig, T)
    h, w = view.depth_gt_m.shape
    assert view.seg_gt[h // 2, w // 2] == 1
    assert abs(view.depth_gt_m[h // 2, w // 2] - 0.4) < 2e-3  # sphere top at z = 0.1
    u = int(round(rig.K[0, 0] * 0.15 / 0.46 + rig.K[0, 2]))  # cylinder top at z = 0.04
    assert view.seg_gt[h // 2, u] == 2
    assert abs(view.depth_gt_m[h // 2, u] - 0.46) < 2e-3


def test_ir_pair_shows_dot_pattern(cylinder_view):
    ir = cylinder_view.frame.ir_left.astype(float)
    assert ir.std() > 10  # textured by the projector
    assert cylinder_view.frame.ir_left.shape == cylinder_view.frame.ir_right.shape
