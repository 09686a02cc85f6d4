"""Collision of candidate base poses with the environment: supports as boxes, the robot as spheres.

The robot at a base pose (trunk frame in the world, roll 0) is covered by

* spheres filling the trunk's collision box (from the URDF), and
* one vertical column of spheres per leg, from the hip (thigh joint, from the URDF) straight down
  to the ground, whatever the leg posture (the feet stand under the hips).

A support (table top, shelf, box) is an oriented box; a sphere ``(c, r)`` collides with it when
``|max(|R^T (c - t)| - h, 0)| < r + margin``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from quadwbg_ms.paths import robot_urdf_path
from quadwbg_ms.reach.collision import _collision_shapes
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.kinematics import WholeBodyKinematics


@dataclass
class SupportBoxes:
    """Boxes of the environment, per env, padded to a common count.

    Attributes:
        pose: box frames in the world. Shape: (E, B, 4, 4).
        half_extents_m: half sizes along the box axes. Shape: (E, B, 3).
        valid: real boxes (False for padding). Shape: (E, B) bool.
    """

    pose: torch.Tensor
    half_extents_m: torch.Tensor
    valid: torch.Tensor

    def rows(self, index: torch.Tensor) -> SupportBoxes:
        """The boxes of some envs: ``index`` a bool mask or indices (which may repeat). Shape: (E,) -> (M,) envs."""
        return SupportBoxes(self.pose[index], self.half_extents_m[index], self.valid[index])

    @classmethod
    def from_aabb(cls, lower_m: torch.Tensor, upper_m: torch.Tensor, valid: torch.Tensor | None = None
                  ) -> SupportBoxes:
        """Axis-aligned boxes from corners. Shape: (E, B, 3), (E, B, 3) -> boxes."""
        pose = torch.eye(4, dtype=lower_m.dtype, device=lower_m.device).repeat(*lower_m.shape[:2], 1, 1)
        pose[..., :3, 3] = (lower_m + upper_m) / 2
        valid = torch.ones(lower_m.shape[:2], dtype=torch.bool, device=lower_m.device) if valid is None else valid
        return cls(pose, (upper_m - lower_m) / 2, valid)

    @classmethod
    def table(cls, centre_xy_m: torch.Tensor, size_xy_m: tuple[float, float], height_m: torch.Tensor,
              top_thickness_m: float | None = None) -> SupportBoxes:
        """One box per env standing on the floor (``top_thickness_m=None``: solid to the floor).

        Shape: (E, 2), (E,) -> boxes with B = 1.
        """
        half = torch.tensor(size_xy_m, dtype=centre_xy_m.dtype, device=centre_xy_m.device) / 2
        lo_z = height_m - top_thickness_m if top_thickness_m is not None else torch.zeros_like(height_m)
        lower = torch.cat([centre_xy_m - half, lo_z[:, None]], -1)[:, None]
        upper = torch.cat([centre_xy_m + half, height_m[:, None]], -1)[:, None]
        return cls.from_aabb(lower, upper, (height_m > 0)[:, None])


class BodySpheres:
    """Spheres covering the trunk and the leg columns at a base pose.

    Args:
        trunk_sphere_spacing_m: spacing of the trunk's sphere grid.
        leg_radius_m: radius of the leg column spheres.
        leg_spheres: spheres per leg column.
        urdf_path: processed URDF; default: the legged description.
    """

    def __init__(self, trunk_sphere_spacing_m: float = 0.15, leg_radius_m: float = 0.06,
                 leg_spheres: int = 6, urdf_path: Path | None = None):
        urdf_path = urdf_path or robot_urdf_path("legged")
        (origin, tag, attr), = _collision_shapes(urdf_path)[spec.BODY_LINK]
        if tag != "box":
            raise ValueError("the trunk collision shape is expected to be a box")
        half = np.array([float(v) for v in attr["size"].split()]) / 2
        self.trunk_half_m = torch.as_tensor(half, dtype=torch.float32)
        self.trunk_origin = torch.as_tensor(origin, dtype=torch.float32)
        # a grid of spheres of radius rho covers the box when the spacing is <= 2 rho / sqrt(3)
        counts = [max(1, math.ceil(2 * h / trunk_sphere_spacing_m)) for h in half]
        axes = [np.linspace(-h + h / n, h - h / n, n) for h, n in zip(half, counts)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        cell = 2 * half / counts
        self.trunk_radius_m = float(np.linalg.norm(cell) / 2)
        self.trunk_centres = torch.as_tensor(grid @ origin[:3, :3].T + origin[:3, 3], dtype=torch.float32)
        wb = WholeBodyKinematics(urdf_path)
        thighs = wb.link_poses(np.eye(4), np.zeros(20), [f"{leg}_thigh" for leg in spec.LEG_NAMES])
        self.hips = torch.as_tensor(np.stack([p[:3, 3] for p in thighs.values()]), dtype=torch.float32)
        self.leg_radius_m = leg_radius_m
        self.leg_spheres = leg_spheres

    def world(self, base_pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sphere centres and radii in the world. Shape: (..., 4, 4) -> (..., M, 3), (M,)."""
        rot, pos = base_pose[..., :3, :3], base_pose[..., :3, 3]
        dev, dt = base_pose.device, base_pose.dtype
        trunk = (rot[..., None, :, :] @ self.trunk_centres.to(dev, dt)[:, :, None]).squeeze(-1) + pos[..., None, :]
        hips = (rot[..., None, :, :] @ self.hips.to(dev, dt)[:, :, None]).squeeze(-1) + pos[..., None, :]
        frac = torch.linspace(0.0, 1.0, self.leg_spheres, device=dev, dtype=dt)
        legs = hips[..., :, None, :].repeat_interleave(self.leg_spheres, dim=-2).clone()
        bottom = self.leg_radius_m
        legs[..., 2] = hips[..., :, None, 2] * (1 - frac) + bottom * frac
        legs = legs.flatten(-3, -2)
        radii = torch.cat([torch.full((trunk.shape[-2],), self.trunk_radius_m),
                           torch.full((legs.shape[-2],), self.leg_radius_m)]).to(dev, dt)
        return torch.cat([trunk, legs], dim=-2), radii

    def trunk_min_z(self, base_pose: torch.Tensor) -> torch.Tensor:
        """Lowest corner of the trunk box above the ground. Shape: (..., 4, 4) -> (...)."""
        signs = torch.tensor([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)],
                             dtype=base_pose.dtype, device=base_pose.device)
        corners = signs * self.trunk_half_m.to(base_pose) + self.trunk_origin[:3, 3].to(base_pose)
        z = (base_pose[..., None, 2, :3] * corners).sum(-1) + base_pose[..., None, 2, 3]
        return z.min(-1).values


