"""Perception for the wrist D415: active-IR stereo depth, target segmentation + tracking, grasps.

Pure numpy / OpenCV / scipy; imports neither sapien nor mani_skill, so it runs unchanged on
the real robot from plain arrays. Entry point: :class:`Perception`.
"""

from .annotation import Annotation, AnnotationSegmenter, AnnotationSegmenterConfig
from .camera import (
    D415_BASELINE_M,
    backproject_depth,
    d415_intrinsics,
    invert_transform,
    project_points,
    transform_points,
)
from .errors import (
    EmptyCloudError,
    EmptyMaskError,
    InvalidAnnotationError,
    InvalidFrameError,
    NotInitialisedError,
    PerceptionError,
    TargetOutOfViewError,
)
from .frame import Frame
from .grasp_detector import AntipodalGraspDetector, GraspDetectorConfig
from .grasp_group import GRASP_ARRAY_LEN, GraspGroup
from .gripper import GripperGeometry
from .metrics import DepthErrorStats, depth_error_stats, mask_iou
from .pipeline import Perception, PerceptionConfig, PerceptionOutput
from .pointcloud import estimate_normals, masked_cloud, voxel_downsample
from .protocols import Segmenter, Tracker
from .registration import RegistrationMaps, fill_depth_holes, registration_maps
from .silhouette import SilhouetteConfig, silhouette_solid
from .stereo import StereoConfig, StereoDepth, StereoResult
from .tcp import grasps_to_tcp_poses, tcp_poses_to_grasps
from .tracker import FlowTracker, FlowTrackerConfig

__all__ = [
    "Annotation",
    "AnnotationSegmenter",
    "AnnotationSegmenterConfig",
    "AntipodalGraspDetector",
    "D415_BASELINE_M",
    "DepthErrorStats",
    "EmptyCloudError",
    "EmptyMaskError",
    "FlowTracker",
    "FlowTrackerConfig",
    "Frame",
    "GRASP_ARRAY_LEN",
    "GraspDetectorConfig",
    "GraspGroup",
    "GripperGeometry",
    "InvalidAnnotationError",
    "InvalidFrameError",
    "NotInitialisedError",
    "Perception",
    "PerceptionConfig",
    "PerceptionError",
    "PerceptionOutput",
    "RegistrationMaps",
    "Segmenter",
    "SilhouetteConfig",
    "StereoConfig",
    "StereoDepth",
    "StereoResult",
    "TargetOutOfViewError",
    "Tracker",
    "backproject_depth",
    "d415_intrinsics",
    "depth_error_stats",
    "estimate_normals",
    "fill_depth_holes",
    "grasps_to_tcp_poses",
    "invert_transform",
    "mask_iou",
    "masked_cloud",
    "project_points",
    "registration_maps",
    "silhouette_solid",
    "tcp_poses_to_grasps",
    "transform_points",
    "voxel_downsample",
]
