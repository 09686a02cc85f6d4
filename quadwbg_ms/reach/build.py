"""Builds the reachability map: FK sampling for seeds, IK at the bin centres, IK completion.

1. **FK sampling.** Joint vectors ``q ~ U(lower, upper)`` in batches; FK gives the pose of the
   end-effector frame, hence a bin ``(voxel, nearest orientation)``. Only samples that land in a
   bin not yet hit are collision-checked (one per bin per batch), so the expensive check runs
   on a shrinking share of the samples as the map fills. A collision-free sample marks its bin
   *hit* (some pose in the bin is reachable) and is kept as the bin's seed.
2. **IK at the bin centres.** Every hit bin gets a DLS IK problem towards its centre pose (voxel
   centre, bin orientation) from its seed; a solution within the joint limits and free of
   collision marks the bin *reachable* (Vahrenkamp-style: the bin's representative pose has a
   valid IK solution). With 5 cm / ~30 deg bins about half of the hit bins pass: the Z1's joint
   limits cut through many bins.
3. **IK completion.** A bin not reachable yet, next to a reachable one (a 6-neighbour voxel with
   the same orientation, or one of the nearest orientations of the same voxel), is tried from
   that neighbour's centre solution; ``ik_rounds`` rounds, each seeding the next.
"""

from __future__ import annotations

import logging
import time

import torch
from tqdm.auto import tqdm

from quadwbg_ms.reach.chain import ArmChain
from quadwbg_ms.reach.collision import BodyCollisionModel
from quadwbg_ms.reach.config import RMConfig
from quadwbg_ms.reach.grid import VoxelGrid
from quadwbg_ms.reach.ik import solve_ik_batch
from quadwbg_ms.reach.rm import ReachabilityMap
from quadwbg_ms.reach.so3 import make_pose, quaternion_to_matrix, super_fibonacci_quaternions

logger = logging.getLogger(__name__)

_DTYPE = torch.float32


