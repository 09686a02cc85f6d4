"""Unregistered base of every QuadWBG task: the B1 + Z1 on flat ground with the wrist D415.

One base env serves locomotion, reaching and pick-up tasks (STYLE.md: no second env stack).
Rates follow VBC, which QuadWBG's benchmark uses: simulation 200 Hz, low-level control 50 Hz
(one env step), high level 6.25 Hz (``LOW_LEVEL_STEPS_PER_HIGH_LEVEL`` = 8 env steps).

Wrist observations (``obs["sensor_data"]["wrist"]``, leading dimension num_envs):

* ``rgb``            (N, H, W, 3) uint8, the RGB camera
* ``ir_left``/``ir_right`` (N, H, W, 1) uint8, IR pair lit by the D415 dot projector
* ``depth``          (N, H, W, 1) int16 mm, ideal depth of the IR-left (depth) camera; for
  reference and scoring only, never an input to perception
* ``segmentation``   (N, H, W, 1) int16 per-actor ids in the IR-left view (scoring only)
* ``segmentation_rgb`` the same in the RGB view (the first-frame annotation is taken from it)

Intrinsics and extrinsics of each camera are in ``obs["sensor_param"]``.
"""

from __future__ import annotations

import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import GPUMemoryConfig, SceneConfig, SimConfig

from quadwbg_ms.robot import spec
from quadwbg_ms.robot.agent import B1Z1, B1Z1Base5D
from quadwbg_ms.robot.d415 import attach_ir_projector, d415_camera_configs, parse_resolution
from quadwbg_ms.tasks.objects_scene import _check_choice
from quadwbg_ms.tasks.sensors import D415SensorMixin

SIM_FREQ_HZ = 200
CONTROL_FREQ_HZ = 50
LOW_LEVEL_STEPS_PER_HIGH_LEVEL = 8
ROBOT_MODES = {"legged": B1Z1.uid, "base_5d": B1Z1Base5D.uid}


def default_lighting(scene) -> None:
    """Ambient light plus one unshadowed directional light, shared by every QuadWBG task."""
    scene.set_ambient_light([0.35, 0.35, 0.35])
    scene.add_directional_light([0.4, 0.3, -1.0], [0.9, 0.9, 0.9], shadow=False)


def step_without_obs(env, action) -> None:
    """One control step of a ManiSkill env (or its wrapper) without computing observations or
    rendering sensors, for scripted phases whose observations nobody reads."""
    u = env.unwrapped
    u._step_action(torch.as_tensor(action, dtype=torch.float32, device=u.device).reshape(u.action_space.shape))
    u._elapsed_steps += 1


class QuadWBGBaseEnv(D415SensorMixin, BaseEnv):
    """B1 + Z1 on a ground plane with the wrist D415 and a third-person camera rig.

    Args:
        robot_mode: ``legged`` (faithful, contacts) or ``base_5d`` (virtual base joints).
        camera_resolution: wrist camera resolution, ``640x360`` (default) or ``424x240``.
        ir_projector: mount the D415 dot projector (off: plain IR images, no pattern).
    """

    SUPPORTED_ROBOTS = list(ROBOT_MODES.values())
    agent: B1Z1

    def __init__(self, *args, robot_mode: str = "legged", camera_resolution: str = "640x360",
                 ir_projector: bool = True, robot_uids=None, **kwargs):
        _check_choice("robot_mode", robot_mode, tuple(ROBOT_MODES))
        parse_resolution(camera_resolution)
        if robot_uids is not None and robot_uids != ROBOT_MODES[robot_mode]:
            raise ValueError(f"robot_uids={robot_uids!r} does not match robot_mode={robot_mode!r}; "
                             "pass robot_mode only")
        self.robot_mode = robot_mode
        self.camera_resolution = camera_resolution
        self.ir_projector = ir_projector
        super().__init__(*args, robot_uids=ROBOT_MODES[robot_mode], **kwargs)

    @property
    def _default_sim_config(self):
        return SimConfig(
            sim_freq=SIM_FREQ_HZ,
            control_freq=CONTROL_FREQ_HZ,
            spacing=20,
            gpu_memory_config=GPUMemoryConfig(max_rigid_contact_count=2**21, max_rigid_patch_count=2**19),
            scene_config=SceneConfig(solver_position_iterations=8, solver_velocity_iterations=1),
        )

    @property
    def _default_sensor_configs(self):
        configs = d415_camera_configs(spec.CAMERA_LINK, self.camera_resolution)
        link = self.agent.robot.links_map[spec.CAMERA_LINK]
        for cfg in configs:
            cfg.mount = link
        return configs

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[-2.2, -2.2, 1.9], target=[0.0, 0.0, 0.4])
        return [CameraConfig("render_camera", pose=pose, width=640, height=480, fov=1.0, near=0.05, far=50,
                             mount=self.camera_rig)]

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=[0, 0, spec.NOMINAL_BASE_HEIGHT_M]))

    def _load_scene(self, options: dict):
        self.ground = build_ground(self.scene, floor_width=60)
        builder = self.scene.create_actor_builder()
        builder.initial_pose = sapien.Pose()
        self.camera_rig = builder.build_kinematic(name="camera_rig")
        self.projector_lights = []
        if self.ir_projector:
            self.projector_lights = attach_ir_projector(self.agent.robot.links_map[spec.CAMERA_LINK])
            self._set_projector(False)
        self._load_task_scene(options)

    def _load_task_scene(self, options: dict):
        """Task-specific actors (objects, supports). Override in subclasses."""

    def _load_lighting(self, options: dict):
        default_lighting(self.scene)

    # ------------------------------------------------------------------ robot state helpers

    def reset_robot(self, env_idx: torch.Tensor, xy: torch.Tensor, yaw: torch.Tensor, keyframe: str = "stand"):
        """Place the robot in the keyframe at planar position ``xy`` (b, 2) and heading ``yaw`` (b,)."""
        b = len(env_idx)
        qpos = self.agent.keyframe_qpos(keyframe).to(self.device).repeat(b, 1)
        if self.robot_mode == "base_5d":
            qpos[:, 0:2] = xy
            qpos[:, 3] = yaw
            self.agent.robot.set_pose(Pose.create_from_pq(torch.zeros(b, 3, device=self.device)))
        else:
            p = torch.zeros(b, 3, device=self.device)
            p[:, :2] = xy
            p[:, 2] = float(self.agent.keyframes[keyframe].pose.p[2])
            q = torch.zeros(b, 4, device=self.device)
            q[:, 0], q[:, 3] = torch.cos(yaw / 2), torch.sin(yaw / 2)
            self.agent.robot.set_pose(Pose.create_from_pq(p, q))
        self.agent.robot.set_qpos(qpos)
        self.agent.robot.set_qvel(torch.zeros_like(qpos))
        self.agent.robot.set_root_linear_velocity(torch.zeros(b, 3, device=self.device))
        self.agent.robot.set_root_angular_velocity(torch.zeros(b, 3, device=self.device))

    @property
    def base_pose(self) -> Pose:
        """World pose of the trunk (the body frame) in both robot modes."""
        return self.agent.robot.links_map[spec.BODY_LINK].pose

    def _get_obs_agent(self):
        obs = super()._get_obs_agent()
        obs["base_pose"] = self.base_pose.raw_pose
        return obs


__all__ = ["CONTROL_FREQ_HZ", "LOW_LEVEL_STEPS_PER_HIGH_LEVEL", "QuadWBGBaseEnv", "ROBOT_MODES", "SIM_FREQ_HZ",
           "default_lighting", "step_without_obs"]
