"""Batched damped-least-squares inverse kinematics of the arm in torch.

One step, for the pose error ``e = [p* - p; log(R* R^T)]`` (body-frame axes) and the
Jacobian ``J`` of :meth:`ArmChain.jacobian`::

    dq = J^T (J J^T + lambda I)^{-1} e,     q <- clip(q + step * dq, lower, upper)

(with the rotation rows of ``e`` and ``J`` scaled by ``rotation_weight``).

Problems that converge leave the active set, so later iterations only pay for the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from quadwbg_ms.reach.chain import ArmChain
from quadwbg_ms.reach.so3 import log3
from quadwbg_ms.robot import spec


@dataclass(frozen=True)
class IKConfig:
    """Settings of the batched DLS IK."""

    max_iters: int = 40
    """Iterations per problem."""
    damping: float = 1e-3
    """Levenberg damping ``lambda`` added to ``J J^T``."""
    max_step_rad: float = 0.4
    """Largest joint change per iteration (the step is scaled down to it)."""
    pos_tol_m: float = 2e-3
    """Position tolerance of a solution (m)."""
    rot_tol_rad: float = 2e-2
    """Rotation tolerance of a solution (rad)."""
    compact_every: int = 5
    """Drop converged problems from the active set every this many iterations."""
    rotation_weight: float = 1.0
    """Weight of the rotation rows in the step (< 1: position first, the orientation may give way
    up to ``rot_tol_rad``; e.g. a lift that tilts the hand where the upright pose is out of reach)."""


@dataclass
class BatchIKResult:
    """Result of :func:`solve_ik_batch`."""

    qpos: torch.Tensor
    """Joint angles. Shape: (N, J)."""
    success: torch.Tensor
    """Converged within tolerance. Shape: (N,) bool."""
    position_error_m: torch.Tensor
    """Shape: (N,)."""
    rotation_error_rad: torch.Tensor
    """Shape: (N,)."""


def pose_error(chain: ArmChain, q: torch.Tensor, target: torch.Tensor,
               frame: str = spec.TCP_LINK) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pose error and Jacobian at ``q``.

    Returns:
        error ``[p* - p; log(R* R^T)]`` (N, 6), Jacobian (N, 6, J), joint poses (N, J, 4, 4).
    """
    jp = chain.joint_poses(q)
    pose = chain.frame_pose(jp, frame)
    err_p = target[:, :3, 3] - pose[:, :3, 3]
    err_r = log3(target[:, :3, :3] @ pose[:, :3, :3].transpose(1, 2))
    return torch.cat([err_p, err_r], dim=-1), chain.jacobian(jp, pose), jp


def solve_ik_batch(chain: ArmChain, target: torch.Tensor, q_init: torch.Tensor,
                   config: IKConfig = IKConfig(), frame: str = spec.TCP_LINK) -> BatchIKResult:
    """Solves ``fk(q) = target`` for a batch of body-frame poses, within the joint limits.

    Args:
        chain: the arm chain.
        target: target poses of ``frame`` in the body frame. Shape: (N, 4, 4).
        q_init: initial joint angles (clipped to the limits). Shape: (N, J).
        config: iterations, damping and tolerances.
        frame: the end-effector frame.
    """
    n = target.shape[0]
    q = torch.minimum(torch.maximum(q_init.clone(), chain.lower), chain.upper)
    success = torch.zeros(n, dtype=torch.bool, device=q.device)
    pos_err = torch.full((n,), float("inf"), dtype=q.dtype, device=q.device)
    rot_err = torch.full((n,), float("inf"), dtype=q.dtype, device=q.device)
    active = torch.arange(n, device=q.device)
    q_act, tgt_act = q, target
    eye = torch.eye(6, dtype=q.dtype, device=q.device) * config.damping
    for it in range(config.max_iters + 1):
        err, jac, _ = pose_error(chain, q_act, tgt_act, frame)
        pe, re = err[:, :3].norm(dim=-1), err[:, 3:].norm(dim=-1)
        done = (pe < config.pos_tol_m) & (re < config.rot_tol_rad)
        last = it == config.max_iters
        if last or it % config.compact_every == 0:
            finished = done | last
            idx = active[finished]
            q[idx], pos_err[idx], rot_err[idx] = q_act[finished], pe[finished], re[finished]
            success[idx] = done[finished]
            keep = ~finished
            active, q_act, tgt_act = active[keep], q_act[keep], tgt_act[keep]
            err, jac = err[keep], jac[keep]
            if last or active.numel() == 0:
                break
        if config.rotation_weight != 1.0:
            w = torch.ones(6, dtype=q.dtype, device=q.device)
            w[3:] = config.rotation_weight
            err, jac = err * w, jac * w[:, None]
        rhs = torch.linalg.solve(jac @ jac.transpose(1, 2) + eye, err[..., None])
        dq = (jac.transpose(1, 2) @ rhs).squeeze(-1)
        scale = (config.max_step_rad / dq.abs().amax(-1).clamp_min(1e-12)).clamp(max=1.0)
        q_act = torch.minimum(torch.maximum(q_act + dq * scale[:, None], chain.lower), chain.upper)
    return BatchIKResult(q, success, pos_err, rot_err)
