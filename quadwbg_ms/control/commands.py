"""Ranges and sampling of the 5D locomotion command: ``theta ~ f(h)``, ``(vx, vy, omega) ~ g(h, theta)``.

The constraint comes from the B1's leg workspace (:mod:`quadwbg_ms.control.leg_ik`). With the
feet below the hips, a trunk at height ``h`` and pitch ``theta`` puts the front / rear hips at
``h -/+ x_hip sin(theta)`` (``x_hip`` = 0.3455 m), so each leg's hip-to-foot-centre length is

    d_front, d_rear = h - r_foot -/+ x_hip sin(theta)

and must stay inside ``[LEG_LENGTH_MIN_M, LEG_LENGTH_MAX_M]`` = [0.22, 0.64] m: 0.64 m leaves
the knee bent (calf -0.85 rad; the calf limit -0.6 rad is reached at 0.669 m) and room to
push; 0.22 m is near the knee's limit (-2.6 rad at 0.19 m). Hence

    f(h):       |sin theta| <= min(d - d_min, d_max - d) / x_hip,   d = h - r_foot,   |theta| <= 0.4

The velocity budget shrinks with the smallest leg-length margin left at (h, theta) (swing lift
and stride both need it): ``scale = clip(margin / MARGIN_FULL_SPEED_M, MIN_SPEED_SCALE, 1)``,

    g(h, theta):  |vx| <= 0.8 s,  |vy| <= 0.5 s,  |omega| <= 1.0 s,
                  |vx| / 0.8 + |vy| / 0.5 + |omega| / 1.0 <= SPEED_BUDGET  (combined motion)

Anchors: VBC's B1 low level (vx in [-0.8, 0.8] m/s, yaw rate in [-1, 1] rad/s) and
walk-these-ways (height offsets [-0.25, 0.15] m, pitch [-0.4, 0.4] rad) bracket these ranges;
the B1's nominal 0.54 m with [0.30, 0.62] m is an offset range of [-0.24, +0.08] m.
"""

from __future__ import annotations

import torch

from quadwbg_ms.control.base5d import COMMAND_HIGH, COMMAND_LOW
from quadwbg_ms.control.leg_ik import HIP_JOINT_XY_M
from quadwbg_ms.robot import spec

LEG_LENGTH_MIN_M = 0.22
LEG_LENGTH_MAX_M = 0.64
MARGIN_FULL_SPEED_M = 0.10
"""Leg-length margin (m) from which the full velocity ranges are allowed."""
MIN_SPEED_SCALE = 0.3
SPEED_BUDGET = 1.5
"""Bound on the sum of the normalised velocity magnitudes (1 = one axis at its limit)."""
VELOCITY_LIMITS = torch.tensor(COMMAND_HIGH[:3].tolist())
"""|vx|, |vy|, |omega| limits at full scale (m/s, m/s, rad/s)."""


def leg_length_margin_m(height_m: torch.Tensor, pitch_rad: torch.Tensor) -> torch.Tensor:
    """Smallest distance of the front/rear leg lengths to the workspace bounds (m). Shape: (N,)"""
    x_hip = HIP_JOINT_XY_M[0][0]
    d = height_m - spec.FOOT_RADIUS_M
    d_front = d - x_hip * torch.sin(pitch_rad)
    d_rear = d + x_hip * torch.sin(pitch_rad)
    lengths = torch.stack([d_front, d_rear], dim=-1)
    return torch.minimum(lengths - LEG_LENGTH_MIN_M, LEG_LENGTH_MAX_M - lengths).min(dim=-1).values


def pitch_limit_rad(height_m: torch.Tensor) -> torch.Tensor:
    """f(h): the largest |pitch| the leg workspace allows at height h. Shape: (N,)"""
    x_hip = HIP_JOINT_XY_M[0][0]
    d = height_m - spec.FOOT_RADIUS_M
    margin = torch.minimum(d - LEG_LENGTH_MIN_M, LEG_LENGTH_MAX_M - d).clamp(min=0.0)
    return torch.arcsin((margin / x_hip).clamp(max=1.0)).clamp(max=float(COMMAND_HIGH[4]))


def velocity_scale(height_m: torch.Tensor, pitch_rad: torch.Tensor) -> torch.Tensor:
    """g(h, theta)'s scale of the velocity ranges in [MIN_SPEED_SCALE, 1]. Shape: (N,)"""
    return (leg_length_margin_m(height_m, pitch_rad) / MARGIN_FULL_SPEED_M).clamp(MIN_SPEED_SCALE, 1.0)


def sample_commands(num: int, generator: torch.Generator | None = None, device=None,
                    height_range_m: tuple[float, float] = spec.BODY_HEIGHT_RANGE_M,
                    speed_fraction: float = 1.0) -> torch.Tensor:
    """Sample 5D commands: h uniform, theta ~ U(+-f(h)), (vx, vy, omega) ~ g(h, theta).

    Velocities are drawn uniformly in the scaled box, then shrunk (all three by one factor) to
    satisfy the combined budget.

    Args:
        num: number of commands N.
        generator: torch RNG (on CPU) for reproducible draws.
        device: device of the result.
        height_range_m: range of h.
        speed_fraction: extra factor on the velocity ranges (1 = the full ranges).

    Returns:
        ``[vx, vy, yaw_rate, height, pitch]``. Shape: (N, 5)
    """
    u = torch.rand(num, 5, generator=generator)
    height = height_range_m[0] + (height_range_m[1] - height_range_m[0]) * u[:, 3]
    pitch = (2 * u[:, 4] - 1) * pitch_limit_rad(height)
    scale = velocity_scale(height, pitch) * speed_fraction
    vel = (2 * u[:, :3] - 1) * VELOCITY_LIMITS * scale[:, None]
    used = (vel.abs() / VELOCITY_LIMITS).sum(dim=1)
    vel = vel * (SPEED_BUDGET / used.clamp(min=SPEED_BUDGET))[:, None]
    return torch.cat([vel, height[:, None], pitch[:, None]], dim=1).to(device or "cpu")


def clip_command(command: torch.Tensor) -> torch.Tensor:
    """Project any 5D command into the feasible set (h box, f(h), g(h, theta)). Shape: (N, 5)"""
    low = torch.as_tensor(COMMAND_LOW, device=command.device)
    high = torch.as_tensor(COMMAND_HIGH, device=command.device)
    height = command[:, 3].clamp(float(low[3]), float(high[3]))
    limit = pitch_limit_rad(height)
    pitch = torch.maximum(torch.minimum(command[:, 4], limit), -limit)
    bound = VELOCITY_LIMITS.to(command.device) * velocity_scale(height, pitch)[:, None]
    vel = torch.maximum(torch.minimum(command[:, :3], bound), -bound)
    used = (vel.abs() / VELOCITY_LIMITS.to(command.device)).sum(dim=1)
    vel = vel * (SPEED_BUDGET / used.clamp(min=SPEED_BUDGET))[:, None]
    return torch.cat([vel, height[:, None], pitch[:, None]], dim=1)


__all__ = ["LEG_LENGTH_MAX_M", "LEG_LENGTH_MIN_M", "SPEED_BUDGET", "clip_command", "leg_length_margin_m",
           "pitch_limit_rad", "sample_commands", "velocity_scale"]
