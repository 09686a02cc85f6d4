"""QuadWBG-PickUp-v1: whole-body pick-up of one object from the floor or a support."""

from __future__ import annotations

from dataclasses import dataclass

import sapien
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from quadwbg_ms.tasks.base import LOW_LEVEL_STEPS_PER_HIGH_LEVEL, QuadWBGBaseEnv, _check_choice
from quadwbg_ms.tasks.objects_scene import ObjectSceneMixin

SUPPORT_HEIGHTS_M = (0.0, 0.3, 0.75, 1.0)
"""Floor, box, table, shelf (the paper's reachability ablation heights)."""
SUPPORT_FOOTPRINTS_M = {0.3: (0.40, 0.40), 0.75: (0.60, 1.00), 1.0: (0.40, 0.80)}
"""Depth (towards the robot) and width of each support box."""
HIGH_LEVEL_EPISODE_STEPS = 150
HIDDEN_Z_M = -10.0
SUCCESS_RULES = ("tcp_distance", "grasped")
"""``tcp_distance``: lifted with the TCP within ``tcp_distance_m`` of the object's centre (the original
proxy for "held"); ``grasped``: lifted with both finger pads pressing on the object (the agent's
``is_grasping`` contact-force check) — the paper's "the target object has been picked up" (§IV)
without penalising a firm grasp away from the bounding-box centre (drills by the handle, long boxes
by an end)."""


@dataclass(frozen=True)
class PickUpRewardWeights:
    """Weights of the dense pick-up reward terms (the planner issue adds GORM/VBC terms)."""

    tcp_to_object: float = 1.0
    grasped: float = 1.0
    lifted: float = 2.0
    fallen: float = -2.0


def tcp_to_object_tanh(distance_m: torch.Tensor, scale_per_m: float = 5.0) -> torch.Tensor:
    """1 - tanh(scale * d): 1 at contact, -> 0 far away. Shape: (N,)"""
    return 1.0 - torch.tanh(scale_per_m * distance_m)


def lift_progress(height_gain_m: torch.Tensor, target_m: float) -> torch.Tensor:
    """Fraction of the required lift achieved, clipped to [0, 1]. Shape: (N,)"""
    return (height_gain_m / target_m).clamp(0.0, 1.0)


