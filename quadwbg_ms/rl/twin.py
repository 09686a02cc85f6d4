"""Batched kinematic twin of the ``base_5d`` mode, in pure torch (no simulator).

The twin replays :class:`quadwbg_ms.control.base5d.Base5DController` for thousands of envs
at once. Each control step (50 Hz, ``dt`` = 0.02 s), exactly as the controller::

    c_applied <- c_applied + (1 - exp(-dt / tau)) * (c - c_applied)       (fitted lag, tau = 0.28 s)
    yaw*  <- yaw* + omega dt;  [x*, y*] <- [x*, y*] + R(yaw*_prev) [vx, vy] dt;  z*, pitch* <- h, theta

(``*``: the virtual-joint *targets*, integrated from the previous target). In SAPIEN the
virtual joints then follow their targets through a stiff PD drive (Kp 1e6, Kd 2e4), which
lags a moving target; the twin models that drive as a first-order lag of the actual joints
towards the targets with time constant ``drive_lag_tau_s`` = Kd / Kp = 0.02 s (a damping-
dominated drive; a scan of 0-25 ms against the ManiSkill task put the best fit at 20 ms, with
0.6 mm / 0.5 mrad worst error over 60 steps, see ``tests/rl/test_twin_agreement.py``). The trunk pose is then
``T = [Rz(yaw) Ry(pitch), (x, y, z)]`` (the base pose convention of ``quadwbg_ms.reach``).

Joint positions for the planner observation: the 12 legs from the closed-form stand pose for
the applied height and pitch (``robot.legs.leg_qpos``, what the controller commands), and the
6 arm joints held at ``spec.ARM_READY_QPOS``: during the approach the arm belongs to the
manipulation module (tracking sphere); the twin keeps it at the fixed ready pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from quadwbg_ms.control.base5d_fitted import FITTED_LAG_TAU_S
from quadwbg_ms.reach.so3 import make_pose, rot_y, rot_z
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.legs import leg_qpos

CONTROL_DT_S = 1.0 / 50.0
"""One control (env) step of the ManiSkill tasks (``tasks/base.py``: 50 Hz)."""
CONTROL_STEPS_PER_HIGH_LEVEL = 8
"""Control steps per high-level (planner) step (``tasks/base.py``: 6.25 Hz)."""
COMMAND_LOW = torch.tensor([-0.8, -0.5, -1.0, spec.BODY_HEIGHT_RANGE_M[0], spec.BODY_PITCH_RANGE_RAD[0]])
COMMAND_HIGH = torch.tensor([0.8, 0.5, 1.0, spec.BODY_HEIGHT_RANGE_M[1], spec.BODY_PITCH_RANGE_RAD[1]])
"""Bounds of the 5D command, equal to ``quadwbg_ms.control.base5d.COMMAND_LOW/HIGH`` (tested)."""
NOMINAL_COMMAND = torch.tensor([0.0, 0.0, 0.0, spec.NOMINAL_BASE_HEIGHT_M, 0.0])


@dataclass(frozen=True)
class TwinConfig:
    """Parameters of the kinematic twin."""

    lag_tau_s: float = FITTED_LAG_TAU_S
    """First-order command lag, as ``Base5DControllerConfig.lag_tau_s``."""
    drive_lag_tau_s: float = 0.02
    """First-order lag of the virtual joints behind their targets: SAPIEN's stiff PD drive,
    Kd / Kp = 2e4 / 1e6 s (0: the joints sit on their targets)."""
    noise_std: tuple[float, float, float, float, float] | None = None
    """Tracking noise per command dimension, as ``Base5DControllerConfig.noise_std`` (None: off)."""
    control_dt_s: float = CONTROL_DT_S
    """Control step."""


def command_from_action(action: torch.Tensor) -> torch.Tensor:
    """Maps a normalised action in [-1, 1]^5 (clipped) to the 5D command. Shape: (E, 5) -> (E, 5)."""
    low, high = COMMAND_LOW.to(action), COMMAND_HIGH.to(action)
    return (low + high) / 2 + (high - low) / 2 * action.clamp(-1.0, 1.0)


def action_from_command(command: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`command_from_action`. Shape: (E, 5) -> (E, 5)."""
    low, high = COMMAND_LOW.to(command), COMMAND_HIGH.to(command)
    return (command - (low + high) / 2) / ((high - low) / 2)


