"""Episode scenes and target grasp poses for the high-level planner (twin and ManiSkill).

Scene sampling copies ``QuadWBG-PickUp-v1``'s ``_initialize_episode`` (``tasks/pickup.py``):
robot planar position uniform in [-0.5, 0.5]^2 m, heading uniform; object 1.5-3 m away in a
uniform direction, yaw uniform, on the floor or on a support box of height 0.3 / 0.75 / 1.0 m
(footprints as in the task, the box's depth axis along the robot-object direction, the
object at least 0.12 m inside the box's edges). The object frame is its bottom centre.

Grasp annotation model (a stand-in for the grasp detector, which the twin cannot run): one
6-DoF TCP pose per object (x = approach, y = closing, graspnetAPI's gripper axes):

* **top-down** (probability ``top_grasp_prob_by_height``, by the height of the object's base:
  1 on the floor, 0.5 on the 0.3 m box, 0.25 on the table, 0 on the 1 m shelf,
  because with the default RM a side grasp of a cup on the floor and a top-down grasp on the
  shelf have no feasible base pose at all, measured 97 % and 100 % of 128 each): approach straight down, tilted by up to
  ``top_tilt_max_rad`` about a random horizontal axis, closing axis at a uniform random yaw
  (the objects are treated as yaw-symmetric); TCP ``top_depth_m`` below the object's top
  (at least at its centre);
* **side**: horizontal approach from the robot's side (the direction from the robot's start
  to the object) rotated by up to ``side_yaw_max_rad`` in yaw and tilted down by
  ``side_pitch_range_rad``; closing axis horizontal; TCP at the object's centre;

plus isotropic position noise ``position_noise_m``. The ManiSkill planner wrapper applies the
same model to the task's ground-truth object pose (the detector is not in that loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from quadwbg_ms.reach.so3 import make_pose, rot_z
from quadwbg_ms.reach.supports import SupportBoxes

SUPPORT_HEIGHTS_M = (0.0, 0.3, 0.75, 1.0)
"""As ``quadwbg_ms.tasks.pickup.SUPPORT_HEIGHTS_M`` (copied: ``rl`` does not import the tasks)."""
SUPPORT_FOOTPRINTS_M = {0.3: (0.40, 0.40), 0.75: (0.60, 1.00), 1.0: (0.40, 0.80)}
"""Depth (towards the robot) and width of each support box, as in ``tasks/pickup.py``."""
CUP_EXTENTS_M = ((0.07, 0.07, 0.07), (0.08, 0.08, 0.085), (0.09, 0.09, 0.1), (0.08, 0.08, 0.095),
                 (0.072, 0.072, 0.11))
"""Bounding boxes of the 5 Cup instances of the object set (``assets/objects/*/meta.json``)."""


@dataclass(frozen=True)
class GraspAnnotationConfig:
    """Distribution of annotated target grasps on an object (see the module docstring)."""

    top_grasp_prob_by_height: tuple[tuple[float, float], ...] = ((0.0, 1.0), (0.3, 0.5), (0.75, 0.25), (1.0, 0.0))
    """(support height m, share of top-down grasps); the knot nearest the object's base height
    applies (the rest approach from the side)."""
    top_tilt_max_rad: float = math.radians(20.0)
    """Largest tilt of a top-down approach from vertical."""
    top_depth_m: float = 0.03
    """TCP depth below the object's top for a top-down grasp."""
    side_yaw_max_rad: float = math.radians(60.0)
    """Largest yaw of a side approach away from the robot-to-object direction."""
    side_pitch_range_rad: tuple[float, float] = (math.radians(-10.0), math.radians(30.0))
    """Downward tilt of a side approach (positive: pointing down)."""
    position_noise_m: float = 0.01
    """Std of the isotropic TCP position noise."""


@dataclass
class PlannerScene:
    """A batch of sampled episodes (world frame; the floor is z = 0).

    Attributes:
        robot_xy_m: robot start position. Shape: (E, 2).
        robot_yaw_rad: robot start heading. Shape: (E,).
        support_height_m: 0 (floor) or the support's height. Shape: (E,).
        support_centre_xy_m: support box centre (also where a floor object's region is). Shape: (E, 2).
        direction_rad: direction from the robot to the support centre. Shape: (E,).
        object_pose: object frames (bottom centre, yaw only). Shape: (E, 4, 4).
        object_extents_m: object bounding box sizes. Shape: (E, 3).
        target_pose: annotated target grasp (TCP) poses. Shape: (E, 4, 4).
    """

    robot_xy_m: torch.Tensor
    robot_yaw_rad: torch.Tensor
    support_height_m: torch.Tensor
    support_centre_xy_m: torch.Tensor
    direction_rad: torch.Tensor
    object_pose: torch.Tensor
    object_extents_m: torch.Tensor
    target_pose: torch.Tensor

    def supports(self) -> SupportBoxes:
        """The support of each env as an oriented box (invalid on the floor). Shape: B = 1."""
        e = self.support_height_m.shape[0]
        half = torch.zeros(e, 3)
        for height, (depth, width) in SUPPORT_FOOTPRINTS_M.items():
            here = torch.isclose(self.support_height_m, torch.tensor(height))
            half[here] = torch.tensor([depth / 2, width / 2, height / 2])
        centre = torch.cat([self.support_centre_xy_m, (self.support_height_m / 2)[:, None]], 1)
        pose = make_pose(rot_z(self.direction_rad), centre)
        return SupportBoxes(pose[:, None], half[:, None], (self.support_height_m > 0)[:, None])


def _rand(gen: torch.Generator, *shape: int) -> torch.Tensor:
    return torch.rand(*shape, generator=gen)


def sample_scenes(num: int, generator: torch.Generator, heights_m: tuple[float, ...] = SUPPORT_HEIGHTS_M,
                  extents_m: tuple[tuple[float, float, float], ...] = CUP_EXTENTS_M,
                  annotation: GraspAnnotationConfig = GraspAnnotationConfig()) -> PlannerScene:
    """Episodes drawn like ``QuadWBG-PickUp-v1`` resets, with annotated target grasps.

    Args:
        num: number of episodes E.
        generator: CPU random generator.
        heights_m: support heights to draw from uniformly.
        extents_m: object bounding boxes to draw from uniformly (default: the Cup instances).
        annotation: the grasp annotation model.
    """
    g = generator
    robot_xy = _rand(g, num, 2) - 0.5
    robot_yaw = (2 * _rand(g, num) - 1) * math.pi
    heights = torch.tensor(heights_m)[torch.randint(len(heights_m), (num,), generator=g)]
    direction = (2 * _rand(g, num) - 1) * math.pi
    distance = 1.5 + 1.5 * _rand(g, num)
    dvec = torch.stack([torch.cos(direction), torch.sin(direction)], 1)
    centre = robot_xy + distance[:, None] * dvec
    obj_xy = centre.clone()
    for height, (depth, width) in SUPPORT_FOOTPRINTS_M.items():
        here = torch.isclose(heights, torch.tensor(height))
        u = (2 * _rand(g, num) - 1) * (depth / 2 - 0.12)
        v = (2 * _rand(g, num) - 1) * (width / 2 - 0.12)
        c, s = dvec[:, 0], dvec[:, 1]
        obj_xy = torch.where(here[:, None], centre + torch.stack([c * u - s * v, s * u + c * v], 1), obj_xy)
    obj_yaw = (2 * _rand(g, num) - 1) * math.pi
    obj_p = torch.cat([obj_xy, (heights + 0.002)[:, None]], 1)
    object_pose = make_pose(rot_z(obj_yaw), obj_p)
    ext = torch.tensor(extents_m)[torch.randint(len(extents_m), (num,), generator=g)]
    target = annotate_grasps(object_pose, ext, robot_xy, g, annotation)
    return PlannerScene(robot_xy, robot_yaw, heights, centre, direction, object_pose, ext, target)


def _frame_from_approach(approach: torch.Tensor, closing_hint: torch.Tensor) -> torch.Tensor:
    """Rotation with x = approach, y = closing (hint made orthogonal). Shape: (E, 3), (E, 3) -> (E, 3, 3)."""
    x = approach / approach.norm(dim=-1, keepdim=True)
    y = closing_hint - (closing_hint * x).sum(-1, keepdim=True) * x
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return torch.stack([x, y, torch.linalg.cross(x, y, dim=-1)], dim=-1)


def annotate_grasps(object_pose: torch.Tensor, extents_m: torch.Tensor, robot_xy_m: torch.Tensor,
                    generator: torch.Generator, config: GraspAnnotationConfig = GraspAnnotationConfig()
                    ) -> torch.Tensor:
    """Target TCP poses on objects from the annotation model (module docstring).

    Args:
        object_pose: object frames (bottom centre). Shape: (E, 4, 4).
        extents_m: bounding box sizes. Shape: (E, 3).
        robot_xy_m: where the robot starts (sets the side the side grasps come from). Shape: (E, 2).
        generator: CPU random generator.
        config: the annotation model.

    Returns:
        TCP poses in the world. Shape: (E, 4, 4).
    """
    g, e = generator, object_pose.shape[0]
    object_pose = object_pose.to(torch.float32)
    up = object_pose[:, :3, 2]
    half_h = extents_m[:, 2].to(torch.float32) / 2
    centre = object_pose[:, :3, 3] + half_h[:, None] * up
    knots = torch.tensor(config.top_grasp_prob_by_height, dtype=torch.float32).T.contiguous()
    nearest = (object_pose[:, 2, 3, None] - knots[0]).abs().argmin(-1)
    top = _rand(g, e) < knots[1][nearest]
    # top-down: approach -z tilted about a random horizontal axis; closing at a random yaw
    tilt = config.top_tilt_max_rad * _rand(g, e)
    tilt_dir = 2 * math.pi * _rand(g, e)
    approach_top = torch.stack([torch.sin(tilt) * torch.cos(tilt_dir), torch.sin(tilt) * torch.sin(tilt_dir),
                                -torch.cos(tilt)], 1)
    close_yaw = 2 * math.pi * _rand(g, e)
    hint_top = torch.stack([torch.cos(close_yaw), torch.sin(close_yaw), torch.zeros(e)], 1)
    pos_top = centre + (half_h - config.top_depth_m).clamp_min(0.0)[:, None] * up
    # side: horizontal approach from the robot's side, yawed and tilted down
    to_obj = centre[:, :2] - robot_xy_m.to(torch.float32)
    yaw = torch.atan2(to_obj[:, 1], to_obj[:, 0]) + (2 * _rand(g, e) - 1) * config.side_yaw_max_rad
    lo, hi = config.side_pitch_range_rad
    down = lo + (hi - lo) * _rand(g, e)
    approach_side = torch.stack([torch.cos(down) * torch.cos(yaw), torch.cos(down) * torch.sin(yaw),
                                 -torch.sin(down)], 1)
    hint_side = torch.stack([-torch.sin(yaw), torch.cos(yaw), torch.zeros(e)], 1)
    approach = torch.where(top[:, None], approach_top, approach_side)
    hint = torch.where(top[:, None], hint_top, hint_side)
    pos = torch.where(top[:, None], pos_top, centre) + config.position_noise_m * torch.randn(e, 3, generator=g)
    return make_pose(_frame_from_approach(approach, hint), pos)


__all__ = ["CUP_EXTENTS_M", "GraspAnnotationConfig", "PlannerScene", "SUPPORT_FOOTPRINTS_M", "SUPPORT_HEIGHTS_M",
           "annotate_grasps", "sample_scenes"]
