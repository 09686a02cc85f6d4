"""The wrist RealSense D415: ManiSkill camera configs and the IR dot projector.

Three cameras ride on ``camera_link`` (x forward, y left, z up): ``wrist_rgb`` at its
origin and the IR pair ``wrist_ir_left`` / ``wrist_ir_right`` at y = -0.0175 m / -0.072 m
(55 mm baseline, D415 layout). The IR pair shares intrinsics (fx = 896.9 px at 1280x720,
scaled to the chosen resolution) and is lit by a textured spot light carrying the D415 dot
pattern that ships inside the ``sapien`` package. SAPIEN's CUDA-only StereoDepthSensor is
not used, so the same renders work on lavapipe and on GPUs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils.structs import Pose

from quadwbg_ms.robot import spec

RESOLUTIONS = {"640x360": (640, 360), "424x240": (424, 240), "1280x720": (1280, 720)}
WRIST_CAMERAS = ("wrist_rgb", "wrist_ir_left", "wrist_ir_right")
PROJECTOR_INTENSITY = 8.0
PROJECTOR_FOV_RAD = 1.4


def pattern_path() -> Path:
    """The D415 dot pattern PNG shipped with sapien."""
    import sapien

    path = Path(sapien.__file__).parent / "sensor" / "assets" / "patterns" / "d415.png"
    if not path.exists():
        raise FileNotFoundError(f"D415 pattern not found at {path}; is sapien 3.0.3 installed?")
    return path


def parse_resolution(resolution: str) -> tuple[int, int]:
    if resolution not in RESOLUTIONS:
        raise ValueError(f"unknown camera resolution {resolution!r}; valid: {', '.join(RESOLUTIONS)}")
    return RESOLUTIONS[resolution]


def intrinsics(width: int, height: int, fx: float) -> np.ndarray:
    """Pinhole intrinsics with the principal point at the image centre. Shape: (3, 3)"""
    return np.array([[fx, 0.0, width / 2.0], [0.0, fx, height / 2.0], [0.0, 0.0, 1.0]])


def d415_camera_configs(mount_uid: str, resolution: str = "640x360", shader_pack: str = "minimal"
                        ) -> list[CameraConfig]:
    """ManiSkill camera configs of the wrist RGB camera and the IR pair."""
    width, height = parse_resolution(resolution)
    d = spec.D415
    common = dict(width=width, height=height, near=d.near_m, far=d.far_m, entity_uid=mount_uid,
                  shader_pack=shader_pack)
    return [
        CameraConfig("wrist_rgb", Pose.create_from_pq([0, 0, 0]), intrinsic=intrinsics(width, height, d.rgb_fx(width)),
                     **common),
        CameraConfig("wrist_ir_left", Pose.create_from_pq([0, d.ir_left_y_m, 0]),
                     intrinsic=intrinsics(width, height, d.ir_fx(width)), **common),
        CameraConfig("wrist_ir_right", Pose.create_from_pq([0, d.ir_right_y_m, 0]),
                     intrinsic=intrinsics(width, height, d.ir_fx(width)), **common),
    ]


def attach_ir_projector(link, intensity: float = PROJECTOR_INTENSITY) -> list:
    """Mount a textured spot light with the D415 pattern on every sub-scene copy of ``link``.

    Args:
        link: ManiSkill ``Link`` of ``camera_link`` or a kinematic ``Actor`` (one SAPIEN entity
            per parallel env).

    Returns:
        The light components, one per env.
    """
    import sapien

    texture = sapien.render.RenderTexture2D(str(pattern_path()))
    lights = []
    for obj in link._objs:
        light = sapien.render.RenderTexturedLightComponent()
        light.color = [intensity] * 3
        light.inner_fov = PROJECTOR_FOV_RAD
        light.outer_fov = PROJECTOR_FOV_RAD
        light.texture = texture
        light.shadow = True
        light.local_pose = sapien.Pose([0, spec.D415.projector_y_m, 0])
        getattr(obj, "entity", obj).add_component(light)  # a Link's component or an Actor's entity
        lights.append(light)
    return lights
