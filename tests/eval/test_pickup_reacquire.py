"""The cylinder a lost target is searched in (planner pick-up): construction, image region, point rule."""

from __future__ import annotations

import numpy as np

from quadwbg_ms.eval.pickup_reacquire import TargetAnchor


def _cloud(centre, radius, height, n=400, seed=0):
    rng = np.random.default_rng(seed)
    ang, r = rng.uniform(0, 2 * np.pi, n), radius * np.sqrt(rng.uniform(0, 1, n))
    return np.stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang), rng.uniform(0, height, n)], 1)


def test_anchor_from_a_cloud_and_its_point_rule():
    a = TargetAnchor.from_points(_cloud((1.0, 2.0), 0.05, 0.1), margin_m=0.03)
    assert np.allclose(a.centre[:2], [1.0, 2.0], atol=0.01)
    assert 0.07 < a.radius_m < 0.09 and a.z_lo_m < 0.0 and 0.12 < a.z_hi_m < 0.14
    pts = np.array([[1.0, 2.0, 0.05], [1.0, 2.0, 0.0], [1.2, 2.0, 0.05], [1.0, 2.0, 0.3]])
    assert a.contains(pts).tolist() == [True, True, False, False]
    assert a.contains(pts, above_bottom_m=0.015).tolist() == [True, False, False, False]  # the support dropped
    assert TargetAnchor.from_points(np.zeros((2, 3)), 0.03) is None


def test_image_region_covers_the_projected_cylinder_and_nothing_behind_the_camera():
    a = TargetAnchor(np.array([0.0, 0.0, 0.0]), 0.05, 0.0, 0.1)
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    # camera 1 m in front of the cylinder (world x), looking back along -x: cam z = -world x
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    cam_from_world[:3, 3] = [0.0, 0.05, 1.0]
    region = a.image_region(K, cam_from_world, (240, 320))
    vs, us = np.nonzero(region)
    assert region[120, 160] and 25 < us.max() - us.min() < 40 and 25 < vs.max() - vs.min() < 40
    behind = cam_from_world.copy()
    behind[:3, 3] = [0.0, 0.05, -1.0]
    assert not a.image_region(K, behind, (240, 320)).any()
