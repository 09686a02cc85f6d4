"""Batched IK and the arm-body collision model."""

import numpy as np
import torch

from quadwbg_ms.reach import IKConfig, solve_ik_batch
from quadwbg_ms.robot import spec


def test_batched_ik_reaches_fk_targets(chain32):
    gen = torch.Generator().manual_seed(5)
    q = chain32.sample_uniform(500, gen)
    target = chain32.fk(q)
    res = solve_ik_batch(chain32, target, q + 0.3 * torch.randn(q.shape, generator=gen), IKConfig(max_iters=40))
    assert float(res.success.float().mean()) > 0.97
    reached = chain32.fk(res.qpos[res.success])
    assert (reached[:, :3, 3] - target[res.success, :3, 3]).norm(dim=-1).max() < 3e-3
    assert bool(((res.qpos >= chain32.lower - 1e-6) & (res.qpos <= chain32.upper + 1e-6)).all())


def test_ik_fails_beyond_reach(chain32):
    target = torch.eye(4).repeat(4, 1, 1)
    target[:, 0, 3] = 2.5  # 2 m in front of the shoulder; the Z1 reaches < 1 m
    res = solve_ik_batch(chain32, target, torch.zeros(4, 6))
    assert not bool(res.success.any())


def test_ready_pose_is_free_and_arm_inside_trunk_collides(chain32, collision32):
    ready = torch.tensor(spec.ARM_READY_QPOS, dtype=torch.float32)[None]
    assert not bool(collision32.in_collision(chain32.joint_poses(ready))[0])
    # configurations whose TCP ends inside the trunk box must be flagged
    q = chain32.sample_uniform(200_000, torch.Generator().manual_seed(6))
    tcp = chain32.fk_lean(q)[:, :3, 3]
    inside = (tcp.abs() < torch.tensor([0.30, 0.13, 0.06])).all(-1)
    assert int(inside.sum()) > 0
    assert bool(collision32.in_collision(chain32.joint_poses(q[inside])).all())


def test_legs_are_obstacles(chain32, collision32):
    # gripper poses at the middle of the front-left thigh (stand posture: knee behind the hip) collide
    q1 = np.arccos((spec.NOMINAL_BASE_HEIGHT_M - spec.FOOT_RADIUS_M) / (2 * spec.THIGH_LENGTH_M))
    mid = torch.tensor([0.3455 - 0.175 * np.sin(q1), 0.072 + spec.HIP_OFFSET_Y_M, -0.175 * np.cos(q1)],
                       dtype=torch.float32)
    q = chain32.sample_uniform(400_000, torch.Generator().manual_seed(7))
    grip = chain32.fk_lean(q, "gripper_base")[:, :3, 3]
    near_leg = ((grip - mid).abs() < 0.02).all(-1)
    assert int(near_leg.sum()) > 0
    assert bool(collision32.in_collision(chain32.joint_poses(q[near_leg])).all())
    assert np.isclose(collision32.box_half.shape[0], 18)
