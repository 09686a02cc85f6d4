"""Layout of a QuadWBG rendered dataset (``quadwbg export``), schema version 1.

A dataset is one folder::

    OUT/
      manifest.json               what is in the folder, the settings, sha256 of every file
      export.yaml                 the resolved ExportConfig (an output, never read back)
      shards/shard_00000.h5       frames 0 .. shard_size-1 (HDF5, one file per shard)
      shards/shard_00001.h5       ...
      grasp_labels/<instance>.npy object-frame grasp labels per object instance (N, 17)
      episodes/pickup.h5, .json   optional: ManiSkill RecordEpisode trajectories (state obs)

Every shard is an HDF5 file whose datasets all share the leading frame axis ``F`` (frames in
this shard); images are chunked one frame per chunk and gzip-compressed (level 4, shuffle).
``H, W`` = the wrist resolution (240 x 424 or 360 x 640). All poses are in the env (world)
frame unless named otherwise; quaternions are ``wxyz`` (SAPIEN's convention); camera frames
are OpenCV's (x right, y down, z forward).

===============================================  ==================  =========  ===========================
dataset                                          shape               dtype      meaning
===============================================  ==================  =========  ===========================
``rgb``                                          (F, H, W, 3)        uint8      wrist RGB camera
``ir_left``, ``ir_right``                        (F, H, W)           uint8      IR pair with the dot pattern
``depth_stereo_mm``                              (F, H, W)           uint16     SGBM stereo depth of the IR-left
                                                                                view, mm, 0 = invalid (as the
                                                                                D415's depth stream)
``depth_ideal_mm``                               (F, H, W)           int16      renderer's ideal depth, IR-left, mm
``segmentation``                                 (F, H, W)           int16      per-actor ids, IR-left view
``segmentation_rgb``                             (F, H, W)           int16      per-actor ids, RGB view
``cameras/<cam>/intrinsic_cv``                   (F, 3, 3)           float32    K, pixels; cam = ``wrist_rgb``,
                                                                                ``wrist_ir_left``, ``wrist_ir_right``
``cameras/<cam>/extrinsic_cv``                   (F, 3, 4)           float32    [R | t], world -> camera (OpenCV)
``cameras/<cam>/cam2world_gl``                   (F, 4, 4)           float32    camera (OpenGL axes) -> world
``object/pose``                                  (F, 7)              float32    object pose [x y z qw qx qy qz]
``object/T_irleft_from_object``                  (F, 4, 4)           float64    object pose in the IR-left frame
``object/actor_id``                              (F,)                int32      the object's id in ``segmentation``
``object/pixels_ir_left``                        (F,)                int32      object pixels in the IR-left view
``object/instance``, ``object/category``         (F,)                str        e.g. ``paper_cup``, ``Cup``
``robot/base_pose``                              (F, 7)              float32    trunk pose
``robot/qpos``                                   (F, 20)             float32    joint positions (ManiSkill order)
``robot/arm_target``                             (F, 6)              float32    commanded arm joint targets
``grasps/array``                                 (F, G, 17)          float32    grasp labels in the IR-left camera
                                                                                frame, graspnetAPI rows (score,
                                                                                width, height, depth, R 9, t 3,
                                                                                object id), best first, padded
                                                                                with NaN after ``count``
``grasps/count``                                 (F,)                int32      valid rows of ``grasps/array``
``frame/index``                                  (F,)                int64      global frame index
``frame/episode``                                (F,)                int64      episode id (its reset seed is
                                                                                ``seed + episode``)
``frame/step``                                   (F,)                int32      control steps since the reset
``frame/support_height_m``                       (F,)                float32    0, 0.3, 0.75 or 1.0
===============================================  ==================  =========  ===========================

Shard attributes: ``schema_version``, ``shard_index``, ``first_frame``, ``num_frames``,
``resolution``, ``segmentation_ids`` (JSON: id -> actor/link name).

**Grasp labels are detector-made, not ground truth.** Per object instance, the geometric
:class:`~quadwbg_ms.perception.AntipodalGraspDetector` runs on dense points sampled from the
instance's visual mesh, seen from several virtual viewpoints, with a floor disk as scene
points (so no grasp goes through the resting plane); the results are merged, NMS-filtered and
stored in the object frame (``grasp_labels/<instance>.npy``). Each frame's labels are those
grasps moved into the IR-left camera frame with the object's simulated pose. They are
kinematically plausible antipodal grasps, not grasps verified by executing them, and they
ignore supports other than the resting plane and any occlusion by the robot.

``manifest.json``: ``format`` (``quadwbg-dataset``), ``schema_version``, a ``header``
(``eval/report.py``'s ``result_header``), ``config`` (the settings that define the content),
``shards`` (``file``, ``index``, ``first_frame``, ``frames``, ``bytes``, ``sha256``),
``grasp_labels`` (``file``, ``instance``, ``count``, ``sha256``), ``episodes`` (files with
sha256, or null), ``total_frames``, ``complete``.
"""

