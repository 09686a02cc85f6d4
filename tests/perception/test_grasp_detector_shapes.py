"""Grasps on thin-walled and boxy targets seen from one wrist-like view (analytic clouds).

Clouds are dense surface samples of known shapes, kept where a pinhole z-buffer from the
camera sees them (a stand-in for a depth image): a bowl and a wide cup only fit the 85 mm
gripper across their rim wall, a box is best taken with the jaws square to its faces.
"""

import numpy as np
import pytest
from pinhole_views import visible_points

from quadwbg_ms.perception import AntipodalGraspDetector, GraspDetectorConfig, GripperGeometry
from quadwbg_ms.perception.pointcloud import min_area_rectangle_axes

DOWN = np.array([0.0, 0.0, -1.0])
MAX_WIDTH_M = GripperGeometry().max_width_m


def _revolved(profile: list[tuple[float, float]], n_around: int = 360, n_along: int = 12) -> np.ndarray:
    """Surface samples of a profile (radius, height) revolved about z."""
    pts = []
    phi = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    for (r0, z0), (r1, z1) in zip(profile[:-1], profile[1:]):
        s = np.linspace(0, 1, n_along)[:, None]
        r, z = r0 + (r1 - r0) * s, z0 + (z1 - z0) * s
        pts.append(np.stack([(r * np.cos(phi)).ravel(), (r * np.sin(phi)).ravel(),
                             np.broadcast_to(z, (len(s), len(phi))).ravel()], axis=1))
    return np.concatenate(pts)


def _floor(half_m: float = 0.2, step_m: float = 0.004) -> np.ndarray:
    g = np.arange(-half_m, half_m, step_m)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def _view(target: np.ndarray, elevation_deg: float, azimuth_deg: float, distance_m: float = 0.6):
    """Visible target and floor points, and the camera position."""
    e, a = np.deg2rad(elevation_deg), np.deg2rad(azimuth_deg)
    eye = distance_m * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    floor = _floor()
    everything = np.concatenate([target, floor])
    label = np.r_[np.ones(len(target), bool), np.zeros(len(floor), bool)]
    seen = visible_points(everything, eye)
    return everything[seen[label[seen]]], everything[seen[~label[seen]]], eye


def _bowl(radius_m=0.08, height_m=0.055, wall_m=0.005, foot_m=0.04):
    s = np.linspace(0, 1, 10)
    outer = [(foot_m + (radius_m - foot_m) * np.sin(0.5 * np.pi * t), height_m * t ** 1.5) for t in s]
    inner = [(r - wall_m, z + wall_m * (1 - t)) for (r, z), t in zip(outer, s)]
    return _revolved([(0.0, 0.0)] + outer + inner[::-1] + [(0.0, wall_m)])


def _cup(radius_top_m, radius_bottom_m, height_m, wall_m=0.004):
    return _revolved([(0.0, 0.0), (radius_bottom_m, 0.0), (radius_top_m, height_m),
                      (radius_top_m - wall_m, height_m), (radius_bottom_m - wall_m, 0.006), (0.0, 0.006)])


def _detect(target_world, scene_world, eye):
    return AntipodalGraspDetector().detect(target_world, scene_world, viewpoint=eye, down=DOWN)


@pytest.mark.parametrize("azimuth_deg", [0.0, 100.0, 230.0])
@pytest.mark.parametrize("elevation_deg", [30.0, 55.0])
def test_bowl_gets_a_rim_grasp_across_its_wall(elevation_deg, azimuth_deg):
    radius, height = 0.08, 0.055
    obj, scene, eye = _view(_bowl(radius, height), elevation_deg, azimuth_deg)
    grasps = _detect(obj, scene, eye)
    assert len(grasps) >= 1  # a 16 cm bowl: only its rim fits the gripper
    assert np.all(grasps.widths <= MAX_WIDTH_M)
    best = grasps[0]
    t = best.translations[0]
    radial = np.array([t[0], t[1], 0.0]) / np.linalg.norm(t[:2])
    assert best.widths[0] < 0.04  # across the 5 mm wall, not across the bowl
    assert best.rotation_matrices[0][:, 0] @ DOWN > np.cos(np.deg2rad(25))  # from above
    assert abs(best.closing_vectors[0] @ radial) > np.cos(np.deg2rad(30))  # closing across the wall
    assert abs(np.linalg.norm(t[:2]) - (radius - 0.0025)) < 0.012  # centred on the wall
    assert height - 0.045 < t[2] < height  # below the rim, above the bottom


def test_wide_cup_gets_a_grasp_within_the_opening():
    # 9 cm across the rim (too wide for the jaws there), 7 cm at the foot
    obj, scene, eye = _view(_cup(0.045, 0.035, 0.10), 40.0, 20.0)
    grasps = _detect(obj, scene, eye)
    assert len(grasps) >= 1
    assert np.all(grasps.widths <= MAX_WIDTH_M)


