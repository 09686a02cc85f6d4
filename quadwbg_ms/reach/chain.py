"""Batched forward kinematics and Jacobians of the Z1 arm in torch.

The chain is read from the pinocchio model of :class:`~quadwbg_ms.robot.kinematics.ArmKinematics`
(joint placements, joint axes, frame placements), so it follows the robot description the
ManiSkill agent loads; nothing is hard-coded here.

For joint ``i`` with placement ``M_i`` (parent joint frame to joint frame at q = 0) and unit
axis ``a_i``::

    T_i = T_parent(i) @ M_i @ [Rot(a_i, q_i), 0; 0, 1]
    T_frame = T_parentJoint(frame) @ M_frame

Poses are in the body (``trunk``) frame: x forward, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import torch

from quadwbg_ms.reach.so3 import axis_angle_matrix
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.kinematics import ArmKinematics

_AXES = {"RX": (1.0, 0.0, 0.0), "RY": (0.0, 1.0, 0.0), "RZ": (0.0, 0.0, 1.0)}


@dataclass
class ArmChain:
    """Serial revolute chain of the arm, batched in torch.

    Attributes:
        placements: joint placements ``M_i``. Shape: (J, 4, 4).
        axes: unit joint axes in the joint frames. Shape: (J, 3).
        lower: lower joint limits (rad). Shape: (J,).
        upper: upper joint limits (rad). Shape: (J,).
        frame_parent: for each named frame, the index of its parent joint in ``0..J-1``.
        frame_placements: frame placements in their parent joint's frame, 4x4 each.
    """

    placements: torch.Tensor
    axes: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor
    frame_parent: dict[str, int]
    frame_placements: dict[str, torch.Tensor]

    @classmethod
    def from_kinematics(cls, kin: ArmKinematics | None = None, dtype: torch.dtype = torch.float64,
                        device: str | torch.device = "cpu") -> ArmChain:
        """Reads the chain from the pinocchio arm model (must be a serial chain of 1-DoF revolutes
        in the order of ``spec.ARM_JOINT_NAMES``)."""
        kin = kin or ArmKinematics()
        model = kin.model
        joint_ids = [model.getJointId(n) for n in spec.ARM_JOINT_NAMES]
        placements, axes = [], []
        for k, jid in enumerate(joint_ids):
            joint = model.joints[jid]
            parent = model.parents[jid]
            expected_parent = 0 if k == 0 else joint_ids[k - 1]
            if parent != expected_parent:
                raise ValueError(f"{model.names[jid]} is not a serial child of the previous arm joint")
            short = joint.shortname()
            if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
                axis = _AXES[short[-2:]]
            elif short == "JointModelRevoluteUnaligned":
                axis = tuple(np.asarray(joint.extract().axis, float))
            else:
                raise ValueError(f"unsupported joint type {short} for {model.names[jid]}")
            placements.append(np.asarray(model.jointPlacements[jid].homogeneous))
            axes.append(axis)
        frame_parent, frame_placements = {}, {}
        for frame in model.frames:
            if frame.parentJoint in joint_ids:
                frame_parent[frame.name] = joint_ids.index(frame.parentJoint)
                frame_placements[frame.name] = torch.as_tensor(
                    np.asarray(frame.placement.homogeneous), dtype=dtype, device=device)
            elif frame.parentJoint == 0:
                frame_parent[frame.name] = -1  # fixed to the body
                frame_placements[frame.name] = torch.as_tensor(
                    np.asarray(frame.placement.homogeneous), dtype=dtype, device=device)
        t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=dtype, device=device)  # noqa: E731
        return cls(t(np.stack(placements)), t(axes), t(kin.lower), t(kin.upper), frame_parent,
                   frame_placements)

    @property
    def num_joints(self) -> int:
        return self.placements.shape[0]

    def to(self, dtype: torch.dtype | None = None, device: str | torch.device | None = None) -> ArmChain:
        """A copy with tensors converted."""
        cv = lambda x: x.to(dtype=dtype or x.dtype, device=device or x.device)  # noqa: E731
        return ArmChain(cv(self.placements), cv(self.axes), cv(self.lower), cv(self.upper),
                        dict(self.frame_parent), {k: cv(v) for k, v in self.frame_placements.items()})

    def joint_poses(self, q: torch.Tensor) -> torch.Tensor:
        """Poses of all joint frames after their rotation. Shape: (N, J) -> (N, J, 4, 4).

        A rotation about a principal axis only mixes two columns of the accumulated rotation,
        ``[c_a, c_b] <- [c c_a + s c_b, -s c_a + c c_b]``, which is done column-wise instead of
        with 4x4 products (about 10x faster on the CPU).
        """
        n = q.shape[0]
        out = torch.zeros(n, self.num_joints, 4, 4, dtype=q.dtype, device=q.device)
        out[:, :, 3, 3] = 1.0
        rot = torch.eye(3, dtype=q.dtype, device=q.device).expand(n, 3, 3)
        pos = torch.zeros(n, 3, dtype=q.dtype, device=q.device)
        cos, sin = torch.cos(q), torch.sin(q)
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        for i in range(self.num_joints):  # loop over the 6 joints, not over samples
            m_rot, m_pos = self.placements[i, :3, :3], self.placements[i, :3, 3]
            pos = pos + rot @ m_pos
            rot = rot if torch.equal(m_rot, eye) else rot @ m_rot
            principal = self._principal[i]
            if principal >= 0:
                a, b = (principal + 1) % 3, (principal + 2) % 3
                c, s = cos[:, i, None], sin[:, i, None]
                ca, cb = rot[:, :, a], rot[:, :, b]
                cols = [None, None, None]
                cols[principal] = rot[:, :, principal]
                cols[a] = c * ca + s * cb
                cols[b] = c * cb - s * ca
                rot = torch.stack(cols, dim=-1)
            else:
                rot = rot @ axis_angle_matrix(self.axes[i], q[:, i])
            out[:, i, :3, :3] = rot
            out[:, i, :3, 3] = pos
        return out

    def fk_lean(self, q: torch.Tensor, frame: str = spec.TCP_LINK) -> torch.Tensor:
        """Like :meth:`fk` but keeps only the running pose (no per-joint outputs), as three
        column tensors; ~2x faster for large batches. Shape: (N, J) -> (N, 4, 4)."""
        n = q.shape[0]
        cols = [torch.zeros(n, 3, dtype=q.dtype, device=q.device) for _ in range(3)]
        for k in range(3):
            cols[k][:, k] = 1.0
        pos = torch.zeros(n, 3, dtype=q.dtype, device=q.device)
        cos, sin = torch.cos(q), torch.sin(q)

        def apply(placement: torch.Tensor, pos: torch.Tensor, cols: list) -> tuple:
            m_rot, m_pos = placement[:3, :3].tolist(), placement[:3, 3].tolist()
            pos = pos + sum(cols[k] * m_pos[k] for k in range(3) if m_pos[k] != 0.0)
            if m_rot != [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]:
                cols = [sum(cols[k] * m_rot[k][j] for k in range(3) if m_rot[k][j] != 0.0) for j in range(3)]
            return pos, cols

        parent = self.frame_parent[frame]
        for i in range(parent + 1):  # loop over the joints up to the frame's parent
            pos, cols = apply(self.placements[i], pos, cols)
            principal = self._principal[i]
            if principal < 0:
                raise ValueError("fk_lean supports joints about principal axes only; use fk")
            a, b = (principal + 1) % 3, (principal + 2) % 3
            c, s = cos[:, i, None], sin[:, i, None]
            cols[a], cols[b] = c * cols[a] + s * cols[b], c * cols[b] - s * cols[a]
        pos, cols = apply(self.frame_placements[frame], pos, cols)
        out = torch.zeros(n, 4, 4, dtype=q.dtype, device=q.device)
        out[:, :3, :3] = torch.stack(cols, dim=-1)
        out[:, :3, 3] = pos
        out[:, 3, 3] = 1.0
        return out

    @property
    def _principal(self) -> list[int]:
        """Index of the principal axis of each joint (0, 1, 2), or -1 for a general axis."""
        res = []
        for axis in self.axes.tolist():
            nz = [k for k, v in enumerate(axis) if abs(v) > 1e-12]
            res.append(nz[0] if len(nz) == 1 and axis[nz[0]] > 0 else -1)
        return res

    def frame_pose(self, joint_poses: torch.Tensor, frame: str) -> torch.Tensor:
        """Pose of a named frame from :meth:`joint_poses`. Shape: (N, J, 4, 4) -> (N, 4, 4)."""
        parent = self.frame_parent[frame]
        if parent < 0:
            return self.frame_placements[frame].expand(joint_poses.shape[0], 4, 4)
        return joint_poses[:, parent] @ self.frame_placements[frame]

    def fk(self, q: torch.Tensor, frame: str = spec.TCP_LINK) -> torch.Tensor:
        """Pose of ``frame`` in the body frame. Shape: (N, J) -> (N, 4, 4)."""
        return self.frame_pose(self.joint_poses(q), frame)

    def jacobian(self, joint_poses: torch.Tensor, frame_pose: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian at the frame origin, body-frame axes (pinocchio LOCAL_WORLD_ALIGNED).

        Column ``i`` is ``[w_i x (p - o_i); w_i]`` with ``w_i = R_i a_i`` the joint axis and
        ``o_i`` the joint origin in the body frame.

        Shape: (N, J, 4, 4), (N, 4, 4) -> (N, 6, J).
        """
        w = (joint_poses[..., :3, :3] @ self.axes[None, :, :, None]).squeeze(-1)  # (N, J, 3)
        o = joint_poses[..., :3, 3]
        lin = torch.linalg.cross(w, frame_pose[:, None, :3, 3] - o, dim=-1)
        return torch.cat([lin, w], dim=-1).transpose(1, 2)

    def sample_uniform(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Joint configurations drawn uniformly within the limits. Shape: () -> (n, J)."""
        u = torch.rand(n, self.num_joints, generator=generator, dtype=self.lower.dtype)
        return (self.lower + u.to(self.lower.device) * (self.upper - self.lower))


def se3_to_tensor(pose: pin.SE3, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """A pinocchio SE3 as a 4x4 tensor."""
    return torch.as_tensor(np.asarray(pose.homogeneous), dtype=dtype)
