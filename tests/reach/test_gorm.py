"""GORM: candidate constraints, distance, reward; IK from GORM base poses (slow, default RM)."""

import math

import numpy as np
import pytest
import torch

from quadwbg_ms.reach import GORM, GORMConfig, RMConfig, SupportBoxes, load_or_build
from quadwbg_ms.reach.so3 import invert_pose, make_pose, rot_y, rot_z
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.kinematics import ArmKinematics


def grasp_targets(n: int, seed: int) -> tuple[torch.Tensor, SupportBoxes]:
    """Grasps on the floor or near the front edge of a support at 0.3 / 0.75 / 1.0 m."""
    gen = torch.Generator().manual_seed(seed)
    height = torch.tensor([0.0, 0.3, 0.75, 1.0])[torch.arange(n) % 4]
    yaw = torch.rand(n, generator=gen) * 2 * math.pi
    tilt = torch.rand(n, generator=gen) * 0.8  # approach tilted up to 0.8 rad from straight down
    rot = rot_z(yaw) @ rot_y(math.pi / 2 - tilt)
    pos = torch.stack([torch.rand(n, generator=gen) * 4 - 2, torch.rand(n, generator=gen) * 4 - 2,
                       height + 0.05], -1)
    # the support's centre lies 0.2 m behind the target along the approach's horizontal direction
    away = torch.stack([torch.cos(yaw), torch.sin(yaw)], -1)
    supports = SupportBoxes.table(pos[:, :2] + 0.2 * away, (0.6, 0.6), height)
    return make_pose(rot, pos), supports


@pytest.fixture(scope="module")
def coarse_gorm(coarse_rm):
    targets, supports = grasp_targets(16, seed=0)
    config = GORMConfig(num_candidates=64, num_proposals=2048, reachability_threshold=0.5)
    gorm = GORM.build(targets, coarse_rm, supports, config, generator=torch.Generator().manual_seed(0))
    return gorm, targets, supports


def test_candidates_respect_locomotion_range_and_supports(coarse_gorm, coarse_rm):
    gorm, targets, supports = coarse_gorm
    assert bool((gorm.num_valid > 0).float().mean() > 0.7)
    ok = gorm.num_valid > 0
    world = gorm.candidates_world()[ok]  # (E', K, 4, 4)
    rot = world[..., :3, :3]
    # roll = 0: the body y axis stays horizontal; pitch within the range
    assert float(rot[..., 2, 1].abs().max()) < 1e-4
    pitch = torch.asin(-rot[..., 2, 0])  # R = Rz(yaw) Ry(pitch): R[2, 0] = -sin(pitch)
    lo, hi = spec.BODY_PITCH_RANGE_RAD
    assert float(pitch.min()) >= lo - 1e-4 and float(pitch.max()) <= hi + 1e-4
    z = world[..., 2, 3]
    assert float(z.min()) >= spec.BODY_HEIGHT_RANGE_M[0] - 1e-4
    assert float(z.max()) <= spec.BODY_HEIGHT_RANGE_M[1] + 1e-4
    # the trunk centre is never inside the support box
    box_lo = supports.pose[ok, 0, :3, 3] - supports.half_extents_m[ok, 0]
    box_hi = supports.pose[ok, 0, :3, 3] + supports.half_extents_m[ok, 0]
    inside = ((world[..., :3, 3] > box_lo[:, None]) & (world[..., :3, 3] < box_hi[:, None])).all(-1)
    assert not bool((inside & supports.valid[ok, :1]).any())
    # the stored reachability is the RM's at the relative pose, above the threshold
    rel = invert_pose(world) @ targets[ok][:, None]
    r = coarse_rm.reachability(rel.reshape(-1, 4, 4)).view(rel.shape[:2])
    assert torch.allclose(r, gorm.reachability[ok], atol=1e-5)
    assert float(r.min()) >= gorm.config.reachability_threshold - 1e-6


