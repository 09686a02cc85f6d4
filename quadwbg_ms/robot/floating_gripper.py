"""A free-floating copy of the robot's gripper, for grasp evaluation without the robot.

The gripper base hangs from a fixed root by virtual x, y, z, rz, ry, rx joints
(``R = Rz(a) Ry(b) Rx(c)``), so a TCP pose maps to joint targets in closed form
(:func:`tcp_pose_to_qpos`). Gravity is off on the gripper (it is "held").
"""

from __future__ import annotations

import torch
from mani_skill.agents.base_agent import BaseAgent
from mani_skill.agents.controllers import PDJointPosControllerConfig, PDJointPosMimicControllerConfig
from mani_skill.agents.registration import register_agent

from quadwbg_ms.paths import robot_dir
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.gripper import ParallelGripperMixin

VIRTUAL_JOINTS = tuple(f"root_{d}_joint" for d in ("x", "y", "z", "rz", "ry", "rx"))
PARKED_QPOS = (0.0, 0.0, 2.0, 0.0, 0.0, 0.0)


def tcp_pose_to_qpos(tcp_pose: torch.Tensor) -> torch.Tensor:
    """Virtual joint positions that put the TCP at a pose.

    Args:
        tcp_pose: homogeneous TCP poses in the env frame. Shape: (N, 4, 4)

    Returns:
        ``[x, y, z, a, b, c]`` of the gripper base with ``R = Rz(a) Ry(b) Rx(c)``. Shape: (N, 6)
    """
    rot = tcp_pose[:, :3, :3]
    base = tcp_pose[:, :3, 3] - rot[:, :, 0] * spec.GRIPPER.tcp_x_m
    # cos b from the first column's horizontal part, not from asin(-r20): near a vertical approach
    # asin is ill-conditioned (a rotation orthonormal to 1e-7, as float32 frames give, put cos b at
    # ~5e-4, off the lock branch, and the yaw came from rounding noise)
    cos_b = torch.hypot(rot[:, 0, 0], rot[:, 1, 0])
    b = torch.atan2(-rot[:, 2, 0], cos_b)
    # approach (x) vertical: gimbal lock, only a -/+ c is defined (from the closing axis y); take c = 0
    lock = cos_b < 1e-4
    a = torch.where(lock, torch.atan2(-rot[:, 0, 1], rot[:, 1, 1]), torch.atan2(rot[:, 1, 0], rot[:, 0, 0]))
    c = torch.where(lock, torch.zeros_like(b), torch.atan2(rot[:, 2, 1], rot[:, 2, 2]))
    return torch.cat([base, torch.stack([a, b, c], dim=1)], dim=1)


@register_agent()
class FloatingGripper(ParallelGripperMixin, BaseAgent):
    """The 2F-85-sized parallel gripper on virtual joints. Action: 6 virtual joint targets, then
    the finger half-opening (m)."""

    uid = "quadwbg_floating_gripper"
    fix_root_link = True
    urdf_config = dict(
        _materials=dict(pad=dict(static_friction=2.0, dynamic_friction=2.0, restitution=0.0)),
        link=dict(left_finger=dict(material="pad", patch_radius=0.01, min_patch_radius=0.01),
                  right_finger=dict(material="pad", patch_radius=0.01, min_patch_radius=0.01)),
    )

    @property
    def urdf_path(self) -> str:
        path = robot_dir() / "floating_gripper.urdf"
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing: run `make setup` (or `quadwbg build-assets`)")
        return str(path)

    @property
    def _controller_configs(self):
        pose = PDJointPosControllerConfig(
            list(VIRTUAL_JOINTS), None, None, stiffness=[4000.0] * 3 + [400.0] * 3, damping=[200.0] * 3 + [40.0] * 3,
            force_limit=[500.0] * 3 + [100.0] * 3, normalize_action=False)
        fingers = PDJointPosMimicControllerConfig(
            list(spec.GRIPPER_JOINT_NAMES), 0.0, spec.GRIPPER.max_opening_m / 2, spec.GRIPPER.finger_kp_n_per_m,
            spec.GRIPPER.finger_kd_n_s_per_m,
            spec.GRIPPER.finger_force_n, normalize_action=False,
            mimic={spec.GRIPPER_JOINT_NAMES[1]: {"joint": spec.GRIPPER_JOINT_NAMES[0]}})
        return dict(pd_joint_pos=dict(pose=pose, gripper=fingers))
