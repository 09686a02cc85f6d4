"""Ground truth for the reachability map: does the arm reach a pose at all?

The RM answers from a table of bins (and :meth:`ReachabilityMap.reachability` smooths it), so a
pose can read 0.6 and still be reachable, or read 0.7 and not be. :class:`IKReachCheck` answers
for the pose itself: batched damped-least-squares IK from several random starts, a solution
counts when it converges within the tolerances, stays within the joint limits (the IK clips to
them) and keeps the arm free of the body (the RM's own sphere/box model). It is the criterion
the RM bins are built on, applied to the exact pose, so it is what the RM estimates.

Typical use::

    check = IKReachCheck()
    ok = check(target_in_body)        # (N, 4, 4) -> (N,) bool
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from quadwbg_ms.reach.chain import ArmChain
from quadwbg_ms.reach.collision import BodyCollisionModel
from quadwbg_ms.reach.ik import IKConfig, solve_ik_batch


@dataclass(frozen=True)
class IKReachCheckConfig:
    """Settings of the IK-verified reachability check."""

    num_starts: int = 16
    """Random joint configurations (uniform within the limits) IK starts from per pose."""
    ik: IKConfig = field(default_factory=lambda: IKConfig(max_iters=60))
    """Iterations and tolerances (2 mm, 0.02 rad by default)."""
    seed: int = 0
    """Seed of the start configurations (the check is deterministic)."""
    chunk_poses: int = 2048
    """Poses solved at once (bounds the memory: ``chunk_poses x num_starts`` problems)."""


class IKReachCheck:
    """Callable: IK-verified reachability of end-effector poses in the body frame.

    Args:
        chain: the arm chain (default: read from the robot description, float64).
        collision: the arm-body collision model (default: built on ``chain``).
        config: starts, IK settings, seed.
    """

    def __init__(self, chain: ArmChain | None = None, collision: BodyCollisionModel | None = None,
                 config: IKReachCheckConfig = IKReachCheckConfig()):
        self.chain = chain if chain is not None else ArmChain.from_kinematics()
        self.collision = collision if collision is not None else BodyCollisionModel(self.chain)
        self.config = config

    def __call__(self, poses: torch.Tensor) -> torch.Tensor:
        """True where some start converges to a within-limits, body-collision-free solution.

        Shape: (N, 4, 4) -> (N,) bool. Raises ``ValueError`` on non-finite poses.
        """
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must have shape (N, 4, 4), got {tuple(poses.shape)}")
        poses = poses.to(self.chain.lower.device, self.chain.lower.dtype)
        if not bool(torch.isfinite(poses).all()):
            raise ValueError("poses contain NaN or inf")
        gen = torch.Generator().manual_seed(self.config.seed)
        m = self.config.num_starts
        out = []
        for part in poses.split(self.config.chunk_poses):
            q0 = self.chain.sample_uniform(part.shape[0] * m, gen)
            res = solve_ik_batch(self.chain, part.repeat_interleave(m, 0), q0, self.config.ik)
            free = ~self.collision.in_collision(self.chain.joint_poses(res.qpos))
            out.append((res.success & free).view(-1, m).any(1))
        return torch.cat(out) if out else torch.zeros(0, dtype=torch.bool)


__all__ = ["IKReachCheck", "IKReachCheckConfig"]
