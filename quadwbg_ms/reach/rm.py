"""The reachability map (RM) of the arm in the body frame: storage, caching and batched queries.

Layout: bin ``(v, o)`` holds the poses of the end-effector frame with their position in voxel
``v`` and their orientation nearest to ``orientations[o]``. ``reachable[v, o]``: the bin's centre
pose (voxel centre, bin orientation) has an IK solution within the joint limits and free of
collision with the body; ``hit[v, o]``: some pose of the bin has one (found by FK sampling).

Queries interpolate a bin score ``s = 1`` (reachable), ``lambda`` (hit only; ``partial_bin_value``)
or 0 between voxel centres (trilinear weights ``w_v``) and between the orientation bins near the
query (the 16 bins nearest to its nearest bin, weights ``w_o = max(0, 1 - theta_o / kappa)``,
normalised, ``theta_o`` the geodesic angle to bin ``o``, ``kappa`` twice the set's largest
nearest-neighbour angle)::

    reachability(T) = sum_v sum_o w_v w_o s[v, o]        in [0, 1]

The voxel reachability index is ``D[v] = mean_o reachable[v, o]``; the dexterous workspace is
``{v : D[v] >= threshold}``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from quadwbg_ms.paths import cache_dir, robot_urdf_path
from quadwbg_ms.reach.config import RM_FORMAT_VERSION, RMConfig
from quadwbg_ms.reach.grid import VoxelGrid
from quadwbg_ms.reach.so3 import quaternion_to_matrix

logger = logging.getLogger(__name__)

NEIGHBOUR_TABLE = 16
"""Candidates searched for a query's k nearest bins: the nearest bins of its nearest bin."""


