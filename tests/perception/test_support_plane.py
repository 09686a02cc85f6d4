"""The support under a target from a noisy floor, and grasps on a flat box that it keeps."""

import numpy as np

from quadwbg_ms.perception import AntipodalGraspDetector, GraspDetectorConfig
from quadwbg_ms.perception.support_plane import SupportConfig, SupportLevel, estimate_support, flatten_support

UP = np.array([0.0, 0.0, 1.0])


def _noisy_floor(n=1500, noise_m=0.01, height_m=0.0, seed=1):
    """A floor 0.3 m across with heights spread like stereo's (uniform +-noise)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.15, 0.15, (n, 2))
    return np.c_[xy, height_m + rng.uniform(-noise_m, noise_m, n)]


def _flat_box(viewpoint, size=(0.09, 0.06, 0.028), n=2500, seed=0):
    """The faces of a box standing on z = 0 that a camera at ``viewpoint`` sees."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    face = rng.integers(0, 3, n)
    pts[np.arange(n), face] = np.sign(pts[np.arange(n), face])
    normal = np.zeros((n, 3))
    normal[np.arange(n), face] = pts[np.arange(n), face]
    pts = pts * np.asarray(size) / 2 + np.array([0.0, 0.0, size[2] / 2])
    return pts[np.einsum("ij,ij->i", normal, viewpoint - pts) > 0]


def test_support_height_is_the_floor_not_its_noise():
    floor = _noisy_floor(noise_m=0.01)
    level = estimate_support(np.array([0.001, 0.03]), floor @ UP)
    assert level.robust
    assert abs(level.height_m) < 0.002  # the 5th percentile would sit 9 mm below
    assert 0.008 < level.band_m <= SupportConfig().band_max_m  # spread of +-10 mm, measured


def test_clean_floor_gets_the_smallest_band_and_a_table_its_top():
    level = estimate_support(np.array([0.75, 0.8]), _noisy_floor(noise_m=0.0, height_m=0.75) @ UP)
    assert level.robust and abs(level.height_m - 0.75) < 1e-9 and level.band_m == SupportConfig().band_min_m


def test_too_few_support_points_fall_back_to_the_low_quantile():
    level = estimate_support(np.array([0.02, 0.05]), np.array([0.0, 0.01, 0.3]))
    assert not level.robust and level.band_m == 0.0 and level.height_m == 0.02  # < 20 scene points


def test_flatten_moves_only_the_band():
    level = SupportLevel(0.0, 0.01, True)
    pts = np.array([[0.0, 0.0, 0.008], [0.1, 0.0, -0.009], [0.0, 0.1, 0.02], [0.0, 0.0, -0.2]])
    flat = flatten_support(pts, UP, level, 0.004)
    np.testing.assert_allclose(flat[:2, 2], [-0.004, -0.004])
    np.testing.assert_array_equal(flat[2:], pts[2:])  # an obstacle above, the floor past an edge below
    np.testing.assert_array_equal(flat[:, :2], pts[:, :2])
    np.testing.assert_array_equal(flatten_support(pts, UP, SupportLevel(0.0, 0.0, False), 0.004), pts)


def test_flat_box_on_a_noisy_floor_keeps_grasps_above_the_floor():
    """A 28 mm box on a floor with stereo-like noise: with the band laid flat the detector finds
    grasps, none with a finger under the floor; without it the floor's noise blocks them all."""
    vp = np.array([0.0, -0.35, 0.35])
    obj, floor = _flat_box(vp), _noisy_floor(noise_m=0.012)
    floor = floor[(np.abs(floor[:, 0]) > 0.045) | (np.abs(floor[:, 1]) > 0.03)]  # not under the box
    down = -UP
    on = AntipodalGraspDetector(GraspDetectorConfig()).detect(obj, floor, vp, down=down)
    off = AntipodalGraspDetector(GraspDetectorConfig(flatten_support_band=False)).detect(obj, floor, vp, down=down)
    assert len(on) > 0 and len(off) == 0
    g = GraspDetectorConfig().gripper
    for R, t, w in zip(on.rotation_matrices, on.translations, on.widths):
        # lowest pad corner at the grasp width, as the detector's support rule measures it
        along = R.T @ UP
        d = GraspDetectorConfig().fingertip_depth_m
        lowest = t @ UP + min(d * along[0], (d - g.finger_length_m) * along[0]) \
            - (w / 2 + g.finger_thickness_m) * abs(along[1]) - 0.5 * g.finger_height_m * abs(along[2])
        assert lowest >= -0.002 - GraspDetectorConfig().support_clearance_m
