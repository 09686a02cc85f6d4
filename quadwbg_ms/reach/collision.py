"""Batched self-collision check of the Z1 arm against the B1 body, from the URDF's collision shapes.

Model (all from the processed URDF, nothing hard-coded):

* the moving arm links (``link02`` .. ``link06``, gripper, fingers, wrist camera) are covered by
  spheres: a cylinder of radius ``r`` and length ``l`` by ``ceil(l / r) + 1`` spheres of radius
  ``r`` on its axis; a box by spheres on its longest axis with the radius of its cross-section's
  circumscribed circle (conservative);
* the body is a set of oriented boxes: the trunk, the arm base ``link00`` and the legs (hips,
  thighs, calves, feet) posed at the stand of a given trunk height (feet under the hips),
  cylinders and spheres replaced by their bounding boxes (conservative);
* arm self-collision: the gripper group (gripper, fingers, camera) against ``link02`` (upper arm)
  and ``link00``.

A sphere ``(c, r)`` hits a box ``(R, t, h)`` when ``|max(|R^T (c - t)| - h, 0)| < r + margin``.
Fingers are taken closed (the URDF's neutral finger positions).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import torch

from quadwbg_ms.paths import robot_urdf_path
from quadwbg_ms.reach.chain import ArmChain
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.kinematics import WholeBodyKinematics

ARM_SPHERE_LINKS = ("link02", "link03", "link04", "link06", "gripper_base", "left_finger",
                    "right_finger", "camera_link")
"""Arm links covered by spheres (``link05`` has no collision shape)."""
GRIPPER_GROUP = ("gripper_base", "left_finger", "right_finger", "camera_link")
"""Links checked against the upper arm for arm self-collision."""
SPHERE_SPACING = 1.5
"""Sphere spacing along a shape's axis, in sphere radii (1.5: the cover's waist is 0.66 r)."""
BODY_LINKS = ("trunk", "link00") + tuple(f"{leg}_{p}" for leg in spec.LEG_NAMES
                                         for p in ("hip", "thigh", "calf", "foot"))


@dataclass(frozen=True)
class CollisionConfig:
    """Settings of the arm-body collision model."""

    margin_m: float = 0.01
    """Clearance required between arm spheres and body boxes (m)."""
    stand_height_m: float = spec.NOMINAL_BASE_HEIGHT_M
    """Trunk height whose leg posture (feet under the hips) is used for the leg boxes."""


def _origin(elem: ET.Element | None) -> np.ndarray:
    """4x4 transform of a URDF ``<origin>`` element."""
    out = np.eye(4)
    if elem is None:
        return out
    xyz = [float(v) for v in elem.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in elem.get("rpy", "0 0 0").split()]
    out[:3, :3] = pin.rpy.rpyToMatrix(*rpy)
    out[:3, 3] = xyz
    return out


def _collision_shapes(urdf_path: Path) -> dict[str, list[tuple[np.ndarray, str, dict]]]:
    """Link name -> [(origin 4x4, geometry tag, attributes)] from the URDF's ``<collision>``s."""
    root = ET.parse(urdf_path).getroot()
    shapes: dict[str, list] = {}
    for link in root.findall("link"):
        for col in link.findall("collision"):
            geom = col.find("geometry")[0]
            shapes.setdefault(link.get("name"), []).append((_origin(col.find("origin")), geom.tag,
                                                            dict(geom.attrib)))
    return shapes


def _spheres_of(origin: np.ndarray, tag: str, attr: dict) -> tuple[np.ndarray, np.ndarray]:
    """Covering spheres (centres in the link frame (S, 3), radii (S,)) of one shape."""
    if tag == "cylinder":
        radius, length = float(attr["radius"]), float(attr["length"])
        axis, cross = 2, (radius, radius)
        half = np.array([radius, radius, length / 2])
    elif tag == "box":
        half = np.array([float(v) for v in attr["size"].split()]) / 2
        axis = int(np.argmax(half))
        cross = tuple(np.delete(half, axis))
        radius = float(np.hypot(*cross))
        length = 2 * half[axis]
    elif tag == "sphere":
        r = float(attr["radius"])
        return origin[None, :3, 3], np.array([r])
    else:
        raise ValueError(f"unsupported collision geometry {tag}")
    count = max(2, math.ceil(length / (SPHERE_SPACING * max(min(cross), 1e-3))) + 1)
    local = np.zeros((count, 3))
    local[:, axis] = np.linspace(-half[axis] + min(cross), half[axis] - min(cross), count) \
        if length > 2 * min(cross) else 0.0
    centres = local @ origin[:3, :3].T + origin[:3, 3]
    return centres, np.full(count, radius)


