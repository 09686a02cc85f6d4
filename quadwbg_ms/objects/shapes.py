"""Procedural, watertight meshes of the seven object categories of the VBC / QuadWBG benchmark.

Every shape is built from closed primitives (spheres, boxes, solids of revolution) and
boolean unions (manifold3d), so each mesh is watertight by construction. Sizes follow the
real objects of VBC's set (YCB fruit, sugar and tea boxes, shampoo and chips-can bottles,
cups, bowls, a power drill), kept graspable by an 85 mm parallel gripper.
"""

from __future__ import annotations

import numpy as np
import trimesh


def _revolve(profile_rz: list[tuple[float, float]], sections: int = 48) -> trimesh.Trimesh:
    """Solid of revolution about z of a closed (r, z) polygon traced counter-clockwise."""
    mesh = trimesh.creation.revolve(np.asarray(profile_rz, float), sections=sections)
    mesh.fix_normals()
    return mesh


def ball(radius_m: float, squash: float = 1.0) -> trimesh.Trimesh:
    """Fruit-like ball; ``squash`` < 1 flattens it along z (an orange, a peach)."""
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius_m)
    mesh.apply_scale([1.0, 1.0, squash])
    return mesh


def box(size_m: tuple[float, float, float], bevel_m: float = 0.0) -> trimesh.Trimesh:
    """Cardboard box (sugar box, tea box, ...); optional bevel rounds the edges."""
    if bevel_m <= 0:
        return trimesh.creation.box(extents=size_m)
    inner = np.asarray(size_m) - 2 * bevel_m
    core = trimesh.creation.box(extents=inner)
    return trimesh.convex.convex_hull(
        np.concatenate([core.vertices + d for d in trimesh.creation.icosphere(1, bevel_m).vertices])
    )


def bottle(radius_m: float, height_m: float, neck_radius_m: float, neck_height_m: float,
           shoulder_m: float = 0.03) -> trimesh.Trimesh:
    """Bottle (shampoo, soda, chips can when the neck equals the body)."""
    body = height_m - neck_height_m - shoulder_m
    profile = [(0.0, 0.0), (radius_m, 0.0), (radius_m, body), (neck_radius_m, body + shoulder_m),
               (neck_radius_m, height_m), (0.0, height_m)]
    return _revolve(profile)


def cup(radius_top_m: float, radius_bottom_m: float, height_m: float, wall_m: float = 0.004,
        base_m: float = 0.006) -> trimesh.Trimesh:
    """Open cup with a tapered wall (YCB stacking cups, paper cups)."""
    profile = [(0.0, 0.0), (radius_bottom_m, 0.0), (radius_top_m, height_m),
               (radius_top_m - wall_m, height_m), (radius_bottom_m - wall_m, base_m), (0.0, base_m)]
    return _revolve(profile)


def bowl(radius_m: float, height_m: float, wall_m: float = 0.005, foot_radius_m: float = 0.04) -> trimesh.Trimesh:
    """Bowl: a curved wall from a flat foot to the rim."""
    n = 10
    t = np.linspace(0.0, 1.0, n)
    outer = [(foot_radius_m + (radius_m - foot_radius_m) * np.sin(0.5 * np.pi * s), height_m * s ** 1.5)
             for s in t]
    inner = [(max(r - wall_m, 0.0), max(z, 0.0) + wall_m * (1 - s)) for (r, z), s in zip(outer, t)]
    profile = [(0.0, 0.0)] + outer + inner[::-1][:-1] + [(0.0, wall_m)]
    profile[-2] = (max(foot_radius_m - wall_m, 0.0), wall_m)
    return _revolve(profile)


def _union(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    mesh = trimesh.boolean.union(parts, engine="manifold")
    mesh.merge_vertices()
    return mesh


def drill(body_length_m: float = 0.20, body_radius_m: float = 0.03, handle_length_m: float = 0.13,
          handle_size_m: tuple[float, float] = (0.04, 0.03), battery_size_m=(0.10, 0.075, 0.06),
          chuck_radius_m: float = 0.015) -> trimesh.Trimesh:
    """Power drill: motor body (cylinder along x), pistol handle, battery pack and chuck.

    The handle is the part the gripper is meant to take (about 30-40 mm thick).
    """
    motor = trimesh.creation.cylinder(radius=body_radius_m, height=body_length_m, sections=32)
    motor.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    chuck = trimesh.creation.cylinder(radius=chuck_radius_m, height=0.05, sections=24)
    chuck.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    chuck.apply_translation([body_length_m / 2 + 0.02, 0, 0])
    handle = trimesh.creation.box(extents=[handle_size_m[0], handle_size_m[1], handle_length_m])
    handle.apply_translation([-0.03, 0, -handle_length_m / 2 - 0.5 * body_radius_m])
    battery = trimesh.creation.box(extents=battery_size_m)
    battery.apply_translation([-0.02, 0, -handle_length_m - 0.5 * body_radius_m - battery_size_m[2] / 2 + 0.005])
    return _union([motor, chuck, handle, battery])
