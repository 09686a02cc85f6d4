"""The high-level planner on ``QuadWBG-PickUp-v1`` in the ``base_5d`` mode (one CPU env).

Same interface as the twin: :meth:`ManiSkillPlannerEnv.reset` / :meth:`step` take and return
the 38-D observation of :func:`quadwbg_ms.rl.planner_obs.planner_observation` and the
normalised 5D action. One high-level step holds the command for 8 env (control) steps; the arm
is commanded to ``spec.ARM_READY_QPOS`` and the gripper open, as the twin assumes.

At reset the arm joints are set to the ready pose (the task's keyframe has the arm folded).
The target grasp is drawn once per episode from the annotation model of
:mod:`quadwbg_ms.rl.grasp_targets` on the task's ground-truth object pose (the perception
stack is not in this loop), stored in the object frame and re-expressed with the object's
current pose at every step (the object may be pushed).

With ``masked_depth=MaskedDepthConfig()`` the env renders the wrist camera (424x240, depth and
segmentation) on demand and :meth:`ManiSkillPlannerEnv.masked_depth` returns the masked-depth
policy's image (ideal depth under the ground-truth target mask, :mod:`quadwbg_ms.rl.masked_depth`);
the control steps then skip the observations (``step_without_obs``) so the cameras render once per
high-level step. With its ``look_at`` the arm tracks the object as in the twin: at reset it is set
to the joints of ``LookAtArm.first_view``, and each high-level
step commands the joints of 8 more, computed from the body pose at the start of the step.
"""

from __future__ import annotations

import gymnasium as gym
import torch

import quadwbg_ms  # noqa: F401  (registers the tasks)
from quadwbg_ms.objects import load_catalog
from quadwbg_ms.reach.so3 import invert_pose
from quadwbg_ms.rl.grasp_targets import GraspAnnotationConfig, annotate_grasps
from quadwbg_ms.rl.masked_depth import LookAtArm, MaskedDepthConfig, downsample_masked_depth, object_centre_in_body
from quadwbg_ms.rl.planner_obs import planner_observation, target_in_body
from quadwbg_ms.rl.twin import CONTROL_STEPS_PER_HIGH_LEVEL, NOMINAL_COMMAND, action_from_command, command_from_action
from quadwbg_ms.robot import spec
from quadwbg_ms.tasks.base import step_without_obs


