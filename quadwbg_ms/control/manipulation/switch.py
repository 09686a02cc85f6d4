"""RM-gated switch from tracking to grasping (paper §III-C).

At every planning (high-level) step the reachability of the selected grasp pose, expressed in
the body frame, is read from the TCP reachability map. Once it reaches the threshold for
``confirm_steps`` consecutive planning steps the env latches into the grasping phase, and the
high-level 5D command is gated: velocities zeroed, height and pitch frozen at the values of the
switch step (the command's, or the measured posture passed to :meth:`PhaseSwitch.gate_command`),
so the body stands still while the arm grasps. ``reset(mask)`` returns envs to tracking (partial
resets; also to release a switch when nothing is plannable from where the body stopped).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import torch

__all__ = ["Phase", "PhaseSwitch", "ReachabilityModel", "SwitchConfig"]


class ReachabilityModel(Protocol):
    """What the switch needs from a reachability map (:class:`quadwbg_ms.reach.ReachabilityMap`)."""

    def reachability(self, poses: torch.Tensor) -> torch.Tensor:
        """Reachability in [0, 1] of TCP poses in the body frame. Shape: (N, 4, 4) -> (N,)."""
        ...


class Phase(IntEnum):
    """Manipulation phase of an env."""

    TRACKING = 0
    GRASPING = 1


@dataclass(frozen=True)
class SwitchConfig:
    """Thresholds of the tracking -> grasping switch."""

    reachability_threshold: float = 0.65
    """Minimum RM reachability of the grasp pose (body frame) to start grasping; the GORM build's
    default threshold, where the reach module measured 99 % of poses solvable by IK."""
    confirm_steps: int = 1
    """Consecutive planning steps at or above the threshold before switching."""
    velocity_dims: tuple[int, ...] = (0, 1, 2)
    """Command entries zeroed while grasping (vx, vy, yaw rate of ``[vx, vy, yaw_rate, h, pitch]``)."""
    posture_dims: tuple[int, ...] = (3, 4)
    """Command entries frozen at their value of the switch step while grasping (height, pitch)."""


class PhaseSwitch:
    """Batched, latching tracking -> grasping switch.

    Args:
        num_envs: batch size.
        rm: reachability of TCP poses in the body frame.
        config: thresholds.
        device: where the per-env state lives.
    """

    def __init__(self, num_envs: int, rm: ReachabilityModel, config: SwitchConfig = SwitchConfig(),
                 device: str | torch.device = "cpu"):
        if not 0.0 <= config.reachability_threshold <= 1.0:
            raise ValueError(f"reachability_threshold must be in [0, 1], got {config.reachability_threshold}")
        if config.confirm_steps < 1:
            raise ValueError(f"confirm_steps must be >= 1, got {config.confirm_steps}")
        self.rm = rm
        self.config = config
        self.phase = torch.full((num_envs,), int(Phase.TRACKING), dtype=torch.long, device=device)
        self.count = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.last_reachability = torch.zeros(num_envs, device=device)
        self.held_command: torch.Tensor | None = None
        """Command of the switch step per env (its posture entries are held). Shape: (N, 5)."""
        self._gated = torch.zeros(num_envs, dtype=torch.bool, device=device)

    @property
    def grasping(self) -> torch.Tensor:
        """Envs in the grasping phase. Shape: (N,) bool."""
        return self.phase == int(Phase.GRASPING)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Back to tracking for the envs in ``mask`` (all if None). Shape: (N,) bool."""
        mask = torch.ones_like(self.grasping) if mask is None else mask.to(self.phase.device)
        self.phase[mask] = int(Phase.TRACKING)
        self.count[mask] = 0
        self.last_reachability[mask] = 0.0
        self._gated[mask] = False

    def update(self, grasp_pose_body: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """One planning step: score the selected grasp and latch envs that pass.

        Args:
            grasp_pose_body: the selected grasp (TCP) pose in the body frame. Shape: (N, 4, 4).
            valid: envs that have a grasp this step (False: none detected; counts as 0). Shape: (N,) bool.

        Returns:
            Envs that switched at this step. Shape: (N,) bool.
        """
        r = self.rm.reachability(grasp_pose_body).to(self.last_reachability)
        if valid is not None:
            r = torch.where(valid.to(r.device), r, torch.zeros_like(r))
        self.last_reachability = r
        tracking = ~self.grasping
        above = r >= self.config.reachability_threshold
        self.count = torch.where(tracking & above, self.count + 1, torch.where(tracking, 0, self.count))
        switched = tracking & (self.count >= self.config.confirm_steps)
        self.phase[switched] = int(Phase.GRASPING)
        return switched

    def gate_command(self, command: torch.Tensor, posture: torch.Tensor | None = None) -> torch.Tensor:
        """The high-level command with grasping envs held still. Shape: (N, 5) -> (N, 5).

        Envs that are tracking pass through; for grasping envs the velocity entries are zero and
        the posture entries are held at their values of the first command gated after the switch,
        or at ``posture`` of that step when given.

        Args:
            command: the planner's command. Shape: (N, 5).
            posture: the measured body posture (the ``posture_dims`` entries: height, pitch) to hold
                for envs switching now; None: the command's own entries. The body follows a command
                with a lag, so at the switch it has not reached the commanded posture yet: holding the
                command's posture moves it on after the switch (a body at 0.39 m commanded to 0.30 m
                sank 7 cm under an arm that had planned from 0.39 m). Shape: (N, len(posture_dims)).
        """
        if self.held_command is None:
            self.held_command = command.detach().clone()
        newly = self.grasping & ~self._gated
        self.held_command[newly] = command[newly].detach()
        if posture is not None:
            for i, d in enumerate(self.config.posture_dims):
                self.held_command[newly, d] = posture[newly, i].to(self.held_command)
        self._gated = self.grasping.clone()
        out = command.clone()
        g = self.grasping
        for d in self.config.velocity_dims:
            out[g, d] = 0.0
        for d in self.config.posture_dims:
            out[g, d] = self.held_command[g, d]
        return out
