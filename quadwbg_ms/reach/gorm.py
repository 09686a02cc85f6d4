"""Generalized Oriented Reachability Map (GORM, paper §III-D): feasible 6-DoF base poses of a target.

Convention: a base pose is the pose of the trunk frame in the world as a 4x4 matrix
(x forward, z up; height = trunk z above the floor z = 0); candidate orientations are stored as
quaternions (w, x, y, z). Pitch is a rotation about the body y axis, positive nose down:
``R_base = Rz(yaw) Ry(pitch)`` (roll = 0).

Build (once per target, batched over envs): invert the RM. For ``S`` proposals per env draw
``pitch ~ U(pitch range)``, ``yaw ~ U(-pi, pi)``; the target's orientation in the body frame is
then ``R_o = R_base^T R_target``; draw a voxel among those where the RM bin nearest to ``R_o``
is reachable and a position ``p_o`` in it; the base is then ``p_base = p_target - R_base p_o``.
Keep proposals whose

1. height is in the 5D controller's range and whose trunk stays above the ground (locomotion range),
2. body spheres (trunk + leg columns) do not touch a support box (environment collision),
3. interpolated RM reachability of ``(R_o, p_o)`` is at least the threshold,

and keep ``K`` of them per env (padded by repetition), stored in the **target frame**
(``T_target^-1 T_base``), so they move with the target and cost nothing to update.

Distance and reward, each step::

    d_k = ||p - p_k|| + angle(R^T R_k),     r_GORM = exp(-(min_k d_k)^2)

with ``(p, R)`` the current base pose in the target frame (Euclidean in metres plus geodesic
in radians, as in the paper).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from functools import lru_cache

import torch

from quadwbg_ms.reach.rm import ReachabilityMap
from quadwbg_ms.reach.so3 import invert_pose, make_pose, matrix_to_quaternion, quaternion_to_matrix, rot_y, rot_z
from quadwbg_ms.reach.supports import SupportBoxes, default_body_spheres, spheres_hit_boxes
from quadwbg_ms.robot import spec

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GORMConfig:
    """Settings of the GORM candidate set and reward."""

    num_candidates: int = 64
    """Candidates ``K`` kept per env (fixed size, padded by repetition). The reward's cost is
    linear in ``K``: 4096 envs x 64 take ~5 ms on one (shared) CPU core."""
    num_proposals: int = 4096
    """Proposals ``S`` drawn per env while building."""
    reachability_threshold: float = 0.65
    """Minimum interpolated RM reachability of the target from a candidate. Measured with the
    default RM (candidates whose relative pose pinocchio IK solves, collision-free / targets
    with no feasible base pose): 0.60 -> 96 % / 11 %, 0.65 -> 99 % / 16 %, 0.75 -> 100 % / 26 %."""
    height_range_m: tuple[float, float] = spec.BODY_HEIGHT_RANGE_M
    """Trunk height range of the 5D controller (m above the floor)."""
    pitch_range_rad: tuple[float, float] = spec.BODY_PITCH_RANGE_RAD
    """Trunk pitch range of the 5D controller (rad, positive nose down)."""
    ground_clearance_m: float = 0.05
    """Lowest trunk-box corner must stay this high above the floor."""
    support_margin_m: float = 0.03
    """Clearance between the body spheres and support boxes."""
    chunk_envs: int = 32
    """Envs built at once (bounds the memory of the build)."""
    ik_fallback_below: int = 0
    """A target with fewer than this many feasible proposals also accepts proposals that pass the
    other filters with an RM reachability of at least ``ik_fallback_threshold`` when IK verifies the
    target from them (``reach.IKReachCheck``; the ``ik_fallback_checks`` highest first). 0: off (the
    paper's filters only). The interpolated RM is conservative (the arm reaches 11-56 % of the poses
    it rates below 0.4), so without it 10-30 % of the box and table targets have no candidate."""
    ik_fallback_threshold: float = 0.2
    """Lowest RM reachability a proposal needs to be IK-checked by the fallback."""
    ik_fallback_checks: int = 32
    """Proposals IK-checked per target by the fallback."""
    ik_fallback_starts: int = 8
    """IK starts per checked proposal (``IKReachCheckConfig.num_starts``)."""


class GORM:
    """GORM candidates of a batch of targets, and the reward ``exp(-(min d)^2)``.

    Attributes:
        target_pose: target grasp poses in the world. Shape: (E, 4, 4).
        position_m: candidate base positions in the target frame. Shape: (E, K, 3).
        quaternion: candidate base orientations in the target frame, (w, x, y, z). Shape: (E, K, 4).
        reachability: RM reachability of the target from each candidate. Shape: (E, K).
        num_valid: distinct feasible candidates found per env (0: none; its reward is 0). Shape: (E,).
    """

    def __init__(self, target_pose: torch.Tensor, position_m: torch.Tensor, quaternion: torch.Tensor,
                 reachability: torch.Tensor, num_valid: torch.Tensor, config: GORMConfig):
        self.target_pose = target_pose
        self.position_m = position_m
        self.quaternion = quaternion
        self.reachability = reachability
        self.num_valid = num_valid
        self.config = config
        self._target_inv = invert_pose(target_pose)
        self._cache_tables()

    def _cache_tables(self) -> None:
        """Per-step tables in component-major layout, (E, 3, K) and (E, 4, K), so the distance is a
        few elementwise passes over contiguous (E, K) slices (CPU batched 3-vector products are slow)."""
        self._pos_soa = self.position_m.transpose(1, 2).contiguous()
        self._quat_soa = self.quaternion.transpose(1, 2).contiguous()

    # ------------------------------------------------------------------ build
    @classmethod
    def build(cls, target_pose_world: torch.Tensor, rm: ReachabilityMap, supports: SupportBoxes | None = None,
              config: GORMConfig = GORMConfig(), generator: torch.Generator | None = None) -> GORM:
        """Candidate base poses for each target.

        Args:
            target_pose_world: target grasp (TCP) poses in the world. Shape: (E, 4, 4).
            rm: the TCP reachability map, on the device of the targets.
            supports: environment boxes per env (tables, shelves); None: only the floor.
            config: sizes, threshold, locomotion range.
            generator: random generator (on the targets' device) for reproducible sets.
        """
        target = target_pose_world.to(rm.device, rm.orientations.dtype)
        chunks = []
        for start in range(0, target.shape[0], config.chunk_envs):
            sl = slice(start, start + config.chunk_envs)
            sup = None if supports is None else SupportBoxes(
                supports.pose[sl].to(target), supports.half_extents_m[sl].to(target), supports.valid[sl].to(rm.device))
            chunks.append(_build_chunk(target[sl], rm, sup, config, generator))
        pos, quat, reach, num_valid = (torch.cat(parts) for parts in zip(*chunks))
        if bool((num_valid == 0).any()):
            logger.warning("GORM: %d of %d targets have no feasible base pose", int((num_valid == 0).sum()),
                           num_valid.numel())
        return cls(target, pos, quat, reach, num_valid, config)

    def update(self, env_idx: torch.Tensor, other: GORM) -> None:
        """Replaces the rows ``env_idx`` (partial reset) by those of ``other`` (built for them)."""
        for name in ("target_pose", "position_m", "quaternion", "reachability", "num_valid"):
            getattr(self, name)[env_idx] = getattr(other, name).to(getattr(self, name))
        self._target_inv = invert_pose(self.target_pose)
        self._cache_tables()

    # ------------------------------------------------------------------ per-step queries
    def _raw_distances(self, base_pose_world: torch.Tensor) -> torch.Tensor:
        """``d_k`` for all candidates, without masking envs that have none. Shape: (E, 4, 4) -> (E, K)."""
        rel = self._target_inv @ base_pose_world.to(self.target_pose)
        p = rel[:, :3, 3, None]  # (E, 3, 1)
        q = matrix_to_quaternion(rel[:, :3, :3])[:, :, None]  # (E, 4, 1)
        diff = self._pos_soa[:, 0] - p[:, 0]
        lin_sq = diff * diff
        for c in (1, 2):  # vector components, not envs
            diff = self._pos_soa[:, c] - p[:, c]
            lin_sq.addcmul_(diff, diff)
        dot = self._quat_soa[:, 0] * q[:, 0]
        for c in (1, 2, 3):
            dot.addcmul_(self._quat_soa[:, c], q[:, c].expand_as(dot))
        return lin_sq.sqrt_().add_(torch.acos(dot.abs_().clamp_(max=1.0)), alpha=2.0)

    def distances(self, base_pose_world: torch.Tensor) -> torch.Tensor:
        """``d_k = ||p - p_k|| + angle(R^T R_k)`` to every candidate. Shape: (E, 4, 4) -> (E, K).

        Envs without candidates get ``inf``.
        """
        return self._raw_distances(base_pose_world).masked_fill_((self.num_valid == 0)[:, None], float("inf"))

    def min_distance(self, base_pose_world: torch.Tensor) -> torch.Tensor:
        """Distance from each current base pose to its nearest candidate (``inf`` where there is none).

        Shape: (E, 4, 4) -> (E,).
        """
        d = self._raw_distances(base_pose_world).amin(-1)
        return torch.where(self.num_valid == 0, torch.full_like(d, float("inf")), d)

    def reward(self, base_pose_world: torch.Tensor) -> torch.Tensor:
        """``r_GORM = exp(-(min d)^2)``, in (0, 1]; 0 for envs without candidates. Shape: (E, 4, 4) -> (E,)."""
        return torch.exp(-self.min_distance(base_pose_world).square())

    def nearest(self, base_pose_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Index and world pose of the nearest candidate. Shape: (E, 4, 4) -> (E,), (E, 4, 4)."""
        idx = self.distances(base_pose_world).argmin(-1)
        world = self.candidates_world()
        return idx, world[torch.arange(idx.numel(), device=idx.device), idx]

    def candidates_world(self) -> torch.Tensor:
        """Candidate base poses in the world. Shape: (E, K, 4, 4)."""
        local = make_pose(quaternion_to_matrix(self.quaternion), self.position_m)
        return self.target_pose[:, None] @ local


def _with_ik_fallback(ok: torch.Tensor, reach: torch.Tensor, rot_o: torch.Tensor, p_o: torch.Tensor,
                      config: GORMConfig) -> torch.Tensor:
    """The proposals ``ok`` (feasible, RM >= the fallback threshold) narrowed to those at the RM
    threshold, plus, for targets with fewer than ``ik_fallback_below`` of them, the IK-verified
    ones among their ``ik_fallback_checks`` best. Shape: (E, S) bool."""
    strict = ok & (reach >= config.reachability_threshold)
    needy = torch.nonzero(strict.sum(-1) < config.ik_fallback_below).squeeze(1)
    if needy.numel() == 0:
        return strict
    score = torch.where(ok[needy] & ~strict[needy], reach[needy], torch.full_like(reach[needy], -1.0))
    m = min(config.ik_fallback_checks, score.shape[1])
    top, cols = torch.topk(score, m, dim=-1)
    rows = needy[:, None].expand(-1, m)
    live = top >= 0
    rows, cols = rows[live], cols[live]
    if rows.numel():
        verified = _ik_check(config.ik_fallback_starts)(make_pose(rot_o[rows, cols], p_o[rows, cols]).cpu())
        verified = verified.to(ok.device)
        strict[rows[verified], cols[verified]] = True
    return strict


@lru_cache(maxsize=2)
def _ik_check(num_starts: int):
    """One IK check per start count (building the chain and the collision model takes ~1 s)."""
    from quadwbg_ms.reach.verify import IKReachCheck, IKReachCheckConfig

    return IKReachCheck(config=IKReachCheckConfig(num_starts=num_starts))


def _build_chunk(target: torch.Tensor, rm: ReachabilityMap, supports: SupportBoxes | None,
                 config: GORMConfig, gen: torch.Generator | None) -> tuple[torch.Tensor, ...]:
    """Proposals, filters and selection for a chunk of envs (see the module docstring)."""
    e, s, k = target.shape[0], config.num_proposals, config.num_candidates
    dev, dt = target.device, target.dtype
    rand = lambda *shape: torch.rand(*shape, generator=gen, device=dev, dtype=dt)  # noqa: E731
    lo_p, hi_p = config.pitch_range_rad
    pitch = lo_p + (hi_p - lo_p) * rand(e, s)
    yaw = (2 * rand(e, s) - 1) * math.pi
    rot_b = rot_z(yaw) @ rot_y(pitch)  # (E, S, 3, 3)
    rot_o = rot_b.transpose(-1, -2) @ target[:, None, :3, :3]  # target orientation in the body frame
    ori, _ = rm.orientation_bins(rot_o.reshape(-1, 3, 3), 1)
    ori = ori.view(e, s)
    lists, counts = rm.voxels_by_orientation
    cnt = counts[ori]
    slot = (rand(e, s) * cnt.clamp_min(1)).long().clamp(max=lists.shape[1] - 1)
    vox = lists[ori, slot].clamp_min(0)
    centres = rm.grid.centres(dt, dev)
    p_o = centres[vox] + (rand(e, s, 3) - 0.5) * rm.grid.voxel_size_m
    p_b = target[:, None, :3, 3] - (rot_b @ p_o[..., None]).squeeze(-1)
    base = make_pose(rot_b, p_b)
    # 1. locomotion range: height, trunk above the ground (roll = 0 and pitch by construction)
    body = default_body_spheres()
    lo_h, hi_h = config.height_range_m
    ok = (cnt > 0) & (p_b[..., 2] >= lo_h) & (p_b[..., 2] <= hi_h)
    ok &= body.trunk_min_z(base) >= config.ground_clearance_m
    # the costly filters run on the survivors only (flattened, then scattered back)
    env_i, prop_i = ok.nonzero(as_tuple=True)
    # 3. reachability threshold (exact relative pose, interpolated RM)
    reach = torch.zeros(e, s, dtype=dt, device=dev)
    reach[env_i, prop_i] = rm.reachability(make_pose(rot_o[env_i, prop_i], p_o[env_i, prop_i]))
    fallback = config.ik_fallback_below > 0
    ok &= reach >= (min(config.reachability_threshold, config.ik_fallback_threshold) if fallback
                    else config.reachability_threshold)
    # 2. environment collision
    if supports is not None and bool(supports.valid.any()):
        env_i, prop_i = ok.nonzero(as_tuple=True)
        centres_w, radii = body.world(base[env_i, prop_i])  # (P, M, 3)
        sub = SupportBoxes(supports.pose[env_i], supports.half_extents_m[env_i], supports.valid[env_i])
        hit = spheres_hit_boxes(centres_w[:, None], radii, sub, config.support_margin_m)[:, 0]
        ok[env_i[hit], prop_i[hit]] = False
    if fallback:
        ok = _with_ik_fallback(ok, reach, rot_o, p_o, config)
    # keep K per env: random among the valid ones, then repeat them to fill the K slots
    num_valid = ok.sum(-1)
    kk = min(k, s)
    order = torch.topk(ok.to(dt) + rand(e, s) * 0.5, kk, dim=-1).indices  # valid ones first
    take = torch.arange(k, device=dev)[None].expand(e, k) % num_valid.clamp(1, kk)[:, None]
    pick = torch.gather(order, 1, take)
    rows = torch.arange(e, device=dev)[:, None]
    local = invert_pose(make_pose(rot_o[rows, pick], p_o[rows, pick]))  # T_target^-1 T_base
    return (local[..., :3, 3], matrix_to_quaternion(local[..., :3, :3]), reach[rows, pick],
            num_valid.clamp(max=k))
