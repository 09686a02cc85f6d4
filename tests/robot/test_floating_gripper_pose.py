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
