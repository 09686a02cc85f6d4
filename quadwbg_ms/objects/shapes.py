"""Procedural, watertight meshes of the seven object categories of the VBC / QuadWBG benchmark.

Every shape is built from closed primitives (spheres, boxes, solids of revolution) and
boolean unions (manifold3d), so each mesh is watertight by construction. Sizes follow the
real objects of VBC's set (YCB fruit, sugar and tea boxes, shampoo and chips-can bottles,
cups, bowls, a power drill), kept graspable by an 85 mm parallel gripper.

The concave shapes (cups, bowls, drills) also carry their own exact convex decomposition in
``mesh.metadata["convex_parts"]`` (a list of (N, 3) vertex arrays, one convex piece each): the
drill's primitives, and for the revolved cups and bowls convex pieces of the profile swept over
angular wedges of the mesh's own sections (:func:`revolved_convex_parts`). The build uses them as
collision shapes, so the collision matches the rendered surface (CoACD filled bowls' cavities).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

SECTIONS = 48
"""Angular sections of every solid of revolution."""


def _revolve(profile_rz: list[tuple[float, float]], sections: int = SECTIONS) -> trimesh.Trimesh:
    """Solid of revolution about z of a closed (r, z) polygon traced counter-clockwise."""
    mesh = trimesh.creation.revolve(np.asarray(profile_rz, float), sections=sections)
    mesh.fix_normals()
    return mesh


def _polygon_distance_m(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance of 2D points to a simple polygon, 0 inside it. Shapes: (P, 2), (V, 2) -> (P,)"""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pvk,vk->pv", points[:, None] - a, ab) / np.einsum("vk,vk->v", ab, ab), 0.0, 1.0)
    dist = np.linalg.norm(points[:, None] - (a + t[..., None] * ab), axis=2).min(axis=1)
    x, y = points[:, :1], points[:, 1:]
    spans = (a[:, 1] > y) != (b[:, 1] > y)
    dy = np.where(spans, b[:, 1] - a[:, 1], 1.0)
    crosses = spans & (x < a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy)
    return np.where(crosses.sum(axis=1) % 2 == 1, 0.0, dist)


def _hull_excess_m(points_rz: np.ndarray, profile_rz: np.ndarray, step_m: float = 1e-4) -> float:
    """How far the 2D convex hull of some profile points reaches outside the profile polygon."""
    hull = points_rz[ConvexHull(points_rz).vertices]
    ends = np.roll(hull, -1, axis=0)
    samples = [a + np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / step_m)))[:, None] * (b - a)
               for a, b in zip(hull, ends)]
    return float(_polygon_distance_m(np.concatenate(samples), profile_rz).max())


def _sweep(points_rz: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """Profile points placed at each angle about z. Shapes: (P, 2), (A,) -> (A * P, 3)"""
    r, z = points_rz[:, 0], points_rz[:, 1]
    c, s = np.cos(angles_rad)[:, None], np.sin(angles_rad)[:, None]
    return np.stack([c * r, s * r, np.broadcast_to(z, (len(angles_rad), len(z)))], axis=-1).reshape(-1, 3)


def revolved_convex_parts(profile_rz, pieces: list[tuple[int, ...]], sections: int = SECTIONS,
                          tol_m: float = 1.5e-3) -> list[np.ndarray]:
    """Convex decomposition of ``_revolve(profile_rz, sections)`` on the mesh's own vertices.

    ``pieces`` are convex polygons of profile indices that tile the profile, ordered along it.
    A piece on the axis (r = 0) is swept once around; the others are merged with their
    predecessor while the merged 2D hull stays within ``tol_m`` of the profile, and each group
    is swept over wedges of whole sections, the widest whose chord sagitta at the group's
    largest radius is at most ``tol_m``. The pieces contain the mesh and reach past its
    surface by at most ~2 ``tol_m`` (the profile's and the wedge's chords; 1.9-2.2 mm measured
    for the bowls at the default).

    Args:
        profile_rz: The closed (r, z) polygon given to ``_revolve``. Shape: (V, 2)
        pieces: Convex sub-polygons (indices into ``profile_rz``), adjacent ones consecutive.
        sections: Angular sections of the revolved mesh.
        tol_m: Largest chord error allowed when merging profile pieces and widening wedges.

    Returns:
        Vertex arrays of the convex pieces. Shapes: list of (N, 3)
    """
    prof = np.asarray(profile_rz, float)
    theta = 2 * np.pi * np.arange(sections + 1) / sections
    parts, groups = [], []
    for idx in pieces:
        pts = prof[list(idx)]
        if len(ConvexHull(pts).vertices) != len(pts):
            raise ValueError(f"profile piece {idx} is not a convex polygon")
        if np.any(pts[:, 0] <= 1e-12):
            parts.append(_sweep(pts, theta[:-1]))
        elif groups and _hull_excess_m(prof[sorted(groups[-1] | set(idx))], prof) <= tol_m:
            groups[-1] |= set(idx)
        else:
            groups.append(set(idx))
    for group in groups:
        pts = prof[sorted(group)]
        width = max(k for k in range(1, sections + 1)
                    if sections % k == 0 and pts[:, 0].max() * (1 - np.cos(np.pi * k / sections)) <= tol_m)
        parts += [_sweep(pts, theta[i:i + width + 1]) for i in range(0, sections, width)]
    return parts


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
    mesh = _revolve(profile)
    mesh.metadata["convex_parts"] = revolved_convex_parts(profile, [(0, 1, 4, 5), (1, 2, 3, 4)])
    return mesh


def bowl(radius_m: float, height_m: float, wall_m: float = 0.005, foot_radius_m: float = 0.04) -> trimesh.Trimesh:
    """Bowl: a curved wall from a flat foot to the rim."""
    n = 10
    t = np.linspace(0.0, 1.0, n)
    outer = [(foot_radius_m + (radius_m - foot_radius_m) * np.sin(0.5 * np.pi * s), height_m * s ** 1.5)
             for s in t]
    inner = [(max(r - wall_m, 0.0), max(z, 0.0) + wall_m * (1 - s)) for (r, z), s in zip(outer, t)]
    profile = [(0.0, 0.0)] + outer + inner[::-1][:-1] + [(0.0, wall_m)]
    profile[-2] = (max(foot_radius_m - wall_m, 0.0), wall_m)
    mesh = _revolve(profile)
    # the foot disc, the foot triangle, then the wall quads outer[i], outer[i + 1], inner[i + 1], inner[i]
    last = len(profile) - 1
    pieces = [(0, 1, last - 1, last), (1, 2, last - 1)] + [(1 + i, 2 + i, last - 1 - i, last - i)
                                                          for i in range(1, n - 1)]
    mesh.metadata["convex_parts"] = revolved_convex_parts(profile, pieces)
    return mesh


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
    parts = [motor, chuck, handle, battery]
    mesh = _union(parts)
    mesh.metadata["convex_parts"] = [p.vertices.copy() for p in parts]
    return mesh