def test_distance_zero_at_candidate_and_grows(coarse_gorm):
    gorm, _, _ = coarse_gorm
    ok = gorm.num_valid > 0
    world = gorm.candidates_world()
    base = world[:, 0].clone()
    d0 = gorm.min_distance(base)
    assert float(d0[ok].abs().max()) < 1e-3
    assert torch.allclose(gorm.reward(base)[ok], torch.ones(int(ok.sum())), atol=1e-3)
    assert bool((gorm.reward(base)[~ok] == 0).all())
    gen = torch.Generator().manual_seed(3)
    direction = torch.randn(base.shape[0], 3, generator=gen)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    prev = d0
    for step in (0.05, 0.2, 1.0, 3.0, 6.0):
        moved = base.clone()
        moved[:, :3, 3] += step * direction
        d = gorm.min_distance(moved)
        assert bool((d[ok] <= step + 1e-3).all())  # triangle inequality: the start is a candidate
        if step >= 3.0:  # far from the whole set: strictly growing
            assert bool((d[ok] > prev[ok]).all())
        prev = d
    turned = base.clone()
    turned[:, :3, :3] = rot_z(torch.full((base.shape[0],), 0.3)) @ base[:, :3, :3]
    assert float(gorm.min_distance(turned)[ok].max()) <= 0.3 + 1e-3
    r_far = gorm.reward(moved)
    assert bool((r_far[ok] < gorm.reward(base)[ok]).all())


def test_partial_update(coarse_gorm, coarse_rm):
    gorm, targets, supports = coarse_gorm
    clone = GORM(targets.clone(), gorm.position_m.clone(), gorm.quaternion.clone(), gorm.reachability.clone(),
                 gorm.num_valid.clone(), gorm.config)
    new_t, new_s = grasp_targets(2, seed=11)
    other = GORM.build(new_t, coarse_rm, new_s, gorm.config)
    clone.update(torch.tensor([3, 7]), other)
    assert torch.equal(clone.target_pose[[3, 7]], new_t.to(clone.target_pose))
    assert torch.equal(clone.position_m[[3, 7]], other.position_m)
    assert torch.equal(clone.position_m[0], gorm.position_m[0])


@pytest.mark.slow
def test_gorm_base_poses_reach_the_target_default_rm():
    """>= 95 % of base poses drawn from GORM give an IK solution (pinocchio, independent of the
    torch solver) within the limits and free of body collision. Uses the default RM (built once
    and cached, ~1-2 min)."""
    from quadwbg_ms.reach import ArmChain, BodyCollisionModel

    rm = load_or_build(RMConfig(), progress=False)
    targets, supports = grasp_targets(200, seed=1)
    gorm = GORM.build(targets, rm, supports, generator=torch.Generator().manual_seed(1))
    kin = ArmKinematics()
    chain = ArmChain.from_kinematics()
    collision = BodyCollisionModel(chain)
    rng = np.random.default_rng(0)
    world = gorm.candidates_world().double()
    hits = trials = 0
    for e in np.flatnonzero(gorm.num_valid.numpy() > 0):
        k = int(rng.integers(int(gorm.num_valid[e])))
        rel = (invert_pose(world[e, k]) @ targets[e].double()).numpy()
        seeds = [spec.ARM_READY_QPOS] + [rng.uniform(kin.lower, kin.upper) for _ in range(15)]
        ok = False
        for seed in seeds:
            res = kin.solve_ik(rel, seed, max_iters=200)
            if res.success and not bool(collision.in_collision(chain.joint_poses(torch.tensor(res.qpos)[None]))[0]):
                ok = True
                break
        hits += ok
        trials += 1
    assert trials >= 120  # targets with no feasible base pose (e.g. top-down on the 1 m shelf) are skipped
    print(f"IK from GORM base poses: {hits}/{trials} = {hits / trials:.3f}")
    assert hits / trials >= 0.95, f"IK from GORM base poses: {hits}/{trials}"


def test_ik_fallback_fills_targets_the_threshold_leaves_empty(coarse_rm):
    """With a threshold no proposal meets, the paper's filters leave every target without a candidate;
    the IK fallback gives candidates from which IK reaches the target."""
    from quadwbg_ms.reach import IKReachCheck

    targets, supports = grasp_targets(8, seed=3)
    strict = GORMConfig(num_candidates=8, num_proposals=1024, reachability_threshold=1.01)
    none = GORM.build(targets, coarse_rm, supports, strict, generator=torch.Generator().manual_seed(0))
    assert int(none.num_valid.sum()) == 0
    fallback = GORMConfig(num_candidates=8, num_proposals=1024, reachability_threshold=1.01,
                          ik_fallback_below=2, ik_fallback_threshold=0.2, ik_fallback_checks=16)
    gorm = GORM.build(targets, coarse_rm, supports, fallback, generator=torch.Generator().manual_seed(0))
    ok = gorm.num_valid > 0
    assert int(ok.sum()) >= 6
    rel = invert_pose(gorm.candidates_world()[ok]) @ targets[ok][:, None]  # target in each candidate's body frame
    assert bool(IKReachCheck()(rel.reshape(-1, 4, 4).double()).all())
    assert float(gorm.reachability[ok].min()) >= 0.2 - 1e-6
