"""What every agent carrying the parallel gripper shares: the grasp predicate and the TCP pose."""

from __future__ import annotations

import torch

from quadwbg_ms.robot import spec

FINGER_LINKS = ("left_finger", "right_finger")


class ParallelGripperMixin:
    """For ManiSkill agents whose articulation has the ``left_finger`` / ``right_finger`` / ``tcp`` links."""

    def is_grasping(self, obj, min_force_n: float = 0.5) -> torch.Tensor:
        """Both finger pads press on ``obj`` with at least ``min_force_n``. Shape: (num_envs,)"""
        forces = [torch.linalg.norm(self.scene.get_pairwise_contact_forces(self.robot.links_map[name], obj), dim=1)
                  for name in FINGER_LINKS]
        return (forces[0] >= min_force_n) & (forces[1] >= min_force_n)

    def tcp_pose(self):
        """World pose of the TCP (x = approach, y = closing), batched."""
        return self.robot.links_map[spec.TCP_LINK].pose