@pytest.mark.parametrize("yaw_deg", [0.0, 25.0, 60.0])
def test_box_grasp_closes_square_to_its_faces(yaw_deg):
    rng = np.random.default_rng(0)
    half = np.array([0.035, 0.025, 0.02])  # 70 x 50 x 40 mm, lying on the floor
    pts = rng.uniform(-1, 1, (20000, 3))
    face = rng.integers(0, 3, len(pts))
    pts[np.arange(len(pts)), face] = np.sign(pts[np.arange(len(pts)), face])
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    box = (pts * half) @ R.T + [0.0, 0.0, half[2]]
    obj, scene, eye = _view(box, 45.0, 30.0)
    grasps = _detect(obj, scene, eye)
    assert len(grasps) >= 1
    assert np.all(grasps.widths <= MAX_WIDTH_M)
    closing = grasps.closing_vectors[0]
    face_normals = R.T  # rows: the box's axes in the world
    assert np.max(np.abs(face_normals @ closing)) > np.cos(np.deg2rad(12))  # not across a diagonal


def test_min_area_rectangle_axes_of_a_rotated_rectangle():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-1, 1, (2000, 3)) * [0.05, 0.02, 0.01]
    yaw = np.deg2rad(35.0)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    axes = min_area_rectangle_axes(pts @ R.T, np.array([0.0, 0.0, 1.0]))
    assert np.allclose(np.abs(axes @ R[:, :2]).max(axis=1), 1.0, atol=0.01)
    assert np.allclose(axes @ [0.0, 0.0, 1.0], 0.0, atol=1e-9)


def test_open_fingers_sweep_the_full_opening():
    g = GripperGeometry()
    local = (np.array([[0.01]]), np.array([[0.035]]), np.array([[0.0]]))  # beside a 40 mm grasp
    width, depth = np.array([0.04]), np.array([0.02])
    inside_closed, _ = g.collision_and_inner(local, width, depth)
    inside_open, _ = g.collision_and_inner(local, width, depth, open_width_m=g.max_width_m)
    assert not inside_closed[0, 0]  # between the closed finger's outer face and the open one
    assert inside_open[0, 0]


def test_rim_rule_takes_only_the_top_of_the_target():
    # a lone vertical sheet (one face of a thin wall) seen from its front and above
    u, v = np.meshgrid(np.arange(-0.03, 0.03, 0.002), np.arange(0.0, 0.04, 0.002))
    sheet = np.stack([u.ravel(), np.zeros(u.size), v.ravel()], axis=1)
    eye = np.array([0.0, 0.45, 0.35])
    detector = AntipodalGraspDetector(GraspDetectorConfig(mirror_unseen_back=False))
    grasps = detector.detect(sheet, viewpoint=eye, down=DOWN)
    assert len(grasps) >= 1
    assert grasps.widths[0] < 0.02  # pinched across the wall, from above
    assert grasps.approach_vectors[0] @ DOWN > np.cos(np.deg2rad(25))
    # the same sheet under a higher part of the target (the side of a drill's battery under its
    # handle) is not a rim: its back may be solid
    rng = np.random.default_rng(0)
    block = rng.uniform(-1, 1, (6000, 3))
    face = rng.integers(0, 3, len(block))
    block[np.arange(len(block)), face] = np.sign(block[np.arange(len(block)), face])
    centre = np.array([0.12, -0.02, 0.09])
    block = block * 0.02 + centre
    block = block[(block - centre) @ (eye - centre) > 0.0]  # the half facing the camera
    grasps = detector.detect(np.concatenate([sheet, block]), viewpoint=eye, down=DOWN)
    assert len(grasps) >= 1
    assert np.all(grasps.widths > 0.02)



def test_height_term_moves_the_grasp_off_the_top_of_a_tall_target():
    """A 24 cm post (4 x 3 cm): measured across the approach only, a top-down grasp on its top
    is "centred"; counting the height above the centroid, a side grasp near its middle wins."""
    rng = np.random.default_rng(0)
    extents, centre = np.array([0.04, 0.03, 0.24]), np.array([0.0, 0.0, 0.12])
    pts = rng.uniform(-0.5, 0.5, (8000, 3)) * extents
    face = rng.integers(0, 3, 8000)
    pts[np.arange(8000), face] = rng.choice([-0.5, 0.5], 8000) * extents[face]
    normals = np.zeros_like(pts)
    normals[np.arange(8000), face] = np.sign(pts[np.arange(8000), face])
    eye = np.array([0.35, -0.25, 0.45])
    obj = (pts + centre)[np.einsum("ij,ij->i", normals, eye - pts - centre) > 0]  # the faces the camera sees
    floor = np.stack(np.meshgrid(np.linspace(-0.25, 0.25, 60), np.linspace(-0.25, 0.25, 60), [0.0]), -1).reshape(-1, 3)
    floor = floor[(np.abs(floor[:, 0]) > 0.03) | (np.abs(floor[:, 1]) > 0.025)]
    down = np.array([0.0, 0.0, -1.0])
    top = AntipodalGraspDetector(GraspDetectorConfig(centre_vertical_weight=0.0)).detect(obj, floor, eye, down=down)
    mid = AntipodalGraspDetector(GraspDetectorConfig()).detect(obj, floor, eye, down=down)
    assert top.translations[0, 2] > 0.2 and top.rotation_matrices[0][2, 0] < -0.9  # top-down on the top
    assert abs(mid.translations[0, 2] - 0.12) < 0.05 and abs(mid.rotation_matrices[0][2, 0]) < 0.3  # from the side