class Base5DTwin:
    """State of E robots in the ``base_5d`` mode.

    Attributes:
        applied_command: the lagged command. Shape: (E, 5).
        target_q: virtual-joint targets x, y, z, yaw, pitch. Shape: (E, 5).
        q: virtual-joint positions (the trunk pose). Shape: (E, 5).
    """

    def __init__(self, num_envs: int, config: TwinConfig = TwinConfig(), device: str | torch.device = "cpu"):
        self.num_envs = num_envs
        self.config = config
        self.device = torch.device(device)
        self.applied_command = NOMINAL_COMMAND.to(self.device).repeat(num_envs, 1)
        self.target_q = torch.zeros(num_envs, 5, device=self.device)
        self.target_q[:, 2] = spec.NOMINAL_BASE_HEIGHT_M
        self.q = self.target_q.clone()
        self._alpha = 1.0 - math.exp(-config.control_dt_s / config.lag_tau_s)
        self._beta = 1.0 if config.drive_lag_tau_s <= 0 else 1.0 - math.exp(-config.control_dt_s /
                                                                            config.drive_lag_tau_s)
        self._arm_q = torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float32, device=self.device)

    def reset(self, env_idx: torch.Tensor, xy_m: torch.Tensor, yaw_rad: torch.Tensor) -> None:
        """Robots ``env_idx`` standing at the nominal height at ``xy_m`` (b, 2), heading ``yaw_rad`` (b,).

        As ``reset_robot`` + the controller's reset: applied command [0, 0, 0, h0, 0].
        """
        q = torch.zeros(len(env_idx), 5, device=self.device)
        q[:, :2], q[:, 2], q[:, 3] = xy_m.to(self.device), spec.NOMINAL_BASE_HEIGHT_M, yaw_rad.to(self.device)
        self.target_q[env_idx] = q
        self.q[env_idx] = q
        self.applied_command[env_idx] = NOMINAL_COMMAND.to(self.device)

    def step(self, command: torch.Tensor, generator: torch.Generator | None = None) -> None:
        """One control step with the 5D command (clipped to the bounds). Shape: (E, 5)."""
        cmd_in = torch.minimum(torch.maximum(command.to(self.device), COMMAND_LOW.to(self.device)),
                               COMMAND_HIGH.to(self.device))
        self.applied_command = self.applied_command + self._alpha * (cmd_in - self.applied_command)
        cmd = self.applied_command
        if self.config.noise_std is not None:
            std = torch.tensor(self.config.noise_std, device=self.device)
            cmd = cmd + torch.randn(cmd.shape, generator=generator, device=self.device) * std
        dt, q = self.config.control_dt_s, self.target_q
        c, s = torch.cos(q[:, 3]), torch.sin(q[:, 3])
        self.target_q = torch.stack([q[:, 0] + (c * cmd[:, 0] - s * cmd[:, 1]) * dt,
                                     q[:, 1] + (s * cmd[:, 0] + c * cmd[:, 1]) * dt,
                                     cmd[:, 3], q[:, 3] + cmd[:, 2] * dt, cmd[:, 4]], dim=1)
        self.q = self.q + self._beta * (self.target_q - self.q)

    def step_high_level(self, command: torch.Tensor, steps: int = CONTROL_STEPS_PER_HIGH_LEVEL,
                        generator: torch.Generator | None = None) -> None:
        """The command held for one high-level step (``steps`` control steps). Shape: (E, 5)."""
        for _ in range(steps):
            self.step(command, generator)

    def planar_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Copies of the virtual joints and their targets, to undo a step with :meth:`restore_planar`."""
        return self.q.clone(), self.target_q.clone()

    def restore_planar(self, mask: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]) -> None:
        """Puts x, y and yaw of the envs in ``mask`` (E,) back to ``state`` (a blocked step); height and
        pitch keep their new values."""
        rows = torch.nonzero(mask.to(self.device)).squeeze(1)[:, None]
        cols = torch.tensor([0, 1, 3], device=self.device)  # x, y, yaw of (x, y, z, yaw, pitch)
        self.q[rows, cols] = state[0][rows, cols]
        self.target_q[rows, cols] = state[1][rows, cols]

    def base_pose(self) -> torch.Tensor:
        """Trunk poses in the world, ``[Rz(yaw) Ry(pitch), (x, y, z)]``. Shape: (E, 4, 4)."""
        return make_pose(rot_z(self.q[:, 3]) @ rot_y(self.q[:, 4]), self.q[:, :3])

    def joint_positions(self) -> torch.Tensor:
        """12 leg joints (spec.LEG_JOINT_NAMES order) then 6 arm joints. Shape: (E, 18)."""
        legs = leg_qpos(self.applied_command[:, 3], self.applied_command[:, 4]).to(self.device)
        return torch.cat([legs, self._arm_q.expand(self.num_envs, 6)], dim=1)


def ready_tcp_in_body() -> torch.Tensor:
    """TCP pose in the body frame with the arm at ``spec.ARM_READY_QPOS`` (torch FK). Shape: (4, 4)."""
    from quadwbg_ms.reach.chain import ArmChain

    chain = ArmChain.from_kinematics(dtype=torch.float64)
    q = torch.as_tensor(np.asarray(spec.ARM_READY_QPOS), dtype=torch.float64)[None]
    return chain.fk(q)[0].to(torch.float32)


__all__ = ["Base5DTwin", "COMMAND_HIGH", "COMMAND_LOW", "CONTROL_DT_S", "CONTROL_STEPS_PER_HIGH_LEVEL",
           "NOMINAL_COMMAND", "TwinConfig", "action_from_command", "command_from_action", "ready_tcp_in_body"]
