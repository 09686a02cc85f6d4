"""The task object: resolving a category / instance / user mesh, and loading one per env."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import sapien
import torch
from mani_skill.utils.structs.actor import Actor
from mani_skill.utils.structs.pose import Pose

from quadwbg_ms.objects import CATEGORIES, TRANSPARENT_CATEGORIES, load_catalog, names_in_category
from quadwbg_ms.paths import objects_dir


def collision_density_kg_m3(meta: dict) -> float:
    """Density to give each collision piece so the actor weighs the instance's ``mass_kg``.

    SAPIEN sums density x volume over the pieces, and a concave object's convex pieces overlap and
    reach slightly past the visual solid, so the catalog density would make it heavier (the
    CoACD-filled bowls had weighed ~2x). Builds before ``collision_volume_m3`` was recorded keep
    the catalog density.
    """
    volume = meta.get("collision_volume_m3")
    if not volume or "mass_kg" not in meta:
        return float(meta["density_kg_m3"])
    return float(meta["mass_kg"]) / float(volume)


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"invalid {name}={value!r}; valid choices: {', '.join(map(repr, choices))}")


class ObjectSceneMixin:
    """Loads ``self.object`` (one instance per env, merged into one batched Actor).

    Subclasses set ``self.object_names``, ``self.object_dirs`` (from :meth:`_resolve_objects`)
    and ``self.transparent`` before ``BaseEnv.__init__``, and call :meth:`_load_objects` in
    ``_load_scene``.
    """

    @staticmethod
    def _resolve_objects(category, object_id, object_path, transparent) -> tuple[list[str], list[Path]]:
        if object_path is not None:
            from quadwbg_ms.objects import prepare_user_object

            path = Path(object_path)
            folder = path if path.is_dir() else prepare_user_object(path)
            if not (folder / "meta.json").exists():
                raise ValueError(f"object_path={object_path!r} is neither a mesh file nor a prepared object folder")
            return [folder.name], [folder]
        if category is not None:
            _check_choice("object_category", category, CATEGORIES)
        names = names_in_category(category) if category is not None else [
            n for c in CATEGORIES for n in names_in_category(c)]
        if object_id is not None:
            _check_choice("object_id", object_id, names)
            names = [object_id]
        catalog = load_catalog()
        if transparent:
            names = [n for n in names if catalog[n]["category"] in TRANSPARENT_CATEGORIES]
            if not names:
                raise ValueError(f"transparent=True needs a category in {TRANSPARENT_CATEGORIES}; "
                                 f"got object_category={category!r}, object_id={object_id!r}")
        return names, [objects_dir() / n for n in names]

    def _load_objects(self):
        choice = self._batched_episode_rng.choice(len(self.object_names), replace=True)
        objs, halves, categories = [], [], []
        pad = sapien.physx.PhysxMaterial(static_friction=1.0, dynamic_friction=1.0, restitution=0.0)
        for i, k in enumerate(np.atleast_1d(choice)):
            folder = self.object_dirs[int(k)]
            meta = json.loads((folder / "meta.json").read_text())
            builder = self.scene.create_actor_builder()
            density = collision_density_kg_m3(meta)
            for part in sorted(folder.glob("collision_*.obj")):
                builder.add_convex_collision_from_file(str(part), material=pad, density=density)
            builder.add_visual_from_file(str(folder / "visual.obj"), material=self._object_material(meta))
            builder.initial_pose = sapien.Pose(p=[0, 0, 2.0 + i])
            builder.set_scene_idxs([i])
            actor = builder.build(name=f"object-{i}")
            self.remove_from_state_dict_registry(actor)
            objs.append(actor)
            halves.append(meta["extents_m"][2] / 2)
            categories.append(CATEGORIES.index(meta["category"]) if meta["category"] in CATEGORIES else -1)
        self.object = Actor.merge(objs, name="object")
        self.add_to_state_dict_registry(self.object)
        self.object_half_height_m = torch.tensor(halves, device=self.device)
        self.object_category_idx = torch.tensor(categories, device=self.device)
        self.object_instance = [self.object_names[int(k)] for k in np.atleast_1d(choice)]

    def _object_material(self, meta: dict) -> sapien.render.RenderMaterial:
        if self.transparent:
            return sapien.render.RenderMaterial(base_color=[0.9, 0.95, 1.0, 0.15], roughness=0.02, metallic=0.0,
                                                transmission=1.0, ior=1.5, specular=1.0)
        return sapien.render.RenderMaterial(base_color=meta["rgba"], roughness=0.6, metallic=0.0)

    def object_centre(self) -> torch.Tensor:
        """World position of the object's bounding-box centre. Shape: (N, 3)"""
        offset = torch.zeros(self.num_envs, 3, device=self.device)
        offset[:, 2] = self.object_half_height_m
        return (self.object.pose * Pose.create_from_pq(offset)).p
