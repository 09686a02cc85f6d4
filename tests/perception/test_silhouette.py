"""Shape from silhouette for see-through targets: a glass standing on the floor, seen from above."""

import cv2
import numpy as np
import pytest

from quadwbg_ms.perception import AntipodalGraspDetector, d415_intrinsics
from quadwbg_ms.perception.silhouette import (
    inside_silhouette_solid,
    looks_opaque,
    looks_see_through,
    silhouette_height,
    silhouette_solid,
    support_height,
)

RADIUS, HEIGHT = 0.035, 0.12


def _view(elevation_deg: float, distance: float = 0.6):
    """Camera (OpenCV frame) looking at a vertical cylinder standing at the world origin."""
    el = np.deg2rad(elevation_deg)
    target = np.array([0.0, 0.0, HEIGHT / 2])
    eye = target + distance * np.array([np.cos(el), 0.0, np.sin(el)])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_wc = np.stack([x, y, z], axis=1)  # camera axes in the world
    K = d415_intrinsics(424, 240)
    # solid cylinder: dense samples of its surface
    phi, hh = np.meshgrid(np.linspace(0, 2 * np.pi, 400), np.linspace(0, HEIGHT, 200))
    side = np.stack([RADIUS * np.cos(phi), RADIUS * np.sin(phi), hh], -1).reshape(-1, 3)
    rr, aa = np.meshgrid(np.linspace(0, RADIUS, 40), np.linspace(0, 2 * np.pi, 200))
    top = np.stack([rr * np.cos(aa), rr * np.sin(aa), np.full_like(rr, HEIGHT)], -1).reshape(-1, 3)
    cam = (np.concatenate([side, top]) - eye) @ R_wc
    uv = np.round((cam / cam[:, 2:3]) @ K.T)[:, :2].astype(int)
    mask = np.zeros((240, 424), np.uint8)
    mask[uv[:, 1], uv[:, 0]] = 1
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
    up = R_wc.T @ np.array([0.0, 0.0, 1.0])
    floor = np.stack(np.meshgrid(np.linspace(-0.2, 0.2, 40), np.linspace(-0.2, 0.2, 40), [0.0]), -1).reshape(-1, 3)
    scene = (floor - eye) @ R_wc
    return K, mask, up, scene, eye, R_wc


@pytest.mark.parametrize("elevation_deg", [30.0, 50.0, 65.0])
def test_silhouette_profile_recovers_the_cylinder(elevation_deg):
    K, mask, up, scene, eye, R_wc = _view(elevation_deg)
    h_support = support_height(scene, up)
    assert h_support == pytest.approx(-eye[2], abs=1e-6)
    prof = silhouette_height(mask, K, up, h_support)
    assert prof["top"] == pytest.approx(HEIGHT, abs=0.012)
    assert np.median(prof["radii"]) == pytest.approx(RADIUS, abs=0.004)
    solid = silhouette_solid(mask, K, up, h_support) @ R_wc.T + eye  # to the world
    lateral_centre = (solid[:, 1].max() + solid[:, 1].min()) / 2
    assert abs(lateral_centre) < 0.005, "the axis lies in the silhouette's middle"
    assert abs(solid[:, 0].max() - RADIUS) < 0.012, "and a radius behind the base's near edge"
    assert solid[:, 2].min() > -0.005 and solid[:, 2].max() < HEIGHT + 0.012


def test_inside_test_on_a_profile_without_heights():
    """A profile with no height bins (a sliver of a mask) has no solid: no point lies inside it (the
    pick-up benchmark had stopped on numpy's interp of an empty profile)."""
    K, mask, up, scene, eye, R_wc = _view(30.0)
    prof = silhouette_height(mask, K, up, support_height(scene, up))
    inside = inside_silhouette_solid(scene[:50], prof)
    assert inside.shape == (50,)
    empty = dict(prof, heights=np.zeros(0), radii=np.zeros(0))
    assert not inside_silhouette_solid(scene[:50], empty).any()
    assert inside_silhouette_solid(np.zeros((0, 3)), empty).shape == (0,)


