"""Reward terms of the 5D locomotion task, as pure functions of batched tensors.

The paper's list (§III-A): command tracking; penalties on vertical body velocity and on roll
and pitch rates; Raibert foot placement and foot clearance (walk-these-ways); action
smoothness; gait-conditioned contact terms and energy (Fu et al., "minimizing energy").
Each term returns one value per env, Shape: (N,); the task sums ``weight * term`` with the
weights of :class:`Loco5DRewardWeights` (negative weights for penalties).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch


@dataclass(frozen=True)
class Loco5DRewardWeights:
    """Weights of the locomotion reward terms (per env step; penalties negative)."""

    lin_vel_xy_tracking_exp: float = 1.0
    yaw_rate_tracking_exp: float = 0.5
    height_tracking_exp: float = 0.5
    pitch_tracking_exp: float = 0.5
    vertical_velocity_l2: float = -2.0
    roll_pitch_rate_l2: float = -0.05
    raibert_foot_placement_l2: float = -5.0
    swing_foot_clearance_l2: float = -30.0
    action_rate_l2: float = -0.01
    action_smoothness_l2: float = -0.01
    swing_contact_force_exp: float = -0.2
    stance_foot_velocity_exp: float = -0.2
    mechanical_power_abs: float = -2e-4
    fallen: float = -10.0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class Loco5DRewardScales:
    """Widths of the exponential kernels."""

    lin_vel_sigma_m2_s2: float = 0.25
    yaw_rate_sigma_rad2_s2: float = 0.25
    height_sigma_m2: float = 0.0025
    pitch_sigma_rad2: float = 0.01
    contact_force_sigma_n: float = 100.0
    foot_velocity_sigma_m_s: float = 0.5


def lin_vel_xy_tracking_exp(cmd_xy: torch.Tensor, vel_xy: torch.Tensor, sigma: float) -> torch.Tensor:
    """exp(-|v_cmd - v|^2 / sigma) of the heading-frame planar velocity. (N, 2), (N, 2) -> (N,)"""
    return torch.exp(-((cmd_xy - vel_xy) ** 2).sum(dim=1) / sigma)


def yaw_rate_tracking_exp(cmd_yaw_rate: torch.Tensor, yaw_rate: torch.Tensor, sigma: float) -> torch.Tensor:
    """exp(-(omega_cmd - omega)^2 / sigma). (N,), (N,) -> (N,)"""
    return torch.exp(-((cmd_yaw_rate - yaw_rate) ** 2) / sigma)


def height_tracking_exp(cmd_height_m: torch.Tensor, height_m: torch.Tensor, sigma: float) -> torch.Tensor:
    """exp(-(h_cmd - h)^2 / sigma). (N,), (N,) -> (N,)"""
    return torch.exp(-((cmd_height_m - height_m) ** 2) / sigma)


def pitch_tracking_exp(cmd_pitch_rad: torch.Tensor, pitch_rad: torch.Tensor, sigma: float) -> torch.Tensor:
    """exp(-(theta_cmd - theta)^2 / sigma). (N,), (N,) -> (N,)"""
    return torch.exp(-((cmd_pitch_rad - pitch_rad) ** 2) / sigma)


def vertical_velocity_l2(lin_vel_body: torch.Tensor) -> torch.Tensor:
    """v_z^2 of the trunk (body frame). (N, 3) -> (N,)"""
    return lin_vel_body[:, 2] ** 2


def roll_pitch_rate_l2(ang_vel_body: torch.Tensor) -> torch.Tensor:
    """omega_x^2 + omega_y^2 of the trunk (body frame). (N, 3) -> (N,)"""
    return (ang_vel_body[:, :2] ** 2).sum(dim=1)


def raibert_foot_placement_l2(foot_xy: torch.Tensor, target_xy: torch.Tensor) -> torch.Tensor:
    """Sum over feet of |p_foot - p_raibert|^2 in the heading frame. (N, 4, 2), (N, 4, 2) -> (N,)"""
    return ((foot_xy - target_xy) ** 2).sum(dim=(1, 2))


def swing_foot_clearance_l2(foot_height_m: torch.Tensor, target_height_m: torch.Tensor,
                            swing: torch.Tensor) -> torch.Tensor:
    """Sum over swing feet of (h_foot - h_target(phase))^2. (N, 4), (N, 4), bool (N, 4) -> (N,)"""
    return (((foot_height_m - target_height_m) ** 2) * swing.float()).sum(dim=1)


def action_rate_l2(action: torch.Tensor, previous: torch.Tensor) -> torch.Tensor:
    """|a_t - a_{t-1}|^2. (N, A), (N, A) -> (N,)"""
    return ((action - previous) ** 2).sum(dim=1)


def action_smoothness_l2(action: torch.Tensor, previous: torch.Tensor, before: torch.Tensor) -> torch.Tensor:
    """|a_t - 2 a_{t-1} + a_{t-2}|^2. (N, A) x 3 -> (N,)"""
    return ((action - 2 * previous + before) ** 2).sum(dim=1)


def swing_contact_force_exp(foot_force_n: torch.Tensor, swing: torch.Tensor, sigma_n: float) -> torch.Tensor:
    """Gait term: sum over feet that should swing of 1 - exp(-|F|^2 / sigma^2). (N, 4, 3), bool (N, 4) -> (N,)"""
    f2 = (foot_force_n ** 2).sum(dim=-1)
    return ((1 - torch.exp(-f2 / sigma_n ** 2)) * swing.float()).sum(dim=1)


def stance_foot_velocity_exp(foot_vel_m_s: torch.Tensor, stance: torch.Tensor, sigma_m_s: float) -> torch.Tensor:
    """Gait term: sum over feet that should stand of 1 - exp(-|v_xy|^2 / sigma^2). (N, 4, 3), bool (N, 4) -> (N,)"""
    v2 = (foot_vel_m_s[..., :2] ** 2).sum(dim=-1)
    return ((1 - torch.exp(-v2 / sigma_m_s ** 2)) * stance.float()).sum(dim=1)


def mechanical_power_abs(torque_nm: torch.Tensor, joint_vel_rad_s: torch.Tensor) -> torch.Tensor:
    """Energy term: sum |tau * qdot| (W). (N, J), (N, J) -> (N,)"""
    return (torque_nm * joint_vel_rad_s).abs().sum(dim=1)


__all__ = ["Loco5DRewardScales", "Loco5DRewardWeights", "action_rate_l2", "action_smoothness_l2",
           "height_tracking_exp", "lin_vel_xy_tracking_exp", "mechanical_power_abs", "pitch_tracking_exp",
           "raibert_foot_placement_l2", "roll_pitch_rate_l2", "stance_foot_velocity_exp",
           "swing_contact_force_exp", "swing_foot_clearance_l2", "vertical_velocity_l2", "yaw_rate_tracking_exp"]
