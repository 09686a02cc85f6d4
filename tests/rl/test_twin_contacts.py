"""The twin's contacts: body and arm spheres against the support and the object, and the blocked step."""

from __future__ import annotations

import math

import pytest
import torch

from quadwbg_ms.reach import RMConfig, load_or_build
from quadwbg_ms.reach.rm import cache_path
from quadwbg_ms.reach.so3 import make_pose, rot_z
from quadwbg_ms.reach.supports import SupportBoxes, default_body_spheres
from quadwbg_ms.rl.planner_env import PlannerEnvConfig, PlannerTwinEnv
from quadwbg_ms.rl.twin import NOMINAL_COMMAND, Base5DTwin
from quadwbg_ms.rl.twin_contacts import BodyContacts, ContactBlockingConfig, arm_spheres_in_body, obstacle_boxes
from quadwbg_ms.robot import spec


def _base(x: float, y: float = 0.0, yaw: float = 0.0, z: float = spec.NOMINAL_BASE_HEIGHT_M) -> torch.Tensor:
    return make_pose(rot_z(torch.tensor([yaw])), torch.tensor([[x, y, z]]))


def _table(x: float, height_m: float, depth_m: float = 0.6, width_m: float = 1.0) -> SupportBoxes:
    return SupportBoxes.table(torch.tensor([[x, 0.0]]), (depth_m, width_m), torch.tensor([height_m]))


def test_arm_spheres_run_from_the_shoulder_to_the_tcp():
    arm = arm_spheres_in_body()
    assert arm.shape[1] == 3 and len(arm) >= 10
    # the ready arm reaches forward of the trunk and above it; consecutive spheres are <= the spacing apart
    assert float(arm[:, 0].max()) > 0.7 and float(arm[:, 2].max()) > 0.4
    assert float((arm[1:] - arm[:-1]).norm(dim=1).max()) <= 0.06 + 1e-6


def test_trunk_in_a_table_touches_and_a_far_body_does_not():
    contacts = BodyContacts(default_body_spheres())
    table = _table(0.0, 0.75)
    assert bool(contacts.touching(_base(0.0), table)[0])
    assert not bool(contacts.touching(_base(-2.0), table)[0])


def test_only_the_arm_reaches_a_table_ahead_of_the_legs():
    """A 0.95 m table whose near edge is 0.7 m ahead of the trunk centre: the legs and trunk stop short of
    it (trunk half length ~0.33 m), the ready gripper (0.68-0.79 m ahead, ~0.86-0.93 m up) is over it."""
    table = _table(0.7 + 0.3, 0.95)
    with_arm = BodyContacts(default_body_spheres(), ContactBlockingConfig(include_arm=True))
    without = BodyContacts(default_body_spheres(), ContactBlockingConfig(include_arm=False))
    assert bool(with_arm.touching(_base(0.0), table)[0])
    assert not bool(without.touching(_base(0.0), table)[0])


def test_the_object_box_is_an_obstacle_on_top_of_the_support():
    contacts = BodyContacts(default_body_spheres())
    table = _table(1.3, 0.75)  # near edge 1.0 m ahead: nothing touches the table
    obj = make_pose(torch.eye(3)[None], torch.tensor([[0.78, 0.0, 0.80]]))  # a cup under the gripper, not on the table
    ext = torch.tensor([[0.08, 0.08, 0.10]])
    assert not bool(contacts.touching(_base(0.0), table)[0])
    assert bool(contacts.touching(_base(0.0), obstacle_boxes(table, obj, ext))[0])
    far = make_pose(torch.eye(3)[None], torch.tensor([[1.3, 0.0, 0.75]]))
    assert not bool(contacts.touching(_base(0.0), obstacle_boxes(table, far, ext))[0])


