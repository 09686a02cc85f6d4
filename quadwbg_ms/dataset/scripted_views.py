"""The scripted motion that makes the export's viewpoints in ``QuadWBG-PickUp-v1``.

After each reset the robot is moved (teleported, standing) to 0.85-1.25 m in front of the
object, facing it, so the wrist camera can see it; then the arm visits random viewpoints:
arm configurations sampled around the ready pose and kept when the wrist camera's optical
axis points within ``max_view_angle_rad`` of the object (forward kinematics with pinocchio,
so no rendering is wasted), the gripper at a random opening. The same generator drives the
frame export (steps without observations, a render every ``steps_between_frames``) and the
RecordEpisode trajectories, so both see the same motion for the same seed.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from quadwbg_ms.robot import spec

ARM_SAMPLE_LOW = np.array([-0.6, 0.5, -2.3, -0.9, -0.6, -0.8])
"""Lower corner of the arm-joint box sampled for viewpoints (rad)."""
ARM_SAMPLE_HIGH = np.array([0.6, 2.5, -0.3, 0.9, 0.6, 0.8])
"""Upper corner of the same box (rad)."""


@dataclass(frozen=True)
class ViewScript:
    """Shape of one scripted episode."""

    frames_per_episode: int = 20
    """Frames rendered per episode (a reset draws a new object instance and scene)."""
    frames_per_viewpoint: int = 4
    """Frames between two new arm targets (the arm moves while they are rendered)."""
    steps_between_frames: int = 3
    """Control steps (50 Hz) simulated before each rendered frame."""
    settle_steps: int = 10
    """Control steps after placing the robot, before the first frame."""
    robot_distance_m: tuple[float, float] = (0.85, 1.25)
    """Range of the trunk's distance from the object after placement."""
    max_view_angle_rad: float = 0.25
    """Largest angle between the camera's optical axis and the direction to the object."""
    view_distance_m: tuple[float, float] = (0.3, 0.9)
    """Range of camera-to-object distances accepted."""
    candidates: int = 96
    """Arm configurations tried per viewpoint."""


class ArmViewSampler:
    """Arm joint targets that point the wrist camera at a world point (pinocchio FK)."""

    def __init__(self):
        from quadwbg_ms.robot.kinematics import ArmKinematics

        self.kin = ArmKinematics(ee_frame=spec.CAMERA_LINK)

    def sample(self, rng: np.random.Generator, world_from_body: np.ndarray, target_world: np.ndarray,
               script: ViewScript) -> np.ndarray:
        """One arm configuration (6,) looking at ``target_world`` (3,); the best candidate if none passes."""
        q = rng.uniform(ARM_SAMPLE_LOW, ARM_SAMPLE_HIGH, size=(script.candidates, 6))
        q = np.clip(q, self.kin.lower, self.kin.upper)
        cams = world_from_body[None] @ self.kin.fk_batch(q)
        tcps = world_from_body[None] @ self.kin.fk_batch(q, spec.TCP_LINK)
        to_target = target_world[None] - cams[:, :3, 3]
        dist = np.linalg.norm(to_target, axis=1)
        cos = np.einsum("ij,ij->i", cams[:, :3, 0], to_target) / np.maximum(dist, 1e-9)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
        ok = (angle < script.max_view_angle_rad) & (dist > script.view_distance_m[0]) \
            & (dist < script.view_distance_m[1]) & (cams[:, 2, 3] > 0.15) & (tcps[:, 2, 3] > 0.08)
        if ok.any():
            return q[rng.choice(np.flatnonzero(ok))]
        return q[int(np.argmin(angle + 10.0 * (cams[:, 2, 3] <= 0.15)))]


def place_robot_facing_object(u, rng: np.random.Generator, script: ViewScript) -> None:
    """Teleport the standing robot ``robot_distance_m`` in front of the object, facing it (env 0)."""
    obj = u.object.pose.p[0, :2].cpu().numpy()
    robot = u.base_pose.p[0, :2].cpu().numpy()
    away = robot - obj
    away /= max(float(np.linalg.norm(away)), 1e-6)
    xy = obj + rng.uniform(*script.robot_distance_m) * away
    yaw = float(np.arctan2(-away[1], -away[0]))
    env_idx = torch.arange(u.num_envs, device=u.device)
    u.reset_robot(env_idx, torch.tensor(xy, dtype=torch.float32, device=u.device)[None],
                  torch.tensor([yaw], dtype=torch.float32, device=u.device))
    u.agent.controller.reset()


def stand_legs(u) -> np.ndarray:
    """Leg joint targets of the stand keyframe (12,)."""
    kf = u.agent.keyframe_qpos("stand")
    return kf[u.agent.joint_indices(spec.LEG_JOINT_NAMES).cpu()].cpu().numpy()


def episode_actions(u, rng: np.random.Generator, script: ViewScript, sampler: ArmViewSampler
                    ) -> Iterator[tuple[np.ndarray, bool]]:
    """The scripted episode after a reset: yields ``(action (19,), render_after_this_step)``.

    Call :func:`place_robot_facing_object` first. Arm targets are sampled lazily from the
    current trunk pose, so the generator must be consumed while the env is stepped.
    """
    legs = stand_legs(u)
    arm = u.agent.robot.get_qpos()[0, u.agent.joint_indices(spec.ARM_JOINT_NAMES)].cpu().numpy()
    opening = spec.GRIPPER.max_opening_m / 2
    for _ in range(script.settle_steps):
        yield np.concatenate([legs, arm, [opening]]).astype(np.float32), False
    for frame in range(script.frames_per_episode):
        if frame % script.frames_per_viewpoint == 0:
            body = u.base_pose.to_transformation_matrix()[0].cpu().numpy()
            arm = sampler.sample(rng, body, u.object_centre()[0].cpu().numpy(), script)
            opening = float(rng.uniform(0.0, spec.GRIPPER.max_opening_m / 2))
        action = np.concatenate([legs, arm, [opening]]).astype(np.float32)
        for step in range(script.steps_between_frames):
            yield action, step == script.steps_between_frames - 1


__all__ = ["ArmViewSampler", "ViewScript", "episode_actions", "place_robot_facing_object", "stand_legs"]
