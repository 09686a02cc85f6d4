"""Gait clock, swing curves, Raibert placement and the 5D command ranges f(h), g(h, theta)."""

from __future__ import annotations

import torch

from quadwbg_ms.control.base5d import COMMAND_HIGH, COMMAND_LOW
from quadwbg_ms.control.commands import (
    LEG_LENGTH_MAX_M,
    LEG_LENGTH_MIN_M,
    SPEED_BUDGET,
    clip_command,
    leg_length_margin_m,
    pitch_limit_rad,
    sample_commands,
    velocity_scale,
)
from quadwbg_ms.control.gait import (
    GaitConfig,
    gait_phase_features,
    leg_phases,
    raibert_touchdown,
    swing_height,
    swing_progress,
)


def test_trot_pairs_diagonal_legs():
    cfg = GaitConfig()
    phi = leg_phases(torch.linspace(0, 0.99, 50), torch.tensor(cfg.offsets))
    stance = phi < cfg.duty
    assert torch.equal(stance[:, 0], stance[:, 3]) and torch.equal(stance[:, 1], stance[:, 2])
    assert not torch.any(stance[:, 0] & stance[:, 1])
    assert gait_phase_features(torch.zeros(3), torch.tensor(cfg.offsets), cfg.duty).shape == (3, 5)


def test_swing_curves_start_and_end_on_the_ground():
    s = torch.tensor([0.0, 0.5, 1.0])
    assert torch.allclose(swing_height(s, 0.08), torch.tensor([0.0, 0.08, 0.0]), atol=1e-6)
    assert torch.allclose(swing_progress(torch.tensor([0.0, 0.1, 0.85, 1.0]), 0.1, 0.85),
                          torch.tensor([0.0, 0.0, 1.0, 1.0]))


def test_raibert_steps_ahead_with_velocity_and_error():
    cfg = GaitConfig()
    nominal = torch.zeros(4, 2)
    hip_v = torch.tensor([[[0.5, 0.0]] * 4])
    still = raibert_touchdown(nominal, hip_v, torch.zeros(1, 2), cfg)
    assert torch.allclose(still[..., 0], torch.full((1, 4), 0.5 * cfg.stance_s / 2))
    too_fast = raibert_touchdown(nominal, hip_v, torch.tensor([[0.3, 0.0]]), cfg)
    assert torch.all(too_fast[..., 0] > still[..., 0])


def test_pitch_limit_keeps_legs_in_workspace():
    h = torch.linspace(COMMAND_LOW[3], COMMAND_HIGH[3], 33)
    limit = pitch_limit_rad(h)
    assert torch.all(limit >= 0) and torch.all(limit <= COMMAND_HIGH[4] + 1e-6)
    assert torch.all(leg_length_margin_m(h, limit) >= -1e-5)
    assert torch.all(leg_length_margin_m(h, -limit) >= -1e-5)
    # the tallest stance has the least pitch freedom
    assert limit[-1] < limit[len(h) // 2]
    assert LEG_LENGTH_MIN_M < LEG_LENGTH_MAX_M


def test_sampled_commands_respect_f_and_g():
    cmd = sample_commands(4000, generator=torch.Generator().manual_seed(0))
    h, p = cmd[:, 3], cmd[:, 4]
    assert torch.all((h >= COMMAND_LOW[3]) & (h <= COMMAND_HIGH[3]))
    assert torch.all(p.abs() <= pitch_limit_rad(h) + 1e-6)
    limits = torch.tensor(COMMAND_HIGH[:3].tolist())
    assert torch.all(cmd[:, :3].abs() <= limits * velocity_scale(h, p)[:, None] + 1e-6)
    assert torch.all((cmd[:, :3].abs() / limits).sum(1) <= SPEED_BUDGET + 1e-5)
    assert cmd[:, 0].max() > 0.6 and cmd[:, 0].min() < -0.6  # the ranges are used, not collapsed
    assert torch.allclose(clip_command(cmd), cmd, atol=1e-5)
