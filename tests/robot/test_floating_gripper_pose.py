"""``tcp_pose_to_qpos``: virtual joints of the floating gripper round-trip TCP poses, top-down ones included."""

from __future__ import annotations

import math

import pytest
import torch

from quadwbg_ms.robot import spec
from quadwbg_ms.robot.floating_gripper import tcp_pose_to_qpos


def _rot(axis: str, t: float) -> torch.Tensor:
    c, s = math.cos(t), math.sin(t)
    m = {"x": [[1, 0, 0], [0, c, -s], [0, s, c]], "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
         "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]
    return torch.tensor(m, dtype=torch.float64)


def _pose_from_qpos(q: torch.Tensor) -> torch.Tensor:
    """TCP pose of virtual joints ``[x, y, z, a, b, c]``, ``R = Rz(a) Ry(b) Rx(c)``."""
    rot = _rot("z", float(q[3])) @ _rot("y", float(q[4])) @ _rot("x", float(q[5]))
    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, :3] = rot
    pose[:3, 3] = q[:3] + rot[:, 0] * spec.GRIPPER.tcp_x_m
    return pose


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2, 1.2, 0.0])
@pytest.mark.parametrize("yaw", [math.radians(30), -2.0])
def test_round_trip(pitch, yaw):
    """Approach x, closing y: a top-down pose at 30 deg yaw closes where it was asked to (gimbal lock)."""
    target = torch.eye(4, dtype=torch.float64)
    if abs(pitch) > 1.5:  # built as a detector would: exact vertical approach, closing axis in the plane
        x = torch.tensor([0.0, 0.0, -math.copysign(1.0, pitch)], dtype=torch.float64)
        y = torch.tensor([-math.sin(yaw), math.cos(yaw), 0.0], dtype=torch.float64)
        target[:3, :3] = torch.stack([x, y, torch.linalg.cross(x, y)], dim=1)
    else:
        target[:3, :3] = _rot("z", yaw) @ _rot("y", pitch) @ _rot("x", 0.4)
    target[:3, 3] = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
    back = _pose_from_qpos(tcp_pose_to_qpos(target[None])[0])
    assert torch.allclose(back, target, atol=1e-6)


def test_near_vertical_float32_pose_keeps_its_yaw():
    """Top-down poses as they come out of float32 camera frames (orthonormal to ~1e-7, approach a
    hair off vertical) keep their closing axis; asin(-r20) put them off the gimbal-lock branch and
    read the yaw from rounding noise (up to 90 deg off)."""
    gen = torch.Generator().manual_seed(0)
    worst = 0.0
    for _ in range(200):
        yaw = float(torch.empty(1).uniform_(-math.pi, math.pi, generator=gen))
        x = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64) + 1e-6 * torch.randn(3, generator=gen,
                                                                                     dtype=torch.float64)
        y = torch.tensor([math.cos(yaw), math.sin(yaw), 0.0], dtype=torch.float64)
        target = torch.eye(4, dtype=torch.float64)
        target[:3, 0], target[:3, 1] = x, y
        target[:3, 2] = torch.linalg.cross(x / x.norm(), y)
        back = _pose_from_qpos(tcp_pose_to_qpos(target.float()[None])[0].double())
        worst = max(worst, math.degrees(math.acos(min(1.0, float(back[:3, 1] @ y)))))
    assert worst < 0.1
