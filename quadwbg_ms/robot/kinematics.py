"""Pinocchio models of the processed B1 + Z1 description.

Two models of the same URDF that the ManiSkill agent loads:

* :class:`WholeBodyKinematics`: free-flyer trunk + 12 leg + 6 arm + 2 finger joints, for link
  poses in the world (leg FK, foot Jacobians) and for checks against SAPIEN.
* :class:`ArmKinematics`: the arm alone with the trunk as a fixed root (legs and fingers
  locked), for TCP/camera poses in the body frame, Jacobians and damped least-squares IK.

Joint vectors are always in the order of :mod:`quadwbg_ms.robot.spec` (legs FR, FL, RR, RL;
then joint1..6; then the two fingers), not in pinocchio's internal order.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pinocchio as pin

from quadwbg_ms.paths import robot_urdf_path
from quadwbg_ms.robot import spec

ALL_JOINT_NAMES = spec.LEG_JOINT_NAMES + spec.ARM_JOINT_NAMES + spec.GRIPPER_JOINT_NAMES


def _q_indices(model: pin.Model, names) -> np.ndarray:
    return np.array([model.joints[model.getJointId(n)].idx_q for n in names])


def _v_indices(model: pin.Model, names) -> np.ndarray:
    return np.array([model.joints[model.getJointId(n)].idx_v for n in names])


def se3_to_matrix(pose: pin.SE3) -> np.ndarray:
    return np.asarray(pose.homogeneous).copy()


class WholeBodyKinematics:
    """Free-flyer model of the whole robot.

    Args:
        urdf_path: processed URDF; default: the legged description in ``assets/``.
    """

    def __init__(self, urdf_path=None):
        self.model = pin.buildModelFromUrdf(str(urdf_path or robot_urdf_path("legged")),
                                            pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        self._q_idx = _q_indices(self.model, ALL_JOINT_NAMES)

    def configuration(self, base_pose: np.ndarray, joint_pos: np.ndarray) -> np.ndarray:
        """Pinocchio configuration from a base pose (4x4) and joints in spec order (20,)."""
        q = pin.neutral(self.model)
        q[:3] = base_pose[:3, 3]
        q[3:7] = pin.Quaternion(base_pose[:3, :3]).coeffs()  # x, y, z, w
        q[self._q_idx] = joint_pos
        return q

    def link_poses(self, base_pose: np.ndarray, joint_pos: np.ndarray, links) -> dict[str, np.ndarray]:
        """World poses (4x4) of the named links (frames) of the description."""
        pin.framesForwardKinematics(self.model, self.data, self.configuration(base_pose, joint_pos))
        return {n: se3_to_matrix(self.data.oMf[self.model.getFrameId(n)]) for n in links}


@dataclass
class IKResult:
    """Result of :meth:`ArmKinematics.solve_ik`."""

    qpos: np.ndarray
    """Arm joints (6,)."""
    success: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int


class ArmKinematics:
    """The Z1 arm with the trunk fixed at the identity: poses are in the body (trunk) frame.

    Args:
        urdf_path: processed URDF; default: the legged description in ``assets/``.
        ee_frame: end-effector frame, ``tcp`` by default (``camera_link`` for the wrist camera).
    """

    def __init__(self, urdf_path=None, ee_frame: str = spec.TCP_LINK):
        full = pin.buildModelFromUrdf(str(urdf_path or robot_urdf_path("legged")))
        lock = [full.getJointId(n) for n in spec.LEG_JOINT_NAMES + spec.GRIPPER_JOINT_NAMES]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        self.ee_frame = ee_frame
        self.ee_id = self.model.getFrameId(ee_frame)
        self._q_idx = _q_indices(self.model, spec.ARM_JOINT_NAMES)
        self._v_idx = _v_indices(self.model, spec.ARM_JOINT_NAMES)

    @cached_property
    def lower(self) -> np.ndarray:
        return self.model.lowerPositionLimit[self._q_idx].copy()

    @cached_property
    def upper(self) -> np.ndarray:
        return self.model.upperPositionLimit[self._q_idx].copy()

    def _q(self, arm_q: np.ndarray) -> np.ndarray:
        q = pin.neutral(self.model)
        q[self._q_idx] = arm_q
        return q

    def fk(self, arm_q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """Pose (4x4) of ``frame`` (default: the end effector) in the body frame."""
        pin.framesForwardKinematics(self.model, self.data, self._q(np.asarray(arm_q, float)))
        fid = self.ee_id if frame is None else self.model.getFrameId(frame)
        return se3_to_matrix(self.data.oMf[fid])

    def fk_batch(self, arm_q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """Poses of a batch. Shape: (N, 6) -> (N, 4, 4)."""
        return np.stack([self.fk(q, frame) for q in np.atleast_2d(arm_q)])

    def jacobian(self, arm_q: np.ndarray) -> np.ndarray:
        """End-effector Jacobian (6x6, rows: linear then angular) in the body frame axes
        at the end-effector origin (pinocchio's LOCAL_WORLD_ALIGNED)."""
        q = self._q(np.asarray(arm_q, float))
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        jac = pin.getFrameJacobian(self.model, self.data, self.ee_id, pin.LOCAL_WORLD_ALIGNED)
        return jac[:, self._v_idx]

    def solve_ik(self, target: np.ndarray, q_init: np.ndarray | None = None, max_iters: int = 100,
                 damping: float = 1e-3, pos_tol_m: float = 1e-3, rot_tol_rad: float = 1e-2,
                 rotation_weight: float = 1.0) -> IKResult:
        """Damped least-squares IK to a body-frame target pose (4x4), clamped to joint limits."""
        target_se3 = pin.SE3(target[:3, :3], target[:3, 3])
        q = np.clip(spec.ARM_READY_QPOS if q_init is None else np.asarray(q_init, float),
                    self.lower, self.upper)
        weights = np.array([1, 1, 1, rotation_weight, rotation_weight, rotation_weight], float)
        for it in range(max_iters):
            pin.framesForwardKinematics(self.model, self.data, self._q(q))
            current = self.data.oMf[self.ee_id]
            err_pos = target_se3.translation - current.translation
            err_rot = pin.log3(target_se3.rotation @ current.rotation.T)
            pos_err, rot_err = float(np.linalg.norm(err_pos)), float(np.linalg.norm(err_rot))
            if pos_err < pos_tol_m and rot_err < rot_tol_rad:
                return IKResult(q, True, pos_err, rot_err, it)
            err = np.concatenate([err_pos, err_rot]) * weights
            jac = self.jacobian(q) * weights[:, None]
            dq = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err)
            q = np.clip(q + dq, self.lower, self.upper)
        return IKResult(q, False, pos_err, rot_err, max_iters)
