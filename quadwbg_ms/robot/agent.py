"""ManiSkill agents of the Unitree B1 + Z1 + parallel gripper + wrist D415.

``b1_z1``        legged mode: floating trunk, 12 leg + 6 arm + 2 finger joints with contacts.
``b1_z1_base5d`` base_5d mode: the trunk hangs from virtual x, y, z, yaw, pitch joints; the
                 5D command (vx, vy, yaw rate, height, pitch) drives them, the legs are posed
                 for the commanded height and pitch (``quadwbg_ms.robot.legs``).
"""

from __future__ import annotations

from copy import deepcopy

import numpy as np
import sapien
import torch
from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers import (
    PDEEPoseControllerConfig,
    PDJointPosControllerConfig,
    PDJointPosMimicControllerConfig,
)
from mani_skill.agents.registration import register_agent

from quadwbg_ms.paths import robot_urdf_path
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.gripper import ParallelGripperMixin
from quadwbg_ms.robot.legs import leg_qpos_np

LEG_KP, LEG_KD, LEG_FORCE = 600.0, 12.0, 140.0
"""Leg PD gains. DESIGN.md measured Kp 400 / Kd 10 holding ~0.54 m; with the Z1 reaching forward
Kp 400 sagged to 0.51 m here, so Kp 600 (sag ~2 cm)."""
ARM_KP, ARM_KD, ARM_FORCE = 1000.0, 60.0, 60.0
"""Arm PD gains: stiff enough that gravity sag stays ~1 cm at full reach (no feed-forward)."""
GRIPPER_KP, GRIPPER_KD, GRIPPER_FORCE = (spec.GRIPPER.finger_kp_n_per_m, spec.GRIPPER.finger_kd_n_s_per_m,
                                         spec.GRIPPER.finger_force_n)

_FOOT_CFG = dict(material="foot", patch_radius=0.03, min_patch_radius=0.03)
_PAD_CFG = dict(material="pad", patch_radius=0.01, min_patch_radius=0.01)


def _keyframe_qpos(joint_names, leg_q: np.ndarray, arm_q: np.ndarray, finger_m: float) -> np.ndarray:
    """Joint vector in the articulation's order from named parts."""
    by_name = dict(zip(spec.LEG_JOINT_NAMES, leg_q)) | dict(zip(spec.ARM_JOINT_NAMES, arm_q))
    by_name |= {n: finger_m for n in spec.GRIPPER_JOINT_NAMES}
    return np.array([by_name[n] for n in joint_names])


# Active joint order of the SAPIEN articulation (breadth-first over the URDF tree).
LEGGED_JOINT_ORDER = (
    "FR_hip_joint", "FL_hip_joint", "RR_hip_joint", "RL_hip_joint", "FR_thigh_joint", "FL_thigh_joint",
    "RR_thigh_joint", "RL_thigh_joint", "joint1", "FR_calf_joint", "FL_calf_joint", "RR_calf_joint",
    "RL_calf_joint", "joint2", "joint3", "joint4", "joint5", "joint6", "left_finger_joint",
    "right_finger_joint",
)


