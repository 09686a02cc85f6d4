"""The base_5d mode follows 5D commands; the arm's EE-delta controller moves the TCP."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from quadwbg_ms.control.base5d_fitted import FITTED_LAG_TAU_S
from quadwbg_ms.robot import spec


def test_base5d_tracks_velocity_height_and_pitch(make_env):
    env = make_env(obs_mode="state", robot_mode="base_5d", control_mode="base_5d")
    env.reset(seed=1)
    u = env.unwrapped
    start = u.base_pose.p[0].clone()
    yaw = float(u.agent.robot.get_qpos()[0, 3])
    command = np.concatenate([[0.5, 0.0, 0.0, 0.45, 0.2], spec.ARM_READY_QPOS, [0.04]]).astype(np.float32)
    for _ in range(2 * u.control_freq):
        env.step(torch.as_tensor(command)[None])
    moved = (u.base_pose.p[0] - start).numpy()
    heading = np.array([np.cos(yaw), np.sin(yaw)])
    assert float(moved[:2] @ heading) == pytest.approx(0.5 * 2 - 0.5 * FITTED_LAG_TAU_S, abs=0.05)  # first-order lag
    assert abs(float(moved[:2] @ np.array([-heading[1], heading[0]]))) < 0.01
    assert float(u.base_pose.p[0, 2]) == pytest.approx(0.45, abs=0.01)
    qpos = u.agent.robot.get_qpos()[0]
    assert float(qpos[4]) == pytest.approx(0.2, abs=0.01)


def test_ee_delta_pose_moves_tcp_forward(make_env):
    env = make_env(obs_mode="state", control_mode="pd_joint_pos_ee_delta_pose", object_category="Ball",
                   support_height=0.0)
    env.reset(seed=0)
    u = env.unwrapped
    u.reset_robot(torch.tensor([0]), torch.zeros(1, 2), torch.zeros(1), keyframe="stand_ready")
    u.agent.controller.reset()
    legs = u.agent.keyframe_qpos("stand")[u.agent.joint_indices(spec.LEG_JOINT_NAMES).cpu()].numpy()

    def tcp_in_body():
        return (u.base_pose.inv() * u.agent.tcp_pose()).p[0].numpy()

    before = tcp_in_body()
    for _ in range(10):
        action = np.concatenate([legs, [0.2, 0, 0, 0, 0, 0], [0.04]]).astype(np.float32)  # +1 cm/step
        env.step(torch.as_tensor(action)[None])
    delta = tcp_in_body() - before
    assert delta[0] > 0.06 and abs(delta[1]) < 0.01 and abs(delta[2]) < 0.03, delta