def test_restore_planar_undoes_x_y_yaw_only():
    tw = Base5DTwin(2)
    tw.reset(torch.arange(2), torch.zeros(2, 2), torch.zeros(2))
    state = tw.planar_state()
    tw.step_high_level(torch.tensor([[0.5, 0.2, 0.5, 0.40, 0.1]]).repeat(2, 1))
    moved = tw.q.clone()
    tw.restore_planar(torch.tensor([True, False]), state)
    assert torch.allclose(tw.q[0, [0, 1, 3]], state[0][0, [0, 1, 3]])
    assert torch.allclose(tw.q[0, [2, 4]], moved[0, [2, 4]])  # height and pitch keep their new values
    assert torch.allclose(tw.q[1], moved[1])
    assert torch.allclose(tw.target_q[0, [0, 1, 3]], state[1][0, [0, 1, 3]])


@pytest.fixture(scope="module")
def rm():
    if not cache_path(RMConfig()).exists():
        pytest.skip("the default RM is not built (make setup builds it)")
    return load_or_build(RMConfig(), progress=False)


@pytest.mark.parametrize("blocking", [True, False])
def test_twin_env_body_stops_at_the_table(rm, blocking):
    """Drive every body straight at its 0.75 m table: with blocking no trunk enters it; without, they pass."""
    cfg = PlannerEnvConfig(num_envs=16, pool_size=16, heights_m=(0.75,), episode_high_level_steps=200,
                           contacts=ContactBlockingConfig(enabled=blocking))
    env = PlannerTwinEnv(cfg, rm)
    table = env.pool_supports.pose[env.pool_idx, 0, :3, 3]
    start = env.twin.base_pose()[:, :2, 3]
    heading = torch.atan2(table[:, 1] - start[:, 1], table[:, 0] - start[:, 0])
    env.twin.reset(torch.arange(16), start, heading)
    forward = NOMINAL_COMMAND.clone()
    forward[0] = 0.8
    ever_inside = torch.zeros(16, dtype=torch.bool)
    for _ in range(40):  # 6.4 s at 0.8 m/s: past a table 1.5-3 m away
        blocked = env._step_twin(forward.expand(16, 5))
        ever_inside |= env.support_contact().bool()
    if blocking:
        assert not bool(ever_inside.any())
        assert bool(blocked.all())  # all are held at the table's edge
    else:
        assert bool(ever_inside.all())
    assert math.isfinite(float(env.twin.q.sum()))


def test_body_blocked_weight_reaches_the_reward(rm):
    from quadwbg_ms.rl.planner_rewards import GORMRewardWeights

    cfg = PlannerEnvConfig(num_envs=8, pool_size=8, heights_m=(0.75,),
                           gorm_weights=GORMRewardWeights(body_blocked=-0.5))
    env = PlannerTwinEnv(cfg, rm)
    base, zeros = env.twin.base_pose(), torch.zeros(8, 5)
    blocked = torch.tensor([True, False] * 4)
    parts = env._reward_terms(base, zeros, zeros, blocked)
    assert torch.equal(parts["body_blocked"], blocked.float())
    weights = cfg.gorm_weights.as_dict()
    total = sum(weights[k] * v for k, v in parts.items())
    free = sum(weights[k] * v for k, v in parts.items() if k != "body_blocked")
    assert torch.allclose(total - free, -0.5 * blocked.float())


def test_contact_free_gorm_candidates_rank_first(rm):
    """At the 0.75 m table about a third of the top-16 GORM candidates put the ready arm or the body into
    the table or the cup; with ``gorm_contact_free`` those go after the free ones (none left where any
    target has a free one)."""
    from quadwbg_ms.rl.planner_env import _touching_candidates, build_pool

    shares = {}
    for free in (False, True):
        cfg = PlannerEnvConfig(pool_size=12, heights_m=(0.75,), gorm_build_candidates=128, gorm_build_proposals=2048,
                               gorm_contact_free=free)
        scenes, gorm = build_pool(cfg, rm, torch.Generator().manual_seed(0))
        obstacles = obstacle_boxes(scenes.supports(), scenes.object_pose, scenes.object_extents_m)
        touching = _touching_candidates(cfg, gorm, obstacles)
        shares[free] = float(touching.mean())
        if free:
            mixed = (touching > 0).any(1) & (touching == 0).any(1)  # targets with free and touching candidates
            assert not bool(mixed.any())
            assert bool((gorm.num_valid > 0).all())
    assert shares[False] > 0.1 and shares[True] < 0.5 * shares[False]
