"""The high-level planner's observation (paper §III-D), shared by the twin and the ManiSkill task.

    o_t = [rot_t (9), trans_t (3), g_t (3), q_t (18), a_{t-1} (5)]                  (38-D)

* ``rot_t``, ``trans_t``: the target grasp pose in the body (trunk) frame, ``T_base^-1 T_target``,
  rotation flattened row-major, translation in metres;
* ``g_t``: the unit gravity direction in the body frame, ``R_base^T [0, 0, -1]``;
* ``q_t``: 12 leg joints (``spec.LEG_JOINT_NAMES`` order) then the 6 arm joints (rad);
* ``a_{t-1}``: the previous action as the normalised 5D command in [-1, 1]
  (``quadwbg_ms.rl.twin.command_from_action`` maps it to m/s, rad/s, m, rad).
"""

from __future__ import annotations

import torch

from quadwbg_ms.reach.so3 import invert_pose

OBS_DIM = 38
"""9 + 3 + 3 + 18 + 5 (the paper lists these parts; they sum to 38, not 45)."""
OBS_SLICES = dict(rot=slice(0, 9), trans=slice(9, 12), gravity=slice(12, 15), joints=slice(15, 33),
                  last_action=slice(33, 38))
"""Where each part sits in the observation vector."""


def target_in_body(base_pose: torch.Tensor, target_pose: torch.Tensor) -> torch.Tensor:
    """Target grasp pose in the body frame, ``T_base^-1 T_target``. Shape: (E, 4, 4), (E, 4, 4) -> (E, 4, 4)."""
    return invert_pose(base_pose) @ target_pose.to(base_pose)


def planner_observation(base_pose: torch.Tensor, target_pose: torch.Tensor, joint_pos: torch.Tensor,
                        last_action: torch.Tensor) -> torch.Tensor:
    """The 38-D planner observation.

    Args:
        base_pose: trunk poses in the world. Shape: (E, 4, 4).
        target_pose: target grasp (TCP) poses in the world. Shape: (E, 4, 4).
        joint_pos: 12 leg + 6 arm joint positions. Shape: (E, 18).
        last_action: previous normalised action. Shape: (E, 5).

    Returns:
        Observations. Shape: (E, 38).
    """
    base_pose = base_pose.to(torch.float32)
    rel = target_in_body(base_pose, target_pose)
    gravity = -base_pose[:, 2, :3]  # R^T [0, 0, -1] = -(third row of R)
    return torch.cat([rel[:, :3, :3].reshape(-1, 9), rel[:, :3, 3], gravity, joint_pos.to(base_pose),
                      last_action.to(base_pose)], dim=1)


__all__ = ["OBS_DIM", "OBS_SLICES", "planner_observation", "target_in_body"]
