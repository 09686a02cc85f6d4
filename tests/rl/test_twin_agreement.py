"""The twin and QuadWBG-PickUp-v1 (base_5d) agree step by step on the same commands (DESIGN.md)."""

from __future__ import annotations

import torch

from quadwbg_ms.reach.so3 import rotation_angle
from quadwbg_ms.rl.planner_obs import OBS_SLICES
from quadwbg_ms.rl.twin import COMMAND_HIGH, COMMAND_LOW, Base5DTwin, TwinConfig

STEPS = 56  # 7 high-level steps of 8 control steps


def _random_commands(seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    cmd = COMMAND_LOW + (COMMAND_HIGH - COMMAND_LOW) * torch.rand(STEPS // 8, 5, generator=g)
    cmd[:, 0] = 0.3 + 0.5 * cmd[:, 0].abs() / 0.8  # forward, so the robot travels
    return cmd


def _twin_trajectory(start_q: torch.Tensor, commands: torch.Tensor, config: TwinConfig) -> torch.Tensor:
    twin = Base5DTwin(1, config)
    twin.reset(torch.tensor([0]), start_q[None, :2], start_q[None, 3])
    poses = []
    for k in range(STEPS):
        twin.step(commands[k // 8][None])
        poses.append(twin.base_pose()[0])
    return torch.stack(poses)


def test_twin_tracks_the_maniskill_trunk_within_mm():
    from quadwbg_ms.rl.maniskill_planner import ManiSkillPlannerEnv

    env = ManiSkillPlannerEnv(support_height=0.0)
    try:
        errors = []
        for seed in (1, 2):
            env.reset(seed=seed)
            start = env.u.agent.robot.get_qpos()[0, :5].cpu()
            commands = _random_commands(seed)
            sim = []
            for k in range(STEPS):
                env.step_command(commands[k // 8][None], steps=1)
                sim.append(env.base_pose()[0])
            sim = torch.stack(sim)
            twin = _twin_trajectory(start, commands, TwinConfig())
            pos_err = (twin[:, :3, 3] - sim[:, :3, 3]).norm(dim=-1)
            ang_err = rotation_angle(twin[:, :3, :3].transpose(1, 2) @ sim[:, :3, :3])
            travel = (sim[-1, :3, 3] - sim[0, :3, 3]).norm()
            errors.append((float(pos_err.max()), float(ang_err.max()), float(travel)))
            # without the drive lag model the twin is measurably worse: the test can tell the models apart
            naive = _twin_trajectory(start, commands, TwinConfig(drive_lag_tau_s=0.0))
            assert float((naive[:, :3, 3] - sim[:, :3, 3]).norm(dim=-1).max()) > 2 * float(pos_err.max())
            # the observation of the ManiSkill wrapper sees the same gravity the twin pose implies
            obs = env.observation()[0]
            assert torch.allclose(obs[OBS_SLICES["gravity"]], -twin[-1, 2, :3], atol=5e-3)
        for pos_m, ang_rad, travel_m in errors:
            assert travel_m > 0.15  # the commands moved the robot
            assert pos_m < 0.003, errors
            assert ang_rad < 0.003, errors
    finally:
        env.close()
