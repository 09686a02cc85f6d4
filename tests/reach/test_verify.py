"""IK-verified reachability (the RM's ground truth) and the RM's bin lookup."""

import pytest
import torch

from quadwbg_ms.reach import BodyCollisionModel, IKReachCheck, IKReachCheckConfig, solve_ik_batch
from quadwbg_ms.reach.so3 import make_pose, quaternion_to_matrix


@pytest.fixture(scope="module")
def check(chain64):
    return IKReachCheck(chain64, BodyCollisionModel(chain64), IKReachCheckConfig(num_starts=8))


def _free_fk(chain, collision, n, seed):
    q = chain.sample_uniform(n, torch.Generator().manual_seed(seed))
    jp = chain.joint_poses(q)
    return chain.frame_pose(jp[~collision.in_collision(jp)], "tcp")


def test_poses_the_arm_takes_are_verified_and_far_ones_are_not(check):
    poses = _free_fk(check.chain, check.collision, 120, seed=5)
    ok = check(poses)
    assert poses.shape[0] > 90
    assert float(ok.float().mean()) >= 0.95  # multi-start IK finds (nearly) every FK pose again
    far = poses.clone()
    far[:, 0, 3] += 1.5  # 1.5 m further forward: beyond the arm's ~0.9 m
    assert not bool(check(far).any())


def test_poses_only_reached_through_the_body_are_rejected(check):
    q = check.chain.sample_uniform(1500, torch.Generator().manual_seed(3))
    jp = check.chain.joint_poses(q)
    hit = check.collision.in_collision(jp)
    poses = check.chain.frame_pose(jp[hit], "tcp")  # the poses of arm configurations that hit the body
    assert poses.shape[0] > 60
    m = check.config.num_starts
    starts = check.chain.sample_uniform(poses.shape[0] * m, torch.Generator().manual_seed(0))
    ik_only = solve_ik_batch(check.chain, poses.repeat_interleave(m, 0), starts, check.config.ik).success
    assert float(ik_only.view(-1, m).any(1).float().mean()) > 0.9  # IK alone solves them
    assert float(check(poses).float().mean()) < 0.2  # but nearly all of them only with the arm in the body


def test_bad_poses_raise(check):
    with pytest.raises(ValueError, match="NaN"):
        check(torch.full((2, 4, 4), float("nan")))
    with pytest.raises(ValueError, match="shape"):
        check(torch.eye(4))
    assert check(torch.zeros(0, 4, 4)).shape == (0,)


def test_bin_reachability_reads_the_bins(coarse_rm):
    rm = coarse_rm
    centres = rm.grid.centres(torch.float32)
    v, o = rm.reachable.nonzero(as_tuple=True)
    pick = torch.randperm(v.numel(), generator=torch.Generator().manual_seed(0))[:500]
    poses = make_pose(quaternion_to_matrix(rm.orientations[o[pick]].float()), centres[v[pick]])
    assert torch.allclose(rm.bin_reachability(poses), torch.ones(500), atol=1e-6)  # reachable bin centres read 1
    miss = (~rm.hit).nonzero(as_tuple=True)
    pick = torch.randperm(miss[0].numel(), generator=torch.Generator().manual_seed(1))[:500]
    poses = make_pose(quaternion_to_matrix(rm.orientations[miss[1][pick]].float()), centres[miss[0][pick]])
    assert float(rm.bin_reachability(poses).abs().max()) == 0.0
    outside = poses.clone()
    outside[:, 0, 3] += 10.0
    assert float(rm.bin_reachability(outside).abs().max()) == 0.0