class _Builder:
    """Mutable state of one build: the bins, one seed configuration per reachable bin."""

    def __init__(self, config: RMConfig):
        self.config = config
        self.chain = ArmChain.from_kinematics().to(dtype=_DTYPE)
        self.collision = BodyCollisionModel(self.chain, config.collision)
        self.gen = torch.Generator().manual_seed(config.seed)
        self.orientations = super_fibonacci_quaternions(config.num_orientations, _DTYPE)
        self._bin_rot_flat = quaternion_to_matrix(self.orientations).reshape(-1, 9).T.contiguous()
        probe = self.chain.fk(self.chain.sample_uniform(200_000, self.gen), config.ee_frame)[:, :3, 3]
        self.grid = VoxelGrid.around(probe, config.voxel_size_m, pad_voxels=2)
        self.num_bins = self.grid.num_voxels * config.num_orientations
        self.marked = torch.zeros(self.num_bins, dtype=torch.bool)  # hit by a collision-free sample
        self.centre_ok = torch.zeros(self.num_bins, dtype=torch.bool)  # centre pose has an IK solution
        self.tried = torch.zeros(self.num_bins, dtype=torch.uint8)  # centre IK attempts
        self.seeds = torch.zeros(self.num_bins, self.chain.num_joints, dtype=torch.float16)
        self.stats = {"fk_samples": 0, "fk_collision_checks": 0, "fk_outside_grid": 0,
                      "centre_ik_problems": 0, "centre_ik_solved": 0, "ik_problems": 0, "ik_filled": 0}

    def bins_of(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Bin ids of poses and whether they lie in the grid. Shape: (N, 4, 4) -> (N,), (N,)."""
        vox, inside = self.grid.voxel_of(poses[:, :3, 3])
        # nearest bin: max |<q, q_o>|  <=>  min angle  <=>  max trace(R_o^T R) = <R_o, R>_F
        ori = (poses[:, :3, :3].reshape(-1, 9) @ self._bin_rot_flat).argmax(-1)
        return vox * self.config.num_orientations + ori, inside

    def mark_free(self, q: torch.Tensor, bins: torch.Tensor, joint_poses: torch.Tensor) -> int:
        """Collision-checks configurations and marks the bins of the free ones; returns how many."""
        free = ~self.collision.in_collision(joint_poses)
        self.marked[bins[free]] = True
        self.seeds[bins[free]] = q[free].to(torch.float16)
        return int(free.sum())

    # ------------------------------------------------------------------ FK sampling
    def fk_sampling(self, progress: bool) -> None:
        cfg = self.config
        num_batches = -(-cfg.num_samples // cfg.batch_size)
        bar = tqdm(range(num_batches), desc="RM: FK sampling", unit="batch", disable=not progress)
        for _ in bar:
            q = self.chain.sample_uniform(cfg.batch_size, self.gen)
            bins, inside = self.bins_of(self.chain.fk_lean(q, cfg.ee_frame))
            self.stats["fk_samples"] += q.shape[0]
            self.stats["fk_outside_grid"] += int((~inside).sum())
            new = inside & ~self.marked[bins]
            idx = new.nonzero().squeeze(-1)
            if idx.numel() == 0:
                continue
            # one sample per new bin: first occurrence after a sort by bin id
            sorted_bins, order = torch.sort(bins[idx], stable=True)
            first = torch.ones_like(sorted_bins, dtype=torch.bool)
            first[1:] = sorted_bins[1:] != sorted_bins[:-1]
            pick = idx[order[first]]
            self.stats["fk_collision_checks"] += pick.numel()
            self.mark_free(q[pick], bins[pick], self.chain.joint_poses(q[pick]))
            bar.set_postfix(reachable_bins=int(self.marked.sum()))

    # ------------------------------------------------------------------ IK at bin centres
    def solve_centres(self, bins: torch.Tensor, seed_bins: torch.Tensor, desc: str, progress: bool) -> int:
        """IK towards the centre poses of ``bins`` from the seeds of ``seed_bins``; marks the solved
        ones reachable (and hit) and stores their solutions as seeds. Returns how many."""
        cfg = self.config
        num_o = cfg.num_orientations
        centres = self.grid.centres(_DTYPE)
        rots = quaternion_to_matrix(self.orientations)
        solved = 0
        chunks = torch.split(torch.arange(bins.numel()), cfg.batch_size)
        bar = tqdm(chunks, desc=desc, unit="batch", disable=not progress)
        for chunk in bar:
            b = bins[chunk]
            target = make_pose(rots[b % num_o], centres[b // num_o])
            res = solve_ik_batch(self.chain, target, self.seeds[seed_bins[chunk]].to(_DTYPE), cfg.ik,
                                 cfg.ee_frame)
            self.tried[b] += 1
            ok = res.success.nonzero().squeeze(-1)
            if ok.numel():
                q_ok = res.qpos[ok]
                free = ~self.collision.in_collision(self.chain.joint_poses(q_ok))
                good = b[ok[free]]
                self.centre_ok[good] = True
                self.marked[good] = True
                self.seeds[good] = q_ok[free].to(torch.float16)
                solved += int(free.sum())
            bar.set_postfix(solved=solved)
        return solved

    def completion_candidates(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Bins not reachable, tried fewer than twice, next to a reachable bin:
        (bin ids, seed bin ids, number of reachable neighbours)."""
        cfg = self.config
        num_o = cfg.num_orientations
        good = self.centre_ok.view(*self.grid.shape, num_o)
        seed_of = torch.full(good.shape, -1, dtype=torch.long)
        support = torch.zeros(good.shape, dtype=torch.int16)
        ids = torch.arange(self.num_bins).view(good.shape)
        for axis in range(3):  # voxel neighbours, same orientation
            for step in (1, -1):
                shifted = torch.roll(good, step, dims=axis)
                src = torch.roll(ids, step, dims=axis)
                edge = [slice(None)] * 4
                edge[axis] = 0 if step == 1 else -1
                shifted[tuple(edge)] = False
                support += shifted
                seed_of = torch.where((seed_of < 0) & shifted, src, seed_of)
        q = self.orientations.double()
        nbr = (q @ q.T).abs().argsort(dim=1, descending=True)[:, 1 : cfg.ik_orientation_neighbours + 1]
        for k in range(nbr.shape[1]):  # orientation neighbours, same voxel
            shifted = good[..., nbr[:, k]]
            support += shifted
            seed_of = torch.where((seed_of < 0) & shifted, ids[..., nbr[:, k]], seed_of)
        cand = (~good) & (seed_of >= 0) & (self.tried.view(good.shape) < 2)
        bins = cand.reshape(-1).nonzero().squeeze(-1)
        return bins, seed_of.reshape(-1)[bins], support.reshape(-1)[bins]

    def centre_ik(self, progress: bool) -> None:
        hit = self.marked.nonzero().squeeze(-1)
        solved = self.solve_centres(hit, hit, "RM: IK at bin centres", progress)
        self.stats["centre_ik_problems"] += int(hit.numel())
        self.stats["centre_ik_solved"] += solved

    def ik_completion(self, progress: bool) -> None:
        cfg = self.config
        for rnd in range(cfg.ik_rounds):
            bins, seed_bins, support = self.completion_candidates()
            if bins.numel() > cfg.ik_max_candidates:
                keep = torch.topk(support.float() + torch.rand(bins.numel(), generator=self.gen),
                                  cfg.ik_max_candidates).indices
                bins, seed_bins = bins[keep], seed_bins[keep]
            filled = self.solve_centres(bins, seed_bins, f"RM: IK completion {rnd + 1}/{cfg.ik_rounds}",
                                        progress)
            self.stats["ik_problems"] += int(bins.numel())
            self.stats["ik_filled"] += filled
            logger.info("IK completion round %d: %d problems, %d bins filled", rnd + 1, bins.numel(), filled)


def build_rm(config: RMConfig = RMConfig(), progress: bool = True,
             num_threads: int | None = 1) -> ReachabilityMap:
    """Builds the RM of ``config`` (no caching; see :func:`quadwbg_ms.reach.rm.load_or_build`).

    Args:
        config: resolution and budget.
        progress: show tqdm bars.
        num_threads: torch intra-op threads during the build (restored after). One thread is
            the default: the build is a stream of small elementwise ops, and on a shared 2-core
            machine a second thread mostly adds spin-waiting (measured: 2-5x slower FK).
    """
    previous_threads = torch.get_num_threads()
    if num_threads:
        torch.set_num_threads(num_threads)
    try:
        return _build(config, progress)
    finally:
        torch.set_num_threads(previous_threads)


def _build(config: RMConfig, progress: bool) -> ReachabilityMap:
    t0 = time.perf_counter()
    builder = _Builder(config)
    builder.fk_sampling(progress)
    t_fk = time.perf_counter() - t0
    hit_fk = int(builder.marked.sum())
    builder.centre_ik(progress)
    builder.ik_completion(progress)
    elapsed = time.perf_counter() - t0
    shape = (builder.grid.num_voxels, config.num_orientations)
    reachable = builder.centre_ok.view(shape).clone()
    hit = builder.marked.view(shape).clone()
    meta = {
        "config": _config_dict(config),
        "build_time_s": elapsed,
        "fk_time_s": t_fk,
        "hit_bins_fk": hit_fk,
        "hit_bins": int(hit.sum()),
        "reachable_bins": int(reachable.sum()),
        "num_bins": builder.num_bins,
        "torch_threads": torch.get_num_threads(),
        **builder.stats,
    }
    logger.info("RM built in %.1f s: %d of %d bins reachable at their centre, %d hit", elapsed,
                meta["reachable_bins"], builder.num_bins, meta["hit_bins"])
    return ReachabilityMap(builder.grid, builder.orientations, reachable, hit, config.ee_frame, meta)


def _config_dict(config: RMConfig) -> dict:
    from dataclasses import asdict

    return asdict(config)
