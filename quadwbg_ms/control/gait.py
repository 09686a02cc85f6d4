"""Periodic gait generator: phase clock, contact schedule, Raibert foot placement, swing curves.

A gait is one phase variable ``phi`` in [0, 1) advanced by ``dt / period_s`` each control
step; leg ``i`` runs at ``phi_i = (phi + offset_i) mod 1`` and is in stance while
``phi_i < duty``. Trot: diagonal pairs (FR+RL, FL+RR) half a period apart.

Raibert's heuristic places the swing foot where it will be centred under its hip half-way
through the next stance, plus a velocity-error correction:

    p_touchdown = p_nominal + v_foot * T_stance / 2 + k_raibert * (v_measured - v_command)

with ``v_foot = v + omega x r_hip`` the hip's planar velocity. The swing foot moves on a
smoothstep in the plane and on a quintic-like bump ``64 s^3 (1 - s)^3`` in height (zero
velocity at lift-off and touchdown, peak ``clearance_m`` at mid-swing).

Everything is batched over envs (tensors of shape (N, ...)).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

TROT_OFFSETS = (0.0, 0.5, 0.5, 0.0)
"""Phase offsets of FR, FL, RR, RL in a trot."""


@dataclass
class GaitConfig:
    """Timing and swing shape of the periodic gait."""

    period_s: float = 0.45
    """Duration of one gait cycle (s)."""
    duty: float = 0.5
    """Fraction of the cycle each foot is on the ground."""
    offsets: tuple[float, float, float, float] = TROT_OFFSETS
    """Phase offsets per leg (FR, FL, RR, RL); the default is a trot."""
    clearance_m: float = 0.08
    """Peak foot lift during swing (m)."""
    raibert_gain_s: float = 0.12
    """Gain of the velocity-error term of the Raibert heuristic (s); sqrt(h/g) ~ 0.23 s at h = 0.54 m."""
    planar_swing_window: tuple[float, float] = (0.1, 0.85)
    """Fractions of the swing where the planar foot motion starts and ends."""
    max_step_m: float = 0.22
    """Bound on the touchdown offset from the nominal foot position, per axis (m)."""

    @property
    def stance_s(self) -> float:
        return self.duty * self.period_s

    @property
    def swing_s(self) -> float:
        return (1.0 - self.duty) * self.period_s


def leg_phases(phase: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Per-leg phase in [0, 1). phase: (N,), offsets: (4,) -> Shape: (N, 4)"""
    return torch.remainder(phase[:, None] + offsets[None], 1.0)


def gait_phase_features(phase: torch.Tensor, offsets: torch.Tensor, duty: float) -> torch.Tensor:
    """The 5 gait-phase observations (walk-these-ways' clock inputs plus the global phase).

    ``sin(2 pi phi_i)`` for the four legs and the stance fraction ``duty``.

    Args:
        phase: global gait phase in [0, 1). Shape: (N,)
        offsets: per-leg phase offsets. Shape: (4,)
        duty: stance fraction of the cycle.

    Returns:
        Shape: (N, 5)
    """
    clocks = torch.sin(2 * torch.pi * leg_phases(phase, offsets))
    return torch.cat([clocks, torch.full_like(phase[:, None], duty)], dim=1)


def hip_planar_velocity(v_xy: torch.Tensor, yaw_rate: torch.Tensor, hip_xy: torch.Tensor) -> torch.Tensor:
    """Planar velocity of each hip for a body twist: ``v + omega x r``.

    Args:
        v_xy: body planar velocity in the heading frame. Shape: (N, 2)
        yaw_rate: body yaw rate. Shape: (N,)
        hip_xy: hip positions in the heading frame. Shape: (4, 2) or (N, 4, 2)

    Returns:
        Shape: (N, 4, 2)
    """
    hip_xy = hip_xy.expand(v_xy.shape[0], 4, 2)
    rot = torch.stack([-hip_xy[..., 1], hip_xy[..., 0]], dim=-1) * yaw_rate[:, None, None]
    return v_xy[:, None, :] + rot


def raibert_touchdown(nominal_xy: torch.Tensor, hip_velocity: torch.Tensor, velocity_error: torch.Tensor,
                      cfg: GaitConfig) -> torch.Tensor:
    """Raibert touchdown point of each foot in the heading frame.

    Args:
        nominal_xy: nominal foot positions. Shape: (4, 2) or (N, 4, 2)
        hip_velocity: commanded planar hip velocities. Shape: (N, 4, 2)
        velocity_error: measured minus commanded body velocity. Shape: (N, 2)
        cfg: gait timing and gains.

    Returns:
        Shape: (N, 4, 2)
    """
    offset = hip_velocity * (cfg.stance_s / 2) + cfg.raibert_gain_s * velocity_error[:, None, :]
    return (nominal_xy if nominal_xy.dim() == 3 else nominal_xy[None]) + offset.clamp(-cfg.max_step_m, cfg.max_step_m)


def smoothstep(s: torch.Tensor) -> torch.Tensor:
    """3 s^2 - 2 s^3 on [0, 1]."""
    s = s.clamp(0.0, 1.0)
    return s * s * (3 - 2 * s)


def swing_height(s: torch.Tensor, clearance_m: float) -> torch.Tensor:
    """Foot lift over the swing fraction ``s`` in [0, 1]: ``sin(pi s) * clearance`` (fast lift-off)."""
    return torch.sin(torch.pi * s.clamp(0.0, 1.0)) * clearance_m


def swing_progress(s: torch.Tensor, start: float, end: float) -> torch.Tensor:
    """Planar swing progress: 0 until ``start``, smoothstep to 1 at ``end``, then 1."""
    return smoothstep((s - start) / (end - start))


__all__ = ["GaitConfig", "TROT_OFFSETS", "gait_phase_features", "hip_planar_velocity", "leg_phases",
           "raibert_touchdown", "smoothstep", "swing_height", "swing_progress"]
