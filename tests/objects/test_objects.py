"""The object set: 34 watertight instances in 7 categories, loadable by SAPIEN; user meshes."""

from __future__ import annotations

from collections import Counter

import pytest
import sapien
import trimesh

from quadwbg_ms.objects import CATEGORIES, OBJECT_SPECS, ObjectAssetError, load_catalog, prepare_user_object
from quadwbg_ms.paths import objects_dir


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
        builder.add_convex_collision_from_file(str(part), density=meta["density_kg_m3"])
    builder.add_visual_from_file(str(folder / "visual.obj"))
    actor = builder.build(name=name)
    body = actor.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    assert body.mass > 0.005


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
