"""Rotation helpers in torch: quaternions (w, x, y, z, ManiSkill's order), SO(3) grids, geodesics.

All functions are batched over any leading dimensions and differentiable where it makes sense.
"""

from __future__ import annotations

import math

import torch

_PHI = math.sqrt(2.0)
_PSI = 1.533751168755204288118041
"""Constants of the super-Fibonacci spiral (Alexa, CVPR 2022)."""


def super_fibonacci_quaternions(n: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Deterministic, near-uniform set of ``n`` unit quaternions covering SO(3).

    Super-Fibonacci spiral: for ``s = i + 1/2``, ``r = sqrt(s/n)``, ``R = sqrt(1 - s/n)``,
    ``alpha = 2 pi s / sqrt(2)``, ``beta = 2 pi s / psi`` the quaternion is
    ``(r sin alpha, r cos alpha, R sin beta, R cos beta)``; canonicalised to ``w >= 0``.

    Shape: () -> (n, 4), (w, x, y, z).
    """
    s = torch.arange(n, dtype=torch.float64) + 0.5
    r = torch.sqrt(s / n)
    big_r = torch.sqrt(1.0 - s / n)
    alpha = 2.0 * math.pi * s / _PHI
    beta = 2.0 * math.pi * s / _PSI
    q = torch.stack([r * torch.sin(alpha), r * torch.cos(alpha), big_r * torch.sin(beta),
                     big_r * torch.cos(beta)], dim=-1)
    q = torch.where(q[:, :1] < 0, -q, q)
    return q.to(dtype)


def matrix_to_quaternion(rot: torch.Tensor) -> torch.Tensor:
    """Rotation matrices to unit quaternions (w, x, y, z) with ``w >= 0``.

    Uses the largest of the four candidate denominators (Shepperd's method), so it is exact
    for all rotations including 180 degrees.

    Shape: (..., 3, 3) -> (..., 4).
    """
    m = rot
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 * q_i^2 for i = w, x, y, z
    sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                      1 - m00 - m11 + m22], dim=-1).clamp_min(1e-12)
    cand = torch.stack([
        torch.stack([sq[..., 0], m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                     m[..., 1, 0] - m[..., 0, 1]], dim=-1),
        torch.stack([m[..., 2, 1] - m[..., 1, 2], sq[..., 1], m[..., 1, 0] + m[..., 0, 1],
                     m[..., 0, 2] + m[..., 2, 0]], dim=-1),
        torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1], sq[..., 2],
                     m[..., 2, 1] + m[..., 1, 2]], dim=-1),
        torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                     m[..., 2, 1] + m[..., 1, 2], sq[..., 3]], dim=-1),
    ], dim=-2)  # (..., 4 candidates, 4)
    best = sq.argmax(dim=-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / (2.0 * torch.sqrt(torch.gather(sq, -1, best[..., None])))
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (w, x, y, z) to rotation matrices. Shape: (..., 4) -> (..., 3, 3)."""
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)


def quaternion_angle(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Geodesic distance on SO(3): ``theta = 2 acos(|<q1, q2>|)`` in radians, in [0, pi].

    Shape: (..., 4), (..., 4) -> (...).
    """
    dot = (q1 * q2).sum(-1).abs().clamp(max=1.0)
    return 2.0 * torch.acos(dot)


def rotation_angle(rot: torch.Tensor) -> torch.Tensor:
    """Rotation angle of matrices, ``acos((tr R - 1) / 2)``. Shape: (..., 3, 3) -> (...)."""
    tr = rot[..., 0, 0] + rot[..., 1, 1] + rot[..., 2, 2]
    return torch.acos(((tr - 1.0) * 0.5).clamp(-1.0, 1.0))


def log3(rot: torch.Tensor) -> torch.Tensor:
    """Rotation vector ``theta * axis`` of rotation matrices (the SO(3) logarithm).

    Near ``theta = pi`` the axis is taken from the largest column of ``R + I`` (sign from
    the skew part), so the result stays finite.

    Shape: (..., 3, 3) -> (..., 3).
    """
    theta = rotation_angle(rot)
    vee = torch.stack([rot[..., 2, 1] - rot[..., 1, 2], rot[..., 0, 2] - rot[..., 2, 0],
                       rot[..., 1, 0] - rot[..., 0, 1]], dim=-1) * 0.5  # sin(theta) * axis
    sin = torch.sin(theta)
    small = theta < 1e-6
    scale = torch.where(small, torch.ones_like(theta), theta / sin.clamp_min(1e-12))
    out = vee * scale[..., None]
    near_pi = theta > math.pi - 1e-3
    if bool(near_pi.any()):
        sym = (rot + torch.eye(3, dtype=rot.dtype, device=rot.device)) * 0.5  # axis axis^T
        col = torch.diagonal(sym, dim1=-2, dim2=-1).argmax(-1)
        axis = torch.gather(sym, -1, col[..., None, None].expand(*col.shape, 3, 1)).squeeze(-1)
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        sign = torch.where((axis * vee).sum(-1, keepdim=True) < 0, -1.0, 1.0)
        out = torch.where(near_pi[..., None], axis * sign * theta[..., None], out)
    return out


def axis_angle_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula ``R = I + sin(a) K + (1 - cos(a)) K^2`` for unit axes.

    Shape: (3,) or (..., 3), (...) -> (..., 3, 3).
    """
    axis = axis.expand(*angle.shape, 3)
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*angle.shape, 3, 3)
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    eye = torch.eye(3, dtype=angle.dtype, device=angle.device)
    return eye + s * k + (1 - c) * (k @ k)


def rot_z(angle: torch.Tensor) -> torch.Tensor:
    """Rotation about z. Shape: (...) -> (..., 3, 3)."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).reshape(*angle.shape, 3, 3)


def rot_y(angle: torch.Tensor) -> torch.Tensor:
    """Rotation about y (positive pitch = nose down for a body with x forward, z up).

    Shape: (...) -> (..., 3, 3).
    """
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack([c, z, s, z, o, z, -s, z, c], dim=-1).reshape(*angle.shape, 3, 3)


def make_pose(rot: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Homogeneous transforms from rotations and translations. Shape: (..., 3, 3), (..., 3) -> (..., 4, 4)."""
    out = torch.zeros(*rot.shape[:-2], 4, 4, dtype=rot.dtype, device=rot.device)
    out[..., :3, :3] = rot
    out[..., :3, 3] = pos
    out[..., 3, 3] = 1.0
    return out


def invert_pose(pose: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms, ``[R^T, -R^T t]``. Shape: (..., 4, 4) -> (..., 4, 4)."""
    rot_t = pose[..., :3, :3].transpose(-1, -2)
    return make_pose(rot_t, -(rot_t @ pose[..., :3, 3:]).squeeze(-1))
