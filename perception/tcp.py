"""Conversion between graspnetAPI grasps and the robot's tool-centre-point (TCP) poses.

Robot TCP convention (used by the simulator side): x = approach, y = finger closing
direction, z = x cross y; origin midway between the finger pads. This equals the
graspnetAPI gripper frame, so the rotation is shared and only the origin may be moved
along the approach by ``approach_offset_m`` (e.g. ``depth - finger_length / 2`` puts it
at the pad centres; default 0 keeps graspnetAPI's grasp centre).
"""

from __future__ import annotations

import numpy as np

from .grasp_group import GraspGroup

__all__ = ["grasps_to_tcp_poses", "tcp_poses_to_grasps"]


def grasps_to_tcp_poses(grasps: GraspGroup, T_target_from_grasp_frame: np.ndarray | None = None,
                        approach_offset_m: float | np.ndarray = 0.0) -> np.ndarray:
    """TCP poses of grasps, optionally in another frame (e.g. the robot base).

    Args:
        grasps: Grasps in some frame (the camera frame as returned by the detector).
        T_target_from_grasp_frame: Transform into the wanted frame, e.g.
            ``Frame.T_base_from_cam``. Shape: (4, 4). Identity if omitted.
        approach_offset_m: Shift of the TCP origin along the approach, one for all grasps or one
            per grasp (Shape: (N,)).

    Returns:
        poses: ``T_target_from_tcp`` per grasp. Shape: (N, 4, 4).
    """
    g = grasps if T_target_from_grasp_frame is None else grasps.transform(T_target_from_grasp_frame)
    poses = g.poses()
    poses[:, :3, 3] += np.reshape(np.asarray(approach_offset_m, float), (-1, 1)) * poses[:, :3, 0]
    return poses


def tcp_poses_to_grasps(poses: np.ndarray, widths_m: np.ndarray, scores: np.ndarray | None = None,
                        heights_m: float = 0.022, depths_m: float = 0.02, approach_offset_m: float = 0.0,
                        object_ids: np.ndarray | int = -1) -> GraspGroup:
    """Inverse of :func:`grasps_to_tcp_poses` (poses Shape: (N, 4, 4), widths Shape: (N,))."""
    poses = np.asarray(poses, float)
    n = poses.shape[0]
    t = poses[:, :3, 3] - approach_offset_m * poses[:, :3, 0]
    s = np.ones(n) if scores is None else scores
    return GraspGroup.from_components(s, widths_m, np.full(n, heights_m), np.full(n, depths_m),
                                      poses[:, :3, :3], t, object_ids)
