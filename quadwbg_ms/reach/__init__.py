"""Reachability of the B1 + Z1: reachability map (RM), tracking sphere, GORM, whole-body workspace.

Pure numpy / torch / pinocchio: nothing here imports sapien or mani_skill.

Typical use::

    from quadwbg_ms.reach import GORM, RMConfig, load_or_build
    rm = load_or_build(RMConfig())                         # cached; ~1-2 min to build once
    r = rm.reachability(target_in_body)                   # (N, 4, 4) -> (N,)
    ok = IKReachCheck()(target_in_body)                   # the same poses, IK-verified (N,) bool
    centre_m, radius_m = load_or_build(RMConfig(ee_frame="camera_link")).tracking_sphere()
    gorm = GORM.build(target_pose_world, rm, supports)    # (E, 4, 4), once per target
    r_gorm = gorm.reward(base_pose_world)                 # (E, 4, 4) -> (E,), each step
"""

from quadwbg_ms.reach.build import build_rm
from quadwbg_ms.reach.chain import ArmChain
from quadwbg_ms.reach.collision import BodyCollisionModel, CollisionConfig, stand_leg_qpos
from quadwbg_ms.reach.config import RMConfig
from quadwbg_ms.reach.gorm import GORM, GORMConfig
from quadwbg_ms.reach.grid import VoxelGrid
from quadwbg_ms.reach.ik import BatchIKResult, IKConfig, solve_ik_batch
from quadwbg_ms.reach.rm import ReachabilityMap, cache_path, description_hash, load_or_build
from quadwbg_ms.reach.supports import BodySpheres, SupportBoxes
from quadwbg_ms.reach.verify import IKReachCheck, IKReachCheckConfig
from quadwbg_ms.reach.workspace import WorkspaceConfig, WorkspaceResult, compute_workspace

__all__ = [
    "ArmChain",
    "BatchIKResult",
    "BodyCollisionModel",
    "BodySpheres",
    "CollisionConfig",
    "GORM",
    "GORMConfig",
    "IKConfig",
    "IKReachCheck",
    "IKReachCheckConfig",
    "RMConfig",
    "ReachabilityMap",
    "SupportBoxes",
    "VoxelGrid",
    "WorkspaceConfig",
    "WorkspaceResult",
    "build_rm",
    "cache_path",
    "compute_workspace",
    "description_hash",
    "load_or_build",
    "solve_ik_batch",
    "stand_leg_qpos",
]
