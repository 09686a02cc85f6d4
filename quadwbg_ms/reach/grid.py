"""Axis-aligned voxel grid of the reachability map, and its trilinear interpolation stencil."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class VoxelGrid:
    """Voxels of edge ``voxel_size_m``; voxel ``(i, j, k)`` has its centre at
    ``origin_m + (i + 1/2, j + 1/2, k + 1/2) * voxel_size_m``; linear index ``(i * ny + j) * nz + k``.
    """

    origin_m: tuple[float, float, float]
    """Corner of voxel (0, 0, 0) in the body frame (m)."""
    voxel_size_m: float
    shape: tuple[int, int, int]

    @classmethod
    def around(cls, points_m: torch.Tensor, voxel_size_m: float, pad_voxels: int = 1) -> VoxelGrid:
        """Smallest grid, aligned to multiples of the voxel size, holding the points (N, 3) plus a pad."""
        lo = torch.floor(points_m.min(0).values / voxel_size_m) - pad_voxels
        hi = torch.ceil(points_m.max(0).values / voxel_size_m) + pad_voxels
        shape = tuple(int(v) for v in (hi - lo).tolist())
        return cls(tuple(float(v) * voxel_size_m for v in lo.tolist()), voxel_size_m, shape)

    @property
    def num_voxels(self) -> int:
        return self.shape[0] * self.shape[1] * self.shape[2]

    def origin(self, like: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(self.origin_m, dtype=like.dtype, device=like.device)

    def voxel_of(self, points_m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Linear index of the voxel holding each point and whether it is inside the grid.

        Shape: (..., 3) -> (...) long, (...) bool (index 0 where outside).
        """
        ijk = torch.floor((points_m - self.origin(points_m)) / self.voxel_size_m).long()
        return self._linear(ijk)

    def _linear(self, ijk: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        dims = torch.as_tensor(self.shape, device=ijk.device)
        inside = ((ijk >= 0) & (ijk < dims)).all(-1)
        ijk = torch.where(inside[..., None], ijk, torch.zeros_like(ijk))
        return (ijk[..., 0] * self.shape[1] + ijk[..., 1]) * self.shape[2] + ijk[..., 2], inside

    def centres(self, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu") -> torch.Tensor:
        """Centres of all voxels in linear order. Shape: (V, 3)."""
        axes = [torch.arange(n, dtype=dtype, device=device) for n in self.shape]
        ijk = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)
        return torch.as_tensor(self.origin_m, dtype=dtype, device=device) + (ijk + 0.5) * self.voxel_size_m

    def trilinear(self, points_m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The 8 voxels around each point (between voxel centres) and their trilinear weights.

        Per axis, with ``u = (p - origin) / size - 1/2``, ``b = floor(u)``, ``f = u - b``: the
        voxels ``b`` and ``b + 1`` with weights ``1 - f`` and ``f``; voxels outside the grid get
        weight 0 (their index is clamped into the grid). The 8 weights are the products over the
        axes and sum to 1 deep inside the grid.

        Shape: (N, 3) -> (N, 8) long, (N, 8) float.
        """
        u = (points_m - self.origin(points_m)) / self.voxel_size_m - 0.5
        base = torch.floor(u)
        frac = u - base
        base = base.long()
        idx, wts = [], []
        for axis, n in enumerate(self.shape):  # the 3 axes
            b = base[:, axis]
            pair = torch.stack([b, b + 1], dim=-1)  # (N, 2)
            w = torch.stack([1.0 - frac[:, axis], frac[:, axis]], dim=-1)
            wts.append(w * ((pair >= 0) & (pair < n)))
            idx.append(pair.clamp(0, n - 1))
        ny, nz = self.shape[1], self.shape[2]
        lin = (idx[0][:, :, None, None] * ny + idx[1][:, None, :, None]) * nz + idx[2][:, None, None, :]
        w = wts[0][:, :, None, None] * wts[1][:, None, :, None] * wts[2][:, None, None, :]
        return lin.reshape(-1, 8), w.reshape(-1, 8)