@register_agent()
class B1Z1(ParallelGripperMixin, BaseAgent):
    """Unitree B1 quadruped with a Z1 arm, a 2F-85-sized gripper and a wrist D415 (legged mode)."""

    uid = "b1_z1"
    fix_root_link = False
    disable_self_collisions = True
    urdf_config = dict(
        _materials=dict(
            foot=dict(static_friction=1.5, dynamic_friction=1.5, restitution=0.0),
            pad=dict(static_friction=2.0, dynamic_friction=2.0, restitution=0.0),
        ),
        link={**{n: _FOOT_CFG for n in spec.FOOT_LINK_NAMES}, "left_finger": _PAD_CFG, "right_finger": _PAD_CFG},
    )
    joint_order = LEGGED_JOINT_ORDER
    keyframes = dict(
        stand=Keyframe(
            pose=sapien.Pose(p=[0, 0, spec.NOMINAL_BASE_HEIGHT_M]),
            qpos=_keyframe_qpos(LEGGED_JOINT_ORDER, leg_qpos_np(spec.NOMINAL_BASE_HEIGHT_M), spec.ARM_STOW_QPOS,
                                spec.GRIPPER.max_opening_m / 2),
        ),
        stand_ready=Keyframe(
            pose=sapien.Pose(p=[0, 0, spec.NOMINAL_BASE_HEIGHT_M]),
            qpos=_keyframe_qpos(LEGGED_JOINT_ORDER, leg_qpos_np(spec.NOMINAL_BASE_HEIGHT_M), spec.ARM_READY_QPOS,
                                spec.GRIPPER.max_opening_m / 2),
        ),
        crouch=Keyframe(
            pose=sapien.Pose(p=[0, 0, spec.CROUCH_BASE_HEIGHT_M]),
            qpos=_keyframe_qpos(LEGGED_JOINT_ORDER, leg_qpos_np(spec.CROUCH_BASE_HEIGHT_M), spec.ARM_STOW_QPOS,
                                spec.GRIPPER.max_opening_m / 2),
        ),
    )

    @property
    def urdf_path(self) -> str:  # resolved lazily so a missing build gives a clear error
        return str(robot_urdf_path("legged"))

    def _arm_controllers(self) -> dict:
        arm_pd_joint_pos = PDJointPosControllerConfig(
            list(spec.ARM_JOINT_NAMES), None, None, ARM_KP, ARM_KD, ARM_FORCE, normalize_action=False)
        arm_pd_ee_delta_pose = PDEEPoseControllerConfig(
            joint_names=list(spec.ARM_JOINT_NAMES), pos_lower=-0.05, pos_upper=0.05, rot_lower=-0.2,
            rot_upper=0.2, stiffness=ARM_KP, damping=ARM_KD, force_limit=ARM_FORCE, ee_link=spec.TCP_LINK,
            urdf_path=str(robot_urdf_path("arm")), root_link_name=spec.BODY_LINK, use_target=True)
        gripper = PDJointPosMimicControllerConfig(
            list(spec.GRIPPER_JOINT_NAMES), 0.0, spec.GRIPPER.max_opening_m / 2, GRIPPER_KP, GRIPPER_KD,
            GRIPPER_FORCE, normalize_action=False,
            mimic={spec.GRIPPER_JOINT_NAMES[1]: {"joint": spec.GRIPPER_JOINT_NAMES[0]}})
        return dict(arm_pd_joint_pos=arm_pd_joint_pos, arm_pd_ee_delta_pose=arm_pd_ee_delta_pose,
                    gripper=gripper)

    @property
    def _controller_configs(self):
        legs_pos = PDJointPosControllerConfig(
            list(spec.LEG_JOINT_NAMES), None, None, LEG_KP, LEG_KD, LEG_FORCE, normalize_action=False)
        legs_delta = PDJointPosControllerConfig(
            list(spec.LEG_JOINT_NAMES), -0.2, 0.2, LEG_KP, LEG_KD, LEG_FORCE, use_delta=True,
            normalize_action=False)
        arm = self._arm_controllers()
        # balance_passive_force=False keeps gravity on: ManiSkill otherwise disables it on every link
        combos = dict(
            pd_joint_pos=dict(legs=legs_pos, arm=arm["arm_pd_joint_pos"], gripper=arm["gripper"],
                              balance_passive_force=False),
            pd_joint_delta_pos=dict(legs=legs_delta, arm=arm["arm_pd_joint_pos"], gripper=arm["gripper"],
                                    balance_passive_force=False),
            pd_joint_pos_ee_delta_pose=dict(legs=legs_pos, arm=arm["arm_pd_ee_delta_pose"],
                                            gripper=arm["gripper"], balance_passive_force=False),
        )
        return deepcopy(combos)

    def keyframe_qpos(self, name: str) -> torch.Tensor:
        """Joint vector of a keyframe in the articulation's order. Shape: (num_joints,)"""
        return torch.as_tensor(self.keyframes[name].qpos, dtype=torch.float32)

    def joint_indices(self, names) -> torch.Tensor:
        """Indices of named joints in the articulation's joint vector."""
        order = [j.name for j in self.robot.get_active_joints()]
        return torch.tensor([order.index(n) for n in names], device=self.device)

    def is_fallen(self, min_height_m: float = 0.25, max_tilt_rad: float = 1.0) -> torch.Tensor:
        """Trunk below ``min_height_m`` or tilted more than ``max_tilt_rad``. Shape: (num_envs,)"""
        pose = self.robot.pose
        q = pose.q  # wxyz
        # z axis of the trunk in the world: third column of the rotation matrix
        up_z = 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)
        return (pose.p[:, 2] < min_height_m) | (up_z < np.cos(max_tilt_rad))


BASE5D_JOINT_ORDER = spec.BASE5D_JOINT_NAMES + LEGGED_JOINT_ORDER


@register_agent()
class B1Z1Base5D(B1Z1):
    """The same robot in the ``base_5d`` mode: virtual joints carry the trunk.

    Controllers: ``base_5d`` takes ``[vx, vy, yaw_rate, height, pitch]`` (body-frame velocities,
    m/s and rad/s; absolute height in m and pitch in rad) for the base, plus the arm and gripper.
    Its lag and noise model lives in :mod:`quadwbg_ms.control.base5d`.
    """

    uid = "b1_z1_base5d"
    fix_root_link = True
    joint_order = BASE5D_JOINT_ORDER
    keyframes = dict(
        stand=Keyframe(
            pose=sapien.Pose(),
            qpos=np.concatenate([
                [0.0, 0.0, spec.NOMINAL_BASE_HEIGHT_M, 0.0, 0.0],
                _keyframe_qpos(LEGGED_JOINT_ORDER, leg_qpos_np(spec.NOMINAL_BASE_HEIGHT_M), spec.ARM_STOW_QPOS,
                               spec.GRIPPER.max_opening_m / 2)]),
        ),
    )

    @property
    def urdf_path(self) -> str:
        return str(robot_urdf_path("base_5d"))

    @property
    def _controller_configs(self):
        from quadwbg_ms.control.base5d import Base5DControllerConfig

        arm = self._arm_controllers()
        base = Base5DControllerConfig(joint_names=list(spec.BASE5D_JOINT_NAMES) + list(spec.LEG_JOINT_NAMES))
        return deepcopy(dict(
            base_5d=dict(base=base, arm=arm["arm_pd_joint_pos"], gripper=arm["gripper"]),
            base_5d_ee_delta_pose=dict(base=base, arm=arm["arm_pd_ee_delta_pose"], gripper=arm["gripper"]),
        ))

    def is_fallen(self, min_height_m: float = 0.25, max_tilt_rad: float = 1.0) -> torch.Tensor:
        return torch.zeros(self.robot.pose.p.shape[0], dtype=torch.bool, device=self.device)
