"""The 34-instance, 7-category object set and its build into ``assets/objects``.

Each instance is a procedural, watertight mesh (``shapes``) modelled on an object of VBC's
set, with a density for its mass. The build writes per instance a visual OBJ, collision
OBJs (convex hull for convex shapes; for the concave cups, bowls and drills the exact convex
pieces their ``shapes`` function builds, within ~2 mm of the visual surface) and ``meta.json``;
``catalog.json`` lists them all. Users add their own meshes with :func:`prepare_user_object`
(concave ones are split by CoACD).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from quadwbg_ms.objects import shapes
from quadwbg_ms.paths import cache_dir, objects_dir

logger = logging.getLogger(__name__)

CATEGORIES = ("Ball", "Long Box", "Square Box", "Bottle", "Cup", "Bowl", "Drill")
CONCAVE_CATEGORIES = ("Cup", "Bowl", "Drill")
TRANSPARENT_CATEGORIES = ("Bottle", "Cup")
"""Categories that have a transparent/specular material variant (glass bottles and cups)."""
BUILD_VERSION = 4


class ObjectAssetError(ValueError):
    """A mesh cannot be used as a task object (missing, empty, not watertight, wrong size)."""


@dataclass(frozen=True)
class ObjectSpec:
    """One instance of the object set."""

    name: str
    category: str
    make: Callable[[], trimesh.Trimesh] = field(repr=False, compare=False)
    density_kg_m3: float
    rgba: tuple[float, float, float, float]
    like: str
    """The real object the shape is modelled on."""


def _spec(name, category, make, density, rgba, like) -> ObjectSpec:
    return ObjectSpec(name, category, make, density, rgba, like)


OBJECT_SPECS: tuple[ObjectSpec, ...] = (
    # Ball: YCB fruit and balls, diameters 50-74 mm.
    _spec("apple", "Ball", lambda: shapes.ball(0.037, 0.92), 850, (0.75, 0.1, 0.1, 1), "YCB apple"),
    _spec("orange", "Ball", lambda: shapes.ball(0.036, 0.95), 900, (0.95, 0.55, 0.05, 1), "YCB orange"),
    _spec("lemon", "Ball", lambda: shapes.ball(0.027, 1.25), 900, (0.95, 0.9, 0.2, 1), "YCB lemon"),
    _spec("peach", "Ball", lambda: shapes.ball(0.030, 0.95), 900, (0.95, 0.6, 0.45, 1), "YCB peach"),
    _spec("plum", "Ball", lambda: shapes.ball(0.025, 1.0), 950, (0.45, 0.1, 0.4, 1), "YCB plum"),
    # Long box: sugar, pudding-pack and cracker-like boxes, one side <= 70 mm.
    _spec("sugar_box", "Long Box", lambda: shapes.box((0.092, 0.045, 0.175)), 450, (0.95, 0.9, 0.7, 1),
          "YCB sugar box"),
    _spec("tea_box_long", "Long Box", lambda: shapes.box((0.06, 0.05, 0.16)), 300, (0.2, 0.5, 0.3, 1),
          "tea box"),
    _spec("rice_box", "Long Box", lambda: shapes.box((0.07, 0.05, 0.20)), 500, (0.8, 0.3, 0.2, 1), "rice box"),
    _spec("spaghetti_box", "Long Box", lambda: shapes.box((0.06, 0.03, 0.25)), 450, (0.2, 0.3, 0.8, 1),
          "pasta box"),
    _spec("toothpaste_box", "Long Box", lambda: shapes.box((0.19, 0.045, 0.04), 0.003), 350,
          (0.9, 0.9, 0.95, 1), "toothpaste box lying flat"),
    # Square box: tea boxes, gelatin and pudding boxes, 60-80 mm.
    _spec("gelatin_box", "Square Box", lambda: shapes.box((0.085, 0.073, 0.028)), 500, (0.8, 0.2, 0.3, 1),
          "YCB gelatin box"),
    _spec("pudding_box", "Square Box", lambda: shapes.box((0.10, 0.075, 0.035)), 450, (0.6, 0.4, 0.2, 1),
          "YCB pudding box (7.5 cm deep so it fits the 85 mm gripper)"),
    _spec("tea_box_square", "Square Box", lambda: shapes.box((0.07, 0.07, 0.07), 0.004), 300,
          (0.1, 0.4, 0.2, 1), "square tea box"),
    _spec("cube_box", "Square Box", lambda: shapes.box((0.06, 0.06, 0.06)), 400, (0.9, 0.6, 0.1, 1),
          "small cube box"),
    _spec("jello_box", "Square Box", lambda: shapes.box((0.075, 0.065, 0.05)), 450, (0.3, 0.2, 0.7, 1),
          "jello box"),
    # Bottle: shampoo, bleach-like, soda and chips-can bottles.
    _spec("shampoo", "Bottle", lambda: shapes.bottle(0.032, 0.20, 0.012, 0.03), 700, (0.3, 0.6, 0.9, 1),
          "shampoo bottle"),
    _spec("soda_bottle", "Bottle", lambda: shapes.bottle(0.034, 0.24, 0.013, 0.05, 0.05), 600,
          (0.2, 0.7, 0.3, 1), "500 ml soda bottle"),
    _spec("chips_can", "Bottle", lambda: shapes.bottle(0.037, 0.25, 0.037, 0.0, 0.0), 350,
          (0.9, 0.2, 0.2, 1), "YCB chips can"),
    _spec("mustard", "Bottle", lambda: shapes.bottle(0.03, 0.19, 0.01, 0.03, 0.04), 700, (0.95, 0.85, 0.1, 1),
          "YCB mustard bottle (round)"),
    _spec("water_bottle", "Bottle", lambda: shapes.bottle(0.033, 0.22, 0.014, 0.04, 0.05), 650,
          (0.7, 0.85, 0.95, 1), "water bottle"),
    # Cup: YCB stacking cups and mugs without handle.
    _spec("cup_small", "Cup", lambda: shapes.cup(0.035, 0.028, 0.07), 1000, (0.9, 0.3, 0.3, 1),
          "YCB cup (small)"),
    _spec("cup_medium", "Cup", lambda: shapes.cup(0.040, 0.032, 0.085), 1000, (0.3, 0.7, 0.3, 1),
          "YCB cup (medium)"),
    _spec("cup_large", "Cup", lambda: shapes.cup(0.045, 0.035, 0.10), 1000, (0.3, 0.3, 0.9, 1),
          "YCB cup (large)"),
    _spec("paper_cup", "Cup", lambda: shapes.cup(0.040, 0.028, 0.095, 0.003), 900, (0.95, 0.95, 0.9, 1),
          "paper cup"),
    _spec("tumbler", "Cup", lambda: shapes.cup(0.036, 0.033, 0.11, 0.004, 0.01), 1100, (0.6, 0.6, 0.65, 1),
          "tumbler"),
    # Bowl: YCB bowl and smaller bowls.
    _spec("bowl_ycb", "Bowl", lambda: shapes.bowl(0.08, 0.055), 1800, (0.85, 0.2, 0.2, 1), "YCB bowl"),
    _spec("bowl_small", "Bowl", lambda: shapes.bowl(0.065, 0.045, 0.005, 0.035), 1800, (0.9, 0.9, 0.85, 1),
          "rice bowl"),
    _spec("bowl_deep", "Bowl", lambda: shapes.bowl(0.07, 0.07, 0.006, 0.035), 1800, (0.3, 0.5, 0.8, 1),
          "deep bowl"),
    _spec("bowl_flat", "Bowl", lambda: shapes.bowl(0.09, 0.04, 0.005, 0.05), 1800, (0.6, 0.8, 0.6, 1),
          "flat bowl"),
    # Drill: power drills of several sizes.
    _spec("drill_ycb", "Drill", lambda: shapes.drill(), 700, (0.1, 0.35, 0.6, 1), "YCB power drill"),
    _spec("drill_compact", "Drill", lambda: shapes.drill(0.16, 0.027, 0.11, (0.038, 0.03), (0.085, 0.065, 0.05)),
          700, (0.9, 0.5, 0.1, 1), "compact drill"),
    _spec("drill_large", "Drill", lambda: shapes.drill(0.23, 0.033, 0.14, (0.042, 0.034), (0.11, 0.08, 0.065)),
          700, (0.2, 0.2, 0.2, 1), "hammer drill"),
    _spec("screwdriver_gun", "Drill", lambda: shapes.drill(0.14, 0.022, 0.10, (0.034, 0.028), (0.07, 0.05, 0.04),
                                                          0.01), 700, (0.8, 0.1, 0.1, 1), "electric screwdriver"),
    _spec("drill_slim", "Drill", lambda: shapes.drill(0.19, 0.025, 0.12, (0.036, 0.028), (0.09, 0.06, 0.05)),
          700, (0.5, 0.7, 0.2, 1), "slim drill"),
)
OBJECTS_BY_NAME = {s.name: s for s in OBJECT_SPECS}


def names_in_category(category: str) -> list[str]:
    if category not in CATEGORIES:
        raise ValueError(f"unknown object category {category!r}; valid: {', '.join(CATEGORIES)}")
    return [s.name for s in OBJECT_SPECS if s.category == category]


def _canonicalise(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Put the mesh (and its ``convex_parts``, if any) on z = 0, centred in x/y on its bounding box."""
    lo, hi = mesh.bounds
    offset = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    mesh = mesh.copy()
    mesh.apply_translation(offset)
    if "convex_parts" in mesh.metadata:
        mesh.metadata["convex_parts"] = [np.asarray(p) + offset for p in mesh.metadata["convex_parts"]]
    return mesh