from __future__ import annotations

SCHEMA_VERSION = 1
FORMAT_NAME = "quadwbg-dataset"
CAMERAS = ("wrist_rgb", "wrist_ir_left", "wrist_ir_right")
CAMERA_PARAMS = ("intrinsic_cv", "extrinsic_cv", "cam2world_gl")
IMAGE_KEYS = ("rgb", "ir_left", "ir_right", "depth_stereo_mm", "depth_ideal_mm", "segmentation", "segmentation_rgb")
STRING_KEYS = ("object/instance", "object/category")
GRASP_ROW_LEN = 17


def shard_name(index: int) -> str:
    """Relative path of shard ``index`` inside the dataset folder."""
    return f"shards/shard_{index:05d}.h5"


def grasp_label_name(instance: str) -> str:
    """Relative path of an instance's object-frame grasp labels."""
    return f"grasp_labels/{instance}.npy"


def frame_dtypes(height: int, width: int, max_grasps: int, num_joints: int = 20) -> dict[str, tuple[tuple, str]]:
    """Per-frame shape (without the leading F axis) and numpy dtype of every non-string dataset."""
    hw = (height, width)
    out: dict[str, tuple[tuple, str]] = {
        "rgb": ((*hw, 3), "uint8"),
        "ir_left": (hw, "uint8"),
        "ir_right": (hw, "uint8"),
        "depth_stereo_mm": (hw, "uint16"),
        "depth_ideal_mm": (hw, "int16"),
        "segmentation": (hw, "int16"),
        "segmentation_rgb": (hw, "int16"),
        "object/pose": ((7,), "float32"),
        "object/T_irleft_from_object": ((4, 4), "float64"),
        "object/actor_id": ((), "int32"),
        "object/pixels_ir_left": ((), "int32"),
        "robot/base_pose": ((7,), "float32"),
        "robot/qpos": ((num_joints,), "float32"),
        "robot/arm_target": ((6,), "float32"),
        "grasps/array": ((max_grasps, GRASP_ROW_LEN), "float32"),
        "grasps/count": ((), "int32"),
        "frame/index": ((), "int64"),
        "frame/episode": ((), "int64"),
        "frame/step": ((), "int32"),
        "frame/support_height_m": ((), "float32"),
    }
    for cam in CAMERAS:
        out[f"cameras/{cam}/intrinsic_cv"] = ((3, 3), "float32")
        out[f"cameras/{cam}/extrinsic_cv"] = ((3, 4), "float32")
        out[f"cameras/{cam}/cam2world_gl"] = ((4, 4), "float32")
    return out


__all__ = ["CAMERAS", "CAMERA_PARAMS", "FORMAT_NAME", "GRASP_ROW_LEN", "IMAGE_KEYS", "SCHEMA_VERSION",
           "STRING_KEYS", "frame_dtypes", "grasp_label_name", "shard_name"]
