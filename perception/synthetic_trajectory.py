"""Reference synthetic scenes and camera trajectories for tests and the benchmark."""

from __future__ import annotations

from typing import Literal

import numpy as np

from .synthetic_render import look_at
from .synthetic_scene import Scene, box, cylinder, plane, sphere

__all__ = ["TARGET_ID", "tabletop_scene", "approach_trajectory"]

TARGET_ID = 1
"""Segmentation id of the target object in :func:`tabletop_scene`."""

CYLINDER_AXIS = np.array([1.0, 0.3, 0.0]) / np.linalg.norm([1.0, 0.3, 0.0])
"""Axis of the lying cylinder target."""


def tabletop_scene(target: Literal["cylinder", "box", "sphere"] = "cylinder",
                   target_material: Literal["opaque", "transparent", "specular"] = "opaque") -> Scene:
    """A floor with the target at the origin and two distractors.

    Target: a lying cylinder (radius 30 mm, length 160 mm, axis ``CYLINDER_AXIS``), a box
    (60 x 100 x 80 mm) or a sphere (radius 35 mm). Distractors: a blue box and a green sphere.
    """
    kw = dict(object_id=TARGET_ID, material=target_material, texture_seed=2, colour_rgb=(0.8, 0.2, 0.2))
    if target == "cylinder":
        obj = cylinder([0.0, 0.0, 0.03], 0.03, 0.08, axis=CYLINDER_AXIS, **kw)
    elif target == "box":
        obj = box([0.0, 0.0, 0.04], [0.03, 0.05, 0.04], **kw)
    else:
        obj = sphere([0.0, 0.0, 0.035], 0.035, **kw)
    return Scene([
        plane(0.0, colour_rgb=(0.55, 0.5, 0.45), object_id=0, texture_seed=1),
        obj,
        box([0.17, 0.06, 0.04], [0.03, 0.05, 0.04], yaw_rad=0.4, colour_rgb=(0.2, 0.4, 0.8), object_id=2,
            texture_seed=3),
        sphere([-0.16, 0.1, 0.04], 0.04, colour_rgb=(0.3, 0.7, 0.3), object_id=3, texture_seed=4),
    ])


def approach_trajectory(num_frames: int, seed: int = 0, start_distance_m: float = 0.55,
                        end_distance_m: float = 0.35) -> list[np.ndarray]:
    """Wrist-camera poses that orbit and approach the target at the origin.

    The camera swings about 60 degrees in azimuth, descends in elevation, moves closer and
    its aim wanders by up to 3 cm, like an arm tracking the target while the body walks.

    Returns:
        ``T_world_from_irleft`` per frame, each Shape: (4, 4).
    """
    rng = np.random.default_rng(seed)
    az0 = rng.uniform(-np.pi, np.pi)
    swing = rng.choice([-1.0, 1.0]) * np.deg2rad(60.0)
    el0, el1 = np.deg2rad(rng.uniform(50, 65)), np.deg2rad(rng.uniform(35, 50))
    phase = rng.uniform(0, 2 * np.pi, 2)
    poses = []
    for s in np.linspace(0.0, 1.0, num_frames):
        az = az0 + swing * s
        el = el0 + (el1 - el0) * s
        r = start_distance_m + (end_distance_m - start_distance_m) * s
        eye = r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        aim = 0.03 * np.array([np.sin(4 * s + phase[0]), np.sin(3 * s + phase[1]), 0.0]) + [0, 0, 0.03]
        poses.append(look_at(eye, aim))
    return poses
