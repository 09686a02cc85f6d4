"""Settings of the reachability map: resolution, sampling budget, IK completion, collision."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

from quadwbg_ms.reach.collision import CollisionConfig
from quadwbg_ms.reach.ik import IKConfig
from quadwbg_ms.robot import spec

RM_FORMAT_VERSION = 2
"""Bump when the build or the file layout changes (invalidates caches)."""


@dataclass(frozen=True)
class RMConfig:
    """How the reachability map (RM) of the arm in the body frame is built.

    The RM holds, for every voxel of a position grid and every orientation of a near-uniform
    SO(3) set, whether the bin's centre pose has an IK solution within the joint limits and free
    of collision with the body (*reachable*), and whether some pose in the bin does (*hit*). A
    voxel's reachability index is the fraction of its orientation bins that are reachable
    (Zacharias et al. 2007; Vahrenkamp et al. 2013).
    """

    voxel_size_m: float = 0.05
    """Edge of the position voxels (m)."""
    num_orientations: int = 128
    """Orientation bins per voxel (super-Fibonacci set on SO(3); 128 bins: ~30 deg covering radius)."""
    ee_frame: str = spec.TCP_LINK
    """Frame whose poses the RM holds: ``tcp`` (grasping) or ``camera_link`` (tracking sphere)."""
    num_samples: int = 8_000_000
    """Joint configurations drawn uniformly within the limits for FK sampling."""
    batch_size: int = 262_144
    """Configurations per FK batch."""
    ik_rounds: int = 0
    """Rounds of IK completion (each may seed the next from the bins it filled). Off by default:
    at 5 cm / 128 orientations a round of 300 k problems filled only ~4 % of them (+5 % bins)
    for ~15 s, as FK sampling already seeds nearly every bin whose centre is reachable."""
    ik_orientation_neighbours: int = 6
    """A missed bin is tried when one of this many nearest orientations in its voxel is reachable."""
    ik_max_candidates: int = 300_000
    """Cap on IK problems per round (the most promising bins first, by reachable neighbours)."""
    ik: IKConfig = field(default_factory=lambda: IKConfig(max_iters=25))
    """Batched DLS IK used for completion."""
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    """Arm-body collision model."""
    partial_bin_value: float = 0.25
    """Value a query gives a bin that is hit but whose centre is not reachable (1 if reachable)."""
    seed: int = 0
    """Random seed of the sampler."""

    def key(self, description_hash: str) -> str:
        """Cache key: robot description hash + these settings + the format version."""
        payload = json.dumps({"desc": description_hash, "cfg": asdict(self), "v": RM_FORMAT_VERSION},
                             sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]
