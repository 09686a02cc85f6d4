"""Closed-form, batched inverse and forward kinematics of the B1's three-joint legs.

Geometry of the processed description (``assets/robots/b1_z1/b1_z1.urdf``), in the trunk
frame (x forward, y left, z up), legs in :data:`quadwbg_ms.robot.spec.LEG_NAMES` order:

* hip abduction joint (axis x) at ``(+-0.3455, -+0.072, 0)``;
* thigh joint (axis y) offset ``-+0.12675`` m along y from the hip joint (right legs negative);
* thigh and calf links 0.35 m each along -z; the foot sphere centre at the calf's end.

For a foot-centre position ``p = (x, y, z)`` relative to the hip joint:

    q_hip   = atan2(z, y) - atan2(z', l_y)          with  z' = -sqrt(y^2 + z^2 - l_y^2)
    d^2     = x^2 + z'^2
    q_calf  = -arccos((d^2 - 2 L^2) / (2 L^2))      (knee bent backwards, as the B1's)
    q_thigh = atan2(-x, -z') - q_calf / 2

The same chain as :func:`quadwbg_ms.robot.legs.leg_qpos` (which keeps the hip at 0 and the foot
below the hip); ``tests/control`` checks this IK against the pinocchio model of the URDF.
"""

from __future__ import annotations

import torch

from quadwbg_ms.robot import spec

HIP_JOINT_XY_M = ((0.3455, -0.072), (0.3455, 0.072), (-0.3455, -0.072), (-0.3455, 0.072))
"""Hip abduction joint positions in the trunk frame (x, y), FR, FL, RR, RL."""
THIGH_OFFSET_Y_M = (-spec.HIP_OFFSET_Y_M, spec.HIP_OFFSET_Y_M, -spec.HIP_OFFSET_Y_M, spec.HIP_OFFSET_Y_M)
"""Signed y offset of the thigh joint from the hip joint, per leg."""
JOINT_LOWER = torch.tensor([-0.75, -1.0, -2.6] * 4)
JOINT_UPPER = torch.tensor([0.75, 3.5, -0.6] * 4)
"""Leg joint limits of the URDF (hip, thigh, calf) x 4, rad."""


def hip_positions(device=None) -> torch.Tensor:
    """Hip joint positions in the trunk frame. Shape: (4, 3)"""
    xy = torch.tensor(HIP_JOINT_XY_M, device=device)
    return torch.cat([xy, torch.zeros(4, 1, device=device)], dim=1)


def nominal_foot_positions(device=None) -> torch.Tensor:
    """Foot positions straight below the thigh joints (hip abduction 0), trunk frame, z = 0.

    Shape: (4, 3)
    """
    p = hip_positions(device)
    p[:, 1] += torch.tensor(THIGH_OFFSET_Y_M, device=device)
    return p


def leg_ik(foot_in_body: torch.Tensor) -> torch.Tensor:
    """Joint angles that put each foot centre at a point of the trunk frame.

    Unreachable points are pulled onto the workspace boundary (the leg stretches towards them).

    Args:
        foot_in_body: foot-centre positions in the trunk frame. Shape: (N, 4, 3)

    Returns:
        Joint positions in spec.LEG_JOINT_NAMES order, clipped to the URDF limits. Shape: (N, 12)
    """
    device = foot_in_body.device
    p = foot_in_body - hip_positions(device)[None]
    l_y = torch.tensor(THIGH_OFFSET_Y_M, device=device)[None]
    length = spec.THIGH_LENGTH_M
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    r2 = (y * y + z * z).clamp(min=l_y * l_y + 1e-4)
    z_leg = -torch.sqrt(r2 - l_y * l_y)
    q_hip = torch.atan2(z, y) - torch.atan2(z_leg, l_y)
    q_hip = torch.atan2(torch.sin(q_hip), torch.cos(q_hip))
    d2 = (x * x + z_leg * z_leg).clamp(0.04, (2 * length - 1e-3) ** 2)
    q_calf = -torch.arccos(((d2 - 2 * length * length) / (2 * length * length)).clamp(-1.0, 1.0))
    q_thigh = torch.atan2(-x, -z_leg) - q_calf / 2
    q = torch.stack([q_hip, q_thigh, q_calf], dim=-1).reshape(-1, 12)
    return torch.maximum(torch.minimum(q, JOINT_UPPER.to(device)), JOINT_LOWER.to(device))


def leg_fk(leg_q: torch.Tensor) -> torch.Tensor:
    """Foot-centre positions in the trunk frame from leg joint angles (inverse of :func:`leg_ik`).

    Args:
        leg_q: joint positions in spec.LEG_JOINT_NAMES order. Shape: (N, 12)

    Returns:
        Foot positions. Shape: (N, 4, 3)
    """
    q = leg_q.reshape(-1, 4, 3)
    q_hip, q_thigh, q_calf = q[..., 0], q[..., 1], q[..., 2]
    length = spec.THIGH_LENGTH_M
    x = -length * torch.sin(q_thigh) - length * torch.sin(q_thigh + q_calf)
    z_leg = -length * torch.cos(q_thigh) - length * torch.cos(q_thigh + q_calf)
    l_y = torch.tensor(THIGH_OFFSET_Y_M, device=leg_q.device)[None]
    c, s = torch.cos(q_hip), torch.sin(q_hip)
    y = l_y * c - z_leg * s
    z = l_y * s + z_leg * c
    return torch.stack([x, y, z], dim=-1) + hip_positions(leg_q.device)[None]


def leg_jacobian(leg_q: torch.Tensor, eps: float = 1e-4) -> torch.Tensor:
    """Foot-position Jacobians by central differences of :func:`leg_fk` (legs are independent).

    Args:
        leg_q: joint positions. Shape: (N, 12)

    Returns:
        ``d p_foot / d q`` per leg, rows x, y, z, columns hip, thigh, calf. Shape: (N, 4, 3, 3)
    """
    columns = []
    for k in range(3):
        dq = torch.zeros(12, device=leg_q.device)
        dq[k::3] = eps
        columns.append((leg_fk(leg_q + dq) - leg_fk(leg_q - dq)) / (2 * eps))
    return torch.stack(columns, dim=-1)


__all__ = ["HIP_JOINT_XY_M", "THIGH_OFFSET_Y_M", "hip_positions", "leg_fk", "leg_ik", "leg_jacobian",
           "nominal_foot_positions"]
