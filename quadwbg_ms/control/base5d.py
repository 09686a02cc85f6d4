"""The ``base_5d`` controller: a 5D command drives the trunk through virtual joints.

Action ``[vx, vy, yaw_rate, height, pitch]``: body-frame planar velocities (m/s), yaw rate
(rad/s), absolute trunk height (m) and pitch (rad, positive nose down). Each control step:

    c_applied <- c_applied + (1 - exp(-dt / tau)) * (c - c_applied)     (first-order lag)
    yaw       <- yaw + omega * dt;  [x, y] <- [x, y] + R(yaw) [vx, vy] * dt
    z, pitch  <- c_applied height, pitch

plus optional Gaussian tracking noise; the virtual joints follow these targets with a stiff
PD drive and the legs are posed for the applied height and pitch (``robot.legs``). ``tau``
and the noise are the parameters fitted to the legged controller's measured tracking.

The planar targets (x, y, yaw) are kept within ``max_target_lead_m`` / ``max_target_lead_rad`` of
the joints' actual positions. In free motion the drive lags its target by < 1 cm and 0.01 rad, so
the cap never binds; against an obstacle (a table) it keeps the body pressed where it stopped, as
legs would. Without it the target ran on through the obstacle while the trunk was held, and the
stiff drive's growing pull launched the trunk past it (metres within a second).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from gymnasium import spaces
from mani_skill.agents.controllers.pd_joint_pos import PDJointPosController, PDJointPosControllerConfig

from quadwbg_ms.control.base5d_fitted import FITTED_LAG_TAU_S
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.legs import leg_qpos

COMMAND_LOW = np.array([-0.8, -0.5, -1.0, spec.BODY_HEIGHT_RANGE_M[0], spec.BODY_PITCH_RANGE_RAD[0]], np.float32)
COMMAND_HIGH = np.array([0.8, 0.5, 1.0, spec.BODY_HEIGHT_RANGE_M[1], spec.BODY_PITCH_RANGE_RAD[1]], np.float32)
"""Bounds of the 5D command: vx, vy (m/s), yaw rate (rad/s), height (m), pitch (rad)."""


class Base5DController(PDJointPosController):
    """Integrates the lagged 5D command into virtual-joint and leg targets. Batched over envs."""

    config: Base5DControllerConfig

    def _initialize_action_space(self):
        self.single_action_space = spaces.Box(COMMAND_LOW, COMMAND_HIGH, dtype=np.float32)

    def reset(self):
        super().reset()
        n = self.qpos.shape[0]
        nominal = torch.tensor([0.0, 0.0, 0.0, spec.NOMINAL_BASE_HEIGHT_M, 0.0], device=self.device)
        if getattr(self, "applied_command", None) is None:
            self.applied_command = nominal.repeat(n, 1)
        else:
            mask = self.scene._reset_mask
            self.applied_command[mask] = torch.cat(
                [torch.zeros_like(self.qpos[mask, :3]), self.qpos[mask, 2:3], self.qpos[mask, 4:5]], dim=1)

    def set_action(self, action):
        action = self._preprocess_action(action)
        dt = 1.0 / self._control_freq
        alpha = 1.0 - float(np.exp(-dt / self.config.lag_tau_s))
        self.applied_command = self.applied_command + alpha * (action - self.applied_command)
        cmd = self.applied_command
        if self.config.noise_std is not None:
            cmd = cmd + torch.randn_like(cmd) * torch.as_tensor(self.config.noise_std, device=self.device)
        q = self._target_qpos  # integrate the previous target so the drive lag does not accumulate
        yaw = q[:, 3] + cmd[:, 2] * dt
        c, s = torch.cos(q[:, 3]), torch.sin(q[:, 3])
        x = q[:, 0] + (c * cmd[:, 0] - s * cmd[:, 1]) * dt
        y = q[:, 1] + (s * cmd[:, 0] + c * cmd[:, 1]) * dt
        x, y, yaw = self._capped_lead(x, y, yaw)
        legs = leg_qpos(cmd[:, 3], cmd[:, 4])
        self._target_qpos = torch.cat([torch.stack([x, y, cmd[:, 3], yaw, cmd[:, 4]], dim=1), legs], dim=1)
        self.set_drive_targets(self._target_qpos)

    def _capped_lead(self, x: torch.Tensor, y: torch.Tensor, yaw: torch.Tensor):
        """Planar targets pulled back to within the configured lead of the actual joints. Shape: (N,) each."""
        qx, qy, qyaw = self.qpos[:, 0], self.qpos[:, 1], self.qpos[:, 3]
        dx, dy = x - qx, y - qy
        scale = (self.config.max_target_lead_m / torch.hypot(dx, dy).clamp_min(1e-9)).clamp(max=1.0)
        lead_yaw = (yaw - qyaw).clamp(-self.config.max_target_lead_rad, self.config.max_target_lead_rad)
        return qx + dx * scale, qy + dy * scale, qyaw + lead_yaw

    def get_state(self) -> dict:
        return {"applied_command": self.applied_command}

    def set_state(self, state: dict):
        self.applied_command = state["applied_command"]


@dataclass
class Base5DControllerConfig(PDJointPosControllerConfig):
    """Config of :class:`Base5DController` (joints: the 5 virtual joints, then the 12 legs)."""

    joint_names: list[str] = field(default_factory=list)
    lower: None = None
    upper: None = None
    stiffness: float = 1e6
    damping: float = 2e4
    force_limit: float = 1e6
    normalize_action: bool = False
    lag_tau_s: float = FITTED_LAG_TAU_S
    """Time constant of the first-order lag between command and applied command (s); default: fitted
    to the legged model-based controller (``quadwbg_ms.control.base5d_fitted``)."""
    max_target_lead_m: float = 0.03
    """Largest distance of the planar (x, y) target ahead of the actual virtual joints (module docstring)."""
    max_target_lead_rad: float = 0.05
    """Largest yaw target ahead of the actual yaw joint."""
    noise_std: tuple[float, float, float, float, float] | None = None
    """Std of the tracking noise per command dimension; None = noiseless. The fitted residual of the
    legged controller is ``quadwbg_ms.control.base5d_fitted.FITTED_NOISE_STD``."""
    controller_cls = Base5DController