def check_mesh(mesh: trimesh.Trimesh, source: str, max_extent_m: float = 0.5) -> None:
    """Raise :class:`ObjectAssetError` when a mesh cannot be a task object."""
    if mesh is None or len(mesh.faces) == 0:
        raise ObjectAssetError(f"{source}: the mesh is empty")
    if not mesh.is_watertight:
        raise ObjectAssetError(f"{source}: the mesh is not watertight (needed for its volume, mass and "
                               "collision decomposition); repair it, e.g. with trimesh.repair or Blender")
    if mesh.volume <= 1e-7:
        raise ObjectAssetError(f"{source}: the mesh has no volume ({mesh.volume:.3g} m^3); inverted normals?")
    extent = float(np.max(mesh.extents))
    if extent > max_extent_m:
        raise ObjectAssetError(f"{source}: the mesh is {extent:.2f} m across (> {max_extent_m} m); "
                               "meshes are read in metres, pass a scale")


def _collision_parts(mesh: trimesh.Trimesh, concave: bool) -> list[trimesh.Trimesh]:
    """Convex collision pieces: the hull, the shape's own pieces (``shapes``), else CoACD's."""
    if not concave:
        return [mesh.convex_hull]
    if "convex_parts" in mesh.metadata:
        return [trimesh.convex.convex_hull(p) for p in mesh.metadata["convex_parts"]]
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), threshold=0.04, max_convex_hull=16,
                            preprocess_mode="off", seed=0)
    return [trimesh.Trimesh(v, f).convex_hull for v, f in parts]