@lru_cache(maxsize=1)
def default_body_spheres() -> BodySpheres:
    """One default :class:`BodySpheres` per process (reads the URDF once)."""
    return BodySpheres()


def spheres_hit_boxes(centres: torch.Tensor, radii: torch.Tensor, boxes: SupportBoxes,
                      margin_m: float) -> torch.Tensor:
    """Whether any sphere of each pose touches any valid box of its env.

    Args:
        centres: sphere centres. Shape: (E, P, M, 3) for E envs, P poses per env, M spheres.
        radii: Shape: (M,).
        boxes: the env's boxes (E, B).
        margin_m: extra clearance.

    Returns:
        Shape: (E, P) bool.
    """
    rot_t = boxes.pose[:, :, :3, :3].transpose(-1, -2)  # (E, B, 3, 3)
    rel = centres[:, :, :, None, :] - boxes.pose[:, None, None, :, :3, 3]  # (E, P, M, B, 3)
    local = (rot_t[:, None, None] @ rel[..., None]).squeeze(-1)
    gap_sq = (local.abs() - boxes.half_extents_m[:, None, None]).clamp_min(0).square().sum(-1)
    touch = gap_sq < (radii[None, None, :, None] + margin_m) ** 2
    return (touch & boxes.valid[:, None, None, :]).flatten(2).any(-1)
