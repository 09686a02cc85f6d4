"""GraspGroup keeps graspnetAPI's (N, 17) layout; sorting, NMS, transforms, TCP conversion."""

import numpy as np
from scipy.spatial.transform import Rotation

from quadwbg_ms.perception import GRASP_ARRAY_LEN, GraspGroup, grasps_to_tcp_poses, tcp_poses_to_grasps


def _group(n=5, seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    return GraspGroup.from_components(rng.random(n), rng.uniform(0.02, 0.08, n), np.full(n, 0.022),
                                      np.full(n, 0.02), R, rng.normal(size=(n, 3)), 7)


def test_layout_matches_graspnetapi():
    g = _group(3)
    a = g.to_array()
    assert a.shape == (3, GRASP_ARRAY_LEN)
    assert np.allclose(a[:, 0], g.scores) and np.allclose(a[:, 1], g.widths)
    assert np.allclose(a[:, 4:13].reshape(-1, 3, 3), g.rotation_matrices)  # row-major R
    assert np.allclose(a[:, 13:16], g.translations) and np.all(a[:, 16] == 7)
    assert np.allclose(g.approach_vectors, g.rotation_matrices[:, :, 0])
    assert len(GraspGroup()) == 0


def test_sort_topk_index():
    g = _group(6)
    s = g.sort_by_score()
    assert np.all(np.diff(s.scores) <= 0)
    assert np.allclose(g.top_k(2).scores, np.sort(g.scores)[::-1][:2])
    assert len(g[g.scores > 0.5]) == int((g.scores > 0.5).sum())
    assert len(g[0]) == 1


def test_transform_roundtrip():
    g = _group(4)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix()
    T[:3, 3] = [0.1, 0.2, -0.3]
    back = g.transform(T).transform(np.linalg.inv(T))
    assert np.allclose(back.to_array(), g.to_array())
    assert np.allclose(g.transform(T).translations, g.translations @ T[:3, :3].T + T[:3, 3])


def test_nms_suppresses_duplicates_and_flipped_twins():
    R = np.eye(3)
    flipped = R @ np.diag([1.0, -1.0, -1.0])  # same parallel-jaw grasp, fingers swapped
    rot_far = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    t = np.array([[0, 0, 0], [0.005, 0, 0], [0.001, 0, 0], [0.2, 0, 0], [0, 0.001, 0]], float)
    g = GraspGroup.from_components(np.array([0.9, 0.8, 0.7, 0.6, 0.5]), np.full(5, 0.05), np.full(5, 0.02),
                                   np.full(5, 0.02), np.stack([R, R, flipped, R, rot_far]), t)
    kept = g.nms(0.03, np.deg2rad(30))
    assert np.allclose(kept.scores, [0.9, 0.6, 0.5])


def test_nms_is_exact_greedy():
    # chain a-b-c: b is suppressed by a, so c (near b only) must survive
    t = np.array([[0, 0, 0], [0.02, 0, 0], [0.04, 0, 0]], float)
    g = GraspGroup.from_components(np.array([0.9, 0.8, 0.7]), np.full(3, 0.05), np.full(3, 0.02),
                                   np.full(3, 0.02), np.stack([np.eye(3)] * 3), t)
    assert np.allclose(g.nms(0.025, np.deg2rad(30)).scores, [0.9, 0.7])


def test_tcp_conversion():
    g = _group(3)
    T = np.eye(4)
    T[:3, 3] = [1.0, 0.0, 0.5]
    poses = grasps_to_tcp_poses(g, T, approach_offset_m=0.01)
    assert poses.shape == (3, 4, 4)
    assert np.allclose(poses[:, :3, :3], g.rotation_matrices)
    assert np.allclose(poses[:, :3, 3], g.translations + T[:3, 3] + 0.01 * g.approach_vectors)
    # TCP z = x cross y
    assert np.allclose(np.cross(poses[:, :3, 0], poses[:, :3, 1]), poses[:, :3, 2])
    back = tcp_poses_to_grasps(poses, g.widths, g.scores, approach_offset_m=0.01)
    assert np.allclose(back.translations, g.transform(T).translations)
    # one offset per grasp: the same as converting each grasp on its own
    offsets = np.array([0.0, 0.01, -0.02])
    each = [grasps_to_tcp_poses(g[i:i + 1], T, approach_offset_m=float(offsets[i]))[0] for i in range(3)]
    assert np.allclose(grasps_to_tcp_poses(g, T, approach_offset_m=offsets), np.stack(each))


def test_save_load(tmp_path):
    g = _group(3)
    g.save_npy(tmp_path / "g.npy")
    assert np.allclose(GraspGroup.from_npy(tmp_path / "g.npy").to_array(), g.to_array())