@dataclass
class ReachabilityMap:
    """Reachability of end-effector poses in the body (trunk) frame.

    Attributes:
        grid: the position voxels.
        orientations: orientation bin centres, unit quaternions (w, x, y, z). Shape: (O, 4).
        reachable: bins whose centre pose is reachable. Shape: (V, O) bool.
        hit: bins with some reachable pose (superset of ``reachable``). Shape: (V, O) bool.
        ee_frame: the frame the map is for (``tcp`` or ``camera_link``).
        meta: build settings and figures (config, description hash, timings, counts).
    """

    grid: VoxelGrid
    orientations: torch.Tensor
    reachable: torch.Tensor
    hit: torch.Tensor
    ee_frame: str
    meta: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ derived tables
    @cached_property
    def orientation_kernel_rad(self) -> float:
        """Blend radius ``kappa``: twice the largest nearest-neighbour angle of the set."""
        q = self.orientations.double()
        ang = 2 * torch.acos((q @ q.T).abs().clamp(max=1.0))
        ang.fill_diagonal_(float("inf"))
        return float(2.0 * ang.min(1).values.max())

    @property
    def partial_bin_value(self) -> float:
        return float(self.meta.get("config", {}).get("partial_bin_value", 0.25))

    @cached_property
    def _score_flat(self) -> torch.Tensor:
        """Bin scores ``s`` as uint8 levels ``round(s * 255)`` (a 4x smaller table to gather from)."""
        score = self.reachable.float() + self.partial_bin_value * (self.hit & ~self.reachable).float()
        return torch.round(score.reshape(-1) * 255.0).to(torch.uint8)

    @cached_property
    def _bin_rot_flat(self) -> torch.Tensor:
        """Bin rotation matrices, flattened and transposed. Shape: (9, O)."""
        return quaternion_to_matrix(self.orientations).reshape(-1, 9).T.contiguous()

    @cached_property
    def _bin_rot_rows(self) -> torch.Tensor:
        """Bin rotation matrices, flattened. Shape: (O, 9)."""
        return self._bin_rot_flat.T.contiguous()

    @cached_property
    def _neighbour_table(self) -> torch.Tensor:
        """The NEIGHBOUR_TABLE nearest bins of each bin (itself first). Shape: (O, M)."""
        q = self.orientations.double()
        m = min(NEIGHBOUR_TABLE, q.shape[0])
        return (q @ q.T).abs().argsort(dim=1, descending=True)[:, :m].to(self.device)

    @cached_property
    def voxel_index(self) -> torch.Tensor:
        """Reachability index of each voxel, the fraction of reachable orientations. Shape: (V,)."""
        return self.reachable.float().mean(1)

    def to(self, device: str | torch.device) -> ReachabilityMap:
        """A copy on another device."""
        return ReachabilityMap(self.grid, self.orientations.to(device), self.reachable.to(device),
                               self.hit.to(device), self.ee_frame, dict(self.meta))

    @property
    def device(self) -> torch.device:
        return self.reachable.device

    # ------------------------------------------------------------------ queries
    def orientation_bins(self, rot: torch.Tensor, k: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``k`` nearest orientation bins of rotations and their geodesic angles.

        Shape: (N, 3, 3) -> (N, k) long, (N, k) rad.
        """
        # trace(R_o^T R) = <R_o, R>_F = 1 + 2 cos(theta): one product against all bins
        flat = rot.reshape(-1, 9).to(self._bin_rot_flat.dtype)
        nearest = (flat @ self._bin_rot_flat).argmax(-1)  # (N,)
        if k == 1:
            idx = nearest[:, None]
        else:
            # the k nearest bins of a rotation lie among the NEIGHBOUR_TABLE nearest of its nearest bin
            cand = self._neighbour_table[nearest]  # (N, M)
            scores = (self._bin_rot_rows[cand] * flat[:, None, :]).sum(-1)
            _, pick = _top_k_small(scores, k)
            idx = torch.gather(cand, 1, pick)
        score = (self._bin_rot_rows[idx] * flat[:, None, :]).sum(-1)
        return idx, torch.acos(((score - 1.0) * 0.5).clamp(-1.0, 1.0))

    def orientation_weights(self, rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Blend weights of orientation bins for rotations: the ``M`` bins nearest to the query's
        nearest bin, weighted ``max(0, 1 - theta / kappa)`` and normalised (no sort needed).

        Shape: (N, 3, 3) -> (N, M) long, (N, M) summing to 1.
        """
        flat = rot.reshape(-1, 9).to(self._bin_rot_flat.dtype)
        all_scores = flat @ self._bin_rot_flat  # trace(R_o^T R) for every bin, (N, O)
        cand = self._neighbour_table[_argmax_rows(all_scores)]  # (N, M)
        score = torch.gather(all_scores, 1, cand)
        theta = torch.acos(((score - 1.0) * 0.5).clamp(-1.0, 1.0))
        w = (1.0 - theta / self.orientation_kernel_rad).clamp_min(0.0)
        return cand, w / w.sum(-1, keepdim=True).clamp_min(1e-12)

    def reachability(self, poses: torch.Tensor) -> torch.Tensor:
        """Interpolated reachability of end-effector poses given in the body frame.

        Zero outside the grid. Shape: (N, 4, 4) -> (N,) in [0, 1].
        """
        poses = poses.to(self.device, self.orientations.dtype)
        vox, w_v = self.grid.trilinear(poses[:, :3, 3])  # (N, 8)
        ori, w_o = self.orientation_weights(poses[:, :3, :3])  # (N, M)
        flat = vox.int()[:, :, None] * self.orientations.shape[0] + ori.int()[:, None, :]  # (N, 8, M)
        vals = self._score_flat[flat].to(w_v.dtype)  # (N, 8, M)
        weights = w_v[:, :, None] * w_o[:, None, :]
        return (vals * weights).sum((1, 2)) * (1.0 / 255.0)

    def bin_reachability(self, poses: torch.Tensor) -> torch.Tensor:
        """Score of the bin holding each pose (its voxel, its nearest orientation), no interpolation:
        1 reachable, ``partial_bin_value`` hit only, 0 otherwise or outside the grid. The classic
        oriented-RM lookup (Vahrenkamp et al. 2013); :meth:`reachability` is its smooth version.

        Shape: (N, 4, 4) -> (N,) in [0, 1].
        """
        vox, ori, inside = self.bin_of(poses)
        flat = vox.clamp_min(0) * self.orientations.shape[0] + ori
        score = self._score_flat[flat].to(self.orientations.dtype) * (1.0 / 255.0)
        return torch.where(inside, score, torch.zeros((), dtype=score.dtype, device=score.device))

    def position_index(self, points_m: torch.Tensor) -> torch.Tensor:
        """Trilinearly interpolated voxel reachability index at points (body frame).

        Shape: (N, 3) -> (N,) in [0, 1].
        """
        vox, w_v = self.grid.trilinear(points_m.to(self.device, self.orientations.dtype))
        return (self.voxel_index[vox] * w_v).sum(-1)

    def bin_of(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Voxel, nearest orientation bin and inside-grid flag of poses.

        Shape: (N, 4, 4) -> (N,), (N,), (N,) bool.
        """
        poses = poses.to(self.device, self.orientations.dtype)
        vox, inside = self.grid.voxel_of(poses[:, :3, 3])
        ori, _ = self.orientation_bins(poses[:, :3, :3], 1)
        return vox, ori[:, 0], inside

    def dexterous_mask(self, threshold: float = 0.5) -> torch.Tensor:
        """Voxels of the dexterous workspace, ``D[v] >= threshold``. Shape: (V,) bool."""
        return self.voxel_index >= threshold

    def tracking_sphere(self, threshold: float = 0.2, prefer_point_m: torch.Tensor | None = None
                        ) -> tuple[torch.Tensor, float]:
        """Largest sphere inside the dexterous workspace of this map's frame (paper §III-C).

        The dexterous voxels ``D[v] >= threshold`` are eroded by a Euclidean distance transform;
        the centre is the voxel farthest from any non-dexterous voxel (ties: the one nearest to
        ``prefer_point_m``, default the dexterous voxels' centroid) and the radius is that
        distance less half a voxel. Build the map with ``ee_frame="camera_link"`` for the wrist
        camera's sphere (what the manipulation module uses), ``tcp`` for the gripper's.

        Returns:
            centre in the body frame (3,) in metres, radius in metres.
        """
        from scipy.ndimage import distance_transform_edt

        mask = self.dexterous_mask(threshold).cpu().view(self.grid.shape).numpy()
        if not mask.any():
            raise ValueError(f"no voxel has a reachability index >= {threshold}")
        dist = distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1, 1:-1].reshape(-1)
        centres = self.grid.centres(torch.float64)
        best = torch.from_numpy(np.flatnonzero(dist >= dist.max() - 1e-9))
        ref = centres[torch.from_numpy(mask.reshape(-1))].mean(0) if prefer_point_m is None \
            else torch.as_tensor(prefer_point_m, dtype=torch.float64)
        pick = best[(centres[best] - ref).norm(dim=-1).argmin()]
        radius = (float(dist.max()) - 0.5) * self.grid.voxel_size_m
        return centres[pick], max(radius, 0.0)

    @cached_property
    def voxels_by_orientation(self) -> tuple[torch.Tensor, torch.Tensor]:
        """For each orientation bin, its reachable voxels (padded with -1) and their count.

        Used to invert the map (GORM). Shape: () -> (O, L) long, (O,) long.
        """
        counts = self.reachable.sum(0)
        ori, vox = self.reachable.T.nonzero(as_tuple=True)  # sorted by orientation
        start = torch.cumsum(counts, 0) - counts
        slot = torch.arange(ori.numel(), device=self.device) - start[ori]
        lists = torch.full((counts.numel(), max(int(counts.max()), 1)), -1, dtype=torch.long, device=self.device)
        lists[ori, slot] = vox
        return lists, counts

    # ------------------------------------------------------------------ persistence
    def save(self, path: Path) -> Path:
        """Writes an ``.npz`` (bit-packed bins) and returns its path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, bits=np.packbits(self.reachable.cpu().numpy().reshape(-1)),
                 hit_bits=np.packbits(self.hit.cpu().numpy().reshape(-1)),
                 orientations=self.orientations.cpu().numpy(),
                 header=json.dumps({"grid": asdict(self.grid), "ee_frame": self.ee_frame,
                                    "num_bins": list(self.reachable.shape), "meta": self.meta,
                                    "format": RM_FORMAT_VERSION}))
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path, device: str | torch.device = "cpu") -> ReachabilityMap:
        """Reads a map written by :meth:`save`."""
        with np.load(path) as data:
            header = json.loads(str(data["header"]))
            v, o = header["num_bins"]
            bits = np.unpackbits(data["bits"], count=v * o).astype(bool).reshape(v, o)
            hit = np.unpackbits(data["hit_bits"], count=v * o).astype(bool).reshape(v, o)
            orientations = torch.from_numpy(data["orientations"])
        g = header["grid"]
        grid = VoxelGrid(tuple(g["origin_m"]), g["voxel_size_m"], tuple(g["shape"]))
        return cls(grid, orientations.to(device), torch.from_numpy(bits).to(device),
                   torch.from_numpy(hit).to(device), header["ee_frame"], header["meta"])


def _argmax_rows(scores: torch.Tensor) -> torch.Tensor:
    """Row-wise argmax of scores in [-1, 3] (traces of rotation products), up to 1e-3.

    The CPU ``argmax`` along rows is ~20x slower than ``amax``; the index is packed into the
    key ``round(1024 (score + 1)) * O + j`` (exact in float32 for O <= 2048), whose ``amax``
    gives the bin, ties within 1e-3 broken by the higher index.

    Shape: (N, O) -> (N,) long.
    """
    num = scores.shape[-1]
    positions = torch.arange(num, dtype=scores.dtype, device=scores.device)
    key = torch.round((scores + 1.0) * 1024.0) * num + positions
    return torch.remainder(key.amax(-1), num).long()


def _top_k_small(scores: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.topk`` for a small ``k``: ``k`` rounds of ``amax``, the index of the maximum read
    off its mask by a product with ``0..M-1`` (on the CPU, ``topk``/``argmax`` along a row are
    10-20x slower than ``amax``). Exact ties (measure zero for real poses) would merge indices;
    they are clamped into range.

    Shape: (N, M) -> (N, k), (N, k) long.
    """
    positions = torch.arange(scores.shape[-1], dtype=scores.dtype, device=scores.device)
    vals, idxs = [], []
    work = scores
    for _ in range(k):  # k is 1..8, not a loop over samples
        val = work.amax(dim=-1, keepdim=True)
        is_max = work >= val
        idx = (is_max.to(scores.dtype) @ positions).round().long().clamp(max=scores.shape[-1] - 1)
        vals.append(val)
        idxs.append(idx[:, None])
        work = work.masked_fill(is_max, float("-inf"))
    return torch.cat(vals, -1), torch.cat(idxs, -1)


def description_hash() -> str:
    """Hash of the robot description the RM is built from (build inputs + processed URDF)."""
    from quadwbg_ms.robot.description import source_hash

    h = hashlib.sha256(source_hash().encode())
    h.update(robot_urdf_path("legged").read_bytes())
    return h.hexdigest()[:16]


def cache_path(config: RMConfig, root: Path | None = None) -> Path:
    """Where the RM of ``config`` is cached: ``<cache>/reach/rm_<frame>_<key>.npz``."""
    root = Path(root) if root is not None else cache_dir()
    return root / "reach" / f"rm_{config.ee_frame}_{config.key(description_hash())}.npz"


def load_or_build(config: RMConfig = RMConfig(), cache_root: Path | None = None, force: bool = False,
                  device: str | torch.device = "cpu", progress: bool = True) -> ReachabilityMap:
    """Loads the cached RM of ``config`` or builds and caches it.

    Args:
        config: resolution, budget and frame of the map.
        cache_root: cache folder (default :func:`quadwbg_ms.paths.cache_dir`).
        force: rebuild even when a cache exists.
        device: where the returned map lives.
        progress: show a tqdm bar while building.
    """
    path = cache_path(config, cache_root)
    if path.exists() and not force:
        t0 = time.perf_counter()
        rm = ReachabilityMap.load(path, device)
        logger.info("loaded RM %s in %.3f s", path.name, time.perf_counter() - t0)
        return rm
    from quadwbg_ms.reach.build import build_rm

    rm = build_rm(config, progress=progress)
    rm.meta["description_hash"] = description_hash()
    rm.save(path)
    logger.info("cached RM at %s", path)
    return rm.to(device)
