"""Whole-body workspace (paper §IV-A, "Whole-body workspace"): convex hulls of grasp-target positions.

* **Arm**: positions the TCP reaches (some orientation, joint limits, no collision with the body)
  with the trunk at the nominal pose: height ``h0``, pitch 0.
* **Whole body**: the union over the 5D controller's body poses, heights ``h`` in the height
  range and pitches ``theta`` in the pitch range (roll 0).

Both are expressed in the ground frame under the trunk (z = 0 on the floor) and cut to
``z >= min_target_z_m`` (a grasp target lies on or above the floor). With ``H_X`` the hull of
the FK-sampled TCP positions in the body frame, the hulls are::

    arm   = hull( clip( T(h0, 0) H_X ) )
    whole = hull( U_{h, theta} clip( T(h, theta) H_X ) ),   T(h, theta) = [Ry(theta), (0, 0, h)]

where ``clip`` keeps the hull vertices above the floor plus the crossings of the hull's edges
with it (exact clipping of a convex polytope by a plane).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import ConvexHull

from quadwbg_ms.reach.chain import ArmChain
from quadwbg_ms.reach.collision import BodyCollisionModel, CollisionConfig
from quadwbg_ms.robot import spec

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkspaceConfig:
    """Settings of the workspace comparison."""

    num_samples: int = 400_000
    """FK samples of the arm (uniform in the joint limits; colliding ones dropped)."""
    nominal_height_m: float = spec.NOMINAL_BASE_HEIGHT_M
    """Trunk height of the arm-only workspace."""
    height_range_m: tuple[float, float] = spec.BODY_HEIGHT_RANGE_M
    pitch_range_rad: tuple[float, float] = spec.BODY_PITCH_RANGE_RAD
    num_heights: int = 9
    """Heights sampled evenly over the range (ends included)."""
    num_pitches: int = 9
    """Pitches sampled evenly over the range (ends included)."""
    min_target_z_m: float = 0.0
    """Lowest grasp target height (the floor)."""
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    seed: int = 0


@dataclass
class WorkspaceResult:
    """Hull figures of both workspaces (m^3, m^2) and their hull points (ground frame)."""

    arm_volume_m3: float
    arm_area_m2: float
    whole_body_volume_m3: float
    whole_body_area_m2: float
    arm_points_m: np.ndarray
    """Points whose hull is the arm workspace. Shape: (P, 3)."""
    whole_body_points_m: np.ndarray
    """Points whose hull is the whole-body workspace. Shape: (Q, 3)."""
    num_valid_samples: int

    @property
    def volume_gain(self) -> float:
        return self.whole_body_volume_m3 / self.arm_volume_m3 - 1.0

    @property
    def area_gain(self) -> float:
        return self.whole_body_area_m2 / self.arm_area_m2 - 1.0


def tcp_positions(config: WorkspaceConfig) -> np.ndarray:
    """Collision-free FK samples of the TCP position in the body frame. Shape: (N, 3)."""
    chain = ArmChain.from_kinematics().to(dtype=torch.float32)
    collision = BodyCollisionModel(chain, config.collision)
    gen = torch.Generator().manual_seed(config.seed)
    out = []
    for start in range(0, config.num_samples, 100_000):
        q = chain.sample_uniform(min(100_000, config.num_samples - start), gen)
        jp = chain.joint_poses(q)
        free = ~collision.in_collision(jp)
        out.append(chain.frame_pose(jp[free], spec.TCP_LINK)[:, :3, 3])
    return torch.cat(out).double().numpy()


def clip_hull(vertices: np.ndarray, hull: ConvexHull, pose: np.ndarray, min_z: float) -> np.ndarray:
    """Vertices of ``pose @ hull`` cut to ``z >= min_z`` (kept vertices + edge crossings).

    Shape: (N, 3) body-frame points, their hull, a 4x4 pose -> (P, 3).
    """
    pts = hull.points @ pose[:3, :3].T + pose[:3, 3]
    edges = np.concatenate([hull.simplices[:, [0, 1]], hull.simplices[:, [1, 2]], hull.simplices[:, [2, 0]]])
    a, b = pts[edges[:, 0]], pts[edges[:, 1]]
    cross = (a[:, 2] - min_z) * (b[:, 2] - min_z) < 0
    t = (min_z - a[cross, 2]) / (b[cross, 2] - a[cross, 2])
    inter = a[cross] + t[:, None] * (b[cross] - a[cross])
    keep = pts[hull.vertices][pts[hull.vertices, 2] >= min_z]
    return np.concatenate([keep, inter])


def body_pose(height_m: float, pitch_rad: float) -> np.ndarray:
    """Trunk pose in the ground frame: ``[Ry(pitch), (0, 0, height)]`` (4x4)."""
    c, s = np.cos(pitch_rad), np.sin(pitch_rad)
    pose = np.eye(4)
    pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    pose[2, 3] = height_m
    return pose


def compute_workspace(config: WorkspaceConfig = WorkspaceConfig(),
                      points_body_m: np.ndarray | None = None) -> WorkspaceResult:
    """Convex-hull volume and area of the arm-only and whole-body workspaces.

    Args:
        config: sampling and the body pose ranges.
        points_body_m: reachable TCP positions in the body frame (N, 3); default: FK samples.
    """
    pts = tcp_positions(config) if points_body_m is None else np.asarray(points_body_m, float)
    hull = ConvexHull(pts)
    arm_pts = clip_hull(pts, hull, body_pose(config.nominal_height_m, 0.0), config.min_target_z_m)
    arm = ConvexHull(arm_pts)
    parts = [clip_hull(pts, hull, body_pose(h, th), config.min_target_z_m)
             for h in np.linspace(*config.height_range_m, config.num_heights)
             for th in np.linspace(*config.pitch_range_rad, config.num_pitches)]
    whole_pts = np.concatenate(parts)
    whole = ConvexHull(whole_pts)
    logger.info("workspace: arm %.3f m3 / %.3f m2, whole body %.3f m3 / %.3f m2", arm.volume, arm.area,
                whole.volume, whole.area)
    return WorkspaceResult(arm.volume, arm.area, whole.volume, whole.area, arm_pts[arm.vertices],
                           whole_pts[whole.vertices], len(pts))
