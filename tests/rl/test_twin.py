"""The kinematic twin, the planner observation, the scene/grasp sampler and the reward terms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from quadwbg_ms.control import base5d
from quadwbg_ms.control.base5d_fitted import FITTED_LAG_TAU_S
from quadwbg_ms.reach.so3 import make_pose, rot_y, rot_z
from quadwbg_ms.rl import planner_rewards as terms
from quadwbg_ms.rl.grasp_targets import sample_scenes
from quadwbg_ms.rl.planner_obs import OBS_DIM, OBS_SLICES, planner_observation
from quadwbg_ms.rl.twin import (
    COMMAND_HIGH,
    COMMAND_LOW,
    Base5DTwin,
    TwinConfig,
    action_from_command,
    command_from_action,
)
from quadwbg_ms.robot import spec


def test_command_bounds_match_the_controller():
    assert np.allclose(COMMAND_LOW.numpy(), base5d.COMMAND_LOW)
    assert np.allclose(COMMAND_HIGH.numpy(), base5d.COMMAND_HIGH)
    a = torch.tensor([[-1.0, 1.0, 0.0, 0.5, -0.5]])
    assert torch.allclose(action_from_command(command_from_action(a)), a, atol=1e-6)


def test_lag_and_integration_closed_form():
    """Constant forward command: applied vx follows 1 - exp(-t / tau); x is its integral (target joints)."""
    tw = Base5DTwin(2, TwinConfig(drive_lag_tau_s=0.0))
    tw.reset(torch.arange(2), torch.zeros(2, 2), torch.tensor([0.0, math.pi / 2]))
    cmd = torch.tensor([[0.5, 0.0, 0.0, 0.54, 0.0]]).repeat(2, 1)
    n, dt = 100, 0.02
    for _ in range(n):
        tw.step(cmd)
    a = 1 - math.exp(-dt / FITTED_LAG_TAU_S)
    v = [0.5 * (1 - (1 - a) ** (k + 1)) for k in range(n)]
    assert float(tw.applied_command[0, 0]) == pytest.approx(v[-1], rel=1e-5)
    assert float(tw.q[0, 0]) == pytest.approx(sum(v) * dt, rel=1e-4)
    assert float(tw.q[1, 1]) == pytest.approx(sum(v) * dt, rel=1e-4)  # heading +90 deg: moves along +y
    assert abs(float(tw.q[1, 0])) < 1e-5


def test_height_pitch_and_pose_convention():
    tw = Base5DTwin(1, TwinConfig(drive_lag_tau_s=0.0))
    tw.reset(torch.tensor([0]), torch.zeros(1, 2), torch.tensor([0.3]))
    for _ in range(400):
        tw.step(torch.tensor([[0.0, 0.0, 0.0, 0.40, 0.2]]))
    pose = tw.base_pose()[0]
    assert float(pose[2, 3]) == pytest.approx(0.40, abs=1e-4)
    assert torch.allclose(pose[:3, :3], rot_z(torch.tensor(0.3)) @ rot_y(torch.tensor(0.2)), atol=1e-4)
    assert pose[2, 0] < 0  # pitch positive: the nose (body x) points down
    q = tw.joint_positions()
    assert q.shape == (1, 18) and torch.allclose(q[0, 12:], torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float32))


def test_observation_layout():
    base = make_pose(rot_z(torch.tensor([0.5])) @ rot_y(torch.tensor([0.3])), torch.tensor([[1.0, 2.0, 0.5]]))
    target = base @ make_pose(torch.eye(3)[None], torch.tensor([[0.4, -0.1, 0.2]]))
    obs = planner_observation(base, target, torch.arange(18.0)[None], torch.full((1, 5), 0.25))
    assert obs.shape == (1, OBS_DIM) == (1, 38)
    assert torch.allclose(obs[0, OBS_SLICES["rot"]], torch.eye(3).flatten(), atol=1e-6)
    assert torch.allclose(obs[0, OBS_SLICES["trans"]], torch.tensor([0.4, -0.1, 0.2]), atol=1e-6)
    g = obs[0, OBS_SLICES["gravity"]]  # pitched nose down: gravity has a +x component in the body frame
    assert torch.allclose(g, torch.tensor([math.sin(0.3), 0.0, -math.cos(0.3)]), atol=1e-6)
    assert torch.equal(obs[0, OBS_SLICES["joints"]], torch.arange(18.0))
    assert torch.equal(obs[0, OBS_SLICES["last_action"]], torch.full((5,), 0.25))


def test_scenes_follow_the_pickup_task():
    sc = sample_scenes(2000, torch.Generator().manual_seed(0))
    d = (sc.support_centre_xy_m - sc.robot_xy_m).norm(dim=-1)
    assert d.min() >= 1.5 and d.max() <= 3.0
    assert sc.support_height_m.unique().tolist() == pytest.approx([0.0, 0.3, 0.75, 1.0])
    rot = sc.target_pose[:, :3, :3]
    assert torch.allclose(rot.transpose(1, 2) @ rot, torch.eye(3).expand_as(rot), atol=1e-5)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(2000), atol=1e-5)
    floor = sc.support_height_m == 0
    assert bool((sc.target_pose[floor, 2, 0] < -0.93).all())  # floor: top-down approach (<= 20 deg tilt)
    shelf = sc.support_height_m == 1.0
    assert bool((sc.target_pose[shelf, 2, 0].abs() < 0.6).all())  # shelf: side approach
    grasp_h = sc.target_pose[:, 2, 3] - sc.support_height_m
    assert grasp_h.min() > -0.04 and grasp_h.max() < 0.15


def test_reward_terms():
    closest, cur = torch.tensor([1.0, 1.0]), torch.tensor([0.9, 1.2])
    assert torch.allclose(terms.tcp_approach_progress(closest, cur), torch.tensor([math.tanh(1.0), 0.0]))
    base = make_pose(rot_z(torch.tensor([0.0, math.pi])), torch.zeros(2, 3))
    obj = torch.tensor([[2.0, 0.0], [2.0, 0.0]])
    assert torch.allclose(terms.base_heading_cosine(base, obj), torch.tensor([1.0, -1.0]), atol=1e-6)
    assert torch.allclose(terms.base_distance_tanh(base, torch.tensor([[0.5, 0.0], [2.0, 0.0]])),
                          torch.tensor([1.0, 1 - math.tanh(2 * 1.4)]), atol=1e-6)
    cmd = torch.tensor([[0.0, 0.0, 0.0, 0.5, 0.0], [0.8, 0.0, 0.0, 0.5, 0.0]])
    still = terms.stand_still_when_close(cmd, torch.tensor([0.1, 0.1]))
    assert float(still[0]) == 1.0 and float(still[1]) < 0.01
    assert float(terms.stand_still_when_close(cmd, torch.tensor([0.5, 0.5])).sum()) == 0.0
    a0, a1, a2 = torch.zeros(1, 5), torch.ones(1, 5), 2 * torch.ones(1, 5)
    assert float(terms.action_rate_l2(a2, a1)) == 5.0 and float(terms.action_acceleration_l2(a2, a1, a0)) == 0.0


def test_support_collision_term_on_hand_made_poses():
    from quadwbg_ms.reach.supports import BodySpheres, SupportBoxes

    # a 0.75 m table whose near edge is 0.5 m in front of the origin
    table = SupportBoxes.table(torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]), (1.0, 1.0),
                               torch.tensor([0.75, 0.75, 0.0]))
    # body under the table top / well clear of it / a floor scene (no support box) at the same pose
    base = make_pose(torch.eye(3).repeat(3, 1, 1), torch.tensor([[0.9, 0.0, 0.5], [-0.4, 0.0, 0.5], [0.9, 0.0, 0.5]]))
    hit = terms.support_collision(BodySpheres(), table, base)
    assert hit.tolist() == [1.0, 0.0, 0.0]
