"""One exported frame from a ManiSkill observation of ``QuadWBG-PickUp-v1`` (env 0)."""

from __future__ import annotations

import numpy as np

from quadwbg_ms.dataset.grasp_labels import labels_in_camera
from quadwbg_ms.dataset.schema import CAMERA_PARAMS, CAMERAS
from quadwbg_ms.perception import GraspGroup, StereoDepth
from quadwbg_ms.perception_io import frame_from_obs

_UINT16_MAX_MM = np.iinfo(np.uint16).max


def stereo_depth_mm(obs: dict, stereo: StereoDepth) -> np.ndarray:
    """SGBM depth of the IR-left view in mm, 0 = invalid. Shape: (H, W) uint16."""
    frame = frame_from_obs(obs)
    depth_m = stereo.compute(frame.ir_left, frame.ir_right, frame.K_ir, frame.baseline_m).depth_m
    return np.clip(np.round(depth_m * 1000.0), 0, _UINT16_MAX_MM).astype(np.uint16)


def build_frame(u, obs: dict, stereo: StereoDepth, object_labels: GraspGroup, category: str,
                index: int, episode: int, step: int, arm_target: np.ndarray) -> dict:
    """Every per-frame field of the schema, for env 0.

    Args:
        u: The unwrapped ``PickUpEnv`` (object pose, robot state).
        obs: Its observation in obs mode ``rgb+depth+segmentation``.
        stereo: The stereo matcher.
        object_labels: The instance's object-frame grasp labels (N, 17).
        category: The instance's category.
        index, episode, step: Global frame index, episode id, control steps since the reset.
        arm_target: Commanded arm joint targets (6,).
    """
    wrist = {k: v[0].cpu().numpy() for k, v in obs["sensor_data"]["wrist"].items()}
    params = {cam: {p: obs["sensor_param"][cam][p][0].cpu().numpy() for p in CAMERA_PARAMS} for cam in CAMERAS}
    actor_id = int(u.object._objs[0].per_scene_id)
    world_from_object = u.object.pose.to_transformation_matrix()[0].cpu().numpy().astype(np.float64)
    irleft_from_world = np.eye(4)
    irleft_from_world[:3] = params["wrist_ir_left"]["extrinsic_cv"]
    irleft_from_object = irleft_from_world @ world_from_object
    seg = wrist["segmentation"][..., 0]
    grasps = labels_in_camera(object_labels, irleft_from_object, actor_id)
    frame = {
        "rgb": wrist["rgb"],
        "ir_left": wrist["ir_left"][..., 0],
        "ir_right": wrist["ir_right"][..., 0],
        "depth_stereo_mm": stereo_depth_mm(obs, stereo),
        "depth_ideal_mm": wrist["depth"][..., 0],
        "segmentation": seg,
        "segmentation_rgb": wrist["segmentation_rgb"][..., 0],
        "object/pose": u.object.pose.raw_pose[0].cpu().numpy(),
        "object/T_irleft_from_object": irleft_from_object,
        "object/actor_id": actor_id,
        "object/pixels_ir_left": int((seg == actor_id).sum()),
        "object/instance": u.object_instance[0],
        "object/category": category,
        "robot/base_pose": u.base_pose.raw_pose[0].cpu().numpy(),
        "robot/qpos": u.agent.robot.get_qpos()[0].cpu().numpy(),
        "robot/arm_target": np.asarray(arm_target, np.float32),
        "grasps/array": grasps.grasp_group_array.astype(np.float32),
        "frame/index": index,
        "frame/episode": episode,
        "frame/step": step,
        "frame/support_height_m": float(u.support_height_m[0]),
    }
    for cam in CAMERAS:
        for p in CAMERA_PARAMS:
            frame[f"cameras/{cam}/{p}"] = params[cam][p]
    return frame


__all__ = ["build_frame", "stereo_depth_mm"]