def _box_of(origin: np.ndarray, tag: str, attr: dict) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box (pose 4x4 in the link frame, half extents (3,)) of one shape."""
    if tag == "box":
        return origin, np.array([float(v) for v in attr["size"].split()]) / 2
    if tag == "cylinder":
        r, length = float(attr["radius"]), float(attr["length"])
        return origin, np.array([r, r, length / 2])
    if tag == "sphere":
        r = float(attr["radius"])
        return origin, np.array([r, r, r])
    raise ValueError(f"unsupported collision geometry {tag}")


def stand_leg_qpos(height_m: float) -> np.ndarray:
    """Leg joints (12, spec order) of a stand with the feet under the hips at a trunk height.

    With thigh = calf = L and the foot sphere radius ``r_f``: ``q_thigh = acos((h - r_f) / 2L)``,
    ``q_calf = -2 q_thigh``, hip 0.
    """
    reach = (height_m - spec.FOOT_RADIUS_M) / (spec.THIGH_LENGTH_M + spec.CALF_LENGTH_M)
    thigh = math.acos(float(np.clip(reach, -1.0, 1.0)))
    return np.tile([0.0, thigh, -2.0 * thigh], 4)


class BodyCollisionModel:
    """Spheres on the arm, boxes on the body; batched checks in torch.

    Args:
        chain: the torch arm chain (its frames give the sphere parents).
        config: margin and leg posture.
        urdf_path: the processed URDF; default: the legged description.
    """

    def __init__(self, chain: ArmChain, config: CollisionConfig = CollisionConfig(),
                 urdf_path: Path | None = None):
        self.config = config
        urdf_path = urdf_path or robot_urdf_path("legged")
        shapes = _collision_shapes(urdf_path)
        dtype, device = chain.placements.dtype, chain.placements.device
        # arm spheres, expressed in their parent joint's frame
        self.sphere_joint: list[int] = []
        centres, radii, gripper = [], [], []
        for link in ARM_SPHERE_LINKS:
            place = chain.frame_placements[link].double().cpu().numpy()
            for shape in shapes.get(link, []):
                c, r = _spheres_of(*shape)
                centres.append(c @ place[:3, :3].T + place[:3, 3])
                radii.append(r)
                self.sphere_joint += [chain.frame_parent[link]] * len(r)
                gripper += [link in GRIPPER_GROUP] * len(r)
        t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=dtype, device=device)  # noqa: E731
        self.sphere_centres = t(np.concatenate(centres))
        self.sphere_radii = t(np.concatenate(radii))
        self.sphere_joint_t = torch.as_tensor(self.sphere_joint, device=device)
        order = np.argsort(self.sphere_joint, kind="stable")
        if not np.array_equal(order, np.arange(len(order))):
            raise ValueError("arm sphere links must be listed in chain order")
        self._joint_groups = [(j, self.sphere_joint.index(j), self.sphere_joint.count(j))
                              for j in sorted(set(self.sphere_joint))]
        self.gripper_mask = torch.as_tensor(gripper, device=device)
        upper = [i for i, j in enumerate(self.sphere_joint) if j == chain.frame_parent["link02"]]
        self.upper_idx = torch.as_tensor(upper, device=device)
        # body boxes in the trunk frame, legs at the stand posture
        wb = WholeBodyKinematics(urdf_path)
        joints = np.concatenate([stand_leg_qpos(config.stand_height_m), np.zeros(8)])
        link_poses = wb.link_poses(np.eye(4), joints, BODY_LINKS)
        poses, halves = [], []
        for link in BODY_LINKS:
            for shape in shapes.get(link, []):
                pose, half = _box_of(*shape)
                poses.append(link_poses[link] @ pose)
                halves.append(half)
        self.box_poses = t(np.stack(poses))
        self.box_half = t(np.stack(halves))
        # R_b^T (c - t_b) for all boxes as one product: c @ [R_1 .. R_B] - [t_1 R_1 .. t_B R_B]
        self._box_rot_cat = torch.cat(list(self.box_poses[:, :3, :3]), dim=1)  # (3, 3B)
        self._box_offset = torch.cat([p[:3, 3] @ p[:3, :3] for p in self.box_poses])  # (3B,)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        world = np.concatenate([(corners * h) @ p[:3, :3].T + p[:3, 3] for p, h in zip(poses, halves)])
        inflate = float(self.sphere_radii.max()) + config.margin_m
        self.aabb_min = t(world.min(0) - inflate)
        self.aabb_max = t(world.max(0) + inflate)
        self._link00 = [i for i, n in enumerate(_box_owner(BODY_LINKS, shapes)) if n == "link00"]

    @property
    def num_spheres(self) -> int:
        return int(self.sphere_radii.shape[0])

    def sphere_centres_body(self, joint_poses: torch.Tensor) -> torch.Tensor:
        """Arm sphere centres in the body frame. Shape: (N, J, 4, 4) -> (N, S, 3)."""
        out = []
        for joint, start, count in self._joint_groups:  # loop over the arm's joints
            local = self.sphere_centres[start:start + count].T  # (3, S_j)
            pose = joint_poses[:, joint]
            out.append((pose[:, :3, :3] @ local + pose[:, :3, 3:]).transpose(1, 2))
        return torch.cat(out, dim=1)

    def in_collision(self, joint_poses: torch.Tensor, self_collision: bool = True) -> torch.Tensor:
        """True where the arm hits the body or the gripper hits the upper arm / arm base
        (``self_collision=False``: the body only, not the gripper against the upper arm).

        Shape: (N, J, 4, 4) -> (N,) bool.
        """
        n = joint_poses.shape[0]
        centres = self.sphere_centres_body(joint_poses)  # (N, S, 3)
        hit = torch.zeros(n, dtype=torch.bool, device=centres.device)
        # arm vs body boxes, after a broad phase against the body's inflated AABB
        near = ((centres > self.aabb_min) & (centres < self.aabb_max)).all(-1)  # (N, S)
        rows, cols = near.nonzero(as_tuple=True)
        if rows.numel():
            c = centres[rows, cols]  # (P, 3)
            r = self.sphere_radii[cols] + self.config.margin_m
            local = (c @ self._box_rot_cat - self._box_offset).view(-1, self.box_half.shape[0], 3)
            gap_sq = (local.abs() - self.box_half).clamp_min(0.0).square().sum(-1)  # (P, B)
            touch = gap_sq < r.square()[:, None]
            # the upper arm touches link00 by construction (adjacent joint); only the gripper counts
            if self._link00:
                touch[:, self._link00] &= self.gripper_mask[cols, None]
            hit[rows[touch.any(-1)]] = True
        return (hit | self._gripper_hits_upper_arm(centres)) if self_collision else hit

    def gripper_hits_upper_arm(self, joint_poses: torch.Tensor) -> torch.Tensor:
        """True where the gripper's spheres touch the upper arm's (the self-collision part of :meth:`in_collision`).

        Shape: (N, J, 4, 4) -> (N,) bool.
        """
        return self._gripper_hits_upper_arm(self.sphere_centres_body(joint_poses))

    def _gripper_hits_upper_arm(self, centres: torch.Tensor) -> torch.Tensor:
        """Gripper spheres against upper-arm spheres. Shape: (N, S, 3) -> (N,) bool."""
        grip = centres[:, self.gripper_mask]  # (N, G, 3)
        upper = centres[:, self.upper_idx]  # (N, U, 3)
        # |g - u|^2 = |g|^2 + |u|^2 - 2 g.u, as one batched product
        dist_sq = (grip.square().sum(-1)[:, :, None] + upper.square().sum(-1)[:, None]
                   - 2.0 * grip @ upper.transpose(1, 2))
        limit = (self.sphere_radii[self.gripper_mask][:, None] + self.sphere_radii[self.upper_idx][None]
                 + self.config.margin_m)
        return (dist_sq < limit.square()).flatten(1).any(-1)


def _box_owner(links, shapes) -> list[str]:
    """The link of each body box, in the order the boxes were built."""
    return [link for link in links for _ in shapes.get(link, [])]
