"""Contacts of the twin's body with the support and the target object: the body is blocked, as in the task.

The kinematic twin has no physics, so without this module the trunk drives through tables and
shelves. In ``QuadWBG-PickUp-v1`` it cannot: the support is a kinematic box, and a body pressed
into it is deflected, often violently (the ``base_5d`` drive integrates its target on while the
trunk is held back), and an arm that sweeps over the table top knocks the object off. A planner
trained without contacts learned to approach through the table's edge (ManiSkill, 0.75 m, seeds
0-99: 40 % mean reachability against 70 % on the twin).

The twin models a contact as a block: a high-level step that would bring a body sphere into an
obstacle, from a pose that touched none, leaves the trunk's planar pose (x, y, yaw) where it was.
The body is covered by :class:`~quadwbg_ms.reach.supports.BodySpheres` (trunk grid and leg
columns, as GORM's feasibility check) plus spheres along the arm at its ready pose
(:func:`arm_spheres_in_body`, where the arm is during the approach); the obstacles are the
support box and the target object's bounding box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from quadwbg_ms.reach.supports import BodySpheres, SupportBoxes, spheres_hit_boxes
from quadwbg_ms.robot import spec

ARM_CHAIN_LINKS = ("link02", "link03", "link04", "link06", "gripper_base", "tcp")
"""Frames along the arm, shoulder to TCP, between which the arm spheres are placed."""


@dataclass(frozen=True)
class ContactBlockingConfig:
    """Whether and how the twin blocks the body at obstacles."""

    enabled: bool = True
    """Block the trunk's planar motion at the support and the object (False: the trunk passes
    through, as the twin did before)."""
    include_object: bool = True
    """The target object's bounding box is an obstacle too (an arm sweeping over the table top)."""
    include_arm: bool = True
    """Spheres along the arm at its ready pose are part of the body."""
    arm_sphere_radius_m: float = 0.05
    """Radius of the arm spheres (the Z1's links are 6-9 cm thick; the gripper about 9 cm wide)."""
    arm_sphere_spacing_m: float = 0.06
    """Spacing of the arm spheres along the chain."""
    margin_m: float = 0.0
    """Extra clearance in the contact test."""


def arm_spheres_in_body(arm_qpos=spec.ARM_READY_QPOS, spacing_m: float = 0.06, urdf_path=None) -> torch.Tensor:
    """Sphere centres along the arm's chain (:data:`ARM_CHAIN_LINKS`) in the trunk frame. Shape: (K, 3)."""
    from quadwbg_ms.paths import robot_urdf_path
    from quadwbg_ms.robot.kinematics import WholeBodyKinematics

    wb = WholeBodyKinematics(urdf_path or robot_urdf_path("legged"))
    joints = np.zeros(20)
    joints[12:18] = np.asarray(arm_qpos, dtype=float)
    poses = wb.link_poses(np.eye(4), joints, ARM_CHAIN_LINKS)
    points = [poses[n][:3, 3] for n in ARM_CHAIN_LINKS]
    centres = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing_m)))
        centres += [a + (b - a) * (k / n) for k in range(1, n + 1)]
    return torch.as_tensor(np.stack(centres), dtype=torch.float32)


class BodyContacts:
    """Whether the body at a base pose touches the env's obstacles.

    Args:
        body: trunk and leg spheres.
        config: which parts and obstacles count.
    """

    def __init__(self, body: BodySpheres, config: ContactBlockingConfig = ContactBlockingConfig()):
        self.body = body
        self.config = config
        self.arm_centres = (arm_spheres_in_body(spacing_m=config.arm_sphere_spacing_m) if config.include_arm
                            else torch.zeros(0, 3))

    def spheres(self, base_pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Body and arm spheres in the world. Shape: (E, 4, 4) -> (E, M, 3), (M,)."""
        centres, radii = self.body.world(base_pose)
        arm = self.arm_centres.to(base_pose)
        arm_world = (base_pose[:, None, :3, :3] @ arm[None, :, :, None]).squeeze(-1) + base_pose[:, None, :3, 3]
        arm_radii = torch.full((len(arm),), self.config.arm_sphere_radius_m, dtype=radii.dtype, device=radii.device)
        return torch.cat([centres, arm_world], 1), torch.cat([radii, arm_radii])

    def touching(self, base_pose: torch.Tensor, obstacles: SupportBoxes) -> torch.Tensor:
        """True where a sphere touches a valid obstacle of its env. Shape: (E, 4, 4) -> (E,) bool."""
        centres, radii = self.spheres(base_pose)
        return spheres_hit_boxes(centres[:, None], radii, obstacles, self.config.margin_m)[:, 0]


def obstacle_boxes(supports: SupportBoxes, object_pose: torch.Tensor | None = None,
                   object_extents_m: torch.Tensor | None = None) -> SupportBoxes:
    """The supports, plus each env's object bounding box when given.

    Args:
        supports: the env's supports (E, B).
        object_pose: object frames (bottom centre). Shape: (E, 4, 4).
        object_extents_m: object bounding-box sizes. Shape: (E, 3).
    """
    if object_pose is None:
        return supports
    box_pose = object_pose.clone()
    box_pose[:, :3, 3] = object_pose[:, :3, 3] + object_pose[:, :3, 2] * object_extents_m[:, 2:] / 2
    return SupportBoxes(torch.cat([supports.pose, box_pose[:, None]], 1),
                        torch.cat([supports.half_extents_m, object_extents_m[:, None] / 2], 1),
                        torch.cat([supports.valid, torch.ones_like(supports.valid[:, :1])], 1))


__all__ = ["ARM_CHAIN_LINKS", "BodyContacts", "ContactBlockingConfig", "arm_spheres_in_body", "obstacle_boxes"]
