"""From ManiSkill observations of the wrist D415 to perception ``Frame`` objects and back.

The simulator side of the perception interface: it reads ``obs["sensor_data"]["wrist"]`` and
``obs["sensor_param"]`` (batched torch tensors) and builds the plain-array ``Frame`` that the
perception package takes, exactly as the robot's driver would. Ground truth (ideal depth,
segmentation) is exposed separately, for scoring and for the first-frame annotation only.
"""

from __future__ import annotations

import numpy as np

from quadwbg_ms.perception import Frame


def world_from_camera_cv(params: dict, camera: str, env_idx: int = 0) -> np.ndarray:
    """4x4 pose of a camera's OpenCV frame (x right, y down, z forward) in the env frame."""
    extrinsic = np.eye(4)
    extrinsic[:3] = params[camera]["extrinsic_cv"][env_idx].cpu().numpy()
    return np.linalg.inv(extrinsic)


def frame_from_obs(obs: dict, env_idx: int = 0, world_from_base: np.ndarray | None = None,
                   ideal_depth: bool = False) -> Frame:
    """A perception frame of env ``env_idx``.

    Args:
        obs: an observation with ``sensor_data["wrist"]`` and ``sensor_param`` (obs mode
            ``rgb+depth+segmentation``).
        world_from_base: 4x4 body pose in the env frame; None: the frame's "base" is the env frame.
        ideal_depth: pass the renderer's ideal depth as ``Frame.depth_m`` (ablation only: it
            skips stereo matching).
    """
    wrist = obs["sensor_data"]["wrist"]
    params = obs["sensor_param"]
    world_from_ir = world_from_camera_cv(params, "wrist_ir_left", env_idx)
    world_from_rgb = world_from_camera_cv(params, "wrist_rgb", env_idx)
    world_from_right = world_from_camera_cv(params, "wrist_ir_right", env_idx)
    base_from_world = np.eye(4) if world_from_base is None else np.linalg.inv(world_from_base)
    baseline = float(np.linalg.norm(world_from_right[:3, 3] - world_from_ir[:3, 3]))
    depth = ideal_depth_m(obs, env_idx) if ideal_depth else None
    return Frame(
        rgb=wrist["rgb"][env_idx].cpu().numpy(),
        ir_left=wrist["ir_left"][env_idx, ..., 0].cpu().numpy(),
        ir_right=wrist["ir_right"][env_idx, ..., 0].cpu().numpy(),
        K_ir=params["wrist_ir_left"]["intrinsic_cv"][env_idx].cpu().numpy().astype(np.float64),
        K_rgb=params["wrist_rgb"]["intrinsic_cv"][env_idx].cpu().numpy().astype(np.float64),
        T_rgb_from_irleft=np.linalg.inv(world_from_rgb) @ world_from_ir,
        T_base_from_cam=base_from_world @ world_from_ir,
        baseline_m=baseline,
        depth_m=depth,
        gravity_base=base_from_world[:3, :3] @ np.array([0.0, 0.0, -1.0]),  # the body's IMU
    )


def target_mask(obs: dict, actor_id: int, view: str = "rgb", env_idx: int = 0) -> np.ndarray:
    """Ground-truth mask of one actor (``segmentation_rgb`` for view ``rgb``, else the IR-left view)."""
    key = "segmentation_rgb" if view == "rgb" else "segmentation"
    return obs["sensor_data"]["wrist"][key][env_idx, ..., 0].cpu().numpy() == actor_id


def ideal_depth_m(obs: dict, env_idx: int = 0) -> np.ndarray:
    """The renderer's ideal depth of the IR-left camera in metres (scoring only)."""
    return obs["sensor_data"]["wrist"]["depth"][env_idx, ..., 0].cpu().numpy().astype(np.float32) / 1000.0
