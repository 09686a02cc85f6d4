"""The object set: 34 watertight instances in 7 categories, loadable by SAPIEN; user meshes."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import sapien
import trimesh
from scipy.spatial import cKDTree

from quadwbg_ms.objects import CATEGORIES, OBJECT_SPECS, ObjectAssetError, load_catalog, prepare_user_object
from quadwbg_ms.objects import catalog as catalog_module
from quadwbg_ms.paths import objects_dir
from quadwbg_ms.tasks.objects_scene import collision_density_kg_m3


def test_catalog_has_34_instances_in_7_categories():
    catalog = load_catalog()
    assert len(catalog) == 34 == len(OBJECT_SPECS)
    counts = Counter(entry["category"] for entry in catalog.values())
    assert set(counts) == set(CATEGORIES)
    assert all(n >= 4 for n in counts.values())


@pytest.mark.parametrize("name", [s.name for s in OBJECT_SPECS])
def test_instance_is_watertight_graspable_and_loads(name):
    folder = objects_dir() / name
    mesh = trimesh.load(folder / "visual.obj", force="mesh")
    assert mesh.is_watertight and mesh.volume > 0
    meta = load_catalog()[name]
    assert 0.01 < meta["mass_kg"] < 1.5
    # some side fits the 85 mm gripper (cups and bowls are taken by their wall)
    assert min(meta["extents_m"]) < 0.085 or meta["category"] in ("Cup", "Bowl")
    parts = sorted(folder.glob("collision_*.obj"))
    assert parts and (len(parts) > 1) == (meta["category"] in ("Cup", "Bowl", "Drill"))
    scene = sapien.Scene()
    builder = scene.create_actor_builder()
    for part in parts:
        builder.add_convex_collision_from_file(str(part), density=collision_density_kg_m3(meta))
    builder.add_visual_from_file(str(folder / "visual.obj"))
    actor = builder.build(name=name)
    body = actor.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    # the simulated body weighs the instance's mass, though its convex pieces overlap and pass the visual
    # solid (the task's density; PhysX's cooked hulls lose up to ~4 %: balls 0.96; catalog density: bowls 1.14)
    assert body.mass == pytest.approx(meta["mass_kg"], rel=0.05)


def test_user_mesh_round_trip(tmp_path, monkeypatch):
    monkeypatch.setenv("QUADWBG_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.05, 0.05, 0.1)).export(path)
    folder = prepare_user_object(path, concave=False)
    assert (folder / "visual.obj").exists() and (folder / "collision_00.obj").exists()


@pytest.mark.parametrize("make, match", [
    (lambda p: trimesh.Trimesh(trimesh.creation.box().vertices, trimesh.creation.box().faces[:-2]).export(p),
     "not watertight"),
    (lambda p: trimesh.creation.box(extents=(2.0, 2.0, 2.0)).export(p), "across"),
    (lambda p: p.write_text("not a mesh"), "cannot be read|empty"),
])
def test_user_mesh_errors(tmp_path, monkeypatch, make, match):
    monkeypatch.setenv("QUADWBG_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "bad.obj"
    make(path)
    with pytest.raises(ObjectAssetError, match=match):
        prepare_user_object(path)


def test_user_mesh_wrong_format(tmp_path):
    with pytest.raises(ObjectAssetError, match="format"):
        prepare_user_object(tmp_path / "mesh.fbx")


def _halfspaces(part: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    hull = part.convex_hull
    return hull.face_normals, np.einsum("ij,ij->i", hull.face_normals, hull.triangles[:, 0])


def _outside_depth_m(visual: trimesh.Trimesh, parts: list[trimesh.Trimesh], per_part: int = 1500) -> np.ndarray:
    """Distance outside the visual solid of points sampled uniformly in each collision piece (0 inside)."""
    rng = np.random.default_rng(0)
    surface, face = trimesh.sample.sample_surface(visual, 200_000, seed=0)
    normal, tree = visual.face_normals[face], cKDTree(surface)
    depths = []
    for part in parts:
        n, d = _halfspaces(part)
        q = rng.uniform(*part.bounds, size=(40 * per_part, 3))
        q = q[np.all(q @ n.T <= d, axis=1)][:per_part]
        dist, j = tree.query(q)
        depths.append(np.where(np.einsum("ij,ij->i", q - surface[j], normal[j]) > 0, dist, 0.0))
    return np.concatenate(depths)


@pytest.mark.parametrize("name", ["bowl_small", "paper_cup"])
def test_concave_collision_follows_the_visual_surface(name, tmp_path):
    """A bowl's or cup's collision pieces stay within 2.5 mm of the rendered surface and cover it;
    a rebuild leaves no stale pieces.

    (CoACD's 16 pieces had filled bowl_small's cavity 7 mm past it, paper_cup's 3.2 mm.)
    """
    spec = catalog_module.OBJECTS_BY_NAME[name]
    mesh = catalog_module._canonicalise(spec.make())
    (tmp_path / name).mkdir()
    (tmp_path / name / "collision_99.obj").write_text("a piece left by an older build")
    meta = catalog_module._write_instance(mesh, tmp_path / name, dict(density_kg_m3=spec.density_kg_m3), True)
    visual = trimesh.load(tmp_path / name / "visual.obj", force="mesh")
    parts = [trimesh.load(f, force="mesh") for f in sorted((tmp_path / name).glob("collision_*.obj"))]
    assert 1 < len(parts) == meta["num_collision_parts"] <= 65
    depth_m = _outside_depth_m(visual, parts)
    assert depth_m.max() < 2.5e-3
    assert np.mean(depth_m > 0.5e-3) < 0.15
    # no holes: points 1 mm under the visual surface lie in some piece (bar the rim's sharp edges)
    points, face = trimesh.sample.sample_surface(visual, 5000, seed=1)
    points = points - 1e-3 * visual.face_normals[face]
    covered = np.zeros(len(points), bool)
    for n, d in map(_halfspaces, parts):
        covered |= np.all(points @ n.T <= d + 1e-9, axis=1)
    assert covered.mean() > 0.99