def _write_instance(mesh: trimesh.Trimesh, out: Path, meta: dict, concave: bool) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    (out / "visual.obj").write_text(trimesh.exchange.obj.export_obj(mesh, include_normals=True))
    parts = _collision_parts(mesh, concave)
    for stale in out.glob("collision_*.obj"):  # an older build may have had more pieces
        stale.unlink()
    for i, part in enumerate(parts):
        (out / f"collision_{i:02d}.obj").write_text(trimesh.exchange.obj.export_obj(part))
    meta = dict(meta, mass_kg=float(mesh.volume * meta["density_kg_m3"]), volume_m3=float(mesh.volume),
                extents_m=[float(x) for x in mesh.extents], num_collision_parts=len(parts),
                collision_volume_m3=float(sum(p.volume for p in parts)), triangles=int(len(mesh.faces)))
    (out / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return meta


def _build_hash() -> str:
    h = hashlib.sha256()
    for mod in (shapes, ):
        h.update(Path(mod.__file__).read_bytes())
    h.update(Path(__file__).read_bytes())
    h.update(str(BUILD_VERSION).encode())
    return h.hexdigest()[:16]


def build_object_set(out_dir: Path | None = None, force: bool = False, progress: bool = True) -> Path:
    """Build all instances into ``out_dir`` (default ``assets/objects``); returns catalog.json."""
    from tqdm import tqdm

    out_dir = Path(out_dir or objects_dir())
    catalog_path = out_dir / "catalog.json"
    digest = _build_hash()
    if not force and catalog_path.exists() and json.loads(catalog_path.read_text()).get("hash") == digest:
        return catalog_path
    entries = []
    for spec in tqdm(OBJECT_SPECS, desc="object set", disable=not progress):
        mesh = _canonicalise(spec.make())
        check_mesh(mesh, spec.name)
        meta = dict(name=spec.name, category=spec.category, density_kg_m3=spec.density_kg_m3,
                    rgba=list(spec.rgba), like=spec.like,
                    has_transparent_variant=spec.category in TRANSPARENT_CATEGORIES)
        entries.append(_write_instance(mesh, out_dir / spec.name, meta, spec.category in CONCAVE_CATEGORIES))
    catalog_path.write_text(json.dumps(dict(hash=digest, objects=entries), indent=2, sort_keys=True) + "\n")
    logger.info("object set written to %s (%d instances)", out_dir, len(entries))
    return catalog_path


def load_catalog(out_dir: Path | None = None) -> dict[str, dict]:
    """Metadata of the built object set, by name."""
    path = Path(out_dir or objects_dir()) / "catalog.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `make setup` (or `quadwbg build-assets`)")
    return {e["name"]: e for e in json.loads(path.read_text())["objects"]}


