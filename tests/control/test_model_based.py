"""The model-based 5D controller: batched state handling, and walking the legged B1 + Z1."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from quadwbg_ms.control.model_based import BaseState, ModelBased5DConfig, ModelBased5DController, roll_pitch_yaw
from quadwbg_ms.robot.agent import LEG_KP


def _standing_state(n: int) -> BaseState:
    p = torch.zeros(n, 3)
    p[:, 2] = 0.54
    q = torch.zeros(n, 4)
    q[:, 0] = 1.0
    return BaseState(p, q, torch.zeros(n, 3), torch.zeros(n, 3))


def test_gains_match_the_agent():
    assert ModelBased5DConfig().leg_kp_nm_rad == LEG_KP


def test_roll_pitch_yaw_sign_convention():
    pitch = 0.3  # nose down = positive rotation about y
    q = torch.tensor([[np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0]])
    assert roll_pitch_yaw(q)[0].tolist() == pytest.approx([0.0, pitch, 0.0], abs=1e-6)


def test_controller_is_batched_and_resets_per_env():
    ctrl = ModelBased5DController(3)
    command = torch.tensor([[0.5, 0.0, 0.0, 0.54, 0.0], [0.0, 0.0, 0.0, 0.45, 0.2], [0.0, 0.3, 0.5, 0.5, 0.0]])
    for _ in range(7):
        out = ctrl.act(command, _standing_state(3))
    assert out.shape == (3, 12) and torch.isfinite(out).all()
    single = ModelBased5DController(1)
    for _ in range(7):
        ref = single.act(command[1:2], _standing_state(1))
    assert torch.allclose(out[1], ref[0], atol=1e-5)  # envs do not interact
    ctrl.reset(torch.tensor([False, True, False]))
    assert ctrl.phase[1] == 0 and ctrl.phase[0] > 0


def test_roll_integrator_and_com_shift_follow_a_heavy_front_left():
    """A trunk rolled left-down and pitched nose-down (what a CoM forward-left does to it) makes
    the roll integrator lift the left side and the CoM estimate move the feet forward-left."""
    cfg = ModelBased5DConfig(roll_ki_per_s=1.0, com_shift_gain=0.5)
    ctrl = ModelBased5DController(2, cfg)
    state = _standing_state(2)
    tilt = torch.tensor([-0.05, 0.05])  # roll (left down), pitch (nose down) of env 0; env 1 level
    half = tilt / 2
    q = torch.stack([torch.cos(half[0]) * torch.cos(half[1]), torch.sin(half[0]) * torch.cos(half[1]),
                     torch.cos(half[0]) * torch.sin(half[1]), -torch.sin(half[0]) * torch.sin(half[1])])
    state.quat_wxyz[0] = q
    command = torch.tensor([[0.0, 0.0, 0.0, 0.54, 0.0]]).repeat(2, 1)
    for _ in range(50):
        ctrl.act(command, state)
    assert ctrl.roll_correction[0] > 0.01 and ctrl.com_shift[0, 0] > 0.005 and ctrl.com_shift[0, 1] > 0.005
    assert ctrl.roll_correction[1].abs() < 1e-6 and torch.all(ctrl.com_shift[1].abs() < 1e-6)
    ctrl.reset(torch.tensor([True, False]))
    assert ctrl.roll_correction[0] == 0 and torch.all(ctrl.com_shift[0] == 0)


@pytest.fixture(scope="module")
def loco_env():
    import gymnasium as gym

    import quadwbg_ms.tasks.loco5d  # noqa: F401
    from quadwbg_ms.tasks.loco5d import Loco5DConfig, Loco5DRandomization

    cfg = Loco5DConfig(command_resample_s=100.0, randomization=Loco5DRandomization(enabled=False))
    env = gym.make("QuadWBG-Loco5D-v1", obs_mode="state", loco_config=cfg)
    yield env
    env.close()


def _drive(env, ctrl, command, steps):
    u = env.unwrapped
    u.command[:] = torch.tensor(command)
    log = []
    for _ in range(steps):
        legs = ctrl.act(u.command, BaseState.from_env(u))
        env.step(torch.cat([legs, u.arm_target(), torch.full((1, 1), 0.04)], dim=1))
        assert not bool(u.agent.is_fallen()[0])
        log.append(u.achieved_command()[0].numpy())
    return np.array(log)


def test_walks_the_legged_robot_with_the_arm_moving(loco_env):
    loco_env.reset(seed=3)
    ctrl = ModelBased5DController(1)
    u = loco_env.unwrapped
    start = u.base_pose.p[0, :2].clone()
    forward = _drive(loco_env, ctrl, [0.5, 0.0, 0.0, 0.54, 0.0], 150)
    moved = float(torch.linalg.norm(u.base_pose.p[0, :2] - start))
    settled = forward[50:]
    assert settled[:, 0].mean() == pytest.approx(0.5, abs=0.08)
    assert abs(settled[:, 1].mean()) < 0.08
    assert moved > 1.0
    turn = _drive(loco_env, ctrl, [0.0, 0.2, 0.6, 0.44, 0.2], 150)[75:]
    assert turn[:, 2].mean() == pytest.approx(0.6, abs=0.12)
    assert turn[:, 1].mean() == pytest.approx(0.2, abs=0.08)
    assert np.abs(turn[:, 3] - 0.44).mean() < 0.03
    assert np.abs(turn[:, 4] - 0.2).mean() < 0.05


def _steps_until_fall(env, ctrl, seed: int, steps: int) -> int | None:
    env.reset(seed=seed)
    u = env.unwrapped
    for t in range(steps):
        legs = ctrl.act(u.command, BaseState.from_env(u))
        env.step(torch.cat([legs, u.arm_target(), torch.full((1, 1), 0.04)], dim=1))
        if bool(u.agent.is_fallen()[0]):
            return t
    return None


def test_wide_stance_stays_up_with_the_com_far_forward():
    """Table I's worst case for this controller: CoM 0.2 m forward, commands resampled (crouching to
    0.32 m at 5 s in this episode), arm moving. With hip-width feet (``stance_width_offset_m=0``) the
    body rolls over at ~9 s; the default 8 cm wider stance keeps it up."""
    from quadwbg_ms.eval.loco import make_env

    env, _ = make_env(False, only="com_x=0.2:0.2")
    try:
        hip_width = ModelBased5DController(1, ModelBased5DConfig(stance_width_offset_m=0.0))
        narrow = _steps_until_fall(env, hip_width, 2, 520)
        assert float(env.unwrapped.com_offset_m[0, 0]) == pytest.approx(0.2)
        assert narrow is not None and narrow > 250
        assert _steps_until_fall(env, ModelBased5DController(1), 2, 520) is None
    finally:
        env.close()
