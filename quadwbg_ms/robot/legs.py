"""Closed-form leg poses of the B1 for a commanded body height and pitch.

The B1 leg is a planar thigh-calf chain of two 0.35 m links in the sagittal plane (the hip
abduction joint is kept at 0). For a body at height ``h`` and pitch ``theta`` (positive =
nose down, about the body y axis), the foot is placed vertically below its hip:

    hip height       z_hip = h -/+ x_hip * sin(theta)      (front/rear hips)
    leg length       d     = z_hip - r_foot
    knee             q_calf  = -arccos((d^2 - 2 L^2) / (2 L^2))
    thigh            q_thigh = -theta - q_calf / 2

Used for the stand/crouch keyframes and by the ``base_5d`` mode, which poses the legs for
the commanded height and pitch.
"""

from __future__ import annotations

import numpy as np
import torch

from quadwbg_ms.robot import spec

HIP_X_M = 0.3455
LEG_SIGN_X = torch.tensor([1.0, 1.0, -1.0, -1.0])
"""+1 for the front legs (FR, FL), -1 for the rear legs (RR, RL), in spec.LEG_NAMES order."""


def leg_qpos(height_m: torch.Tensor, pitch_rad: torch.Tensor) -> torch.Tensor:
    """Leg joint positions (spec.LEG_JOINT_NAMES order) for a body height and pitch.

    Args:
        height_m: trunk height above the ground. Shape: (N,)
        pitch_rad: trunk pitch, positive nose down. Shape: (N,)

    Returns:
        Joint positions. Shape: (N, 12)
    """
    height_m = torch.as_tensor(height_m, dtype=torch.float32)
    pitch_rad = torch.as_tensor(pitch_rad, dtype=torch.float32, device=height_m.device)
    sign = LEG_SIGN_X.to(height_m.device)
    z_hip = height_m[:, None] - sign[None] * HIP_X_M * torch.sin(pitch_rad[:, None])
    length = spec.THIGH_LENGTH_M
    d = (z_hip - spec.FOOT_RADIUS_M).clamp(0.2, 2 * length - 1e-3)
    calf = -torch.arccos(((d * d - 2 * length * length) / (2 * length * length)).clamp(-1.0, 1.0))
    thigh = -pitch_rad[:, None] - calf / 2
    hip = torch.zeros_like(thigh)
    return torch.stack([hip, thigh, calf], dim=-1).reshape(-1, 12)


def leg_qpos_np(height_m: float, pitch_rad: float = 0.0) -> np.ndarray:
    """Single-pose numpy version of :func:`leg_qpos`. Shape: (12,)"""
    return leg_qpos(torch.tensor([height_m]), torch.tensor([pitch_rad]))[0].numpy().astype(np.float64)
