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


def test_a_far_cloud_gives_a_prism_stretched_along_the_line_of_sight():
    """Stereo depth at range r is uncertain by about sigma * r^2 along the camera's ray: the prism reaches
    that far before and behind the cloud, and no farther to the side."""
    cloud = _cloud((2.0, 0.0), 0.03, 0.08)
    camera = np.array([0.0, 0.0, 0.6])
    sigma = 0.5 / (333.0 * 0.055)  # 0.5 px of disparity, 333 px focal length, 55 mm baseline
    a = TargetAnchor.from_points(cloud, 0.03, camera, sigma)
    r = np.linalg.norm(np.median(cloud, axis=0) - camera)
    assert np.isclose(a.range_m, r) and np.allclose(a.along, [1.0, 0.0], atol=0.01)
    assert np.isclose(a.along_m, sigma * r ** 2 * np.linalg.norm(np.median(cloud, axis=0)[:2]) / r)
    assert 0.09 < a.along_m < 0.13
    behind, before, side = [2.0 + a.along_m + 0.05, 0.0, 0.04], [2.0 - a.along_m - 0.05, 0.0, 0.04], [2.0, 0.1, 0.04]
    far_behind = [2.0 + a.along_m + a.radius_m + 0.01, 0.0, 0.04]
    assert a.contains(np.array([behind, before, side, far_behind])).tolist() == [True, True, False, False]
    cyl = TargetAnchor.from_points(cloud, 0.03)
    assert cyl.along_m == 0.0 and not cyl.contains(np.array([behind]))[0] and np.isinf(cyl.range_m)
    # seen from the side (camera on +y looking along -y) the prism covers a wider image area than the cylinder
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])
    cam_from_world[:3, 3] = -cam_from_world[:3, :3] @ np.array([2.0, 1.5, 0.04])
    wide, narrow = a.image_region(K, cam_from_world, (240, 320)), cyl.image_region(K, cam_from_world, (240, 320))
    assert (narrow & ~wide).sum() == 0
    us_w, us_n = np.nonzero(wide)[1], np.nonzero(narrow)[1]
    assert (us_w.max() - us_w.min()) - (us_n.max() - us_n.min()) > 300 * 2 * a.along_m / 1.5 * 0.8


def test_a_target_without_a_cloud_gets_a_prism_around_its_mask_ray_point():
    camera = np.array([0.0, 0.0, 0.6])
    point = np.array([1.5, 0.5, 0.78])  # a plum's mask ray point on a 0.75 m table
    a = TargetAnchor.around_point(point, 0.03, camera, 0.5 / (333.0 * 0.055))
    assert np.allclose(a.centre, point) and np.isclose(a.radius_m, 0.06) and np.isinf(a.range_m)
    assert a.along_m > 0.03 and np.allclose(a.along, point[:2] / np.linalg.norm(point[:2]))
    table_top, plum_top, beside = [1.5, 0.5, 0.75], [1.5, 0.5, 0.8], [1.5, 0.62, 0.78]
    assert a.contains(np.array([table_top, plum_top, beside]), above_bottom_m=0.015).tolist() == [False, True, False]
