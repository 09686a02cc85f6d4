"""QuadWBG-GraspEval-v1: one object, a free-floating D415 and a free-floating gripper."""

from __future__ import annotations

import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from quadwbg_ms.robot.d415 import attach_ir_projector, d415_camera_configs, parse_resolution
from quadwbg_ms.robot.floating_gripper import PARKED_QPOS, FloatingGripper
from quadwbg_ms.tasks.base import CONTROL_FREQ_HZ, SIM_FREQ_HZ, default_lighting
from quadwbg_ms.tasks.objects_scene import ObjectSceneMixin, _check_choice
from quadwbg_ms.tasks.sensors import D415SensorMixin

VIEW_DISTANCE_M = (0.45, 0.8)
VIEW_ELEVATION_RAD = (0.45, 1.15)
TABLE_HEIGHT_M = 0.75


def look_at_quaternion(eye: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """wxyz quaternions of frames at ``eye`` with x towards ``target`` and z up-ish (camera convention).

    Shape: (N, 3), (N, 3) -> (N, 4)
    """
    forward = torch.nn.functional.normalize(target - eye, dim=1)
    up = torch.tensor([0.0, 0.0, 1.0], device=eye.device).expand_as(forward)
    left = torch.nn.functional.normalize(torch.cross(up, forward, dim=1), dim=1)
    true_up = torch.cross(forward, left, dim=1)
    rot = torch.stack([forward, left, true_up], dim=2)
    from mani_skill.utils.geometry.rotation_conversions import matrix_to_quaternion

    return matrix_to_quaternion(rot)


@register_env("QuadWBG-GraspEval-v1", max_episode_steps=400)
class GraspEvalEnv(ObjectSceneMixin, D415SensorMixin, BaseEnv):
    """**Task Description:**
    Grasp evaluation of the perception pipeline without the legged robot: a free-floating D415
    (the wrist camera) views one object from a random wrist-like viewpoint; a free-floating copy
    of the robot's gripper executes the detected grasp (approach, close, lift, shake).

    **Randomizations:**
    - object instance per env (``object_category`` / ``object_id``), yaw uniform, at the origin
      on the floor or on a 0.75 m table (``on_table``)
    - camera 0.45-0.8 m from the object, 26-66 degrees above the horizon, any azimuth, looking
      at the object's centre

    **Success Conditions:**
    - after the lift and shake, the object is held by both finger pads and raised more than
      ``lift_height_m`` (0.1 m) above its resting height

    The gripper is driven with ``pd_joint_pos`` on its virtual joints (see
    ``quadwbg_ms.robot.floating_gripper.tcp_pose_to_qpos``); it starts parked 2 m up.
    """

    SUPPORTED_ROBOTS = [FloatingGripper.uid]
    agent: FloatingGripper

    def __init__(self, *args, object_category: str | None = None, object_id: str | None = None,
                 object_path: str | None = None, transparent: bool = False, on_table: bool = False,
                 camera_resolution: str = "640x360", lift_height_m: float = 0.1, robot_uids=None, **kwargs):
        self.object_names, self.object_dirs = self._resolve_objects(object_category, object_id, object_path,
                                                                    transparent)
        parse_resolution(camera_resolution)
        _check_choice("on_table", on_table, (True, False))
        if not lift_height_m > 0:
            raise ValueError(f"lift_height_m must be > 0, got {lift_height_m!r}")
        self.transparent = transparent
        self.on_table = on_table
        self.camera_resolution = camera_resolution
        self.lift_height_m = float(lift_height_m)
        super().__init__(*args, robot_uids=FloatingGripper.uid, **kwargs)

    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=SIM_FREQ_HZ, control_freq=CONTROL_FREQ_HZ, spacing=10,
                         scene_config=SceneConfig(solver_position_iterations=12, solver_velocity_iterations=2))

    @property
    def _default_sensor_configs(self):
        configs = d415_camera_configs("camera_rig", self.camera_resolution)
        for cfg in configs:
            cfg.mount = self.camera_rig
        return configs

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.35, -0.35, 0.35 + TABLE_HEIGHT_M * self.on_table],
                                    target=[0.0, 0.0, 0.08 + TABLE_HEIGHT_M * self.on_table])
        return [CameraConfig("render_camera", pose=pose, width=512, height=384, fov=0.9, near=0.02, far=20)]

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())

    def _load_lighting(self, options: dict):
        default_lighting(self.scene)

    def _load_scene(self, options: dict):
        self.ground = build_ground(self.scene, floor_width=20)
        builder = self.scene.create_actor_builder()
        builder.initial_pose = sapien.Pose(p=[0.5, 0, 0.5])
        self.camera_rig = builder.build_kinematic(name="camera_rig")
        self.projector_lights = attach_ir_projector(self.camera_rig)
        self._set_projector(False)
        if self.on_table:
            builder = self.scene.create_actor_builder()
            half = [0.4, 0.5, TABLE_HEIGHT_M / 2]
            builder.add_box_collision(half_size=half)
            builder.add_box_visual(half_size=half, material=sapien.render.RenderMaterial(
                base_color=[0.55, 0.42, 0.3, 1.0], roughness=0.8))
            builder.initial_pose = sapien.Pose(p=[0, 0, TABLE_HEIGHT_M / 2])
            self.table = builder.build_kinematic(name="table")
        self._load_objects()

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            rest_z = TABLE_HEIGHT_M if self.on_table else 0.0
            yaw = (torch.rand(b) * 2 - 1) * torch.pi
            p = torch.zeros(b, 3)
            p[:, 2] = rest_z + 0.002
            q = torch.stack([torch.cos(yaw / 2), torch.zeros(b), torch.zeros(b), torch.sin(yaw / 2)], 1)
            self.object.set_pose(Pose.create_from_pq(p, q))
            self.object.set_linear_velocity(torch.zeros(b, 3))
            self.object.set_angular_velocity(torch.zeros(b, 3))
            qpos = torch.zeros(b, 8)
            qpos[:, :6] = torch.tensor(PARKED_QPOS)
            qpos[:, 6:] = 0.0425
            self.agent.robot.set_qpos(qpos)
            self.agent.robot.set_qvel(torch.zeros_like(qpos))
            if not hasattr(self, "object_rest_z"):
                self.object_rest_z = torch.zeros(self.num_envs)
            self.object_rest_z[env_idx] = p[:, 2]
            self.place_camera(env_idx)

    def place_camera(self, env_idx: torch.Tensor) -> None:
        """A random wrist-like viewpoint looking at the object's centre."""
        with torch.device(self.device):
            b = len(env_idx)
            distance = VIEW_DISTANCE_M[0] + (VIEW_DISTANCE_M[1] - VIEW_DISTANCE_M[0]) * torch.rand(b)
            elevation = VIEW_ELEVATION_RAD[0] + (VIEW_ELEVATION_RAD[1] - VIEW_ELEVATION_RAD[0]) * torch.rand(b)
            azimuth = (torch.rand(b) * 2 - 1) * torch.pi
            target = self.object_centre()[env_idx] + 0.02 * torch.randn(b, 3)
            eye = target + distance[:, None] * torch.stack(
                [torch.cos(elevation) * torch.cos(azimuth), torch.cos(elevation) * torch.sin(azimuth),
                 torch.sin(elevation)], 1)
            self.camera_rig.set_pose(Pose.create_from_pq(eye, look_at_quaternion(eye, target)))

    def evaluate(self):
        gain = self.object.pose.p[:, 2] - self.object_rest_z
        grasped = self.agent.is_grasping(self.object)
        return dict(success=grasped & (gain > self.lift_height_m), is_grasped=grasped, object_height_gain_m=gain)

    def _get_obs_extra(self, info: dict):
        obs = dict(tcp_pose=self.agent.tcp_pose().raw_pose, camera_pose=self.camera_rig.pose.raw_pose)
        if self.obs_mode_struct.use_state:
            obs.update(object_pose=self.object.pose.raw_pose)
        return obs

    def compute_dense_reward(self, obs, action, info):
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info)


