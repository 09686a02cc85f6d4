"""QuadWBG-Loco5D-v1: observation layout, command resampling, latency, randomisation, rewards."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import quadwbg_ms.tasks.loco5d  # noqa: F401  (registers the task)
from quadwbg_ms.robot import spec
from quadwbg_ms.tasks.loco5d import ARM_TARGET_HIGH, ARM_TARGET_LOW, Loco5DConfig, Loco5DRandomization


@pytest.fixture(scope="module")
def env():
    cfg = Loco5DConfig(command_resample_s=0.2, arm_move_s=(0.1, 0.2))
    e = gym.make("QuadWBG-Loco5D-v1", obs_mode="state", loco_config=cfg)
    e.reset(seed=0)
    yield e
    e.close()


def _stand_action(u) -> torch.Tensor:
    a = torch.zeros(1, 19)
    a[:, :12] = u.agent.keyframe_qpos("stand")[u._leg_idx.cpu()]
    return a


def test_observation_dimensions_are_the_papers(env):
    u = env.unwrapped
    obs, _ = env.reset(seed=1)
    assert u.proprio_obs().shape == (1, 64)
    assert u.privileged_obs().shape == (1, 21)
    assert torch.allclose(u.proprio_obs(noise=False)[:, :5], u.command)
    gravity = u.proprio_obs(noise=False)[0, 5:8]
    assert gravity[2] == pytest.approx(-1.0, abs=0.05)


def test_randomisation_is_applied_and_reported(env):
    u = env.unwrapped
    dr = u.cfg.randomization
    priv = u.privileged_obs()[0]
    friction, payload, com, grip, strength = priv[3], priv[4], priv[5:8], priv[8], priv[9:21]
    assert dr.friction_range[0] <= friction <= dr.friction_range[1]
    assert 0.0 <= payload <= 20.0 and 0.0 <= grip <= 2.0
    assert abs(com[0]) <= 0.2 and torch.all(com[1:].abs() <= 0.15)
    assert torch.all((strength >= 0.7) & (strength <= 1.3))
    trunk = u.agent.robot.links_map[spec.BODY_LINK]._objs[0]
    assert trunk.mass > 26.0 + float(payload) - 0.5  # the description's trunk is ~26.3 kg
    shape = u.agent.robot.links_map[spec.FOOT_LINK_NAMES[0]]._objs[0].collision_shapes[0]
    assert shape.physical_material.static_friction == pytest.approx(float(friction), rel=1e-5)


def test_commands_resample_and_arm_moves(env):
    u = env.unwrapped
    env.reset(seed=2)
    first = u.command.clone()
    arm_idx = u.agent.joint_indices(spec.ARM_JOINT_NAMES)
    for _ in range(25):  # moves of 5-10 steps: by now between two random targets, past the stow pose
        target = u.arm_target()[0].clone()  # what this step sends to the arm
        env.step(_stand_action(u))
    assert not torch.allclose(first, u.command)
    assert torch.all(target >= torch.tensor(ARM_TARGET_LOW) - 1e-5)
    assert torch.all(target <= torch.tensor(ARM_TARGET_HIGH) + 1e-5)
    arm_drive = u.agent.controller.controllers["arm"]._target_qpos[0]
    assert torch.allclose(arm_drive, target, atol=1e-5)  # the task, not the zero action, drives the arm
    assert not torch.allclose(u.agent.robot.get_qpos()[0, arm_idx], torch.zeros(6), atol=1e-3)


def test_latency_delays_the_sensor_frames(env):
    u = env.unwrapped
    env.reset(seed=3)
    for _ in range(3):
        env.step(_stand_action(u))
    u.latency_steps[:] = 1.0
    delayed = u.proprio_obs(noise=False)[0, 5:47]
    assert torch.allclose(delayed, u._sensor_history[1, 0])
    u.latency_steps[:] = 0.5
    half = u.proprio_obs(noise=False)[0, 5:47]
    assert torch.allclose(half, 0.5 * (u._sensor_history[0, 0] + u._sensor_history[1, 0]), atol=1e-6)


def test_reward_terms_are_finite_and_all_weighted(env):
    u = env.unwrapped
    env.reset(seed=4)
    _, reward, *_ = env.step(_stand_action(u))
    terms = u.reward_terms()
    assert set(terms) == set(u.cfg.rewards.as_dict())
    for name, value in terms.items():
        assert value.shape == (1,) and torch.isfinite(value).all(), name
    assert torch.isfinite(reward).all()


def test_tracking_rewards_prefer_matching_commands(env):
    u = env.unwrapped
    env.reset(seed=5)
    for _ in range(5):
        env.step(_stand_action(u))
    achieved = u.achieved_command()
    u.command[:] = achieved
    good = u.reward_terms()
    u.command[:] = achieved + torch.tensor([0.5, 0.3, 0.5, 0.1, 0.2])
    bad = u.reward_terms()
    for name in ("lin_vel_xy_tracking_exp", "yaw_rate_tracking_exp", "height_tracking_exp", "pitch_tracking_exp"):
        assert good[name] > bad[name], name


def test_legged_mode_only():
    with pytest.raises(ValueError, match="legged"):
        gym.make("QuadWBG-Loco5D-v1", robot_mode="base_5d")
    assert Loco5DRandomization().latency_s == (0.005, 0.045)