def test_see_through_test_and_grasp_on_the_solid():
    K, mask, up, scene, eye, R_wc = _view(45.0)
    h_support = support_height(scene, up)
    prof = silhouette_height(mask, K, up, h_support)
    floor_seen_through = scene[:200]
    assert looks_see_through(floor_seen_through, prof["top"], up, h_support)
    opaque = silhouette_solid(mask, K, up, h_support)  # a cloud with the target's own height
    assert not looks_see_through(opaque, prof["top"], up, h_support)
    grasps = AntipodalGraspDetector().detect(opaque, scene, np.zeros(3), down=-up)
    assert len(grasps) > 0
    centre = grasps.translations[0] @ R_wc.T + eye
    assert np.linalg.norm(centre[:2]) < 0.02, "the top grasp closes around the axis"
    assert grasps.widths[0] == pytest.approx(2 * RADIUS + 0.01, abs=0.012)


def test_pipeline_grasps_a_see_through_sphere_from_its_silhouette(transparent_view):
    """Stereo sees the table through the glass sphere; the pipeline grasps the silhouette solid."""
    from quadwbg_ms.perception import Annotation, Perception
    from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID

    p = Perception()
    _, grasps = p.reset(transparent_view.frame, Annotation.from_mask(transparent_view.seg_gt_rgb == TARGET_ID))
    assert p.last_see_through and len(grasps) > 0
    K, depth = transparent_view.frame.K_ir, transparent_view.depth_gt_m
    v, u = np.nonzero(transparent_view.seg_gt == TARGET_ID)
    z = depth[v, u]
    surface = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)  # ideal, scoring only
    assert np.linalg.norm(grasps.translations[0] - surface.mean(axis=0)) < 0.04
    assert grasps.translations[0, 2] > np.quantile(surface[:, 2], 0.1), "behind the visible front, not on the table"


def _bowl_cloud(R_wc, eye, raised_share: float) -> np.ndarray:
    """Stereo cloud of an opaque bowl seen from above, camera frame: its inside floor 5 mm above
    the support and its wall rising to 5 cm, ``raised_share`` of the points 2 cm or more up."""
    rng = np.random.default_rng(0)
    n = 2000
    n_wall = int(round(raised_share * n))
    r = 0.06 * np.sqrt(rng.uniform(size=n - n_wall))
    a = rng.uniform(0, 2 * np.pi, n)
    floor = np.stack([r * np.cos(a[n_wall:]), r * np.sin(a[n_wall:]), np.full(n - n_wall, 0.005)], 1)
    h = rng.uniform(0.02, 0.05, n_wall)
    wall = np.stack([(0.06 + h) * np.cos(a[:n_wall]), (0.06 + h) * np.sin(a[:n_wall]), h], 1)
    return (np.concatenate([floor, wall]) - eye) @ R_wc


def test_an_opaque_bowl_seen_from_above_is_not_see_through():
    """Two thirds of a bowl's stereo points lie on its inside floor, within the support band, and
    its cloud is far lower than its silhouette: the see-through test fires on it (the oracle
    pick-up grasped a dome above the rim). Stereo matched most of its mask and a quarter of its
    points stand on the wall: it looks opaque. A glass's mask keeps little stereo depth."""
    K, mask, up, scene, eye, R_wc = _view(50.0)
    h_support = support_height(scene, up)
    prof = silhouette_height(mask, K, up, h_support)
    bowl = _bowl_cloud(R_wc, eye, raised_share=0.25)
    assert looks_see_through(bowl, prof["top"], up, h_support)
    assert looks_opaque(bowl, 0.9, up, h_support)
    assert not looks_opaque(bowl, 0.4, up, h_support), "most of the mask without depth: a glass"
    assert not looks_opaque(_bowl_cloud(R_wc, eye, raised_share=0.05), 0.9, up, h_support), "nothing raised"
    assert not looks_opaque(scene[:200], 0.9, up, h_support), "the support seen through a glass"
    assert not looks_opaque(np.zeros((0, 3)), 1.0, up, h_support)