@register_env("QuadWBG-PickUp-v1", max_episode_steps=HIGH_LEVEL_EPISODE_STEPS * LOW_LEVEL_STEPS_PER_HIGH_LEVEL)
class PickUpEnv(ObjectSceneMixin, QuadWBGBaseEnv):
    """**Task Description:**
    The B1 + Z1 must pick up one object with its parallel gripper: walk to it, grasp it and lift
    it. This is the VBC benchmark setting that QuadWBG follows (34 objects in 7 categories).

    **Randomizations:**
    - robot planar position uniform in [-0.5, 0.5]^2 m, heading uniform in [-pi, pi]
    - object 1.5-3.0 m from the robot in a uniformly random direction, yaw uniform
    - object instance: chosen per env at reconfiguration from ``object_category`` /
      ``object_id`` (use ``reconfiguration_freq=1`` for a new instance every episode)
    - support height from {0, 0.3, 0.75, 1.0} m (floor, box, table, shelf) or ``random``;
      the object lies on the support's top, away from its edges

    **Success Conditions:**
    - the object is raised more than ``lift_height_m`` (0.35 m) above its resting height
      with both finger pads pressing on it (``success_rule="grasped"``, the default: the paper's
      "the target object has been picked up") or with the TCP within ``tcp_distance_m`` (0.1 m)
      of the object's centre (``success_rule="tcp_distance"``, the default before session 9: it
      fails a drill lifted by its handle and a long box lifted at one end), held for
      ``hold_steps`` (25) consecutive low-level steps, within 150 high-level steps
      (1200 env steps at 50 Hz). ``fallen`` reports a robot whose trunk fell or tipped. ``evaluate``
      reports both rules (``success_tcp_distance``, ``success_grasped``); ``success`` is the chosen one.

    Args:
        object_category: one of the 7 categories, or None for any.
        object_id: an instance name (see ``quadwbg_ms.objects.OBJECT_SPECS``), or None.
        object_path: a user mesh prepared by ``quadwbg_ms.objects.prepare_user_object``
            (folder) or a mesh file (OBJ/STL/GLB), instead of the object set.
        transparent: render the object with a glass-like transparent, specular material
            (bottles and cups only).
        support_height: 0, 0.3, 0.75, 1.0 or ``"random"``.
        lift_height_m, tcp_distance_m, hold_steps: the success thresholds.
        success_rule: ``"grasped"`` or ``"tcp_distance"`` (see ``SUCCESS_RULES``).
    """

    def __init__(self, *args, object_category: str | None = None, object_id: str | None = None,
                 object_path: str | None = None, transparent: bool = False, support_height="random",
                 lift_height_m: float = 0.35, tcp_distance_m: float = 0.1, hold_steps: int = 25,
                 success_rule: str = "grasped", **kwargs):
        self.object_names, self.object_dirs = self._resolve_objects(object_category, object_id, object_path,
                                                                    transparent)
        if support_height != "random":
            _check_choice("support_height", support_height, SUPPORT_HEIGHTS_M)
        _check_choice("success_rule", success_rule, SUCCESS_RULES)
        for name, value in dict(lift_height_m=lift_height_m, tcp_distance_m=tcp_distance_m,
                                hold_steps=hold_steps).items():
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        self.transparent = transparent
        self.support_height = support_height
        self.lift_height_m = float(lift_height_m)
        self.tcp_distance_m = float(tcp_distance_m)
        self.hold_steps = int(hold_steps)
        self.success_rule = success_rule
        self.reward_weights = PickUpRewardWeights()
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ scene

    def _load_task_scene(self, options: dict):
        self._load_objects()
        self.supports = {}
        for height, (depth, width) in SUPPORT_FOOTPRINTS_M.items():
            builder = self.scene.create_actor_builder()
            half = [depth / 2, width / 2, height / 2]
            builder.add_box_collision(half_size=half)
            builder.add_box_visual(half_size=half, material=sapien.render.RenderMaterial(
                base_color=[0.55, 0.42, 0.3, 1.0], roughness=0.8))
            builder.initial_pose = sapien.Pose(p=[0, 0, HIDDEN_Z_M])
            self.supports[height] = builder.build_kinematic(name=f"support_{height:.2f}m")

    # ------------------------------------------------------------------ episodes

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            robot_xy = (torch.rand(b, 2) - 0.5)
            robot_yaw = (torch.rand(b) * 2 - 1) * torch.pi
            self.reset_robot(env_idx, robot_xy, robot_yaw)

            if self.support_height == "random":
                heights = torch.tensor(SUPPORT_HEIGHTS_M)[torch.randint(len(SUPPORT_HEIGHTS_M), (b,))]
            else:
                heights = torch.full((b,), float(self.support_height))
            direction = (torch.rand(b) * 2 - 1) * torch.pi
            distance = 1.5 + 1.5 * torch.rand(b)
            centre = robot_xy + distance[:, None] * torch.stack([torch.cos(direction), torch.sin(direction)], 1)
            obj_xy = centre.clone()
            for height, (depth, width) in SUPPORT_FOOTPRINTS_M.items():
                here = torch.isclose(heights, torch.tensor(height))
                u = (torch.rand(b) * 2 - 1) * (depth / 2 - 0.12)
                v = (torch.rand(b) * 2 - 1) * (width / 2 - 0.12)
                c, s = torch.cos(direction), torch.sin(direction)
                offset = torch.stack([c * u - s * v, s * u + c * v], 1)
                obj_xy = torch.where(here[:, None], centre + offset, obj_xy)
                p = torch.zeros(b, 3)
                p[:, :2] = centre
                p[:, 2] = torch.where(here, torch.tensor(height / 2), torch.tensor(HIDDEN_Z_M))
                q = torch.stack([torch.cos(direction / 2), torch.zeros(b), torch.zeros(b), torch.sin(direction / 2)], 1)
                self.supports[height].set_pose(Pose.create_from_pq(p, q))
            obj_p = torch.zeros(b, 3)
            obj_p[:, :2] = obj_xy
            obj_p[:, 2] = heights + 0.002
            yaw = (torch.rand(b) * 2 - 1) * torch.pi
            obj_q = torch.stack([torch.cos(yaw / 2), torch.zeros(b), torch.zeros(b), torch.sin(yaw / 2)], 1)
            self.object.set_pose(Pose.create_from_pq(obj_p, obj_q))
            rig_p = torch.zeros(b, 3)
            rig_p[:, :2] = (robot_xy + obj_xy) / 2
            rig_yaw = direction + torch.pi / 4 + torch.pi / 2
            self.camera_rig.set_pose(Pose.create_from_pq(rig_p, torch.stack(
                [torch.cos(rig_yaw / 2), torch.zeros(b), torch.zeros(b), torch.sin(rig_yaw / 2)], 1)))
            self.object.set_linear_velocity(torch.zeros(b, 3))
            self.object.set_angular_velocity(torch.zeros(b, 3))

            if not hasattr(self, "object_rest_z"):
                n = self.num_envs
                self.object_rest_z = torch.zeros(n)
                self.support_height_m = torch.zeros(n)
                # steps held lifted per env, one column per rule of SUCCESS_RULES
                self._hold_counter = torch.zeros(n, len(SUCCESS_RULES), dtype=torch.int32)
                self._last_counted_step = torch.full((n,), -1, dtype=torch.int32)
            self.object_rest_z[env_idx] = obj_p[:, 2]
            self.support_height_m[env_idx] = heights
            self._hold_counter[env_idx] = 0
            self._last_counted_step[env_idx] = -1

    def record_rest_height(self) -> None:
        """Take the object's current height as its resting height (all envs), e.g. after an object
        spawned in an unstable pose (the upright lemon) has fallen over and come to rest; restarts the
        hold counters."""
        self.object_rest_z[:] = self.object.pose.p[:, 2]
        self._hold_counter[:] = 0

    # ------------------------------------------------------------------ evaluation

    def evaluate(self):
        centre = self.object_centre()
        tcp_dist = torch.linalg.norm(self.agent.tcp_pose().p - centre, dim=1)
        height_gain = self.object.pose.p[:, 2] - self.object_rest_z
        is_grasped = self.agent.is_grasping(self.object)
        raised = height_gain > self.lift_height_m
        lifted = torch.stack([raised & (tcp_dist < self.tcp_distance_m), raised & is_grasped], dim=1)  # SUCCESS_RULES
        steps = self.elapsed_steps.to(torch.int32).clone()  # clone: .to() may alias the env counter
        new_step = steps != self._last_counted_step
        self._hold_counter = torch.where(lifted, self._hold_counter + new_step.int()[:, None],
                                         torch.zeros_like(self._hold_counter))
        self._last_counted_step = steps
        fallen = self.agent.is_fallen()
        success = (self._hold_counter >= self.hold_steps) & ~fallen[:, None]
        rule = SUCCESS_RULES.index(self.success_rule)
        return dict(
            success=success[:, rule],
            success_tcp_distance=success[:, SUCCESS_RULES.index("tcp_distance")],
            success_grasped=success[:, SUCCESS_RULES.index("grasped")],
            is_grasped=is_grasped,
            lifted=lifted[:, rule],
            fallen=fallen,
            fail=fallen,
            tcp_to_object_m=tcp_dist,
            object_height_gain_m=height_gain,
        )

    def _get_obs_extra(self, info: dict):
        obs = dict(tcp_pose=self.agent.tcp_pose().raw_pose)
        if self.obs_mode_struct.use_state:
            obs.update(object_pose=self.object.pose.raw_pose, support_height_m=self.support_height_m[:, None],
                       tcp_to_object=self.object_centre() - self.agent.tcp_pose().p)
        return obs

    def compute_dense_reward(self, obs, action: torch.Tensor, info: dict):
        w = self.reward_weights
        return (w.tcp_to_object * tcp_to_object_tanh(info["tcp_to_object_m"])
                + w.grasped * info["is_grasped"].float()
                + w.lifted * lift_progress(info["object_height_gain_m"], self.lift_height_m)
                * info["is_grasped"].float()
                + w.fallen * info["fallen"].float())

    def compute_normalized_dense_reward(self, obs, action: torch.Tensor, info: dict):
        w = self.reward_weights
        return self.compute_dense_reward(obs, action, info) / (w.tcp_to_object + w.grasped + w.lifted)


__all__ = ["PickUpEnv", "SUPPORT_HEIGHTS_M", "SUCCESS_RULES", "PickUpRewardWeights", "tcp_to_object_tanh",
           "lift_progress"]
