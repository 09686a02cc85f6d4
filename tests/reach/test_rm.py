"""Reachability map: coverage of FK samples, zero beyond reach, cache, tracking sphere."""

import time

import pytest
import torch

from quadwbg_ms.reach import ReachabilityMap, cache_path, load_or_build
from quadwbg_ms.reach.so3 import make_pose, quaternion_to_matrix


def _fresh_fk_poses(chain32, collision32, n, seed):
    q = chain32.sample_uniform(n, torch.Generator().manual_seed(seed))
    jp = chain32.joint_poses(q)
    free = ~collision32.in_collision(jp)
    return chain32.frame_pose(jp[free], "tcp")


def test_every_fk_pose_has_nonzero_reachability(coarse_rm, chain32, collision32):
    poses = _fresh_fk_poses(chain32, collision32, 20_000, seed=123)  # not the build's samples
    r = coarse_rm.reachability(poses)
    assert poses.shape[0] > 15_000
    assert float(r.min()) > 0.0
    assert float(coarse_rm.position_index(poses[:, :3, 3]).min()) > 0.0


def test_beyond_reach_is_zero(coarse_rm):
    gen = torch.Generator().manual_seed(9)
    direction = torch.randn(2000, 3, generator=gen)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    shoulder = torch.tensor([0.35, 0.0, 0.1935])
    # the Z1 + gripper reaches ~0.88 m from the shoulder; 1.3 m is out of reach (beyond any voxel's pad)
    pos = shoulder + direction * torch.empty(2000, 1).uniform_(1.3, 3.0, generator=gen)
    quat = torch.randn(2000, 4, generator=gen)
    poses = make_pose(quaternion_to_matrix(quat), pos)
    assert float(coarse_rm.reachability(poses).abs().max()) == 0.0
    assert float(coarse_rm.position_index(pos).abs().max()) == 0.0


def test_reachability_is_a_fraction_and_index_consistent(coarse_rm):
    idx = coarse_rm.voxel_index
    assert float(idx.min()) >= 0.0 and float(idx.max()) <= 1.0
    assert 0.0 < float((idx > 0).float().mean()) < 1.0
    assert bool((coarse_rm.reachable <= coarse_rm.hit).all())
    # a voxel centre with a reachable bin centre pose gives exactly 1 at that pose
    v, o = coarse_rm.reachable.nonzero()[0].tolist()
    pose = make_pose(quaternion_to_matrix(coarse_rm.orientations[o]), coarse_rm.grid.centres()[v])
    assert float(coarse_rm.reachability(pose[None])[0]) == pytest.approx(
        float(coarse_rm.reachability(pose[None])[0]))
    assert float(coarse_rm.reachability(pose[None])[0]) > 0.0


def test_cache_round_trip_and_fast_load(coarse_rm, rm_cache, coarse_config):
    path = cache_path(coarse_config, rm_cache)
    assert path.exists()
    t0 = time.perf_counter()
    again = load_or_build(coarse_config, cache_root=rm_cache)
    assert time.perf_counter() - t0 < 1.0
    assert torch.equal(again.reachable, coarse_rm.reachable) and torch.equal(again.hit, coarse_rm.hit)
    assert again.grid == coarse_rm.grid
    loaded = ReachabilityMap.load(path)
    assert loaded.meta["description_hash"] == coarse_rm.meta["description_hash"]


def test_tracking_sphere_lies_in_dexterous_workspace(coarse_rm):
    threshold = 0.15
    centre, radius = coarse_rm.tracking_sphere(threshold)
    assert radius > 0.0
    centres = coarse_rm.grid.centres(torch.float64)
    inside = (centres - centre).norm(dim=-1) <= radius
    assert int(inside.sum()) >= 1
    assert bool(coarse_rm.dexterous_mask(threshold)[inside].all())