class ManiSkillPlannerEnv:
    """One ``QuadWBG-PickUp-v1`` env (``robot_mode="base_5d"``, ``control_mode="base_5d"``) for the planner.

    Args:
        support_height: 0, 0.3, 0.75, 1.0 or "random".
        object_category: object category of the task (default Cup, as the paper's ablation).
        annotation: grasp annotation model.
        control_steps_per_high_level: env steps per planner step (8: 6.25 Hz).
        masked_depth: render the masked-depth image (module docstring); None: state observations only.
    """

    def __init__(self, support_height=0.0, object_category: str = "Cup",
                 annotation: GraspAnnotationConfig = GraspAnnotationConfig(),
                 control_steps_per_high_level: int = CONTROL_STEPS_PER_HIGH_LEVEL,
                 masked_depth: MaskedDepthConfig | None = None, **env_kwargs):
        kwargs = dict(robot_mode="base_5d", control_mode="base_5d", obs_mode="state", object_category=object_category,
                      support_height=support_height, ir_projector=False, reconfiguration_freq=1)
        if masked_depth is not None:
            kwargs.update(obs_mode="depth+segmentation", camera_resolution="424x240")
        kwargs.update(env_kwargs)
        self.masked_depth_config = masked_depth
        self.look_at = LookAtArm(masked_depth) if masked_depth is not None and masked_depth.look_at else None
        self.env = gym.make("QuadWBG-PickUp-v1", **kwargs)
        self.u = self.env.unwrapped
        self.annotation = annotation
        self.steps_per_high_level = control_steps_per_high_level
        self._catalog = load_catalog()
        self._joint_idx = self.u.agent.joint_indices(list(spec.LEG_JOINT_NAMES) + list(spec.ARM_JOINT_NAMES)).cpu()
        self._arm_idx = self.u.agent.joint_indices(list(spec.ARM_JOINT_NAMES)).cpu()
        self._arm = torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float32)
        self._grip = torch.tensor([spec.GRIPPER.max_opening_m / 2])
        self.last_action = action_from_command(NOMINAL_COMMAND)[None]

    def close(self) -> None:
        self.env.close()

    # ------------------------------------------------------------------ state
    def base_pose(self) -> torch.Tensor:
        """Trunk pose in the world. Shape: (1, 4, 4)."""
        return self.u.base_pose.to_transformation_matrix().cpu().to(torch.float32)

    def object_pose(self) -> torch.Tensor:
        """Object frame (bottom centre) in the world. Shape: (1, 4, 4)."""
        return self.u.object.pose.to_transformation_matrix().cpu().to(torch.float32)

    def target_pose(self) -> torch.Tensor:
        """Target grasp (TCP) pose in the world, following the object. Shape: (1, 4, 4)."""
        return self.object_pose() @ self._grasp_in_object

    def joint_positions(self) -> torch.Tensor:
        """12 legs + 6 arm joints. Shape: (1, 18)."""
        return self.u.agent.robot.get_qpos().cpu()[:, self._joint_idx].to(torch.float32)

    def observation(self) -> torch.Tensor:
        return planner_observation(self.base_pose(), self.target_pose(), self.joint_positions(), self.last_action)

    def masked_depth(self) -> torch.Tensor:
        """The masked wrist depth image now (renders the wrist cameras). Shape: (1, 1, H, W)."""
        from quadwbg_ms.perception_io import ideal_depth_m, target_mask

        if self.masked_depth_config is None:
            raise RuntimeError("this env was made without masked_depth=MaskedDepthConfig(...)")
        obs = self.u.get_obs()
        actor_id = int(self.u.object._objs[0].per_scene_id)
        return downsample_masked_depth(ideal_depth_m(obs), target_mask(obs, actor_id, view="ir"),
                                       self.masked_depth_config)

    def target_in_body(self) -> torch.Tensor:
        """Target grasp in the body frame. Shape: (1, 4, 4)."""
        return target_in_body(self.base_pose(), self.target_pose())

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int) -> torch.Tensor:
        """New episode (task reset with ``seed``, grasp drawn with the same seed). Returns obs (1, 38)."""
        self.env.reset(seed=seed)
        qpos = self.u.agent.robot.get_qpos().clone()  # the arm starts at the ready pose, as in the twin
        qpos[:, self._arm_idx.to(qpos.device)] = self._arm.to(qpos)
        self.u.agent.robot.set_qpos(qpos)
        name = self.u.object_instance[0]
        ext = torch.tensor([self._catalog[name]["extents_m"]], dtype=torch.float32)
        gen = torch.Generator().manual_seed(int(seed))
        obj = self.object_pose()
        target = annotate_grasps(obj, ext, self.base_pose()[:, :2, 3], gen, self.annotation)
        self._grasp_in_object = invert_pose(obj) @ target
        self.last_action = action_from_command(NOMINAL_COMMAND)[None]
        self._arm = torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float32)
        if self.look_at is not None:  # the first view, as in the twin (the arm is placed there)
            self._arm = self.look_at.first_view(self._object_in_body())[0]
            qpos[:, self._arm_idx.to(qpos.device)] = self._arm.to(qpos)
            self.u.agent.robot.set_qpos(qpos)
        return self.observation()

    def _object_in_body(self) -> torch.Tensor:
        """The object's centre in the body frame. Shape: (1, 3)."""
        ext = torch.tensor([self._catalog[self.u.object_instance[0]]["extents_m"]], dtype=torch.float32)
        return object_centre_in_body(self.base_pose(), self.object_pose(), ext)

    def step(self, action: torch.Tensor) -> torch.Tensor:
        """One high-level step with a normalised action (1, 5). Returns obs (1, 38)."""
        a = action.detach().to(torch.float32).reshape(1, 5).clamp(-1.0, 1.0)
        if self.look_at is not None:
            self._arm = self.look_at.step(self._arm[None], self._object_in_body())[0]
        self.step_command(command_from_action(a))
        self.last_action = a
        return self.observation()

    def step_command(self, command: torch.Tensor, steps: int | None = None) -> None:
        """Holds a physical 5D command (1, 5) for ``steps`` env steps (default: one high-level step)."""
        full = torch.cat([command.reshape(5), self._arm, self._grip])[None]
        for _ in range(steps or self.steps_per_high_level):
            if self.masked_depth_config is None:
                self.env.step(full)
            else:  # the cameras render only when masked_depth() asks
                step_without_obs(self.env, full)


def reachability_now(env: ManiSkillPlannerEnv, rm) -> float:
    """RM reachability of the target grasp from the current trunk pose."""
    return float(rm.reachability(env.target_in_body())[0])


__all__ = ["ManiSkillPlannerEnv", "reachability_now"]