def prepare_user_object(path: str | Path, category: str = "Custom", scale: float = 1.0,
                        density_kg_m3: float = 600.0, concave: bool = True) -> Path:
    """Check a user mesh (OBJ/STL/GLB/PLY, metres) and build its task assets in the cache.

    Returns the folder (visual.obj, collision_*.obj, meta.json) that tasks load with
    ``object_path=``. Raises :class:`ObjectAssetError` with the reason when it is unusable.
    """
    path = Path(path)
    if path.suffix.lower() not in (".obj", ".stl", ".glb", ".gltf", ".ply"):
        raise ObjectAssetError(f"{path}: unsupported mesh format {path.suffix!r}; use OBJ, STL, GLB or PLY")
    if not path.exists():
        raise ObjectAssetError(f"{path}: no such file")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many types for broken files
        raise ObjectAssetError(f"{path}: cannot be read as a mesh ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ObjectAssetError(f"{path}: the mesh is empty")
    mesh.apply_scale(scale)
    check_mesh(mesh, str(path))
    mesh = _canonicalise(mesh)
    key = hashlib.sha256(path.read_bytes() + f"{scale}{density_kg_m3}{concave}{BUILD_VERSION}".encode())
    out = cache_dir() / "user_objects" / f"{path.stem}-{key.hexdigest()[:12]}"
    if (out / "meta.json").exists():
        return out
    meta = dict(name=path.stem, category=category, density_kg_m3=density_kg_m3, rgba=[0.7, 0.7, 0.7, 1.0],
                like=str(path), has_transparent_variant=False)
    _write_instance(mesh, out, meta, concave)
    return out


__all__ = ["CATEGORIES", "OBJECT_SPECS", "ObjectAssetError", "ObjectSpec", "build_object_set",
           "check_mesh", "load_catalog", "names_in_category", "prepare_user_object"]
