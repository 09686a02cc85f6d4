"""Quaternion / SO(3) helpers."""

import math

import numpy as np
import pinocchio as pin
import torch

from quadwbg_ms.reach.so3 import (
    log3,
    matrix_to_quaternion,
    quaternion_angle,
    quaternion_to_matrix,
    super_fibonacci_quaternions,
)


def _random_rotations(n, seed=0):
    q = torch.randn(n, 4, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))


def test_quaternion_round_trip_including_half_turns():
    rot = torch.cat([_random_rotations(200), torch.diag(torch.tensor([1.0, -1, -1], dtype=torch.float64))[None],
                     torch.diag(torch.tensor([-1.0, 1, -1], dtype=torch.float64))[None]])
    back = quaternion_to_matrix(matrix_to_quaternion(rot))
    assert (back - rot).abs().max() < 1e-9


def test_quaternion_is_wxyz():
    half = math.sqrt(0.5)
    rot_z90 = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    assert torch.allclose(matrix_to_quaternion(rot_z90), torch.tensor([half, 0, 0, half], dtype=torch.float64))


def test_log3_matches_pinocchio():
    rot = _random_rotations(100, seed=3)
    ours = log3(rot).numpy()
    for r, v in zip(rot.numpy(), ours):
        assert np.abs(pin.log3(r) - v).max() < 1e-7


def test_super_fibonacci_covers_so3():
    q = super_fibonacci_quaternions(128)
    assert q.shape == (128, 4) and torch.allclose(q.norm(dim=-1), torch.ones(128, dtype=q.dtype))
    probes = matrix_to_quaternion(_random_rotations(5000, seed=4))
    nearest = quaternion_angle(probes[:, None], q[None]).min(-1).values
    # 128 geodesic balls of radius r cover SO(3) only when (r - sin r) / pi >= 1/128, r >= 0.52 rad
    assert float(nearest.max()) < 0.75
    pair = quaternion_angle(q[:, None], q[None]) + torch.eye(128, dtype=q.dtype) * 10
    assert float(pair.min()) > 0.25  # no two bins nearly coincide
